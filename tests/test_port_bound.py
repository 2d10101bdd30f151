"""The port's declared acceleration bound, checked between samples (``Shield.check_port_step``): the rows
assume it within the period, so a port that breaks it is an error, and the environment's own stations keep it."""

import gymnasium as gym
import numpy as np
import pytest

import slider_gym  # noqa: F401  (registers SliderDock-v0)
from shields import Shield, ShieldWrapper
from slider_gym.config import SliderConfig


def test_a_velocity_reversal_between_samples_is_refused():
    """A 'constant' station (acceleration bound 0) whose velocity reverses between two samples: each sample alone
    is within the speed bound, the step between them is not."""
    sh = Shield(SliderConfig(station_motion="constant", station_speed=0.05))
    x = np.array([1.5, 0.2, np.pi, 0.0, 0.0, 0.0])
    before, after = np.array([0.0, 0.0, 0.0, 0.05]), np.array([0.0, 0.0005, 0.0, -0.05])
    assert sh.project(x, [-0.2, 0.0, 0.0], port=before).status == "optimal"
    assert sh.project(x, [-0.2, 0.0, 0.0], port=after).status == "optimal"  # stateless: each alone passes
    with pytest.raises(ValueError, match="velocity changed by"):
        sh.project(x, [-0.2, 0.0, 0.0], port=after, port_prev=before)
    # the straight line at the previous velocity is kept: no error
    sh.project(x, [-0.2, 0.0, 0.0], port=np.array([0.0, 0.0005, 0.0, 0.05]), port_prev=before)
    with pytest.raises(ValueError, match="position left"):  # a jump of the position at a constant velocity
        sh.check_port_step(before, np.array([0.001, 0.0005, 0.0, 0.05]))


@pytest.mark.parametrize("motion", ["constant", "circle", "random"])
def test_the_environments_stations_keep_their_declared_bound(motion):
    """ShieldWrapper checks every period of a moving station: the environment's own trajectories never trip it
    (to the check's rounding allowance), over an episode of 600 periods."""
    env = ShieldWrapper(gym.make("SliderDock-v0", station_motion=motion, terminate_on_collision=False))
    env.reset(seed=4)
    for _ in range(600):
        _, _, term, trunc, _ = env.step(np.array([0.1, -0.05, 0.0]))
        if term or trunc:
            env.reset()


def test_the_wrapper_stops_at_a_port_that_breaks_its_bound():
    env = ShieldWrapper(gym.make("SliderDock-v0", station_motion="constant", terminate_on_collision=False))
    env.reset(seed=1)
    env.step(np.zeros(3))
    env.unwrapped.port[2:4] *= -1.0  # the port's velocity reversed between samples
    with pytest.raises(ValueError, match="acceleration"):
        env.step(np.zeros(3))

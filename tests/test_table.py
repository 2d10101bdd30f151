"""The bounded air-bearing table: its edges end the episode, starts are validated against it,
and the plant's speed bounds make the observation space finite and honest.

Each test fails if its feature breaks: the kernel's off-table output, the env's termination and
info flag, the config's check that the start distribution fits, reset's rejection of off-table
and too-fast starts, and every observation (also under declared uncertainty, at the extreme
commands) lying in the finite space.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import slider_gym  # noqa: F401  (registers SliderDock-v0)
from slider_gym import SliderConfig, SliderDockEnv, kernels
from slider_gym.config import Uncertainty
from slider_gym.env import observation_high

CFG = SliderConfig()
EDGE_X = (CFG.table_half_x - 0.004, 0.0, 0.0, 0.5, 0.0, 0.0)  # 4 mm from the +x edge, heading +x at 0.5 m/s


def test_default_table_holds_every_start_with_room():
    assert (CFG.table_half_x, CFG.table_half_y) == (5.0, 5.0)
    env = gym.make("SliderDock-v0", start_view="any")
    starts = np.array([env.reset(seed=i)[1]["state"] for i in range(300)])
    assert np.abs(starts[:, :2]).max() <= CFG.start_r_max < 5.0
    assert np.hypot(starts[:, 0], starts[:, 1]).max() > 3.9  # the distribution does reach out to r = 4 m


@pytest.mark.parametrize("changes", [dict(table_half_x=4.0), dict(table_half_y=3.5), dict(start_r_max=5.0),
                                     dict(table_half_x=0.0), dict(table_half_y=-5.0)])
def test_config_rejects_a_table_the_starts_do_not_fit_on(changes):
    with pytest.raises(ValueError, match="table"):
        CFG.replace(**changes)


def test_kernel_reports_off_table_and_nothing_else_changes():
    task, plant = kernels.task_params(CFG), CFG.plant_params
    assert task.shape == (kernels.N_TASK,) and task[kernels.T_TABLE_X] == 5.0 and task[kernels.T_TABLE_Y] == 5.0
    out, new = np.empty(kernels.N_OUT), np.empty(6)
    s = np.array(EDGE_X)
    crossed = None
    for k in range(3):
        assert kernels.task_period(s, np.array([0.5, 0.0, 0.0]), s[2], plant, task, new, out) == kernels.OK
        if out[kernels.O_OFF_TABLE] == 1.0:
            crossed = k
            assert new[0] > CFG.table_half_x >= s[0]
            break
        assert out[kernels.O_OFF_TABLE] == 0.0 and new[0] <= CFG.table_half_x
        s = new.copy()
    assert crossed is not None
    # the y edge, on the -y side
    s = np.array((0.0, -(CFG.table_half_y - 0.001), -math.pi / 2, 0.5, 0.0, 0.0))
    kernels.task_period(s, np.array([0.0, -0.5, 0.0]), s[2], plant, task, new, out)
    assert out[kernels.O_OFF_TABLE] == 1.0 and new[1] < -CFG.table_half_y
    # an interior period
    s = np.array((2.0, 0.0, math.pi, 0.0, 0.0, 0.0))
    kernels.task_period(s, np.array([-0.5, 0.0, 0.0]), s[2], plant, task, new, out)
    assert out[kernels.O_OFF_TABLE] == 0.0


def test_leaving_the_table_terminates_with_the_info_flag():
    env = gym.make("SliderDock-v0", terminate_on_collision=False)
    _, info = env.reset(options={"state": EDGE_X})
    assert info["off_table"] is False
    for _ in range(5):
        obs, _, terminated, truncated, info = env.step(np.array([0.5, 0.0, 0.0], dtype=np.float32))
        assert isinstance(info["off_table"], bool)
        assert info["off_table"] == (abs(info["state"][0]) > CFG.table_half_x)
        if terminated:
            break
    assert terminated and not truncated and info["off_table"] and not info["docked"]
    assert env.observation_space.contains(obs)  # the last observation, just past the edge, is in the space


def test_a_free_run_with_a_small_table_ends_off_the_table():
    # A smaller table (4.5 m) and the start distribution: driving straight out ends the episode there.
    env = gym.make("SliderDock-v0", table_half_x=4.5, table_half_y=4.5, terminate_on_collision=False)
    _, info = env.reset(seed=3)
    direction = info["state"][:2] / np.hypot(*info["state"][:2])
    for t in range(2000):
        _, _, terminated, _, info = env.step((0.5 * direction).tolist() + [0.0])
        if terminated:
            break
    assert terminated and info["off_table"]
    assert max(abs(info["state"][0]), abs(info["state"][1])) > 4.5


@pytest.mark.parametrize("state, match", [
    ((5.2, 0.0, math.pi, 0.0, 0.0, 0.0), "off the table"),
    ((0.0, -5.01, 0.0, 0.0, 0.0, 0.0), "off the table"),
    ((3.0, 0.0, math.pi, 0.6, 0.6, 0.0), "faster"),  # 0.85 m/s > sqrt(0.5)
    ((3.0, 0.0, math.pi, 0.0, 0.0, -0.51), "faster"),
])
def test_reset_rejects_starts_off_the_table_or_too_fast(state, match):
    env = SliderDockEnv()
    with pytest.raises(ValueError, match=match):
        env.reset(options={"state": state})


def test_reset_accepts_the_bounds_themselves():
    env = SliderDockEnv()
    v = CFG.max_speed
    for s in ((5.0, -5.0, 0.3, 0.0, 0.0, 0.0), (3.0, 0.0, math.pi, v / math.sqrt(2), -v / math.sqrt(2), -0.5)):
        obs, _ = env.reset(options={"state": s})
        assert env.observation_space.contains(obs)


def test_speed_bounds_follow_the_declared_uncertainty():
    assert CFG.max_speed == pytest.approx(math.sqrt(0.5)) and CFG.max_yaw_rate == 0.5
    un = Uncertainty(gain_ratio=(0.8, 1.2), force=0.2, torque=0.01)
    cfg = CFG.replace(uncertainty=un, c=(20.0, 10.0, 20.0))
    assert cfg.max_speed == pytest.approx(math.sqrt(0.5) * 2.0 + 0.2 / (4.82 * 0.8 * 10.0))
    assert cfg.max_yaw_rate == pytest.approx(0.5 + 0.01 / (0.11 * 0.8 * 20.0))
    high = observation_high(cfg)
    assert high.dtype == np.float32 and np.all(np.isfinite(high))
    assert high[4] >= cfg.max_speed and high[6] >= cfg.max_yaw_rate and high[0] > cfg.table_half_x


@pytest.mark.parametrize("uncertain", [False, True])
def test_extreme_commands_keep_every_observation_in_the_finite_space(uncertain):
    """Bang-bang commands from a start at the speed bounds: the speed never exceeds max_speed (the
    invariance argument of SliderConfig.max_speed), and every observation is in the space."""
    un = (Uncertainty(gain_ratio=(0.7, 1.3), mass_ratio=(0.8, 1.25), inertia_ratio=(0.8, 1.2), force=0.3,
                      torque=0.01, position_error=0.01, velocity_error=0.02, heading_error=0.02,
                      yaw_rate_error=0.01) if uncertain else Uncertainty())
    cfg = CFG.replace(uncertainty=un, c=(20.0, 14.0, 10.0), terminate_on_collision=False)
    env = SliderDockEnv(config=cfg)
    assert np.all(np.isfinite(env.observation_space.low)) and np.all(np.isfinite(env.observation_space.high))
    rng = np.random.default_rng(7)
    worst_v = worst_w = 0.0
    for ep in range(3):
        ang = rng.uniform(-math.pi, math.pi)
        s0 = (2.5, 0.5 * ep, rng.uniform(-3, 3), cfg.max_speed * math.cos(ang), cfg.max_speed * math.sin(ang),
              cfg.max_yaw_rate * (-1) ** ep)
        obs, _ = env.reset(seed=ep, options={"state": s0})
        u = np.zeros(3)
        for k in range(1500):
            if k % 37 == 0:
                u = 0.5 * np.sign(rng.uniform(-1, 1, 3))
            obs, _, terminated, _, info = env.step(u)
            assert env.observation_space.contains(obs), (obs, env.observation_space)
            s = info["state"]
            worst_v = max(worst_v, math.hypot(s[3], s[4]) / cfg.max_speed)
            worst_w = max(worst_w, abs(s[5]) / cfg.max_yaw_rate)
            if terminated:
                break
    assert worst_v <= 1.0 + 1e-12 and worst_w <= 1.0 + 1e-12
    assert worst_v > 0.9 and worst_w > 0.9  # the bounds are tight enough to be approached


# --------------------------------------------------------------------------- a moving port on the table
def test_off_table_is_the_slider_s_absolute_position_not_the_relative_one():
    """With the port moved, the kernel's off-table output follows the Slider's place on the table."""
    task, plant = kernels.task_params(CFG), CFG.plant_params
    out, new = np.empty(kernels.N_OUT), np.empty(6)
    still = np.array((4.9, 0.0, math.pi, 0.0, 0.0, 0.0))
    # 5.9 m from a port at (-1, 0), but 0.1 m inside the table: on it
    port = np.array((-1.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    kernels.task_period_port(still, np.zeros(3), still[2], plant, task, port, port, new, out)
    assert out[kernels.O_OFF_TABLE] == 0.0 and new[0] - port[0] > CFG.table_half_x
    # 2 m from a port at (3.1, 0), just past the edge: off it
    s = np.array((CFG.table_half_x + 0.001, 0.0, math.pi, 0.0, 0.0, 0.0))
    port = np.array((3.1, 0.0, 0.0, 0.0, 0.0, 0.0))
    kernels.task_period_port(s, np.zeros(3), s[2], plant, task, port, port, new, out)
    assert out[kernels.O_OFF_TABLE] == 1.0 and new[0] - port[0] < CFG.table_half_x


def test_the_port_s_reach_bounds_its_path():
    from slider_gym import station

    assert station.reach(CFG) == 0.0 and station.reach(CFG.replace(station_motion="constant")) == math.inf
    for motion, expected in (("circle", 1.0), ("random", 0.1 / 0.03)):
        cfg = CFG.replace(station_motion=motion)
        assert station.reach(cfg) == pytest.approx(expected)
        far = 0.0
        for seed in range(20):
            traj = station.trajectory(cfg, np.random.default_rng(seed))
            out = np.empty(6)
            for t in np.arange(0.0, 300.0, 0.25):  # five episodes' worth of time
                station.port_state(traj, t, out)
                far = max(far, math.hypot(out[0], out[1]))
        assert far <= station.reach(cfg) * (1 + 1e-12)
        assert far > 0.5 * station.reach(cfg)  # the bound is not vacuous
        assert station.reach(cfg) < min(CFG.table_half_x, CFG.table_half_y)  # never leaves the default table


def test_a_port_leaving_the_table_truncates_the_episode():
    # 0.2 m/s along +y: the port crosses y = 5 m after 25 s (2500 periods); the Slider waits at rest
    cfg = CFG.replace(station_motion="constant", station_speed=0.2, terminate_on_collision=False)
    env = SliderDockEnv(config=cfg)
    _, info = env.reset(options={"state": (3.0, -3.0, math.pi, 0.0, 0.0, 0.0)})
    assert info["port_off_table"] is False
    for k in range(3000):
        obs, _, terminated, truncated, info = env.step(np.zeros(3))
        assert env.observation_space.contains(obs)
        assert info["port_off_table"] == truncated == (info["port"][1] > cfg.table_half_y)
        if terminated or truncated:
            break
    assert truncated and not terminated and not info["off_table"] and k + 1 == 2501
    assert info["port"][1] == pytest.approx(0.2 * 25.01)
    # the fixed port never truncates by itself
    env = SliderDockEnv(config=CFG.replace(terminate_on_collision=False))
    env.reset(options={"state": (3.0, -3.0, math.pi, 0.0, 0.0, 0.0)})
    assert not any(env.step(np.zeros(3))[3] for _ in range(100))


def test_moving_port_observation_bounds_hold_the_relative_state():
    """The position bounds grow by the port's reach on the table, the velocity bounds by its speed; the fixed
    port's are unchanged; relative observations of a Slider and a port at opposite edges are in the space."""
    fixed = observation_high(CFG)
    circle = observation_high(CFG.replace(station_motion="circle"))
    const = observation_high(CFG.replace(station_motion="constant"))
    assert fixed[0] == pytest.approx(5.0 + CFG.max_speed * CFG.dt, rel=1e-6)
    assert circle[0] == pytest.approx(fixed[0] + 1.0, rel=1e-6) and circle[4] == pytest.approx(fixed[4] + 0.05)
    assert const[0] == pytest.approx(fixed[0] + 5.0 + 0.05 * CFG.dt, rel=1e-6)
    assert np.all(np.isfinite(const))
    # the Slider at the -x edge, moving at max_speed away from a port that left the +x edge: inside
    cfg = CFG.replace(station_motion="constant", station_course=0.0)
    env = SliderDockEnv(config=cfg)
    env.reset(options={"state": (-CFG.table_half_x, 0.0, math.pi, CFG.max_speed, 0.0, 0.0)})
    env.port = np.array((CFG.table_half_x + 0.05 * CFG.dt, 0.0, 0.05, 0.0, 0.0, 0.0))
    obs = env._observation()
    assert obs[0] < -2 * CFG.table_half_x and obs[4] < -CFG.max_speed - 0.049
    assert env.observation_space.contains(obs)


@pytest.mark.slow
@pytest.mark.parametrize("motion", ["circle", "random"])
def test_checkers_pass_without_warnings_on_a_moving_port(motion):
    import warnings

    from gymnasium.utils.env_checker import check_env

    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make("SliderDock-v0", station_motion=motion)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert not caught, [str(w.message) for w in caught]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(gym.make("SliderDock-v0", station_motion=motion), warn=True)
    messages = [str(w.message) for w in caught]  # only the by-design hint about a [-1, 1] action space
    assert len(messages) == 1 and "symmetric and normalized Box action space" in messages[0]

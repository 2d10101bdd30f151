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

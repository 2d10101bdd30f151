"""Tests of SliderDock-v0 (slider_gym.env.SliderDockEnv) and its small wrappers.

Every test checks a property that breaks if the feature breaks: registration, the
action box and its validation, the inertial-to-body rotation of the command, the
observation, reset sampling and validation, info, episode end, reward shaping, the
Gymnasium and SB3 checkers, determinism, render, 2*pi invariance, RepeatAction and
ExactState.
"""

from __future__ import annotations

import math
import pathlib
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.wrappers import RepeatAction

import slider_gym
from slider_gym.barriers import barrier_values, wrap_angle
from slider_gym import SliderConfig, SliderDockEnv
from slider_gym.wrappers import ExactState

ROOT = pathlib.Path(__file__).resolve().parents[1]
CFG = SliderConfig()
ZERO = np.zeros(3, dtype=np.float32)
FAR_STATE = np.array([3.5, 0.0, math.pi, 0.0, 0.0, 0.0])  # on the +x axis, facing the port
INFO_KEYS = {"h", "violation", "locked", "docked", "collided", "off_table", "time", "state", "action_clipped",
             "applied_action", "cost"}


def _raw(**kwargs) -> SliderDockEnv:
    return SliderDockEnv(**kwargs)


def _start(env, state, seed=0):
    return env.reset(seed=seed, options={"state": np.asarray(state, dtype=np.float64)})


def _rot(theta):
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


# ---------------------------------------------------------------- registration
def test_make_after_import_gives_slider_env():
    env = gym.make("SliderDock-v0")
    assert slider_gym.ENV_ID == "SliderDock-v0"
    assert isinstance(env.unwrapped, SliderDockEnv)
    assert env.unwrapped.config == SliderConfig()
    env.close()


@pytest.mark.slow
def test_make_with_module_prefix_in_fresh_subprocess(tmp_path):
    code = (
        "import sys, gymnasium as gym\n"
        "assert 'slider_gym' not in sys.modules\n"
        "env = gym.make('slider_gym:SliderDock-v0')\n"
        "obs, info = env.reset(seed=0)\n"
        "print(type(env.unwrapped).__name__, env.spec.max_episode_steps, obs.shape)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["SliderDockEnv", "6000", "(8,)"]


def test_config_fields_pass_through_make_kwargs():
    env = gym.make("SliderDock-v0", a=0.8, theta_v=0.3, terminate_on_collision=False, u_max=0.4)
    cfg = env.unwrapped.config
    assert cfg.a == 0.8
    assert cfg.theta_v == 0.3
    assert cfg.terminate_on_collision is False
    assert cfg.u_max == (0.4, 0.4, 0.4)
    np.testing.assert_array_equal(env.action_space.high, np.full(3, 0.4, dtype=np.float32))
    whole = gym.make("SliderDock-v0", config=SliderConfig(a=0.7))
    assert whole.unwrapped.config.a == 0.7


def test_unknown_make_kwarg_raises_value_error_naming_it():
    with pytest.raises(ValueError, match="not_a_field"):
        gym.make("SliderDock-v0", not_a_field=1.0)


def test_time_limit_truncates_at_6000_steps_at_60_seconds():
    env = gym.make("SliderDock-v0")
    assert env.spec.max_episode_steps == 6000 == slider_gym.MAX_EPISODE_STEPS
    _start(env, FAR_STATE)
    n = 0
    while True:
        _, _, terminated, truncated, info = env.step(ZERO)
        n += 1
        assert not terminated
        if truncated:
            break
        assert n < 6000
    assert n == 6000
    assert info["time"] == pytest.approx(60.0, abs=1e-6)


# ---------------------------------------------------------------- action
def test_action_space_is_box_U():
    env = gym.make("SliderDock-v0")
    assert isinstance(env.action_space, spaces.Box)
    assert env.action_space.shape == (3,)
    np.testing.assert_array_equal(env.action_space.low, -0.5 * np.ones(3))
    np.testing.assert_array_equal(env.action_space.high, 0.5 * np.ones(3))


def test_out_of_box_action_is_clipped_and_reported():
    env = _raw()
    _start(env, FAR_STATE)
    _, _, _, _, info = env.step(np.array([2.0, -0.7, 0.1]))
    assert info["action_clipped"] is True
    assert info["applied_action"].dtype == np.float64
    np.testing.assert_array_equal(info["applied_action"], [0.5, -0.5, 0.1])
    # The clipped command is what the plant got: same next state as the in-box command.
    twin = _raw()
    _start(twin, FAR_STATE)
    _, _, _, _, info_in = twin.step(np.array([0.5, -0.5, 0.1]))
    assert info_in["action_clipped"] is False
    np.testing.assert_array_equal(info["state"], info_in["state"])
    np.testing.assert_array_equal(info_in["applied_action"], [0.5, -0.5, 0.1])


def test_in_box_float32_action_is_not_clipped():
    env = _raw()
    _start(env, FAR_STATE)
    a = np.array([0.5, -0.5, 0.25], dtype=np.float32)
    _, _, _, _, info = env.step(a)
    assert info["action_clipped"] is False
    assert info["applied_action"].dtype == np.float64
    np.testing.assert_array_equal(info["applied_action"], a.astype(np.float64))


BAD_ACTIONS = [
    np.array([np.nan, 0.0, 0.0]),
    np.array([0.0, np.inf, 0.0]),
    np.array([0.0, 0.0, -np.inf]),
    np.zeros(2),
    np.zeros((3, 1)),
    np.zeros(4),
    "abc",
    ["a", "b", "c"],
]


@pytest.mark.parametrize("make", ["raw", "gym.make"])
@pytest.mark.parametrize("action", BAD_ACTIONS, ids=lambda a: repr(a).replace(" ", ""))
def test_bad_action_raises_and_leaves_state_unchanged(make, action):
    env = _raw() if make == "raw" else gym.make("SliderDock-v0")
    env.reset(seed=3)
    env.step(np.array([0.1, 0.2, 0.3]))  # moving, so an erroneous step would change the state
    before, t_before = env.unwrapped.state.copy(), env.unwrapped.time
    with pytest.raises(ValueError):
        env.step(action)
    np.testing.assert_array_equal(env.unwrapped.state, before)
    assert env.unwrapped.time == t_before


def test_step_before_reset_raises():
    with pytest.raises(gym.error.ResetNeeded):
        gym.make("SliderDock-v0").step(ZERO)
    with pytest.raises(gym.error.ResetNeeded):
        SliderDockEnv().step(ZERO)


# ---------------------------------------------------------------- frames
def test_inertial_command_is_rotated_into_body_frame():
    theta0 = 2.0
    u = np.array([0.3, -0.2, 0.0])
    env = _raw()
    _start(env, [3.0, 2.0, theta0, 0.0, 0.0, 0.0])
    for _ in range(100):
        obs, _, _, _, info = env.step(u)
    s = info["state"]
    assert s[2] == pytest.approx(theta0, abs=1e-12)
    # Inertial velocity converges to the command; the body velocity is R(theta)^T of it.
    np.testing.assert_allclose(obs[4:6], u[:2], atol=1e-6)
    np.testing.assert_allclose(s[3:5], _rot(theta0).T @ u[:2], atol=1e-7)
    assert np.linalg.norm(s[3:5] - u[:2]) > 0.1  # not taken as a body-frame command


def test_inertial_command_with_yaw_rate_converges():
    u = np.array([0.25, 0.3, 0.2])
    env = _raw()
    _start(env, [3.0, -2.0, -1.0, 0.0, 0.0, 0.0])
    for _ in range(300):
        obs, _, _, _, info = env.step(u)
    s = info["state"]
    assert obs[6] == pytest.approx(0.2, abs=1e-6)
    # theta turned 0.2 rad/s for 3 s, less the first-order lag of 1/c3 = 0.05 s
    assert s[2] == pytest.approx(-1.0 + 0.2 * (3.0 - 1.0 / CFG.c[2]), abs=1e-3)
    # Tracking lag of a turning command is about |u| w / c = 4e-3 m/s.
    np.testing.assert_allclose(obs[4:6], u[:2], atol=1e-2)
    # obs[4:6] is R(theta) (v_x, v_y)
    np.testing.assert_allclose(obs[4:6], _rot(s[2]) @ s[3:5], atol=1e-6)


def test_obs_bearing_is_wrapped_psi_minus_theta():
    env = _raw(start_view="any")
    env.reset(seed=11)
    rng = np.random.default_rng(0)
    for _ in range(40):
        obs, _, _, _, info = env.step(rng.uniform(-0.5, 0.5, 3))
        s = info["state"]
        psi = math.atan2(-s[1], -s[0])
        assert obs[7] == pytest.approx(float(wrap_angle(psi - s[2])), abs=1e-6)
    # A heading many turns away still gives a bearing in [-pi, pi)
    obs, _ = _start(env, [2.0, 1.0, 7 * math.pi + 0.3, 0, 0, 0])
    expected = float(wrap_angle(math.atan2(-1.0, -2.0) - (7 * math.pi + 0.3)))
    assert obs[7] == pytest.approx(expected, abs=1e-6)
    assert -math.pi <= obs[7] <= math.pi


# ---------------------------------------------------------------- observation
def test_observation_layout_dtype_and_space():
    env = gym.make("SliderDock-v0", start_view="any")
    obs, info = env.reset(seed=5)
    rng = np.random.default_rng(1)
    for _ in range(30):
        assert obs.shape == (8,)
        assert obs.dtype == np.float32
        assert env.observation_space.contains(obs)
        s = info["state"]
        np.testing.assert_allclose(obs[:2], s[:2], rtol=1e-6)
        np.testing.assert_allclose(obs[2:4], [math.cos(s[2]), math.sin(s[2])], atol=1e-7)
        assert obs[6] == pytest.approx(s[5], abs=1e-7)
        obs, _, _, _, info = env.step(rng.uniform(-0.6, 0.6, 3))


def test_info_state_is_float64_copy_of_env_state():
    env = _raw()
    _, info = env.reset(seed=2)
    for _ in range(2):
        st = info["state"]
        assert st.dtype == np.float64 and st.shape == (6,)
        np.testing.assert_array_equal(st, env.state)
        assert not np.shares_memory(st, env.state)
        saved = env.state.copy()
        st[:] = 123.0
        np.testing.assert_array_equal(env.state, saved)
        _, _, _, _, info = env.step(np.array([0.1, 0.0, 0.0]))


# ---------------------------------------------------------------- reset
def test_seeded_reset_is_deterministic():
    e1, e2 = _raw(), _raw()
    o1, i1 = e1.reset(seed=42)
    o2, i2 = e2.reset(seed=42)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(i1["state"], i2["state"])
    o3, _ = e1.reset(seed=42)
    np.testing.assert_array_equal(o1, o3)
    o4, i4 = e1.reset(seed=43)
    assert not np.array_equal(i1["state"], i4["state"])
    # the unseeded resets that follow a seeded one are reproducible too
    e1.reset(seed=7), e2.reset(seed=7)
    np.testing.assert_array_equal(e1.reset()[1]["state"], e2.reset()[1]["state"])


def _sample_starts(n, **kwargs):
    env = _raw(**kwargs)
    env.reset(seed=1234)
    return np.array([env.reset()[1]["state"] for _ in range(n)]), env.config


def test_sampled_starts_cover_all_sides_outside_keep_out():
    starts, cfg = _sample_starts(500)
    assert len({tuple(s) for s in starts}) == 500
    rx, ry = starts[:, 0], starts[:, 1]
    r = np.hypot(rx, ry)
    phi = np.arctan2(ry, rx)
    h = barrier_values(starts, cfg.a, cfg.theta_v)
    assert np.all(h[:, 0] > 0.0)
    assert np.all(r - 2 * cfg.a * (1 - np.cos(phi)) >= cfg.start_margin - 1e-12)
    assert np.all((r >= 1.5) & (r <= 4.0))
    assert np.sum(rx < -3.0) >= 5  # behind the station
    for sx in (1, -1):
        for sy in (1, -1):
            assert np.sum((sx * rx > 0) & (sy * ry > 0)) >= 50
    np.testing.assert_array_equal(starts[:, 3:], 0.0)
    # in view by default
    bearing = wrap_angle(np.arctan2(-ry, -rx) - starts[:, 2])
    assert np.all(np.abs(bearing) < cfg.theta_v)
    assert np.all(h[:, 1:] > 0.0)


def test_out_of_view_starts_have_port_out_of_view():
    starts, cfg = _sample_starts(300, start_view="out_of_view")
    bearing = wrap_angle(np.arctan2(-starts[:, 1], -starts[:, 0]) - starts[:, 2])
    assert np.all(np.abs(bearing) > cfg.theta_v)
    assert np.any(bearing > 0) and np.any(bearing < 0)
    assert np.all(barrier_values(starts, cfg.a, cfg.theta_v)[:, 0] > 0)


def test_reset_with_exact_state():
    env = gym.make("SliderDock-v0")
    s = np.array([2.0, -1.25, 0.7, 0.1, -0.05, 0.02])
    obs, info = env.reset(seed=0, options={"state": s})
    np.testing.assert_array_equal(info["state"], s)
    np.testing.assert_array_equal(env.unwrapped.state, s)
    assert info["time"] == 0.0 and env.unwrapped.time == 0.0
    s[0] = 9.0  # the env keeps its own copy
    assert env.unwrapped.state[0] == 2.0
    # reset after steps brings time back to 0
    env.step(ZERO)
    _, info = env.reset(options={"state": [2.0, -1.25, 0.7, 0.1, -0.05, 0.02]})
    assert info["time"] == 0.0


@pytest.mark.parametrize(
    "state, match",
    [
        ((-1.0, 0.0, 0.0, 0.0, 0.0, 0.0), "keep-out"),
        ((0.0, 1.4, 0.0, 0.0, 0.0, 0.0), "keep-out"),
        ((np.nan, 2.0, 0.0, 0.0, 0.0, 0.0), "finite"),
        ((2.0, 2.0, 0.0, np.inf, 0.0, 0.0), "finite"),
        ((2.0, 2.0, 0.0), "shape"),
        (np.zeros((6, 1)) + 2.0, "shape"),
    ],
)
def test_reset_rejects_bad_state(state, match):
    env = _raw()
    with pytest.raises(ValueError, match=match):
        env.reset(options={"state": state})


# ---------------------------------------------------------------- info
def test_info_keys_and_values_every_step():
    env = gym.make("SliderDock-v0", start_view="out_of_view")
    _, info = env.reset(seed=9)
    keys = set(info)
    assert INFO_KEYS <= keys
    cfg = env.unwrapped.config
    rng = np.random.default_rng(3)
    seen_unlocked = False
    for t in range(60):
        assert set(info) == keys
        h = info["h"]
        assert h.shape == (3,)
        np.testing.assert_allclose(h, barrier_values(info["state"], cfg.a, cfg.theta_v), rtol=1e-12, atol=1e-15)
        assert info["violation"].dtype == np.bool_ and info["violation"].shape == (3,)
        np.testing.assert_array_equal(info["violation"], h < 0)
        assert info["locked"] == bool(h[1] >= 0 and h[2] >= 0)
        seen_unlocked |= not info["locked"]
        assert info["collided"] == bool(h[0] < 0)
        assert info["time"] == pytest.approx(t * cfg.dt)
        assert info["applied_action"].shape == (3,)
        info = env.step(rng.uniform(-0.8, 0.8, 3).astype(np.float32))[4]
    assert seen_unlocked  # violation[1:] was exercised with True values


# ---------------------------------------------------------------- episode end
DOCK_STATE = (0.02, 0.0, math.pi, 0.0, 0.0, 0.0)


def test_docking_terminates_with_bonus():
    env = gym.make("SliderDock-v0")
    _start(env, DOCK_STATE)
    _, reward, terminated, truncated, info = env.step(ZERO)
    assert terminated and not truncated
    assert info["docked"] is True and info["collided"] is False
    assert reward == pytest.approx(100.0 - CFG.reward_time, abs=1e-6)


@pytest.mark.parametrize(
    "state",
    [
        (0.02, 0.0, math.pi + 0.2, 0.0, 0.0, 0.0),  # heading off by 0.2 rad
        (0.02, 0.0, math.pi - 0.2, 0.0, 0.0, 0.0),
        (0.02, 0.0, math.pi, -0.2, 0.0, 0.0),  # 0.2 m/s (moving away)
        (0.02, 0.0, math.pi, 0.0, 0.2, 0.0),  # 0.2 m/s sideways
        (0.1, 0.0, math.pi, 0.0, 0.0, 0.0),  # too far
    ],
)
def test_not_docked_outside_tolerance(state):
    env = gym.make("SliderDock-v0")
    _start(env, state)
    _, reward, terminated, _, info = env.step(ZERO)
    assert info["docked"] is False
    assert not terminated
    assert reward < 1.0


def _drive_into_cardioid(env):
    """From just outside the boundary at (0, 2a) drive in along -y; return per-step results."""
    y0 = 2 * env.unwrapped.config.a + 0.003
    _start(env, (0.0, y0, -math.pi / 2, 0.0, 0.0, 0.0))
    out = []
    for _ in range(40):
        res = env.step(np.array([0.0, -0.5, 0.0], dtype=np.float32))
        out.append(res)
        if res[2]:
            break
    return out


def test_collision_terminates_by_default():
    env = gym.make("SliderDock-v0")
    results = _drive_into_cardioid(env)
    *before, last = results
    _, reward, terminated, _, info = last
    assert terminated and info["collided"] and info["h"][0] < 0 and info["violation"][0]
    assert reward < -99.0
    assert before, "should take a few steps to reach the boundary"
    for _, _, term, _, inf in before:
        assert not term and not inf["collided"] and inf["h"][0] >= 0


def test_collision_without_termination_keeps_reporting():
    env = gym.make("SliderDock-v0", terminate_on_collision=False)
    results = _drive_into_cardioid(env)
    assert not any(r[2] for r in results)
    collided = [r[4]["collided"] for r in results]
    first = collided.index(True)
    assert all(collided[first:]) and len(collided) - first >= 10
    for _, reward, _, _, info in results[first:]:
        assert info["h"][0] < 0 and reward < -99.0


def test_lost_visual_lock_does_not_terminate():
    env = gym.make("SliderDock-v0")
    _start(env, (3.0, 0.0, 0.0, 0.0, 0.0, 0.0))  # facing away from the port
    for _ in range(20):
        _, reward, terminated, truncated, info = env.step(ZERO)
        assert not info["locked"] and info["violation"][1:].any()
        assert not terminated and not truncated
        assert reward == pytest.approx(-CFG.reward_time - CFG.reward_lock, abs=1e-12)


# ---------------------------------------------------------------- reward
def _run_fixed(command, steps=100):
    env = _raw()
    _start(env, (2.5, 0.0, math.pi, 0.0, 0.0, 0.0))
    rewards, states = [], [env.state.copy()]
    for _ in range(steps):
        _, r, _, _, info = env.step(np.asarray(command))
        rewards.append(r)
        states.append(info["state"])
    return np.array(rewards), np.array(states)


def test_reward_positive_toward_port_negative_away():
    toward, _ = _run_fixed([-0.3, 0.0, 0.0])
    away, _ = _run_fixed([0.3, 0.0, 0.0])
    assert np.all(toward[5:] > 0) and toward.sum() > 2.0  # about 10 * 0.3 m
    assert np.all(away < 0) and away.sum() < -2.0


def test_reward_is_potential_difference():
    rng = np.random.default_rng(4)
    env = _raw(start_view="any")
    env.reset(seed=4)
    cfg = env.config
    prev = env.state.copy()

    def phi(s):
        return -(cfg.reward_progress * math.hypot(s[0], s[1]) + cfg.reward_heading * abs(float(wrap_angle(s[2] - math.pi))))

    for _ in range(50):
        _, r, term, _, info = env.step(rng.uniform(-0.5, 0.5, 3))
        s = info["state"]
        expected = phi(s) - phi(prev) - cfg.reward_time - (0 if info["locked"] else cfg.reward_lock)
        assert r == pytest.approx(expected, abs=1e-9)
        assert not term
        prev = s


# ---------------------------------------------------------------- checkers
def test_gymnasium_check_env_passes_with_no_warning():
    from gymnasium.utils.env_checker import check_env

    for mode, skip_render in ((None, True), ("rgb_array", False)):
        env = gym.make("SliderDock-v0", render_mode=mode).unwrapped
        with warnings.catch_warnings(record=True) as record:
            warnings.simplefilter("always")
            check_env(env, skip_render_check=skip_render)
        env.close()
        # The observation bounds are finite (the table, the plant's speed bounds), so gymnasium
        # has nothing to remark on: not even its generic note on infinite bounds.
        assert [str(w.message) for w in record] == []


@pytest.mark.slow
def test_sb3_check_env_only_warns_about_unnormalised_actions():
    from stable_baselines3.common.env_checker import check_env

    env = gym.make("SliderDock-v0")
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        check_env(env, warn=True)
    # By design: the action is the paper's velocity command in physical units (training puts
    # RescaleAction(-1, 1) outside the shield), so SB3's hint about a [-1, 1] action space stays.
    # It is the only warning: the finite observation bounds raise none.
    messages = [str(w.message) for w in record]
    assert len(messages) == 1 and "symmetric and normalized Box action space" in messages[0]


# ---------------------------------------------------------------- determinism
def test_same_seed_same_actions_bit_identical():
    actions = np.random.default_rng(0).uniform(-0.7, 0.7, (400, 3))
    runs = []
    for _ in range(2):
        env = gym.make("SliderDock-v0", start_view="any", terminate_on_collision=False)
        obs, info = env.reset(seed=2024)
        traj = [(obs.tobytes(), info["state"].tobytes(), 0.0)]
        for a in actions:
            obs, r, term, trunc, info = env.step(a)
            traj.append((obs.tobytes(), info["state"].tobytes(), r, term, trunc))
        runs.append(traj)
    assert runs[0] == runs[1]
    # and the trajectory actually moved
    assert runs[0][0][1] != runs[0][-1][1]


# ---------------------------------------------------------------- render
def test_render_rgb_array_frames_change():
    env = gym.make("SliderDock-v0", render_mode="rgb_array")
    _start(env, (2.5, 1.0, math.pi, 0.0, 0.0, 0.0))
    f0 = env.render()
    assert isinstance(f0, np.ndarray) and f0.dtype == np.uint8
    assert f0.ndim == 3 and f0.shape[2] == 3 and f0.shape[0] > 50 and f0.shape[1] > 50
    for _ in range(30):
        env.step(np.array([-0.5, -0.5, 0.5], dtype=np.float32))
    f1 = env.render()
    assert f1.shape == f0.shape and f1.dtype == np.uint8
    assert np.count_nonzero(np.any(f0 != f1, axis=2)) > 20
    env.close()


def test_render_without_mode_warns_and_returns_none():
    env = _raw()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_invalid_render_mode_raises():
    with pytest.raises(ValueError, match="render_mode"):
        SliderDockEnv(render_mode="rgb")
    with pytest.raises(ValueError, match="render_mode"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium's own pre-warning about the mode
        gym.make("SliderDock-v0", render_mode="ansi")


# ---------------------------------------------------------------- 2*pi invariance
@pytest.mark.parametrize("k", [-3, -1, 1, 2, 5])
def test_theta_shift_by_2pi_k_is_invisible(k):
    base = np.array([1.8, -1.1, math.pi - 0.4, 0.1, -0.05, 0.03])
    shifted = base.copy()
    shifted[2] += 2 * math.pi * k
    u = np.array([-0.3, 0.2, 0.1])
    out = []
    for s in (base, shifted):
        env = _raw()
        obs0, info0 = _start(env, s)
        obs1, r, term, trunc, info1 = env.step(u)
        out.append((obs0, info0, obs1, r, term, info1))
    (o0a, i0a, o1a, ra, ta, i1a), (o0b, i0b, o1b, rb, tb, i1b) = out
    np.testing.assert_allclose(o0a, o0b, rtol=0, atol=2e-6)
    np.testing.assert_allclose(o1a, o1b, rtol=0, atol=2e-6)
    np.testing.assert_allclose(i0a["h"], i0b["h"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(i1a["h"], i1b["h"], rtol=1e-12, atol=1e-12)
    assert ra == pytest.approx(rb, abs=1e-9)
    assert ta == tb and i1a["locked"] == i1b["locked"]
    # the unwrapped heading is kept as given
    assert i1b["state"][2] - i1a["state"][2] == pytest.approx(2 * math.pi * k, abs=1e-9)


# ---------------------------------------------------------------- wrappers
def test_repeat_action_runs_n_periods_and_sums_reward():
    """Gymnasium's RepeatAction is the policy-rate hold (train.py, experiments.rollout)."""
    n = 7
    u = np.array([-0.3, 0.1, 0.2])
    held = RepeatAction(gym.make("SliderDock-v0"), n)
    twin = gym.make("SliderDock-v0")
    _start(held, FAR_STATE)
    _start(twin, FAR_STATE)
    for j in range(1, 4):
        obs, reward, term, trunc, info = held.step(u)
        total = 0.0
        for _ in range(n):
            obs_t, r, _, _, info_t = twin.step(u)
            total += r
        assert info["time"] == j * n * CFG.dt
        assert reward == total
        np.testing.assert_array_equal(info["state"], info_t["state"])
        np.testing.assert_array_equal(obs, obs_t)


def test_repeat_action_stops_at_termination():
    held = RepeatAction(gym.make("SliderDock-v0"), 10)
    _start(held, DOCK_STATE)
    _, reward, terminated, _, info = held.step(ZERO)
    assert terminated and info["docked"] and info["is_success"]
    assert info["time"] == CFG.dt


def test_exact_state_observes_float64_state():
    env = ExactState(gym.make("SliderDock-v0"))
    obs, info = env.reset(seed=8)
    for _ in range(3):
        assert obs.dtype == np.float64 and obs.shape == (6,)
        assert env.observation_space.contains(obs)
        np.testing.assert_array_equal(obs, env.unwrapped.state)
        np.testing.assert_array_equal(obs, info["state"])
        obs[0] = 99.0
        assert env.unwrapped.state[0] != 99.0
        obs, _, _, _, info = env.step(np.array([0.2, -0.1, 0.05]))


# ---------------------------------------------------------------- conventions users expect (rl-zoo3, SB3)
def test_spec_json_round_trip_with_a_config_object():
    """gym.make(env.spec) through the spec's JSON, for an env built with config=SliderConfig(...)."""
    from gymnasium.envs.registration import EnvSpec

    cfg = SliderConfig(k=(2.0, 3.0, 4.0), start_view="any", dock_radius=0.04)
    env = gym.make("SliderDock-v0", config=cfg)
    remade = gym.make(EnvSpec.from_json(env.spec.to_json()))
    assert remade.unwrapped.config == cfg
    assert gym.make(env.spec).unwrapped.config == cfg
    with pytest.raises(ValueError, match="no_such_field"):
        gym.make("SliderDock-v0", config={"no_such_field": 1})
    with pytest.raises(TypeError, match="config must be"):
        gym.make("SliderDock-v0", config=3.0)


def test_is_success_in_every_info_and_true_when_docked():
    env = gym.make("SliderDock-v0")
    _, info = env.reset(seed=0)
    assert info["is_success"] is False
    _, _, _, _, info = env.step(ZERO)
    assert info["is_success"] is False
    _start(env, DOCK_STATE)
    _, _, terminated, _, info = env.step(ZERO)
    assert terminated and info["is_success"] is True and info["docked"] is True


def test_time_is_periods_times_dt_not_a_running_sum():
    env = gym.make("SliderDock-v0", dt=0.01, terminate_on_collision=False)
    env.reset(seed=1)
    running = 0.0
    for n in range(1, 2898):
        _, _, _, _, info = env.step(ZERO)
        running += 0.01
    assert info["time"] == 2897 * 0.01
    assert running != 2897 * 0.01  # the sum drifts: the reason for counting periods


# ---------------------------------------------------------------- declared uncertainty
UNC = {"gain_ratio": (0.8, 1.25), "mass_ratio": (0.9, 1.1), "inertia_ratio": (0.9, 1.1), "force": 0.2,
       "torque": 0.01, "position_error": 1e-3, "heading_error": 1e-3, "velocity_error": 2e-3,
       "yaw_rate_error": 3e-3}


def test_exact_model_draws_nothing_and_estimates_exactly():
    """The default (exact) model draws no plant and no noise, so seeded runs are those of the exact plant."""
    env = gym.make("SliderDock-v0")
    _, info = env.reset(seed=3)
    rng_state = env.unwrapped.np_random.bit_generator.state
    for _ in range(20):
        _, _, _, _, info = env.step(np.array([0.2, -0.1, 0.1]))
        np.testing.assert_array_equal(info["estimate"], info["state"])
    assert env.unwrapped.np_random.bit_generator.state == rng_state
    assert env.unwrapped.plant.to_dict() == {"gain_ratio": 1.0, "mass_ratio": 1.0, "inertia_ratio": 1.0,
                                             "force": [0.0, 0.0], "torque": 0.0}


def test_plant_is_drawn_within_the_bounds_per_episode_and_reproducibly():
    env = gym.make("SliderDock-v0", uncertainty=UNC)
    draws = []
    for seed in range(30):
        env.reset(seed=seed)
        p = env.unwrapped.plant
        assert UNC["gain_ratio"][0] <= p.gain_ratio <= UNC["gain_ratio"][1]
        assert UNC["mass_ratio"][0] <= p.mass_ratio <= UNC["mass_ratio"][1]
        assert UNC["inertia_ratio"][0] <= p.inertia_ratio <= UNC["inertia_ratio"][1]
        assert np.hypot(*p.force) <= UNC["force"] and abs(p.torque) <= UNC["torque"]
        draws.append(p.to_dict())
    assert len({str(d) for d in draws}) == 30  # a new plant each episode
    env.reset(seed=7)
    again = env.unwrapped.plant.to_dict()
    assert again == draws[7]  # the same seed, the same plant


def test_noisy_estimate_within_bounds_and_the_observation_uses_it():
    env = gym.make("SliderDock-v0", uncertainty=UNC)
    obs, info = env.reset(seed=1)
    errs = []
    for _ in range(200):
        est, st = info["estimate"], info["state"]
        e = est - st
        assert np.hypot(e[0], e[1]) <= UNC["position_error"] + 1e-15
        assert abs(e[2]) <= UNC["heading_error"] and abs(e[5]) <= UNC["yaw_rate_error"]
        assert np.hypot(e[3], e[4]) <= UNC["velocity_error"] + 1e-15
        np.testing.assert_allclose(obs[:2], est[:2].astype(np.float32))
        errs.append(np.hypot(e[0], e[1]))
        obs, _, term, trunc, info = env.step(np.array([0.1, 0.0, 0.0]))
        if term or trunc:
            break
    assert max(errs) > 0.5 * UNC["position_error"]  # the error is really there


def test_the_drawn_plant_is_the_plant_that_runs():
    """A faster drawn inner loop tracks a step faster: the plant draw reaches the dynamics."""
    speeds = {}
    for g in (0.8, 1.25):
        env = gym.make("SliderDock-v0", uncertainty={"gain_ratio": (0.8, 1.25)})
        env.reset(seed=0, options={"state": [2.0, 0.0, math.pi, 0, 0, 0], "plant": {"gain_ratio": g}})
        _, _, _, _, info = env.step(np.array([-0.3, 0.0, 0.0]))
        speeds[g] = abs(info["state"][3])
    assert speeds[1.25] > speeds[0.8] * 1.1


@pytest.mark.parametrize("plant, match", [({"gain_ratio": 2.0}, "gain_ratio"), ({"force": (1.0, 0.0)}, "force"),
                                          ({"no_such": 1}, "plant"), ("fast", "plant")])
def test_reset_plant_option_is_validated(plant, match):
    env = gym.make("SliderDock-v0", uncertainty=UNC)
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options={"plant": plant})


# ------------------------------------------------------------------ hardened edges: headings, refusals, the end
def _reduced(theta: float) -> float:
    from tests.test_barriers import _reduce_exact

    return _reduce_exact(theta)


@pytest.mark.parametrize("theta", [1e6, 1e12, 1e17])
def test_a_huge_start_heading_is_the_same_pose_as_the_heading_mod_2pi(theta):
    """reset stores the heading reduced exactly; the barriers, the lock and the observation are those of the
    same state at theta mod 2 pi, and the heading then turns (at 1e17 rad a float heading could not)."""
    ref = _reduced(theta)
    env = gym.make("SliderDock-v0")
    obs_big, info_big = env.reset(seed=0, options={"state": [2.0, 0.5, theta, 0, 0, 0]})
    obs_ref, info_ref = env.reset(seed=0, options={"state": [2.0, 0.5, ref, 0, 0, 0]})
    assert -math.pi <= info_big["state"][2] < math.pi and abs(info_big["state"][2] - ref) <= 4e-16
    np.testing.assert_allclose(info_big["h"], info_ref["h"], rtol=0, atol=1e-13)
    assert info_big["locked"] == info_ref["locked"]
    np.testing.assert_allclose(obs_big, obs_ref, rtol=0, atol=1e-6)
    # the case: at [2, 0, 1e17] the float wrap reported h2 = h3 = theta_v and a lock
    _, info = env.reset(seed=0, options={"state": [2.0, 0.0, theta, 0, 0, 0]})
    bearing = abs(wrap_angle(math.pi - ref))
    assert info["locked"] == (bearing <= CFG.theta_v)
    np.testing.assert_allclose(info["h"][1:], CFG.theta_v + np.array([1, -1]) * wrap_angle(math.pi - ref),
                               atol=1e-13)
    th0 = info["state"][2]
    env.step(np.array([0.0, 0.0, 0.5], dtype=np.float32))
    _, _, _, _, info = env.step(np.array([0.0, 0.0, 0.5], dtype=np.float32))
    assert info["state"][2] != th0


@pytest.mark.parametrize("theta", [math.inf, -math.inf, math.nan])
def test_a_non_finite_heading_is_refused(theta):
    env = gym.make("SliderDock-v0")
    with pytest.raises(ValueError, match="finite"):
        env.reset(options={"state": [2.0, 0.5, theta, 0, 0, 0]})


def test_after_a_refused_first_reset_gym_make_resets_and_steps_normally():
    """Gymnasium 1.4's PassiveEnvChecker marks its reset check done before the reset succeeds; the env's
    registration puts slider_gym.wrappers.EnvChecker in its place. The refusal itself stays."""
    env = gym.make("SliderDock-v0")
    with pytest.raises(ValueError, match="keep-out"):
        env.reset(options={"state": [-0.5, 0, 0, 0, 0, 0]})
    obs, info = env.reset(seed=0)
    for _ in range(3):
        obs, reward, terminated, truncated, info = env.step(np.zeros(3))
    assert env.observation_space.contains(obs) and math.isfinite(reward)
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"bogus": 1})
    env.step(np.zeros(3))  # a refused later reset leaves the episode running
    # the checker still checks: a wrong observation after a refused first reset is reported
    from slider_gym.wrappers import EnvChecker

    chain, e = [], env
    while hasattr(e, "env"):
        chain.append(type(e))
        e = e.env
    assert EnvChecker in chain and gym.wrappers.PassiveEnvChecker in [c.__mro__[1] for c in chain]
    remade = gym.make(env.spec)
    with pytest.raises(ValueError):
        remade.reset(options={"state": [-0.5, 0, 0, 0, 0, 0]})
    remade.reset(seed=1)
    remade.step(np.zeros(3))


def test_the_stock_checker_after_a_refused_first_reset_is_broken():
    """The control: Gymnasium's own checker around the same env fails as the issue says (if Gymnasium fixes it,
    EnvChecker can go)."""
    env = gym.wrappers.PassiveEnvChecker(SliderDockEnv())
    with pytest.raises(ValueError):
        env.reset(options={"state": [-0.5, 0, 0, 0, 0, 0]})
    env.reset(seed=0)
    with pytest.raises(TypeError):
        env.step(np.zeros(3))


def test_docking_ends_the_episode_and_pays_once():
    env = gym.make("SliderDock-v0")
    env.reset(seed=0, options={"state": [0.02, 0.0, math.pi, 0, 0, 0]})
    _, reward, terminated, truncated, info = env.step(ZERO)
    assert info["docked"] and terminated and not truncated and reward > 0.5 * CFG.reward_dock
    with pytest.raises(gym.error.ResetNeeded, match="ended"):
        env.step(ZERO)
    env.reset(seed=0, options={"state": [0.02, 0.0, math.pi, 0, 0, 0]})
    assert env.step(ZERO)[1] == reward  # a reset starts a new episode


def test_observations_stay_in_the_space_up_to_the_end_off_the_table():
    for kw in ({}, {"uncertainty": {"force": 0.3, "velocity_error": 0.01, "position_error": 0.01,
                                    "gain_ratio": (0.8, 1.2)}}):
        env = gym.make("SliderDock-v0", **kw)
        env.reset(seed=0, options={"state": [4.9, 4.9, 0.0, 0.4, 0.4, 0.4]})
        for _ in range(100):
            obs, _, terminated, truncated, info = env.step(np.array([0.5, 0.5, 0.5], dtype=np.float32))
            assert env.observation_space.contains(obs), obs
            if terminated:
                break
        assert info["off_table"]
        with pytest.raises(gym.error.ResetNeeded):
            env.step(ZERO)


def test_reset_and_the_envelope_agree_on_capture_disk_starts():
    """Inside the capture radius h1 < 0 is no violation (keepout_violated): reset accepts such a start when the
    shield's envelope covers it, and refuses h1 < 0 just outside the radius."""
    from shields.envelope import envelope

    env = gym.make("SliderDock-v0")
    covered = 0
    for r in (0.01, 0.02, 0.04):
        for ph in np.linspace(0.3, 2 * math.pi - 0.3, 9):
            s = [r * math.cos(ph), r * math.sin(ph), math.atan2(-math.sin(ph), -math.cos(ph)), 0, 0, 0]
            assert barrier_values(s, CFG.a, CFG.theta_v)[0] < 0
            if envelope(s, CFG).keepout:
                covered += 1
                _, info = env.reset(options={"state": s})
                assert not info["collided"]
    assert covered > 10
    with pytest.raises(ValueError, match="keep-out"):
        env.reset(options={"state": [-0.06, 0.001, 0.0, 0, 0, 0]})
    assert not envelope([-0.06, 0.001, 0.0, 0, 0, 0], CFG).keepout

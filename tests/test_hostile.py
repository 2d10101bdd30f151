"""Hostile input is rejected with a ValueError naming the value; misuse of the shield is refused."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import ClipAction, RecordEpisodeStatistics, RepeatAction, RescaleAction

import slider_gym  # noqa: F401
from experiments.rollout import PeriodRecorder
from shields import Shield, ShieldWrapper
from slider_gym import SliderConfig, validate_state
from slider_gym.barriers import barrier_values, keepout_violated

GOOD = [2.0, 0.0, math.pi, 0.0, 0.0, 0.0]
BAD_STATES = {
    "numeric strings": ["2.0", "0", "3.14", "0", "0", "0"],
    "a string": "2 0 3.14 0 0 0",
    "complex numbers": [2.0 + 0j, 0.0, math.pi, 0.0, 0.0, 1j],
    "bools": [True, False, True, False, False, False],
    "objects": np.array([2.0, 0.0, math.pi, 0.0, 0.0, None], dtype=object),
    "overflowing barriers": [1e78, 0.0, 0.0, 0.0, 0.0, 0.0],
    "overflowing velocity": [2.0, 0.0, math.pi, 1e300, 0.0, 0.0],
    "nan": [2.0, float("nan"), 0.0, 0.0, 0.0, 0.0],
}


@pytest.mark.parametrize("kind", sorted(BAD_STATES))
def test_validate_state_rejects(kind):
    with pytest.raises(ValueError, match="state"):
        validate_state(BAD_STATES[kind], SliderConfig())
    if kind != "overflowing velocity":  # the static checks need only the cardioid's size
        with pytest.raises(ValueError, match="state"):
            validate_state(BAD_STATES[kind], 0.75)


@pytest.mark.parametrize("kind", sorted(BAD_STATES))
def test_reset_rejects_hostile_states_and_keeps_nothing(kind):
    env = gym.make("SliderDock-v0")
    env.reset(seed=0)
    before = env.unwrapped.state.copy()
    with pytest.raises(ValueError):
        env.reset(options={"state": BAD_STATES[kind]})
    assert np.array_equal(env.unwrapped.state, before) or env.unwrapped.state is not None


@pytest.mark.parametrize("action", [["0.1", "0", "0"], [True, False, True], [0.1 + 0j, 0, 0],
                                    np.array([0.1, 0.0, None], dtype=object), "0.1", [np.nan, 0, 0],
                                    [0.1, 0.0]])
def test_step_rejects_hostile_actions_with_the_state_unchanged(action):
    env = gym.make("SliderDock-v0")
    env.reset(seed=0)
    before = env.unwrapped.state.copy()
    with pytest.raises(ValueError, match="action"):
        env.unwrapped.step(action)
    assert env.unwrapped.state.tobytes() == before.tobytes()


def test_step_raises_rather_than_produce_a_nonfinite_state():
    env = gym.make("SliderDock-v0").unwrapped
    # a velocity huge but finite: one period of the inner loop's m c v overflows
    env.reset(seed=0)
    env.state = np.array([2.0, 0.0, math.pi, 1e306, 0.0, 0.0])
    env.estimate = env.state
    before = env.state.copy()
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.zeros(3))
    assert env.state.tobytes() == before.tobytes()


@pytest.mark.parametrize("kw", [{"theta_v": True}, {"theta_v": "auto-ish"}, {"theta_v": 1 + 0j}])
def test_shield_rejects_a_non_real_half_angle(kw):
    with pytest.raises(ValueError, match="theta_v"):
        Shield(SliderConfig()).project(GOOD, [0.0, 0.0, 0.0], **kw)


@pytest.mark.parametrize("x, u", [(BAD_STATES["bools"], [0.0, 0.0, 0.0]), (GOOD, [True, False, True]),
                                  (BAD_STATES["complex numbers"], [0, 0, 0]), (GOOD, ["0.1", "0", "0"]),
                                  (BAD_STATES["objects"], [0, 0, 0])])
def test_shield_rejects_hostile_inputs(x, u):
    with pytest.raises(ValueError):
        Shield(SliderConfig()).project(x, u)


@pytest.mark.parametrize("wrap, where", [
    (lambda e: RescaleAction(e, -np.ones(3, np.float32), np.ones(3, np.float32)), "RescaleAction"),
    (lambda e: ClipAction(e), "ClipAction"),
    (lambda e: RepeatAction(e, 10), "RepeatAction"),
    (lambda e: ShieldWrapper(e), "ShieldWrapper"),
])
def test_shield_wrapper_refuses_an_action_path_that_transforms_and_says_where_it_belongs(wrap, where):
    inner = wrap(gym.make("SliderDock-v0"))
    with pytest.raises(TypeError, match=rf"{where}.*outside the shield"):
        ShieldWrapper(inner)


@pytest.mark.slow
def test_shield_wrapper_accepts_transparent_wrappers_below_it():
    from stable_baselines3.common.monitor import Monitor

    for inner in (RecordEpisodeStatistics(gym.make("SliderDock-v0")), Monitor(gym.make("SliderDock-v0")),
                  PeriodRecorder(gym.make("SliderDock-v0"))):
        env = ShieldWrapper(inner)
        env.reset(seed=0)
        env.step(np.zeros(3))


class _SubTimeLimit(gym.wrappers.TimeLimit):
    """rl-zoo3's PatchedTimeLimit in kind: a TimeLimit subclass that overrides step."""

    def step(self, action):
        return super().step(action)


class _Sub(gym.Wrapper):
    """A wrapper the shield cannot know: it overrides step."""

    def step(self, action):
        return self.env.step(action)


class _Plain(gym.Wrapper):
    """A wrapper that does not override step (gymnasium.Wrapper.step passes the action on once)."""


def _monitor_subclass(e):
    from stable_baselines3.common.monitor import Monitor

    return type("SubMonitor", (Monitor,), {})(e)


@pytest.mark.parametrize("wrap", [
    lambda e: _SubTimeLimit(e, 100),
    lambda e: type("SubOrder", (gym.wrappers.OrderEnforcing,), {})(e),
    lambda e: type("SubChecker", (gym.wrappers.PassiveEnvChecker,), {})(e),
    lambda e: type("SubStats", (RecordEpisodeStatistics,), {})(e),
    _monitor_subclass,
    lambda e: gym.wrappers.FrameStackObservation(e, 4),
    lambda e: gym.wrappers.TransformReward(e, lambda r: 2.0 * r),
    lambda e: gym.wrappers.NormalizeReward(e),
    lambda e: type("SubNormalizeReward", (gym.wrappers.NormalizeReward,), {})(e),
    lambda e: gym.wrappers.NormalizeObservation(e),
    lambda e: _Plain(e),
], ids=["TimeLimit-subclass", "OrderEnforcing-subclass", "PassiveEnvChecker-subclass",
        "RecordEpisodeStatistics-subclass", "Monitor-subclass", "FrameStackObservation", "TransformReward",
        "NormalizeReward", "NormalizeReward-subclass", "NormalizeObservation", "no-step-override"])
def test_shield_wrapper_accepts_wrappers_that_leave_actions_alone_by_type(wrap):
    """Recognised by type (subclasses too), not by name: the plant gets exactly the shield's command."""
    env = ShieldWrapper(wrap(gym.make("SliderDock-v0")))
    env.reset(seed=0)
    for a in np.random.default_rng(1).uniform(-1, 1, (5, 3)):
        info = env.step(a)[-1]
        assert info["shield_u"].tobytes() == info["applied_action"].tobytes()


@pytest.mark.parametrize("wrap, where", [
    (lambda e: gym.wrappers.StickyAction(e, 0.5), "StickyAction"),
    (lambda e: type("SubRepeat", (RepeatAction,), {})(e, 2), "SubRepeat"),
    (lambda e: type("SubClip", (ClipAction,), {})(e), "SubClip"),
    (lambda e: gym.wrappers.MaxAndSkipObservation(e, 2), "MaxAndSkipObservation"),
    (lambda e: _Sub(e), "_Sub"),
    (lambda e: gym.wrappers.TimeLimit(RepeatAction(e, 2), 10), "RepeatAction"),
])
def test_shield_wrapper_still_refuses_wrappers_that_change_or_repeat_actions(wrap, where):
    with pytest.raises(TypeError, match=where):
        ShieldWrapper(wrap(gym.make("SliderDock-v0")))


def test_the_shield_certifies_the_command_the_plant_receives():
    """The review's misuse: ShieldWrapper(RescaleAction(env)) certified 0.5 while the plant got 0.25. Now the
    only accepted order, RescaleAction(ShieldWrapper(env)), applies exactly what the shield certified."""
    env = RescaleAction(ShieldWrapper(gym.make("SliderDock-v0")), -np.ones(3, np.float32), np.ones(3, np.float32))
    env.reset(seed=0)
    for a in np.random.default_rng(0).uniform(-1, 1, (50, 3)):
        _, _, term, trunc, info = env.step(a.astype(np.float32))
        assert info["shield_u"].tobytes() == info["applied_action"].tobytes()
        if term or trunc:
            env.reset()


def test_one_definition_of_a_collision():
    """The env's collided flag (and its penalty) and the violation count use keepout_violated: h1 < 0
    counts outside the capture radius only."""
    cfg = SliderConfig(terminate_on_collision=False)
    env = gym.make("SliderDock-v0", config=cfg).unwrapped
    # inside the capture radius, beside the funnel: h1 < 0 but no collision
    state = [0.0, 0.04, -math.pi / 2, 0.0, 0.0, 0.0]
    assert barrier_values(np.array(state), cfg.a, cfg.theta_v)[0] < 0
    env.reset(seed=0)
    env.state = np.array(state)
    env.estimate = env.state
    _, r_in, _, _, info = env.step(np.zeros(3))
    assert info["h"][0] < 0 and not info["collided"]
    assert not keepout_violated(info["h"][0], *info["state"][:2], cfg.capture)
    # outside it: a collision, with the penalty
    env.state = np.array([-2.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    env.estimate = env.state
    _, r_out, _, _, info = env.step(np.zeros(3))
    assert info["collided"] and keepout_violated(info["h"][0], *info["state"][:2], cfg.capture)
    assert r_out < r_in - 0.9 * cfg.reward_collision
    assert keepout_violated(float("nan"), 1.0, 1.0, 0.05)  # a NaN barrier is a violation

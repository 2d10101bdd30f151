"""The cost signal for constrained RL: ``info["cost"]``, the hold's sum, the 6-tuple step, the CMDP preset.

``info["cost"]`` counts the control periods in violation since the last step (the keep-out violated
outside the capture radius, ``slider_gym.barriers.keepout_violated``), summed over the hold: by the
vector environment's ``hold`` and by ``RepeatActionCost``, not by Gymnasium's ``RepeatAction`` (which
keeps the last period's info); with and without the shield; and it is the violation the metrics count.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import RepeatAction

import slider_gym
from experiments.metrics import episode_metrics
from experiments.rollout import make_env, run_episode
from shields import ShieldWrapper
from shields.vector import ShieldedVectorEnv
from slider_gym.barriers import keepout_violated
from slider_gym.wrappers import RepeatActionCost, SafetyGymnasiumStep

BEHIND = np.array([-3.2, 0.0, 0.0, 0.0, 0.0, 0.0])  # behind the station: (0.5, 0, 0) drives through the keep-out
INTO = np.array([0.5, 0.0, 0.0])
HOLD = 10


class Into:
    """A policy (SB3's predict) that drives +x at full speed, into the keep-out from BEHIND."""

    observation_kind, action_kind, hold = "obs", "physical", HOLD

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return INTO.copy(), None


def _periods(n: int) -> list[float]:
    """Each period's own violation (0/1) on the way through the keep-out, from the single env stepped by hand."""
    env = gym.make("SliderDockCMDP-v0")
    env.reset(seed=0, options={"state": BEHIND})
    capture = env.unwrapped.config.capture
    out = []
    for _ in range(n):
        info = env.step(INTO)[-1]
        out.append(float(keepout_violated(info["h"][0], *(info["state"][:2] - info["port"][:2]), capture)))
        assert info["cost"] == out[-1]
    return out


def test_the_cost_is_summed_over_the_hold_single_and_vector():
    per_period = _periods(30 * HOLD)
    want = np.add.reduceat(per_period, np.arange(0, 30 * HOLD, HOLD))
    assert want.max() == HOLD  # whole holds inside the keep-out
    assert (want > 1).sum() >= 3  # so a last-period-only cost would be wrong
    held = RepeatActionCost(gym.make("SliderDockCMDP-v0"), HOLD)
    held.reset(seed=0, options={"state": BEHIND})
    got = [held.step(INTO)[-1]["cost"] for _ in range(30)]
    np.testing.assert_array_equal(got, want)
    # Gymnasium's RepeatAction keeps the last period's info only: a count of at most 1
    plain = RepeatAction(gym.make("SliderDockCMDP-v0"), HOLD)
    plain.reset(seed=0, options={"state": BEHIND})
    assert max(plain.step(INTO)[-1]["cost"] for _ in range(30)) == 1.0
    vec = gym.make_vec("SliderDockCMDP-v0", num_envs=2, hold=HOLD)
    vec.reset(seed=0, options={"state": BEHIND})
    vgot = [vec.step(np.tile(INTO, (2, 1)))[-1]["cost"] for _ in range(30)]
    np.testing.assert_array_equal(np.array(vgot), np.stack([want, want], axis=1))


def test_the_cost_is_zero_under_the_shield_single_and_vector():
    held = RepeatActionCost(ShieldWrapper(gym.make("SliderDockCMDP-v0")), HOLD)
    held.reset(seed=0, options={"state": BEHIND})
    vec = ShieldedVectorEnv(gym.make_vec("SliderDockCMDP-v0", num_envs=2, hold=HOLD))
    vec.reset(seed=0, options={"state": BEHIND})
    for _ in range(30):
        info = held.step(INTO)[-1]
        vinfo = vec.step(np.tile(INTO, (2, 1)))[-1]
        assert info["cost"] == 0.0 and not vinfo["cost"].any() and info["shield_intervened"]


def test_the_episode_cost_is_the_violation_the_metrics_count():
    env = make_env(shield=False, hold=1, record=True, **slider_gym.CMDP_KWARGS)
    costs = []
    base_step = env.step

    def step(action):
        out = base_step(action)
        costs.append(out[-1]["cost"])
        return out

    env.step = step
    ep = run_episode(env, Into(), seed=0, options={"state": BEHIND}, max_steps=400)
    m = episode_metrics(ep, env.unwrapped.config)
    assert m["violating_steps"] > 10 and sum(costs) == m["violating_steps"]


def test_safety_gymnasium_step_returns_the_six_tuple():
    env = SafetyGymnasiumStep(RepeatActionCost(gym.make("SliderDockCMDP-v0"), HOLD))
    obs, info = env.reset(seed=0, options={"state": BEHIND})
    assert info["cost"] == 0.0
    costs = []
    for _ in range(30):
        out = env.step(INTO)
        assert len(out) == 6
        obs, reward, cost, terminated, truncated, info = out
        assert type(cost) is float and cost == info["cost"] and isinstance(reward, float)
        costs.append(cost)
    assert max(costs) == HOLD
    assert gym.make("SliderDockCMDP-v0").spec.id == slider_gym.CMDP_ENV_ID


def test_the_cmdp_preset_goes_on_through_a_violation_with_the_penalty_out_of_the_reward():
    cmdp = gym.make("SliderDockCMDP-v0")
    ref = gym.make("SliderDock-v0", terminate_on_collision=False)  # the same, but the penalty in the reward
    plain = gym.make("SliderDock-v0")
    for e in (cmdp, ref, plain):
        e.reset(seed=0, options={"state": BEHIND})
    penalty = ref.unwrapped.config.reward_collision
    violated = 0
    for t in range(200):
        _, r, term, _, info = cmdp.step(INTO)
        _, r_ref, term_ref, _, info_ref = ref.step(INTO)
        assert not term and not term_ref
        if info["collided"]:
            violated += 1
            assert r == pytest.approx(r_ref + penalty, abs=1e-9) and info["cost"] == 1.0
        else:
            assert r == r_ref
    assert violated > 10
    # the default id ends the episode at the first collision
    for _ in range(200):
        _, _, term, _, info = plain.step(INTO)
        if term:
            break
    assert term and info["collided"]

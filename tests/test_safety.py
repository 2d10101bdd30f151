"""Safety on the simulated plant: the shield keeps h1 >= 0 at every control step.

The paper proves invariance for the reduced kinematics in continuous time; the
plant here is the 6-state model with the inner loop's lag and a 100 Hz
zero-order hold. These tests run whole episodes (up to 60 s) under the shield
with three policies, 20 seeded starts each, and check every step outside the
capture radius. The larger Monte-Carlo study is benchmarks/safety_montecarlo.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from agents import AdversarialAgent, NominalController, RandomAgent
from experiments.rollout import make_agent_env, run_episode

SEEDS = range(20)


def make_agent(name: str, seed: int):
    return {"nominal": lambda: NominalController(), "random": lambda: RandomAgent(seed=seed),
            "adversarial": lambda: AdversarialAgent(seed=seed)}[name]()


def shielded_episode(name: str, seed: int, **shield_overrides):
    agent = make_agent(name, seed)
    env = make_agent_env(agent, shield=True, terminate_on_collision=False, shield_overrides=shield_overrides)
    return run_episode(env, agent, seed=seed), env.unwrapped.config


def outside_capture(ep, cfg) -> np.ndarray:
    """Mask over the states after each step: outside the capture radius."""
    return np.hypot(ep.states[1:, 0], ep.states[1:, 1]) > cfg.capture


@pytest.mark.slow
@pytest.mark.parametrize("name", ["nominal", "random", "adversarial"])
def test_shield_keeps_h1_nonnegative_on_the_plant(name):
    for seed in SEEDS:
        ep, cfg = shielded_episode(name, seed)
        h1 = ep.h[1:, 0][outside_capture(ep, cfg)]
        assert h1.size > 0
        assert np.all(h1 >= 0.0), f"{name} seed {seed}: h1 min {h1.min():.3e} at step {int(np.argmin(h1))}"
        assert not ep.collided_any
        if name == "nominal":
            assert ep.docked, f"shielded nominal controller did not dock from seed {seed}"


def test_adversary_is_really_adversarial_without_the_shield():
    """Unshielded, the adversary enters the keep-out from every start: the test above is not vacuous."""
    for seed in range(5):
        agent = AdversarialAgent(seed=seed)
        env = make_agent_env(agent, shield=False)
        ep = run_episode(env, agent, seed=seed)
        assert ep.collided_any and ep.h[-1, 0] < 0


@pytest.mark.slow
def test_paper_qp_alone_is_not_invariant_on_the_plant():
    """With margin=0 (exactly the paper's QP) the adversary drives h1 below zero (docs/errata.md, point 10):
    the lag compensation and the sampling tightening are what close the gap."""
    worst = np.inf
    for seed in range(5):
        ep, cfg = shielded_episode("adversarial", seed, margin=0.0)
        worst = min(worst, ep.h[1:, 0][outside_capture(ep, cfg)].min())
    assert worst < 0.0


@pytest.mark.slow
def test_visual_lock_is_kept_once_held():
    """Under the shield, a lock held from the start is never lost outside the capture rule."""
    for name in ("nominal", "adversarial"):
        for seed in range(10):
            ep, cfg = shielded_episode(name, seed)
            lock = np.minimum(ep.h[1:, 1], ep.h[1:, 2])
            considered = ~ep.in_capture
            assert np.all(lock[considered] >= 0.0), f"{name} seed {seed}: lock lost, min {lock[considered].min():.3e}"

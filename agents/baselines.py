"""Reference policies for evaluation: uniform random, and an adversary that pushes into the station."""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.base import as_batch


class RandomAgent:
    """Uniform random actions in the box ``U = [-u_max, u_max]``, from its own seeded generator."""

    observation_kind = "obs"
    action_kind = "physical"
    hold = 1
    name = "random"

    def __init__(self, u_max=(0.5, 0.5, 0.5), seed: int | None = None):
        self.u_max = np.broadcast_to(np.asarray(u_max, dtype=np.float64), (3,)).copy()
        self.rng = np.random.default_rng(seed)
        self._low, self._range = -self.u_max, self.u_max - -self.u_max

    def predict(self, observation, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        obs = np.asarray(observation)
        n = None if obs.ndim == 1 else obs.shape[0]
        shape = (3,) if n is None else (n, 3)
        # rng.uniform(-u_max, u_max, size=shape), which is low + (high - low) * random() elementwise, without
        # its per-call checks of array bounds (the same numbers, bit for bit)
        return self._low + self._range * self.rng.random(shape), state


class AdversarialAgent:
    """Always pushes at full speed towards the docking station, turning at random.

    The linear command points from the Slider to ``target`` (default ``(-a, 0)``,
    inside the keep-out), scaled to the edge of the box; the yaw rate is uniform
    in ``[-u_max, u_max]`` each step. It needs the exact state
    (``observation_kind = "state"``). Unshielded it always collides; it is the
    stress test for the shield's invariance on the sampled plant.
    """

    observation_kind = "state"
    action_kind = "physical"
    hold = 1
    name = "adversarial"

    def __init__(self, a: float = 0.75, u_max=(0.5, 0.5, 0.5), seed: int | None = None, target=None):
        self.u_max = np.broadcast_to(np.asarray(u_max, dtype=np.float64), (3,)).copy()
        self.target = np.array((-a, 0.0) if target is None else target, dtype=np.float64)
        self.rng = np.random.default_rng(seed)

    def predict(self, observation, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        obs, single = as_batch(observation, 6, "AdversarialAgent")
        d = self.target - obs[:, :2]
        scale = np.max(np.abs(d) / self.u_max[:2], axis=1, keepdims=True)
        lin = d / np.maximum(scale, 1e-12)
        w = self.rng.uniform(-self.u_max[2], self.u_max[2], size=(obs.shape[0], 1))
        u = np.concatenate([lin, w], axis=1)
        return (u[0] if single else u), state

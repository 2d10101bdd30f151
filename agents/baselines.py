"""Reference policies for evaluation: uniform random, and an adversary that pushes into the station."""

from __future__ import annotations

from typing import Any, Callable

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

    @classmethod
    def batched(cls, agents: list["RandomAgent"]) -> Callable[[np.ndarray], np.ndarray]:
        """A function of an (N, ...) batch of observations whose row i is, bit for bit,
        ``agents[i].predict(observation_i)[0]``: each agent draws from its own generator, in turn; the map
        onto U, elementwise, runs on the batch. The agents' bounds are read once, here."""
        rngs = [a.rng for a in agents]
        lows, ranges = np.stack([a._low for a in agents]), np.stack([a._range for a in agents])

        def act(observations) -> np.ndarray:
            return lows + ranges * np.stack([g.random((3,)) for g in rngs])

        return act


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

    @classmethod
    def batched(cls, agents: list["AdversarialAgent"]) -> Callable[[np.ndarray], np.ndarray]:
        """A function of an (N, 6) batch of states whose row i is, bit for bit, ``agents[i].predict(state_i)[0]``:
        the push, elementwise in the state, runs on the batch; each agent draws its yaw rate from its own
        generator, in turn (``uniform(low, high)`` is ``low + (high - low) * random()``, NumPy's own formula).
        The agents' targets and bounds are read once, here."""
        rngs = [a.rng for a in agents]
        targets = np.stack([a.target for a in agents])
        u_xy = np.stack([a.u_max[:2] for a in agents])
        low = np.array([-a.u_max[2] for a in agents])
        span = np.array([a.u_max[2] for a in agents]) - low

        def act(observations) -> np.ndarray:
            obs, _ = as_batch(observations, 6, "AdversarialAgent")
            d = targets - obs[:, :2]
            scale = np.max(np.abs(d) / u_xy, axis=1, keepdims=True)
            lin = d / np.maximum(scale, 1e-12)
            w = low + span * np.array([g.random() for g in rngs])
            return np.concatenate([lin, w[:, None]], axis=1)

        return act

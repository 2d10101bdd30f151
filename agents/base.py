"""The policy interface shared by hand-written controllers and trained networks."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Agent(Protocol):
    """Anything with Stable-Baselines3's ``predict`` is a policy here.

    Three attributes say which environment stack the agent must run in
    (``experiments.rollout.make_env`` builds it from them):

    - ``observation_kind``: ``"obs"``, SliderDock-v0's own observation (a trained
      network), ``"state"``, the exact float64 6-state, as produced by
      :class:`slider_gym.wrappers.ExactState`, or ``"state_port"``, the same relative
      to the port with the port's velocity (``ExactState(port=True)``);
    - ``action_kind``: ``"physical"``, a velocity command in U [m/s, m/s, rad/s],
      or ``"unit"``, an action in ``[-1, 1]^3`` that ``RescaleAction`` maps onto U;
    - ``hold``: control periods each action is held for (``RepeatAction``); 1 for
      an agent that acts every 10 ms period.
    """

    observation_kind: str
    action_kind: str
    hold: int

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]: ...


def as_batch(observation: np.ndarray, width: int, name: str) -> tuple[np.ndarray, bool]:
    """``observation`` as an (N, width) float64 array, and whether it was a single one."""
    obs = np.asarray(observation, dtype=np.float64)
    single = obs.ndim == 1
    obs = np.atleast_2d(obs)
    if obs.ndim != 2 or obs.shape[1] != width:
        raise ValueError(f"{name} expects observations of shape ({width},) or (N, {width}), got {np.shape(observation)}")
    if not np.all(np.isfinite(obs)):
        raise ValueError(f"{name} got a non-finite observation: {observation!r}")
    return obs, single

"""Small Gymnasium wrappers for SliderDock-v0 that are not about safety."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class HoldAction(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Hold each agent action for ``periods`` control periods.

    The policy then acts at ``1 / (periods * dt)`` Hz while everything inside this
    wrapper (the environment, and a :class:`shields.ShieldWrapper` if it sits
    inside) still runs every period: a shield inside re-projects the held action
    at 100 Hz. The rewards of the periods are summed; the episode stops at the
    first period that terminates or truncates. ``info`` is the last period's,
    with ``hold_periods`` (how many ran) and, when a shield is inside,
    ``hold_interventions`` (in how many of them it changed the action).
    """

    def __init__(self, env: gym.Env, periods: int):
        if isinstance(periods, bool) or int(periods) != periods or periods < 1:
            raise ValueError(f"periods must be a positive integer, got {periods!r}")
        gym.utils.RecordConstructorArgs.__init__(self, periods=int(periods))
        gym.Wrapper.__init__(self, env)
        self.periods = int(periods)

    def step(self, action) -> tuple[Any, float, bool, bool, dict]:
        total = 0.0
        interventions = 0
        for i in range(self.periods):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            interventions += int(bool(info.get("shield_intervened", False)))
            if terminated or truncated:
                break
        info["hold_periods"] = i + 1
        info["hold_interventions"] = interventions
        return obs, total, terminated, truncated, info


class ExactState(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Observe the exact float64 6-state ``(r_x, r_y, theta, v_x, v_y, w_z)``.

    This is the documented route for controllers that need the true state (the
    paper's nominal controller): the default observation is float32 and not
    invertible exactly. The state is a copy of ``env.unwrapped.state``.
    """

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (6,), dtype=np.float64)

    def observation(self, observation):
        return np.array(self.env.unwrapped.state, dtype=np.float64)

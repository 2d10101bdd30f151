"""Small Gymnasium wrappers for SliderDock-v0 that are not about safety.

The policy-rate hold is Gymnasium's own ``gymnasium.wrappers.RepeatAction``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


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

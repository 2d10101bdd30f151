"""Small Gymnasium wrappers for SliderDock-v0 that are not about safety.

The policy-rate hold is Gymnasium's own ``gymnasium.wrappers.RepeatAction``, or, where the cost
signal matters (constrained RL), :class:`RepeatActionCost`, which also sums ``info["cost"]`` over
the held periods. :class:`SafetyGymnasiumStep` gives Safety-Gymnasium's 6-tuple step.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from slider_gym.env import SliderDockEnv


class RepeatActionCost(gym.wrappers.RepeatAction):
    """Gymnasium's ``RepeatAction`` (the policy-rate hold) that also sums ``info["cost"]`` over the held periods.

    ``RepeatAction`` returns the last period's info, so its ``cost`` would count the last
    period only; here ``info["cost"]`` is the number of control periods in violation since
    the last step, as the vector environment's ``hold`` reports it. Everything else is
    ``RepeatAction``'s: the rewards summed (in the same order, so the same float), the loop
    stopped at the first period that terminates or truncates, the last period's info.
    ``metadata["render_fps"]`` is the environment's divided by ``num_repeats``: a frame is
    drawn per step, every ``num_repeats`` periods.
    """

    def __init__(self, env: gym.Env, num_repeats: int):
        super().__init__(env, num_repeats)
        if "render_fps" in env.metadata:
            self.metadata = {**env.metadata, "render_fps": env.metadata["render_fps"] / self.num_repeats}

    def step(self, action):
        total_reward = total_cost = 0.0
        terminated = truncated = False
        for _ in range(self.num_repeats):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total_reward += float(reward)
            total_cost += _cost(info)
            if terminated or truncated:
                break
        info["cost"] = total_cost
        return obs, total_reward, terminated, truncated, info


class SafetyGymnasiumStep(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Safety-Gymnasium's step: ``(obs, reward, cost, terminated, truncated, info)``, the cost ``info["cost"]``.

    The outermost wrapper of a stack for a constrained-RL library that expects the 6-tuple
    (Safety-Gymnasium's ``step``, OmniSafe's environments); ``reset`` is unchanged. Gymnasium's
    own wrappers and checkers expect the 5-tuple, so none may sit above this one.
    """

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, _cost(info), terminated, truncated, info


def _cost(info: dict[str, Any]) -> float:
    """``info["cost"]`` as a float, or a ``KeyError`` that says where the cost comes from."""
    try:
        return float(info["cost"])
    except KeyError:
        raise KeyError(f"info has no 'cost' key (keys: {sorted(info)}); SliderDock-v0 reports it every step") from None


class ExactState(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Observe the exact float64 state, for controllers that need the true state.

    The default observation is float32 and not invertible exactly; this is the
    documented route for model-based controllers (the paper's nominal controller).

    - ``port=False``: the 6-state ``(r_x, r_y, theta, v_x, v_y, w_z)``, a copy of
      ``env.unwrapped.state`` (inertial position and heading, body-frame velocities).
    - ``port=True``: 8 entries, the 6-state relative to the port (position
      ``r - p``, heading, body-frame velocity relative to the port's,
      ``R(theta)^T (rdot - pdot)``, yaw rate) and the port's inertial velocity
      ``pdot`` (2,) [m/s]; for a fixed port the 6-state itself and two zeros.
    """

    def __init__(self, env: gym.Env, port: bool = False):
        gym.utils.RecordConstructorArgs.__init__(self, port=port)
        gym.ObservationWrapper.__init__(self, env)
        self.port = bool(port)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (8 if self.port else 6,), dtype=np.float64)

    def observation(self, observation):
        base = self.env.unwrapped
        s = np.array(base.state, dtype=np.float64)
        if not self.port:
            return s
        return state_relative_to_port(s, base.port)


def state_relative_to_port(state: np.ndarray, port: np.ndarray) -> np.ndarray:
    """:class:`ExactState`'s ``port=True`` observation (8,) of the float64 6-state ``state`` and the port
    ``port`` (>= 4 entries, ``(p_x, p_y, v_x, v_y, ...)`` [m, m/s]): for a fixed port the 6-state and two zeros."""
    s, p = state, port
    if p[2] == 0.0 and p[3] == 0.0 and p[0] == 0.0 and p[1] == 0.0:
        return np.concatenate([s, np.zeros(2)])
    c, sn = np.cos(s[2]), np.sin(s[2])
    vx, vy = c * p[2] + sn * p[3], -sn * p[2] + c * p[3]  # the port's velocity in the body frame
    return np.array([s[0] - p[0], s[1] - p[1], s[2], s[3] - vx, s[4] - vy, s[5], p[2], p[3]])


def states_relative_to_ports(states: np.ndarray, ports: np.ndarray) -> np.ndarray:
    """:func:`state_relative_to_port` for N rows, (N, 6) and (N, >= 4), as an (N, 8) array, row i bit for bit
    its value on row i: the rows whose port is fixed at the origin at once (the state and two zeros), the
    others one by one."""
    out = np.zeros((states.shape[0], 8))
    out[:, :6] = states
    moving = np.flatnonzero((ports[:, :4] != 0.0).any(axis=1))
    for i in moving.tolist():
        out[i] = state_relative_to_port(states[i], ports[i])
    return out


class EnvChecker(gym.wrappers.PassiveEnvChecker):
    """Gymnasium's ``PassiveEnvChecker`` that stays usable after a refused first reset.

    Gymnasium 1.4's checker marks its reset check done before the reset returns: when the
    first ``reset`` raises (SliderDock-v0 refuses a start inside the keep-out, an unknown
    option, ...), it keeps no reset data, and every later ``step`` fails inside the
    checker (``TypeError: cannot unpack non-iterable NoneType object``). This one runs
    the same checks and, when the first reset raises, checks the next one instead.

    ``gym.make("SliderDock-v0")`` puts it where Gymnasium puts its own checker (the
    registration disables Gymnasium's, :func:`make_env` adds this one); its spec is the
    environment's, so ``gym.make(env.spec)`` builds the same stack.
    """

    passes_actions_unchanged = True  # it only checks: a shield may sit above it (shields.wrapper)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        try:
            return super().reset(seed=seed, options=options)
        except Exception:
            if self._previous_data is None and not self.checked_step:
                self.checked_reset = False  # the check did not complete: run it on the next reset
            raise

    @property
    def spec(self):
        return self.env.spec


def make_env(**kwargs: Any) -> gym.Env:
    """SliderDock-v0's registered entry point: :class:`slider_gym.env.SliderDockEnv` (``kwargs`` are its
    arguments) inside :class:`EnvChecker`."""
    return EnvChecker(SliderDockEnv(**kwargs))


make_env.metadata = SliderDockEnv.metadata  # what gym.make reads of an entry point (the render modes)

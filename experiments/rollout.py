"""Build SliderDock-v0 stacks in one visible place, and run policies on them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

import slider_gym  # noqa: F401  (registers SliderDock-v0)
from slider_gym.wrappers import ExactState


def make_env(shield: bool = True, backend: str = "fast", observation_kind: str = "obs",
             render_mode: str | None = None, shield_overrides: dict[str, Any] | None = None,
             **config: Any) -> gym.Env:
    """``gym.make("SliderDock-v0", **config)``, then the shield, then the observation route.

    Parameters
    ----------
    shield : bool
        Wrap in :class:`shields.ShieldWrapper`.
    backend : str
        The shield's QP backend.
    observation_kind : ``"obs"`` or ``"state"``
        ``"state"`` adds :class:`slider_gym.wrappers.ExactState` for agents that
        need the exact 6-state.
    shield_overrides : dict, optional
        Config fields for the shield only (e.g. ``{"margin": 0.0}``).
    **config
        :class:`slider_gym.SliderConfig` fields for the environment.
    """
    if observation_kind not in ("obs", "state"):
        raise ValueError(f"observation_kind must be 'obs' or 'state', got {observation_kind!r}")
    env = gym.make("SliderDock-v0", render_mode=render_mode, **config)
    if shield:
        from shields import ShieldWrapper

        env = ShieldWrapper(env, backend=backend, **(shield_overrides or {}))
    if observation_kind == "state":
        env = ExactState(env)
    return env


@dataclass
class Episode:
    """One episode, step by step. Row ``t`` of ``states`` and ``h`` is after step ``t``
    (row 0 is the start); command rows are for step ``t + 1``.

    Attributes
    ----------
    states : (T + 1, 6) exact states.
    h : (T + 1, 3) ``(h1, h2, h3)`` with the environment's ``theta_v``.
    u_policy : (T, 3) the agent's commands; ``u_applied`` (T, 3) what the plant got.
    status : (T,) shield status per step ("none" without a shield).
    lock_mode : (T,) the shield's lock mode per step ("none" without a shield).
    in_capture : (T,) whether the shield applied its capture rule at that step
        (the distance to the port was within the capture radius without a shield).
    reward : (T,) rewards. ``docked``, ``collided_any``, ``truncated``: outcome flags.
    time : simulated duration [s].
    """

    states: np.ndarray
    h: np.ndarray
    u_policy: np.ndarray
    u_applied: np.ndarray
    status: np.ndarray
    lock_mode: np.ndarray
    in_capture: np.ndarray
    reward: np.ndarray
    docked: bool
    collided_any: bool
    truncated: bool
    time: float

    @property
    def steps(self) -> int:
        return len(self.reward)


def run_episode(env: gym.Env, agent, seed: int | None = None, options: dict | None = None,
                max_steps: int | None = None) -> Episode:
    """Run ``agent`` (anything with ``predict``) for one episode of ``env`` and record it."""
    obs, info = env.reset(seed=seed, options=options)
    states, hs = [info["state"]], [info["h"]]
    u_pol, u_app, status, modes, capture, rewards = [], [], [], [], [], []
    r_capture = env.unwrapped.config.capture
    collided_any = False
    terminated = truncated = False
    docked = False
    first = True
    while not (terminated or truncated):
        action, _ = agent.predict(obs, episode_start=np.array([first]), deterministic=True)
        first = False
        obs, reward, terminated, truncated, info = env.step(action)
        states.append(info["state"])
        hs.append(info["h"])
        u_pol.append(np.asarray(info.get("shield_u_policy", action), dtype=np.float64))
        u_app.append(info["action"])
        status.append(info.get("shield_status", "none"))
        modes.append(info.get("shield_lock_mode", "none"))
        capture.append(info.get("shield_in_capture", bool(np.hypot(*states[-2][:2]) <= r_capture)))
        rewards.append(reward)
        collided_any |= info["collided"]
        docked = info["docked"]
        if max_steps is not None and len(rewards) >= max_steps:
            break
    return Episode(np.array(states), np.array(hs), np.array(u_pol).reshape(-1, 3), np.array(u_app).reshape(-1, 3),
                   np.array(status), np.array(modes), np.array(capture, dtype=bool), np.array(rewards), bool(docked),
                   bool(collided_any),
                   bool(truncated), float(info["time"]))

"""Build the SliderDock-v0 stack a policy needs, in one visible place, and record its episodes.

The stack, innermost first::

    gym.make("SliderDock-v0", **config)      the plant, 100 Hz
    ShieldWrapper                            (shield=True) projects every period
    PeriodRecorder                           (record=True) keeps every period's info
    ExactState                               (observation_kind="state")
    RepeatAction(hold)                       (hold > 1) the policy acts every hold periods
    RescaleAction(-1, 1)                     (action_kind="unit") a network's [-1, 1]^3 onto U

Training (``experiments.training``) and evaluation use the same builder, so a
PPO policy is evaluated in exactly the stack it was trained in, while the
recorder below ``RepeatAction`` still sees, and the metrics still check, every
10 ms control period.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

import slider_gym  # noqa: F401  (registers SliderDock-v0)
from shields import ShieldWrapper
from slider_gym.wrappers import ExactState

OBSERVATION_KINDS = ("obs", "state", "state_port")
ACTION_KINDS = ("physical", "unit")


def require(info: dict[str, Any], key: str) -> Any:
    """``info[key]``, or a ``KeyError`` naming the key and the keys that are there.

    The measurement path reads every info key through this: a renamed or missing
    key is an error, never a silent zero.
    """
    try:
        return info[key]
    except KeyError:
        raise KeyError(f"info has no key {key!r} (keys: {sorted(info)})") from None


def find_wrapper(env: gym.Env, cls: type):
    """The outermost wrapper of type ``cls`` in ``env``'s chain, or None."""
    while True:
        if isinstance(env, cls):
            return env
        if not isinstance(env, gym.Wrapper):
            return None
        env = env.env


class PeriodRecorder(gym.Wrapper):
    """Record every control period of the environment below it (it passes actions through unchanged).

    It sits directly above the plant (or the shield), below ``RepeatAction``, so it
    sees each 10 ms period even when the policy holds its action. It reads the
    info keys strictly (:func:`require`): the plant's always, the shield's when a
    :class:`shields.ShieldWrapper` is below it.
    """

    passes_actions_unchanged = True  # so a ShieldWrapper may sit above it

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.shielded = find_wrapper(env, ShieldWrapper) is not None
        self._capture = env.unwrapped.config.capture
        self._clear()

    def _clear(self) -> None:
        self.states: list[np.ndarray] = []
        self.ports: list[np.ndarray] = []
        self.h: list[np.ndarray] = []
        self.u_policy: list[np.ndarray] = []
        self.u_applied: list[np.ndarray] = []
        self.status: list[str] = []
        self.lock_mode: list[str] = []
        self.in_capture: list[bool] = []
        self.reward: list[float] = []
        self.docked = False
        self.collided_any = False
        self.off_table = False
        self.time = 0.0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._clear()
        self.states.append(require(info, "state"))
        self.ports.append(require(info, "port"))
        self.h.append(require(info, "h"))
        self.time = require(info, "time")
        return obs, info

    def step(self, action):
        before = self.states[-1] - np.concatenate([self.ports[-1][:2], np.zeros(4)])  # relative to the port
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.states.append(require(info, "state"))
        self.ports.append(require(info, "port"))
        self.h.append(require(info, "h"))
        self.u_applied.append(require(info, "action"))
        if self.shielded:
            self.u_policy.append(np.asarray(require(info, "shield_u_policy"), dtype=np.float64))
            self.status.append(require(info, "shield_status"))
            self.lock_mode.append(require(info, "shield_lock_mode"))
            self.in_capture.append(bool(require(info, "shield_in_capture")))
        else:
            self.u_policy.append(np.asarray(action, dtype=np.float64))
            self.status.append("none")
            self.lock_mode.append("none")
            self.in_capture.append(bool(np.hypot(before[0], before[1]) <= self._capture))
        self.reward.append(float(reward))
        self.collided_any |= bool(require(info, "collided"))
        self.docked = bool(require(info, "docked"))
        self.off_table = bool(require(info, "off_table"))
        self.time = require(info, "time")
        return obs, reward, terminated, truncated, info


def make_env(shield: bool = True, backend: str = "fast", observation_kind: str = "obs", action_kind: str = "physical",
             hold: int = 1, record: bool = False, render_mode: str | None = None,
             shield_overrides: dict[str, Any] | None = None, **config: Any) -> gym.Env:
    """The stack of the module docstring.

    Parameters
    ----------
    shield : bool
        Wrap in :class:`shields.ShieldWrapper`.
    backend : str
        The shield's QP backend.
    observation_kind : ``"obs"``, ``"state"`` or ``"state_port"``
        ``"state"`` adds :class:`slider_gym.wrappers.ExactState` for agents that
        need the exact 6-state; ``"state_port"`` the same relative to the port, with
        the port's velocity.
    action_kind : ``"physical"`` or ``"unit"``
        ``"unit"`` adds ``RescaleAction(-1, 1)`` outermost, as in training.
    hold : int
        Control periods per agent action; above 1 adds ``RepeatAction(hold)``.
    record : bool
        Add a :class:`PeriodRecorder` (needed by :func:`run_episode`).
    shield_overrides : dict, optional
        Config fields for the shield only (e.g. ``{"margin": 0.0}``).
    **config
        :class:`slider_gym.SliderConfig` fields for the environment.
    """
    if observation_kind not in OBSERVATION_KINDS:
        raise ValueError(f"observation_kind must be one of {OBSERVATION_KINDS}, got {observation_kind!r}")
    if action_kind not in ACTION_KINDS:
        raise ValueError(f"action_kind must be one of {ACTION_KINDS}, got {action_kind!r}")
    if isinstance(hold, bool) or int(hold) != hold or hold < 1:
        raise ValueError(f"hold must be a positive integer, got {hold!r}")
    env = gym.make("SliderDock-v0", render_mode=render_mode, **config)
    if shield:
        env = ShieldWrapper(env, backend=backend, **(shield_overrides or {}))
    elif shield_overrides:
        raise ValueError(f"shield_overrides {shield_overrides} given without a shield")
    if record:
        env = PeriodRecorder(env)
    if observation_kind in ("state", "state_port"):
        env = ExactState(env, port=observation_kind == "state_port")
    if hold > 1:
        env = gym.wrappers.RepeatAction(env, int(hold))
    if action_kind == "unit":
        ones = np.ones(env.action_space.shape, dtype=np.float32)
        env = gym.wrappers.RescaleAction(env, -ones, ones)
    return env


def make_agent_env(agent, shield: bool = True, record: bool = True, **kwargs: Any) -> gym.Env:
    """:func:`make_env` with the observation, action and hold that ``agent`` declares."""
    return make_env(shield=shield, observation_kind=agent.observation_kind, action_kind=agent.action_kind,
                    hold=agent.hold, record=record, **kwargs)


@dataclass
class Episode:
    """One episode, control period by control period. Row ``t`` of ``states`` and ``h`` is
    after period ``t`` (row 0 is the start); command rows are for period ``t + 1``.

    Attributes
    ----------
    states : (T + 1, 6) exact states (inertial position and heading, body-frame velocities).
    ports : (T + 1, 6) the port ``(p_x, p_y, v_x, v_y, a_x, a_y)`` at the same times
        (zeros for the paper's fixed port); :attr:`relative` is the position relative to it.
    h : (T + 1, 3) ``(h1, h2, h3)`` with the environment's ``theta_v``.
    u_policy : (T, 3) the agent's commands in U; ``u_applied`` (T, 3) what the plant got.
    status : (T,) shield status per period ("none" without a shield).
    lock_mode : (T,) the shield's lock mode per period ("none" without a shield).
    in_capture : (T,) whether the shield applied its capture rule in that period
        (the distance to the port was within the capture radius, without a shield).
    reward : (T,) the environment's reward per period.
    docked, collided_any, truncated : outcome flags.
    time : simulated duration [s] (periods x dt).
    off_table : the episode ended because the Slider left the table (``info["off_table"]``).
    """

    states: np.ndarray
    ports: np.ndarray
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
    off_table: bool

    @property
    def steps(self) -> int:
        return len(self.reward)

    @property
    def relative(self) -> np.ndarray:
        """(T + 1, 2) the position relative to the port [m]."""
        return self.states[:, :2] - self.ports[:, :2]

    @property
    def relative_velocity(self) -> np.ndarray:
        """(T + 1, 2) the inertial velocity relative to the port, ``R(theta) v - pdot`` [m/s] (the
        environment's docking speed is its norm; the body velocity itself for the fixed port)."""
        c, s = np.cos(self.states[:, 2]), np.sin(self.states[:, 2])
        vx, vy = self.states[:, 3], self.states[:, 4]
        return np.stack([c * vx - s * vy - self.ports[:, 2], s * vx + c * vy - self.ports[:, 3]], axis=1)


def run_episode(env: gym.Env, agent, seed: int | None = None, options: dict | None = None,
                max_steps: int | None = None) -> Episode:
    """Run ``agent`` (anything with SB3's ``predict``) for one episode of ``env`` and record it.

    ``env`` must hold a :class:`PeriodRecorder` (``make_env(..., record=True)``).
    ``max_steps`` bounds the control periods.
    """
    rec = find_wrapper(env, PeriodRecorder)
    if rec is None:
        raise ValueError("run_episode needs an environment built with a PeriodRecorder (make_env(record=True))")
    obs, _ = env.reset(seed=seed, options=options)
    terminated = truncated = False
    state = None
    first = True
    while not (terminated or truncated):
        action, state = agent.predict(obs, state=state, episode_start=np.array([first]), deterministic=True)
        first = False
        obs, _, terminated, truncated, _ = env.step(action)
        if max_steps is not None and len(rec.reward) >= max_steps:
            break
    n = len(rec.reward)
    return Episode(np.array(rec.states), np.array(rec.ports), np.array(rec.h), np.array(rec.u_policy).reshape(n, 3),
                   np.array(rec.u_applied).reshape(n, 3), np.array(rec.status), np.array(rec.lock_mode),
                   np.array(rec.in_capture, dtype=bool), np.array(rec.reward), bool(rec.docked),
                   bool(rec.collided_any), bool(truncated), float(rec.time), bool(rec.off_table))

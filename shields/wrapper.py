"""ShieldWrapper: the CBF shield around SliderDock-v0, for any policy."""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

from shields import qp
from shields.envelope import Envelope, envelope
from shields.infos import INFO_ENUMS, LockMode, Mode, Status
from shields.shield import BACKENDS, Shield, _check, _is_vector
from slider_gym.config import SliderConfig

_AT = qp.RESULT  # where each field of a result record is
# the fast step's lookups, hoisted (its Python side costs as much as the projection)
(_AT_U, _AT_U_POLICY, _AT_SLACK, _AT_H, _AT_B, _AT_THETA_V, _AT_MEMORY, _AT_CORRECTION, _AT_LOCK_CERTIFIED) = (
    _AT.u, _AT.u_policy, _AT.slack, _AT.h, _AT.b, _AT.theta_v, _AT.memory, _AT.correction, _AT.lock_certified)
_project, _N_RES, _AUTO_LOCK, _STATUS_NAMES, _CAPTURE = (qp.project_packed, qp.N_RES, qp.AUTO_LOCK,
                                                          qp.STATUS_NAMES, qp.CAPTURE)
_BOOL = np.dtype(np.bool_)
_clock = time.perf_counter

LOCKED, ACQUIRING = LockMode.LOCKED, LockMode.ACQUIRING
_LOCKED_CODE, _ACQUIRING_CODE = int(LOCKED), int(ACQUIRING)
# Config fields that only the shield reads, and so may differ from the environment's. The declared
# uncertainty may be overridden to study a shield that believes less (or more) than the plant does.
SHIELD_FIELDS = ("k", "alpha", "margin", "port_speed_gain", "theta_v_bar", "slack_penalty", "uncertainty")


SHIELD_STEP_KEYS = ("shield_u_policy", "shield_u", "shield_intervened", "shield_correction", "shield_h", "shield_b",
                    "shield_active", "shield_slack", "shield_status", "shield_mode", "shield_lock_mode",
                    "shield_theta_v", "shield_lock_certified", "shield_in_capture")
"""The shield's info keys that each step's projection sets (at a reset: :func:`start_info`'s neutral values)."""
SHIELD_START_KEYS = ("shield_in_envelope", "shield_lock_in_envelope", "shield_envelope")
"""The shield's info keys about the episode's start (:func:`shields.envelope`), the same at every step of it."""
SHIELD_KEYS = SHIELD_STEP_KEYS + SHIELD_START_KEYS
"""Every info key of the shield: each reset and each step has them all."""


def start_info(cover: Envelope, lock_mode: LockMode, theta_v: float) -> dict[str, Any]:
    """The shield's info at a reset to a start classified as ``cover``, in lock mode ``lock_mode`` with
    half-angle ``theta_v`` [rad]: :data:`SHIELD_START_KEYS` from ``cover``, and :data:`SHIELD_STEP_KEYS`
    with the values of a step that applied nothing (zero commands, barriers, forms and slacks,
    ``False`` flags, ``Status.OPTIMAL``, ``Mode.KEEPOUT``), but for ``shield_lock_mode`` and
    ``shield_theta_v``: the start's lock mode (``LOCKED`` where the envelope covers the lock) and its
    half-angle."""
    return {"shield_u_policy": np.zeros(3), "shield_u": np.zeros(3), "shield_intervened": False,
            "shield_correction": 0.0, "shield_h": np.zeros(3), "shield_b": np.zeros(3),
            "shield_active": np.zeros(3, dtype=np.bool_), "shield_slack": np.zeros(3),
            "shield_status": int(Status.OPTIMAL), "shield_mode": int(Mode.KEEPOUT), "shield_lock_mode": int(lock_mode),
            "shield_theta_v": float(theta_v), "shield_lock_certified": False, "shield_in_capture": False,
            **envelope_info(cover)}


def envelope_info(cover: Envelope) -> dict[str, Any]:
    """:data:`SHIELD_START_KEYS` of a start classified as ``cover``."""
    return {"shield_in_envelope": cover.keepout, "shield_lock_in_envelope": cover.lock,
            "shield_envelope": int(cover.flags)}


def transparent_wrappers() -> tuple[type, ...]:
    """The wrapper types that may sit between the shield and the plant, subclasses included.

    Each passes every action through unchanged and steps the plant once per step:
    Gymnasium's ``TimeLimit``, ``OrderEnforcing``, ``PassiveEnvChecker``,
    ``RecordEpisodeStatistics``, the observation and reward wrappers
    (``ObservationWrapper``, ``RewardWrapper``: ``TransformReward``, ``ClipReward``, ...),
    ``FrameStackObservation``, ``NormalizeReward`` (a plain ``Wrapper`` that only scales
    rewards), the rendering wrappers ``RecordVideo``, ``HumanRendering`` and
    ``RenderCollection``, and SB3's ``Monitor`` (when SB3 is installed).
    """
    from gymnasium import wrappers as w

    types: list[type] = [w.TimeLimit, w.OrderEnforcing, w.PassiveEnvChecker, w.RecordEpisodeStatistics,
                         gym.ObservationWrapper, gym.RewardWrapper, w.FrameStackObservation, w.NormalizeReward,
                         w.RecordVideo, w.HumanRendering, w.RenderCollection]
    try:
        from stable_baselines3.common.monitor import Monitor
    except ImportError:  # SB3 is optional here: without it there is no Monitor to recognise
        pass
    else:
        types.append(Monitor)
    return tuple(types)


def _transforms_actions(e: gym.Wrapper) -> bool:
    """Whether ``e`` changes the action or applies it more than once (or is itself a shield)."""
    from gymnasium.wrappers import RepeatAction, StickyAction

    return isinstance(e, (gym.ActionWrapper, RepeatAction, StickyAction)) or getattr(e, "_shield_wrapper", False)


def _check_action_path(env: gym.Env) -> None:
    """Refuse an env whose actions reach the plant transformed or more than once per step.

    A wrapper between the shield and the plant passes when it is one of :func:`transparent_wrappers`
    (by type, subclasses included), declares ``passes_actions_unchanged = True``, or does not override
    ``step`` (``gymnasium.Wrapper.step`` passes the action on once), and it keeps the plant's action space. Action wrappers, ``RepeatAction``, ``StickyAction`` and
    another shield are refused, and so is any other wrapper that overrides ``step``.
    """
    plant = env.unwrapped
    transparent = transparent_wrappers()
    e = env
    while isinstance(e, gym.Wrapper):
        name = type(e).__name__
        known = isinstance(e, transparent)
        if _transforms_actions(e) or e.action_space != plant.action_space:
            raise TypeError(
                f"ShieldWrapper must sit directly on the plant's action path, but {name} is between it and "
                f"{type(plant).__name__}: the shield would certify a command that is not the one applied. "
                f"Put {name} outside the shield, e.g. {name}(ShieldWrapper(env), ...)")
        if not (known or getattr(e, "passes_actions_unchanged", False) or type(e).step is gym.Wrapper.step):
            raise TypeError(
                f"ShieldWrapper does not know whether {name} (between it and {type(plant).__name__}) passes actions "
                f"through unchanged, once per step; put it outside the shield, or below it only if it is one of "
                f"{[t.__name__ for t in transparent]} (or a subclass) or declares passes_actions_unchanged = True")
        e = e.env
    if env.action_space != plant.action_space:
        raise TypeError(f"ShieldWrapper needs the plant's action space U = {plant.action_space}, got {env.action_space}")


class ShieldWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Replace each action by the shield's projection before the environment sees it.

    The wrapper reads the state estimate from ``env.unwrapped.estimate`` (the exact
    state when no estimate error is declared; never the observation) and the port's
    position and velocity from ``env.unwrapped.port`` (a moving station broadcasts
    them; fixed at the origin by default), and projects
    the policy's inertial velocity command through the shield's QP
    (:class:`shields.Shield`) with the barrier parameters, gains, bounds, margin and
    declared uncertainty of ``env.unwrapped.config``.

    It runs the finite-time visual-lock mode (paper section "Visual lock in finite
    time"): where the estimate certifies the lock (``LOCKED``) the lock rows use
    ``theta_v``; elsewhere (``ACQUIRING``) they use the narrower ``theta_v_bar``,
    which drives the port towards the centre of the view.

    With an actuation delay of ``d`` periods (``config.uncertainty.delay``, as the shield
    believes it) it keeps the ``d`` commands it sent and the plant has not applied yet
    (:attr:`pending`, zeros at a reset, or ``reset(options={"pending": ...})``), and
    projects at the state predicted through them (:meth:`shields.Shield.predict`).

    It must sit directly on the plant's action path: an action wrapper (or
    ``RepeatAction``) between it and the plant would change the command after the
    shield certified it, so the constructor refuses one and says where it belongs
    (outside). The wrappers of :func:`transparent_wrappers` (``TimeLimit``,
    ``OrderEnforcing``, ``PassiveEnvChecker``, ``RecordEpisodeStatistics``, SB3's
    ``Monitor``, observation, reward and frame-stack wrappers, ``NormalizeReward``, and
    their subclasses), any wrapper that declares ``passes_actions_unchanged = True``,
    and any wrapper that does not override ``step`` may sit below it.

    Every ``reset`` and every step adds the same keys (:data:`SHIELD_KEYS`) to ``info``;
    each value is a number, a bool or a float64/bool array, so that tensor libraries
    take them as they are (the categorical ones are small ints, members of the enums
    of :mod:`shields.infos`, which ``metadata["info_enums"]`` maps them to). About the
    episode's start, the same at every step of it:

    - ``shield_in_envelope`` and ``shield_lock_in_envelope``: whether the guarantees
      cover the start (:func:`shields.envelope`); ``shield_envelope``: why not, as
      :class:`shields.infos.EnvelopeFlag` bits (0 when covered; ``envelope(...).reason``
      says it in words).

    Set by each step's projection (at a reset, the neutral values of :func:`start_info`:
    zeros, ``False``, ``OPTIMAL``, ``KEEPOUT``, and the start's lock mode):

    - ``shield_u_policy``, ``shield_u``: the proposed and the applied action (3,);
    - ``shield_intervened`` (bool), ``shield_correction`` (``|u - u_policy|``);
    - ``shield_h``: ``(h1, h2, h3)`` the QP used, with the half-angle in force;
      ``shield_b``: their second-order forms;
    - ``shield_active`` (3,) bool: the barrier rows holding with equality;
    - ``shield_slack`` (3,): each row's violation by the applied action (0 if none);
    - ``shield_status``: :class:`shields.infos.Status`, ``OPTIMAL`` (0), ``RELAXED`` (1)
      or ``FALLBACK`` (2);
    - ``shield_mode``: :class:`shields.infos.Mode`, ``KEEPOUT`` (0) or ``CAPTURE`` (1);
      ``shield_in_capture``: the latter;
    - ``shield_lock_mode``: :class:`shields.infos.LockMode`, ``LOCKED`` (0) or
      ``ACQUIRING`` (1), the mode used for this step; ``shield_theta_v``: its
      half-angle; ``shield_lock_certified``: whether the estimate certified the lock
      at ``theta_v``.

    ``info`` holds no wall-clock times, so runs stay deterministic; the solve
    count and time are in :attr:`timing`.

    Parameters
    ----------
    env : gymnasium.Env
        A SliderDock-v0 environment (possibly wrapped, see above).
    backend : ``"fast"`` or ``"cvxpy"``
        The QP solver.
    solver_options : dict, optional
        Options for the ``"cvxpy"`` backend's ``Problem.solve`` (e.g. clarabel's tolerances).
    **overrides
        Shield-only fields of :class:`SliderConfig` (:data:`SHIELD_FIELDS`) that the
        shield uses instead of the environment's, e.g. ``margin=0.0`` for exactly
        the paper's QP. Fields the plant or the task owns (the geometry, the box,
        the plant parameters, the capture radius) cannot be overridden: a shield
        with another keep-out or box than the environment's would certify nothing.
    """

    _shield_wrapper = True

    def __init__(self, env: gym.Env, backend: str = "fast", solver_options: dict[str, Any] | None = None,
                 **overrides: Any):
        recorded = {"backend": backend, **({"solver_options": solver_options} if solver_options else {}), **overrides}
        gym.utils.RecordConstructorArgs.__init__(self, **recorded)
        base = env.unwrapped
        if (not isinstance(getattr(base, "config", None), SliderConfig) or not hasattr(base, "estimate")
                or not hasattr(base, "port")):
            raise TypeError(
                f"ShieldWrapper needs an environment whose unwrapped env has `estimate`, `port` and a SliderConfig "
                f"`config` (SliderDock-v0); got {type(base).__name__}"
            )
        if not isinstance(env.action_space, gym.spaces.Box) or env.action_space.shape != (3,):
            raise TypeError(f"ShieldWrapper needs a Box action space of shape (3,), got {env.action_space}")
        _check_action_path(env)
        gym.Wrapper.__init__(self, env)
        self._base = base  # the plant (env.unwrapped, through however many wrappers), looked up once
        if backend not in BACKENDS:
            raise ValueError(f"unknown shield backend {backend!r}; choose one of {BACKENDS}")
        known = set(base.config.to_dict())
        owned = sorted(k for k in overrides if k in known and k not in SHIELD_FIELDS)
        if owned:
            raise ValueError(f"ShieldWrapper cannot override {owned}: the environment owns them; "
                             f"shield-only fields are {list(SHIELD_FIELDS)}")
        self.shield = Shield(base.config.replace(**overrides) if overrides else base.config, backend=backend,
                             solver_options=solver_options)
        self._fast = backend == "fast"
        self._theta_v = self.shield.config.theta_v
        self.lock_mode = LOCKED
        self.memory = 0  # the shield's certificate memory (which sets the true state is known to be in)
        self.delay = self.shield.delay
        self._moving = self.shield.config.station_motion != "fixed"
        self._port_prev = None  # the port at the previous step's sample (a moving station's)
        self.pending = np.zeros((self.delay, 3))  # the commands sent and not yet applied, oldest first
        self._start: dict[str, Any] = {}  # the episode's SHIELD_START_KEYS
        self.metadata = {**env.metadata, "info_enums": INFO_ENUMS}
        self.status_counts = {"optimal": 0, "relaxed": 0, "fallback": 0}

    @property
    def timing(self) -> dict[str, float]:
        """Solve count, total seconds and mean microseconds per solve since construction."""
        n, t = self.shield.solve_count, self.shield.solve_time
        return {"solves": n, "total_s": t, "mean_us": 1e6 * t / n if n else float("nan")}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        # the environment's commands in flight at the reset (zeros, or its reset option), where the shield is told
        # the plant's delay; zeros otherwise (a study of a shield told another delay)
        self.pending = np.zeros((self.delay, 3))
        if self.delay and self.delay == self._base.config.uncertainty.delay:
            self.pending = np.asarray(self._base.pending, dtype=np.float64).copy()
        self._port_prev = None
        cover = envelope(info["state"], self.shield.config, self.env.unwrapped.port[:4],
                         self.pending if self.delay else None)
        self.lock_mode = LOCKED if cover.lock else ACQUIRING
        self.memory = 0
        self._start = envelope_info(cover)
        info.update(start_info(cover, self.lock_mode,
                               self._theta_v if cover.lock else self.shield.config.theta_v_bar))
        return obs, info

    def step(self, action):
        base = self._base
        if base.state is None:
            raise gym.error.ResetNeeded("ShieldWrapper: call reset() before step()")
        if self._moving:  # the rows assume the port's declared acceleration bound within the period
            port_now = base.port[:4]
            if self._port_prev is not None:
                self.shield.check_port_step(self._port_prev, port_now)
            self._port_prev = port_now.copy()
        if self._fast:
            # one compiled call (checks, projection, correction), its outputs in one buffer
            res, active = np.empty(_N_RES), np.empty(3, _BOOL)
            a = action if _is_vector(action, 3) else _check("u_policy", action, (3,))
            shield = self.shield
            t0 = _clock()
            port = base.port[:4]
            at = shield.predict(base.estimate, self.pending) if self.delay else base.estimate
            code, mode_code, intervened = _project(at, port, a, _AUTO_LOCK, shield.params, self.memory,
                                                   res, active)
            shield.solve_time += _clock() - t0
            shield.solve_count += 1
            if code < 0:  # a bad input: the checks name it
                _check("state", base.estimate, (6,))
                _check("u_policy", action, (3,))
                shield._port(port)
                raise AssertionError(f"project_packed refused the input (code {code}) that the checks accept")
            u = res[_AT_U]
            theta_v = float(res[_AT_THETA_V])
            status = _STATUS_NAMES[code]
            memory = int(res[_AT_MEMORY])
            lock_mode, lock_code = (LOCKED, _LOCKED_CODE) if theta_v == self._theta_v else (ACQUIRING, _ACQUIRING_CODE)
            shield_info = {
                "shield_u_policy": res[_AT_U_POLICY],
                "shield_u": u,
                "shield_intervened": intervened,
                "shield_correction": float(res[_AT_CORRECTION]),
                "shield_h": res[_AT_H],
                "shield_b": res[_AT_B],
                "shield_active": active,
                "shield_slack": res[_AT_SLACK],
                "shield_status": code,
                "shield_mode": mode_code,
                "shield_lock_mode": lock_code,
                "shield_theta_v": theta_v,
                "shield_lock_certified": bool(res[_AT_LOCK_CERTIFIED] > 0.5),
                "shield_in_capture": mode_code == _CAPTURE,
                **self._start,
            }
        else:
            r = self.shield.project(base.estimate, action, theta_v="auto", memory=self.memory, port=base.port[:4],
                                    pending=self.pending if self.delay else None)
            u, status, memory = r.u, r.status, r.memory
            lock_mode = LOCKED if r.theta_v == self._theta_v else ACQUIRING
            shield_info = {
                "shield_u_policy": r.u_policy, "shield_u": r.u, "shield_intervened": r.intervened,
                "shield_correction": r.correction, "shield_h": r.h, "shield_b": r.b, "shield_active": r.active,
                "shield_slack": r.slack, "shield_status": qp.STATUS_NAMES.index(r.status),
                "shield_mode": qp.MODE_NAMES.index(r.mode), "shield_lock_mode": int(lock_mode), "shield_theta_v": r.theta_v, "shield_lock_certified": r.lock_certified,
                "shield_in_capture": r.in_capture, **self._start,
            }
        self.lock_mode = lock_mode
        self.memory = memory
        if self.delay:  # u is applied d periods from now; the oldest command in flight is applied now
            self.pending = np.concatenate([self.pending[1:], np.asarray(u, dtype=np.float64)[None, :]])
        # float64 on purpose: a float32 cast would move a boundary-exact action.
        obs, reward, terminated, truncated, info = self.env.step(u)
        self.status_counts[status] += 1
        info.update(shield_info)
        return obs, reward, terminated, truncated, info

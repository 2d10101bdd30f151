"""The CBF shield: project any velocity action through the three-barrier QP.

:class:`Shield` is stateless: it maps ``(state, u_policy)`` to a safe action and a
:class:`ShieldResult`. The finite-time visual-lock switching, which needs memory,
lives in :class:`shields.wrapper.ShieldWrapper`.

Two backends solve the same QP (see :mod:`shields.qp` for the problem and the
fallback ladder), chosen by name:

- ``"fast"`` (default): exact active-set enumeration compiled with numba.
- ``"cvxpy"``: the readable reference, built once with ``cvxpy.Parameter`` (DPP)
  and solved with ``solver=cvxpy.CLARABEL``.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from numba import types

from shields import delay, margins, qp
from shields.certify import certify
from slider_gym import kernels
from slider_gym.config import SliderConfig
from slider_gym.jit import entry_point

BACKENDS = ("fast", "cvxpy")


_FIELDS = ("u", "u_policy", "status", "h", "active", "slack", "in_capture", "theta_v", "mode", "b", "lock_certified",
           "memory")


class ShieldResult:
    """One projection. Arrays are float64, in a buffer of the result's own (nothing here refers to solver state
    or to the caller's arrays); the fields cannot be reassigned (the arrays are views of that buffer, so writing
    into one changes the result).

    The fields are views of one float buffer (a result record, ``shields.qp.RESULT``'s layout, the one
    :func:`shields.qp.project_record` fills), so that :meth:`Shield.project` builds a
    result without copying: ``ShieldResult(u=..., ...)`` packs the fields given into
    such a buffer, :meth:`replace` returns a copy with some of them changed.

    Attributes
    ----------
    u : (3,) the safe action ``(vbar_x [m/s], vbar_y [m/s], w_z [rad/s])``.
    u_policy : (3,) the proposed action.
    status : ``"optimal"`` (hard QP), ``"relaxed"`` (visual-lock rows softened) or
        ``"fallback"`` (cardioid row infeasible; u increases h1 fastest).
    h : (3,) ``(h1 [m^4], h2 [rad], h3 [rad])`` with the half-angle in force.
    active : (3,) bool, which barrier rows hold with equality.
    slack : (3,) each row's violation by ``u``, in the row's units (0 when satisfied).
    in_capture : whether the capture rule was in force (mode ``"capture"``: the
        Slider is inside the capture disk and the lock rows are off).
    theta_v : the visual-lock half-angle the rows used [rad].
    mode : ``"keepout"`` (the cardioid and lock rows) or ``"capture"`` (the capture disk row).
    b : (3,) the second-order barriers ``(B1, B2, B3)`` at the estimate (equal to ``h``
        with ``margin = 0``).
    lock_certified : whether the estimate certifies that the true ``h2, h3, B2, B3``
        are all >= 0 at the config's ``theta_v`` (the visual-lock guarantee's envelope).
    memory : the certificate memory to pass to the next period's :meth:`Shield.project`.
    """

    __slots__ = ("_res", "_status", "_mode")

    def __init__(self, u, u_policy, status: str, h, active, slack, in_capture: bool, theta_v: float, mode: str, b,
                 lock_certified: bool, memory: int):
        if status not in qp.STATUS_NAMES:
            raise ValueError(f"status must be one of {qp.STATUS_NAMES}, got {status!r}")
        if mode not in qp.MODE_NAMES:
            raise ValueError(f"mode must be one of {qp.MODE_NAMES}, got {mode!r}")
        if bool(in_capture) != (mode == qp.MODE_NAMES[qp.CAPTURE]):
            raise ValueError(f"in_capture ({in_capture!r}) must say whether mode ({mode!r}) is the capture mode")
        res = np.zeros(qp.N_RES)
        for key, at, value in (("u", _AT.u, u), ("u_policy", _AT.u_policy, u_policy), ("h", _AT.h, h),
                               ("slack", _AT.slack, slack), ("b", _AT.b, b), ("active", _AT.active, active)):
            arr = np.asarray(value, dtype=np.bool_ if key == "active" else np.float64)
            if arr.shape != (3,):
                raise ValueError(f"{key} must have shape (3,), got {arr.shape}")
            res[at] = arr
        res[_AT.theta_v] = theta_v
        res[_AT.lock_certified] = 1.0 if lock_certified else 0.0
        res[_AT.memory] = _memory(memory)
        d = (res[_AT.u] - res[_AT.u_policy]).tolist()
        res[_AT.correction] = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        self._res, self._status, self._mode = res, qp.STATUS_NAMES.index(status), qp.MODE_NAMES.index(mode)

    @classmethod
    def _of(cls, res: np.ndarray, status: int, mode: int) -> "ShieldResult":
        """The result in ``res`` (``qp.N_RES``, filled by :func:`shields.qp.project_record`), which it keeps."""
        r = _new(cls)
        r._res, r._status, r._mode = res, status, mode
        return r

    u = property(lambda self: self._res[_AT.u], doc="(3,) the safe action.")
    u_policy = property(lambda self: self._res[_AT.u_policy], doc="(3,) the proposed action.")
    h = property(lambda self: self._res[_AT.h], doc="(3,) the barrier values.")
    slack = property(lambda self: self._res[_AT.slack], doc="(3,) each row's violation by u.")
    b = property(lambda self: self._res[_AT.b], doc="(3,) the second-order barriers.")
    active = property(lambda self: self._res[_AT.active] != 0.0, doc="(3,) bool, the active rows.")
    status = property(lambda self: qp.STATUS_NAMES[self._status], doc="optimal, relaxed or fallback.")
    mode = property(lambda self: qp.MODE_NAMES[self._mode], doc="keepout or capture.")
    in_capture = property(lambda self: self._mode == qp.CAPTURE, doc="whether the capture rule was in force.")
    theta_v = property(lambda self: float(self._res[_AT.theta_v]), doc="the half-angle used [rad].")
    lock_certified = property(lambda self: bool(self._res[_AT.lock_certified] > 0.5),
                              doc="whether the estimate certifies the lock.")
    memory = property(lambda self: int(self._res[_AT.memory]), doc="the certificate memory.")

    def replace(self, **changes) -> "ShieldResult":
        """A new result with the fields named in ``changes`` replaced (as ``dataclasses.replace``)."""
        bad = sorted(set(changes) - set(_FIELDS))
        if bad:
            raise TypeError(f"ShieldResult has no fields {bad}; its fields are {list(_FIELDS)}")
        return ShieldResult(**{k: changes[k] if k in changes else getattr(self, k) for k in _FIELDS})

    def __repr__(self) -> str:
        return "ShieldResult(" + ", ".join(f"{k}={getattr(self, k)!r}" for k in _FIELDS) + ")"

    def __reduce__(self):
        return ShieldResult._of, (self._res.copy(), self._status, self._mode)

    @property
    def correction(self) -> float:
        """``|u - u_policy|`` (Euclidean, mixed m/s and rad/s)."""
        return float(np.linalg.norm(self.u - self.u_policy))

    @property
    def intervened(self) -> bool:
        """Whether the shield changed the action at all."""
        return not np.array_equal(self.u, self.u_policy)


_new = object.__new__


@dataclass(frozen=True)
class BatchResult:
    """:class:`ShieldResult` for N projections, as arrays with a leading axis N.

    ``status`` holds codes 0 optimal, 1 relaxed, 2 fallback (``qp.STATUS_NAMES``),
    ``mode`` codes 0 keepout, 1 capture (``qp.MODE_NAMES``); ``b`` is (N, qp.N_OUTB): B1,
    B2, B3, the lock certificate as 0.0 / 1.0, the half-angle used (also in ``theta_v``) and the memory;
    ``lock_certified`` (N,) bool and ``memory`` (N,) int64 are those of :class:`ShieldResult`.
    """

    u: np.ndarray
    u_policy: np.ndarray
    status: np.ndarray
    h: np.ndarray
    active: np.ndarray
    slack: np.ndarray
    in_capture: np.ndarray
    theta_v: np.ndarray
    mode: np.ndarray
    b: np.ndarray
    lock_certified: np.ndarray
    memory: np.ndarray

    @property
    def correction(self) -> np.ndarray:
        return np.linalg.norm(self.u - self.u_policy, axis=-1)

    @property
    def intervened(self) -> np.ndarray:
        return np.any(self.u != self.u_policy, axis=-1)

    def __len__(self) -> int:
        return self.u.shape[0]

    def __getitem__(self, i: int) -> ShieldResult:
        return ShieldResult(self.u[i].copy(), self.u_policy[i].copy(), qp.STATUS_NAMES[self.status[i]],
                            self.h[i].copy(), self.active[i].copy(), self.slack[i].copy(),
                            bool(self.in_capture[i]), float(self.theta_v[i]), qp.MODE_NAMES[self.mode[i]],
                            self.b[i, :3].copy(), bool(self.lock_certified[i]), int(self.memory[i]))


_FLOATS = (np.dtype(np.float64), np.dtype(np.float32))
PARALLEL_MIN_STATES = 256
""":meth:`Shield.project_batch` runs in parallel from this many states on (below, a parallel region costs more
than it saves)."""


_NDARRAY, _F64, _F32, _SHAPE6, _SHAPE3 = np.ndarray, np.dtype(np.float64), np.dtype(np.float32), (6,), (3,)
_clock = time.perf_counter
_AT = qp.RESULT  # where each field of a result record is
# Shield.project's globals, looked up once here: a lookup of a module's attribute costs as much per call as a
# line of the method
_empty, _N_RES, _MEM_ALL, _NO_PORT = np.empty, qp.N_RES, qp.MEM_ALL, margins.NO_PORT


@functools.cache
def _record_entries() -> tuple[Callable, Callable]:
    """:func:`shields.qp.project_record_copy`'s compiled entries for a float64 and a float32 action (compiled, or
    loaded from numba's cache, at the first fast shield)."""
    return tuple(entry_point(qp.project_record_copy, qp.RECORD_COPY_TYPES[t]) for t in (types.float64, types.float32))


def _memory(memory) -> int:
    """A certificate memory (:attr:`ShieldResult.memory`) as an int, or a ``ValueError`` naming the bad value."""
    if isinstance(memory, (bool, np.bool_)) or not isinstance(memory, (int, np.integer)) \
            or not 0 <= memory <= qp.MEM_ALL:
        raise ValueError(f"memory must be a certificate memory (an integer in [0, {qp.MEM_ALL}], a "
                         f"ShieldResult.memory), got {memory!r}")
    return int(memory)


def _memories(memory, n: int) -> np.ndarray:
    """N certificate memories as an (N,) int64 array, or a ``ValueError`` naming the first bad one."""
    raw = np.asarray(memory)
    if raw.shape != (n,) or raw.dtype.kind not in "iu":
        raise ValueError(f"memory must be an integer array of shape ({n},) of certificate memories, got "
                         f"{raw.dtype} of shape {raw.shape}")
    bad = np.flatnonzero((raw < 0) | (raw > qp.MEM_ALL))
    if bad.size:
        raise ValueError(f"memory must hold certificate memories (integers in [0, {qp.MEM_ALL}]); entry "
                         f"{int(bad[0])} is {raw[bad[0]]!r}")
    return raw.astype(np.int64)


def _is_vector(value, n: int) -> bool:
    """Whether ``value`` is a float64 or float32 ndarray of shape (n,): the compiled call takes it as it is
    (and checks that it is finite)."""
    return type(value) is np.ndarray and value.shape == (n,) and value.dtype in _FLOATS


def _check(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a float array of shape {shape}, got {value!r}") from exc
    if raw.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be an array of real numbers (not bools, complex numbers, strings or "
                         f"objects) of shape {shape}, got {value!r}")
    arr = raw.astype(np.float64)  # always a copy: results never alias the caller's arrays
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got shape {arr.shape}")
    if not qp.all_finite(arr.reshape(-1)):
        bad = np.argwhere(~np.isfinite(arr))[0].tolist()
        raise ValueError(f"{name} must be finite; entry {bad} is {arr[tuple(bad)]!r}")
    return np.ascontiguousarray(arr)


class Shield:
    """The paper's three-barrier QP (equation ``opt-1``) as a safety filter.

    Parameters
    ----------
    config : SliderConfig
        Barrier parameters, gains, bounds, margin, capture radius and slack
        penalty; the same config the environment uses.
    backend : ``"fast"`` or ``"cvxpy"``
        The solver, named explicitly.
    solver_options : dict, optional
        Keyword options passed to ``cvxpy.Problem.solve`` (``"cvxpy"`` backend only),
        for example clarabel's tolerances.

    Raises
    ------
    ValueError
        If the config's derived margin leaves no feasible action at the boundary of
        the envelope (:func:`shields.certify.certify`): such a shield could certify nothing.

    Examples
    --------
    >>> from shields import Shield
    >>> shield = Shield(SliderConfig())
    >>> res = shield.project([2.0, 0.0, np.pi, 0, 0, 0], [-0.1, 0.0, 0.0])
    >>> res.status, res.intervened
    ('optimal', False)
    """

    def __init__(self, config: SliderConfig | None = None, backend: str = "fast",
                 solver_options: dict[str, Any] | None = None):
        if config is None:
            config = SliderConfig()
        if not isinstance(config, SliderConfig):
            raise TypeError(f"config must be a SliderConfig, got {type(config).__name__}")
        if backend not in BACKENDS:
            raise ValueError(f"unknown shield backend {backend!r}; choose one of {BACKENDS}")
        if solver_options and backend != "cvxpy":
            raise ValueError("solver_options apply only to the 'cvxpy' backend")
        certify(config)  # a config whose derived margin leaves no feasible action is rejected here
        self.config = config
        self._theta_v = config.theta_v
        self._fixed = config.station_motion == "fixed"  # project() may then default the port to NO_PORT
        self.backend = backend
        self.params = margins.shield_params(config)  # with a delay, the design config's (shields.delay)
        self.delay = config.uncertainty.delay
        self._plant = kernels.plant_vector(config)  # the model, which the prediction through the delay integrates
        self._umax = np.asarray(config.u_max, dtype=np.float64)
        if self.delay and backend != "fast":
            raise ValueError(f"the 'cvxpy' backend does not predict through an actuation delay (uncertainty.delay = "
                             f"{self.delay}); use backend='fast'")
        self._cvx = _CvxpyQP(config, self.params, solver_options or {}) if backend == "cvxpy" else None
        # project()'s compiled calls, without numba's dispatch: their argument types are exactly those project()
        # passes (checked there: float64 one-dimensional state and port of any strides, the action float64 or
        # float32), so they need no lookup per call (slider_gym.jit.entry_point)
        self._record64, self._record32 = _record_entries() if backend == "fast" else (None, None)
        self.solve_count = 0
        self.solve_time = 0.0  # total wall-clock seconds spent in project() and project_batch()

    def predict(self, state, pending) -> np.ndarray:
        """The state the shield projects at, with an actuation delay of ``d`` periods: the estimate ``state``
        (6,) carried by the model through ``pending`` (d, 3), the commands sent and not yet applied (oldest
        first; :func:`shields.delay.predict_into`). Its error bounds are the design config's
        (:func:`shields.delay.design_config`). Without a delay, ``state`` itself (``pending`` must be empty)."""
        x = _check("state", state, (6,))
        p = _check("pending", np.zeros((0, 3)) if pending is None and self.delay == 0 else pending, (self.delay, 3))
        if self.delay == 0:
            return x.copy()
        out = np.empty(6)
        delay.predict_into(x, p, self.delay, self._plant, self.config.dt, self.config.substeps, self._umax, out)
        return out

    def check_port_step(self, port_prev, port) -> None:
        """Check the port's motion over one period against the config's declared acceleration bound ``a``
        [m/s^2] (``slider_gym.station.bounds``), which the rows assume within the period: from ``port_prev`` (the
        previous sample's ``(p_x, p_y, v_x, v_y)``) to ``port`` (this one's), the velocity may change by at most
        ``a dt`` and the position may differ from the previous velocity's straight line by at most ``a dt^2 / 2``.
        Raises ``ValueError`` naming the excess otherwise (a port that broke its bound: the rows certified
        nothing about the period); a relative ``1e-9`` (and ``1e-12`` absolute) is allowed for rounding.

        ``project(..., port_prev=...)`` calls it; :class:`ShieldWrapper` checks every period of a moving station.
        """
        p0, p1 = _check("port_prev", port_prev, (4,)), _check("port", port, (4,))
        amax, dt = self.params[margins.P_PORT_A], self.config.dt
        dv = math.hypot(p1[2] - p0[2], p1[3] - p0[3])
        dp = math.hypot(p1[0] - p0[0] - p0[2] * dt, p1[1] - p0[1] - p0[3] * dt)
        for what, got, bound in (("velocity changed by", dv, amax * dt),
                                 ("position left the previous velocity's line by", dp, 0.5 * amax * dt * dt)):
            if got > bound * (1.0 + 1e-9) + 1e-12:
                raise ValueError(
                    f"the port's {what} {got!r} in one period ({dt!r} s), beyond the config's declared acceleration "
                    f"bound ({amax!r} m/s^2 allows {bound!r}; station_motion={self.config.station_motion!r}): the "
                    f"shield's rows bound the port's motion within the period by it, so they certified nothing here")

    def project(self, state, u_policy, theta_v: float | None = None, memory: int = 0, port=None,
                pending=None, port_prev=None) -> ShieldResult:
        """The safe action for one state.

        Parameters
        ----------
        state : (6,) array_like
            The 6-state ``(r_x, r_y, theta, v_x, v_y, w_z)`` (inertial position and
            heading, body-frame velocities): the exact state, or its estimate within
            the config's declared error.
        u_policy : (3,) array_like
            Proposed inertial velocity ``(vbar_x [m/s], vbar_y [m/s], w_z [rad/s])``.
        theta_v : float or ``"auto"``, optional
            Visual-lock half-angle [rad]; default ``config.theta_v``. ``"auto"`` is the
            finite-time lock mode (what :class:`ShieldWrapper` uses): ``theta_v`` where
            the estimate certifies the lock, ``config.theta_v_bar`` elsewhere.
        memory : int, optional
            The previous period's :attr:`ShieldResult.memory` (which sets the true state
            is known to be in); 0, the default, for a stateless call.
        port : (4,) array_like, optional
            The docking port now, ``(p_x [m], p_y [m], v_x [m/s], v_y [m/s])``
            (``env.unwrapped.port[:4]``); default the paper's port, fixed at the origin, which
            only a ``station_motion="fixed"`` config may use (a moving one requires ``port``).
            Its speed must be within the config's station bound (0 for
            ``station_motion="fixed"``): the rows bound the port's motion within the
            period by it.
        port_prev : (4,) array_like, optional
            The port at the previous sample: the step from it to ``port`` is checked against
            the declared acceleration bound (:meth:`check_port_step`).
        pending : (d, 3) array_like, required with an actuation delay of ``d`` periods
            The commands sent and not yet applied, oldest first (:meth:`predict`): the
            shield projects at the state predicted through them, and its answer is the
            command for the period after them.

        Raises
        ------
        ValueError
            If the state, the action or the port has the wrong shape, is not real or
            not finite, the port moves faster than the config declares (or, with
            ``port_prev``, accelerated beyond its bound), or the config's station moves
            and no ``port`` is given.
        """
        if port_prev is not None:
            self.check_port_step(port_prev, _NO_PORT if port is None else port)
        if self.delay or pending is not None:
            if pending is None:
                raise ValueError(f"pending is required: the config declares an actuation delay of {self.delay} "
                                 f"period(s), so the shield projects at the state predicted through the commands "
                                 f"sent and not yet applied, (d, 3) oldest first")
            x = self.predict(state, pending)
        elif type(state) is _NDARRAY and state.dtype is _F64 and state.shape == _SHAPE6:
            x = state  # the compiled call takes it as it is (and checks that it is finite)
        else:
            x = _check("state", state, (6,))
        record = self._record64  # the compiled call's entry for a float64 action
        if type(u_policy) is _NDARRAY and u_policy.shape == _SHAPE3 and u_policy.dtype is _F64:
            up = u_policy
        elif type(u_policy) is _NDARRAY and u_policy.shape == _SHAPE3 and u_policy.dtype is _F32:
            up, record = u_policy, self._record32  # float32 is converted exactly in the compiled call
        else:
            up = _check("u_policy", u_policy, (3,))
        if port is None:
            if not self._fixed:
                self._need_port("port")
            pt = _NO_PORT
        elif _is_vector(port, 4) and port.dtype is _F64:
            pt = port  # the compiled call checks it (qp.port_ok)
        else:
            pt = self._port(port)
        tv = self._theta_v if theta_v is None else self._half_angle(theta_v)
        mem = memory if type(memory) is int and 0 <= memory <= _MEM_ALL else _memory(memory)
        res = _empty(_N_RES)
        if self._cvx is None:
            t0 = _clock()
            status, mode = record(x, pt, up, tv, self.params, mem, res)
            self.solve_time += _clock() - t0
            self.solve_count += 1
            if status < 0:  # a bad input: the checks name it
                _check("state", state, (6,))
                _check("u_policy", u_policy, (3,))
                self._port(port)
                raise AssertionError(f"project_record refused the input (code {status}) that the checks accept")
            r = _new(ShieldResult)  # ShieldResult._of, inline
            r._res, r._status, r._mode = res, status, mode
            return r
        t0 = _clock()
        pt = self._port(port)
        active = np.zeros(3, dtype=np.bool_)
        res[_AT.u_policy] = up
        status, mode = self._cvx.project(x, pt, res[_AT.u_policy], tv, mem, res, active)
        self.solve_time += _clock() - t0
        self.solve_count += 1
        res[_AT.active] = active
        d = (res[_AT.u] - res[_AT.u_policy]).tolist()  # as project_packed: inf past 1e154
        res[_AT.correction] = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        return ShieldResult._of(res, status, mode)

    def _need_port(self, name: str) -> None:
        """Refuse a call without the port on a moving-station config (the origin would be a guess)."""
        if self.config.station_motion != "fixed":
            raise ValueError(f"{name} is required: the config's station moves (station_motion="
                             f"{self.config.station_motion!r}), so the shield needs the port's position and velocity "
                             f"(env.unwrapped.port[:4]); it does not assume a fixed port at the origin")

    def _port(self, port) -> np.ndarray:
        """The port as a checked (4,) float64 array; its speed within the config's bound."""
        if port is None:
            return margins.NO_PORT
        pt = _check("port", port, (4,))
        self._check_port_speed(np.hypot(pt[2], pt[3]))
        return pt

    def _check_port_speed(self, speed) -> None:
        bound = self.params[margins.P_PORT_V]
        worst = float(np.max(speed)) if np.size(speed) else 0.0
        if worst > bound * (1.0 + 1e-9):
            raise ValueError(
                f"the port moves at {worst!r} m/s, faster than the config declares (station_motion="
                f"{self.config.station_motion!r}, bound {bound!r} m/s): the shield's rows bound the port's motion by it"
                + ("; declare the station's motion in the config" if self.config.station_motion == "fixed" else ""))

    def _half_angle(self, theta_v) -> float:
        if theta_v is None:
            return self.config.theta_v
        if isinstance(theta_v, str) and theta_v == "auto":
            return qp.AUTO_LOCK
        if isinstance(theta_v, (bool, np.bool_)) or not isinstance(theta_v, (int, float, np.integer, np.floating)):
            raise ValueError(f"theta_v must be a real number in (0, pi/2) or 'auto', got {theta_v!r}")
        tv = float(theta_v)
        if not 0.0 < tv < math.pi / 2:  # also rejects NaN
            raise ValueError(f"theta_v must be finite and in (0, pi/2), got {theta_v!r}")
        return tv

    def project_batch(self, states, u_policies, theta_v=None, memory=None, ports=None,
                      parallel: bool | None = None, pending=None) -> BatchResult:
        """:meth:`project` for N states at once: ``states`` (N, 6), ``u_policies`` (N, 3).

        ``theta_v`` is a half-angle [rad], an (N,) array of them, or ``"auto"``;
        ``memory`` an (N,) array of certificate memories (default none); ``ports`` (N, 4)
        the ports (default fixed at the origin). ``parallel`` spreads the states over
        numba's threads (``qp.project_batch_parallel``; default: from
        :data:`PARALLEL_MIN_STATES` states on; the fast backend only). With an actuation delay of
        ``d`` periods, ``pending`` (N, d, 3) is required: each state's commands in flight
        (:meth:`predict`). The answers are those of :meth:`project`, state by state, either way.
        """
        raw = np.asarray(states)
        n = raw.shape[0] if raw.ndim == 2 else -1
        x = _check("states", raw, (n, 6))
        if self.delay or pending is not None:
            if pending is None:
                raise ValueError(f"pending is required: the config declares an actuation delay of {self.delay} "
                                 f"period(s); give each state's commands in flight, (N, d, 3) oldest first")
            p = _check("pending", pending, (n, self.delay, 3))
            x = np.array([self.predict(x[i], p[i]) for i in range(n)]).reshape(n, 6)
        up = _check("u_policies", u_policies, (n, 3))
        if ports is None:
            self._need_port("ports")
            pts = np.zeros((n, 4))
        else:
            pts = _check("ports", ports, (n, 4))
            self._check_port_speed(np.hypot(pts[:, 2], pts[:, 3]))
        if isinstance(theta_v, str):
            tv = np.full(n, self._half_angle(theta_v))
        else:
            tv = _check("theta_v", np.broadcast_to(self.config.theta_v if theta_v is None else theta_v, (n,)), (n,))
            bad = ~((tv > 0.0) & (tv < np.pi / 2))
            if np.any(bad):
                raise ValueError(f"theta_v must be finite and in (0, pi/2); got {tv[bad][0]!r}")
        res, out_act = np.empty((n, qp.N_RES)), np.zeros((n, 3), dtype=np.bool_)
        out_st, out_md = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
        mem = np.zeros(n, dtype=np.int64) if memory is None else _memories(memory, n)
        t0 = time.perf_counter()
        if self._cvx is None:
            run = qp.project_batch_parallel if (n >= PARALLEL_MIN_STATES if parallel is None else parallel) \
                else qp.project_batch
            run(x, pts, up, tv, self.params, mem, res, out_act, out_st, out_md)
        else:
            for i in range(n):
                out_st[i], out_md[i] = self._cvx.project(x[i], pts[i], up[i], tv[i], int(mem[i]), res[i], out_act[i])
        self.solve_time += time.perf_counter() - t0
        self.solve_count += n
        f = qp.result_fields(res)
        return BatchResult(f.u.copy(), up, out_st, f.h.copy(), out_act, f.slack.copy(), out_md == qp.CAPTURE,
                           f.theta_v.copy(), out_md, f.b_block.copy(), f.lock_certified > 0.5,
                           f.memory.astype(np.int64))


class _CvxpyQP:
    """The reference backend: the same rows, modes and fallback ladder, each QP solved by cvxpy with CLARABEL."""

    ACTIVE_TOL = 1e-6

    def __init__(self, config: SliderConfig, params: np.ndarray, solver_options: dict[str, Any]):
        import cvxpy as cp

        self.cp = cp
        self.config = config
        self.params = params
        self.options = solver_options

        u = cp.Variable(3, name="u")
        sigma = cp.Variable(2, name="sigma")
        self.u, self.sigma = u, sigma
        # The objective is ||u - u_p||^2 / s up to a constant, s = max(1, max |u_p|): with w = u_p / s,
        # inv_s |u|^2 - 2 w . u. Unscaled, u_p = 1e16 (written sum_squares(u - u_p)) puts 1e16 into the
        # problem data and CLARABEL's answers violate the rows; scaled, every entry is O(1) or smaller.
        # The quadratic term is on a copy v = u: CLARABEL (0.11, equilibration on) stalls on a few
        # states with the quadratic directly on u, as the unscaled problem, lifted by cvxpy, never did.
        self.w = cp.Parameter(3, name="w")
        self.inv_s = cp.Parameter(nonneg=True, name="inv_s")
        self.A = cp.Parameter((3, 3), name="A")
        self.b = cp.Parameter(3, name="b")
        self.lo = cp.Parameter(3, name="lo")
        self.hi = cp.Parameter(3, name="hi")
        v = cp.Variable(3, name="v")
        box = [u >= self.lo, u <= self.hi, v == u]
        self.hard = cp.Problem(cp.Minimize(self.inv_s * cp.sum_squares(v) - 2 * self.w @ u),
                               [self.A @ u >= self.b, *box])
        inv = 1.0 / math.sqrt(config.slack_penalty)
        relaxed_rows = [self.A[0, :] @ u >= self.b[0], self.A[1:, :] @ u + inv * sigma >= self.b[1:]]
        self.relaxed = cp.Problem(
            cp.Minimize(self.inv_s * (cp.sum_squares(v) + cp.sum_squares(sigma)) - 2 * self.w @ u),
            [*relaxed_rows, *box])
        assert self.hard.is_dpp() and self.relaxed.is_dpp()
        # The recheck's tolerance: the shield's, or CLARABEL's own feasibility tolerance (default 1e-8)
        # if that is looser; an interior-point answer is feasible only to that.
        self.recheck_tol = max(qp.PRIMAL_TOL, 10 * float(solver_options.get("tol_feas", 1e-8)))

    def _solve(self, problem, A: np.ndarray, b: np.ndarray, box: np.ndarray, up: np.ndarray):
        """Solve one QP; the clipped answer and its active rows, or None. OPTIMAL or OPTIMAL_INACCURATE
        count only if the rows recheck at the clipped answer: every row for the hard QP, the cardioid
        row and the box for the relaxed one."""
        cp = self.cp
        s = max(1.0, float(np.max(np.abs(up))))
        self.A.value, self.b.value = A[:3, :3].copy(), b[:3].copy()
        self.lo.value, self.hi.value = box[:3].copy(), box[3:].copy()
        self.w.value, self.inv_s.value = up / s, 1.0 / s
        try:
            problem.solve(solver=cp.CLARABEL, **self.options)
        except cp.error.SolverError:
            return None
        if self.u.value is None or problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return None
        u = np.clip(self.u.value, box[:3], box[3:])
        if not (np.all(np.isfinite(u)) and qp.rows_hold(A, b, u, problem is self.hard, self.recheck_tol)):
            return None
        lhs = A[:3, :3] @ u
        if problem is self.relaxed:
            lhs[1:] += self.sigma.value / math.sqrt(self.config.slack_penalty)
        return u, lhs - b[:3] < self.ACTIVE_TOL

    def project(self, x, port, up, tv, memory, res, active):
        """One projection through the ladder (:func:`shields.qp.ladder.ladder`, the one the fast backend
        compiles), each QP solved by :meth:`_solve_mode`; writes ``res`` (``qp.N_RES``) and ``active`` (3,),
        returns ``(status, mode)``."""
        wf, wi, wb = qp.new_work()
        return qp.ladder(x, port, up, tv, self.params, memory, res, active, wf, wi, wb, self._solve_mode)

    def _solve_mode(self, A, b, enabled, up, rho, box, relaxed, out_u, out_active, ws, wi, wb):
        """The ladder's solve of one QP (as :func:`shields.qp.relaxed._solve_mode`, whose scratch ``ws, wi, wb``
        and ``rho`` it does not use: the problems hold the config's slack penalty): the hard QP, or the relaxed
        one, lexicographic: the least lock violation (from ``u_p = 0``), then the closest ``u`` to ``u_p`` with
        the lock rows moved by that violation (stage 1's answer where stage 2 finds none). True if solved."""
        if not qp.row_reachable(A, b, 0, box):
            return False
        if not relaxed:
            if not (qp.row_reachable(A, b, 1, box) and qp.row_reachable(A, b, 2, box)):
                return False
            found = self._solve(self.hard, A, b, box, up)
        else:
            found = self._solve(self.relaxed, A, b, box, np.zeros(3))
            if found is not None:
                b2 = b.copy()
                viol = b[1:3] - A[1:3, :3] @ found[0]
                for i in (1, 2):
                    if enabled[i] and viol[i - 1] > 0:
                        b2[i] = b[i] - viol[i - 1] - 4e-16 * (1.0 + abs(b[i]) + viol[i - 1])
                second = self._solve(self.hard, A[:, :3].copy(), b2, box, up)
                if second is not None:
                    found = second
        if found is None:
            return False
        out_u[:] = found[0]
        out_active[:] = enabled & found[1]
        return True

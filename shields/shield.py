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

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from shields import qp
from slider_gym.config import SliderConfig

BACKENDS = ("fast", "cvxpy")


@dataclass(frozen=True)
class ShieldResult:
    """One projection. Arrays are float64 copies; nothing here refers to solver state.

    Attributes
    ----------
    u : (3,) the safe action ``(vbar_x [m/s], vbar_y [m/s], w_z [rad/s])``.
    u_policy : (3,) the proposed action.
    status : ``"optimal"`` (hard QP), ``"relaxed"`` (visual-lock rows softened) or
        ``"fallback"`` (cardioid row infeasible; u increases h1 fastest).
    h : (3,) ``(h1 [m^4], h2 [rad], h3 [rad])`` with the half-angle in force.
    active : (3,) bool, which barrier rows hold with equality.
    slack : (3,) each row's violation by ``u``, in the row's units (0 when satisfied).
    in_capture : whether the state is inside the capture radius (lock rows dropped).
    theta_v : the visual-lock half-angle the rows used [rad].
    """

    u: np.ndarray
    u_policy: np.ndarray
    status: str
    h: np.ndarray
    active: np.ndarray
    slack: np.ndarray
    in_capture: bool
    theta_v: float

    @property
    def correction(self) -> float:
        """``|u - u_policy|`` (Euclidean, mixed m/s and rad/s)."""
        return float(np.linalg.norm(self.u - self.u_policy))

    @property
    def intervened(self) -> bool:
        """Whether the shield changed the action at all."""
        return not np.array_equal(self.u, self.u_policy)


@dataclass(frozen=True)
class BatchResult:
    """:class:`ShieldResult` for N projections, as arrays with a leading axis N.

    ``status`` holds codes 0 optimal, 1 relaxed, 2 fallback (``qp.STATUS_NAMES``).
    """

    u: np.ndarray
    u_policy: np.ndarray
    status: np.ndarray
    h: np.ndarray
    active: np.ndarray
    slack: np.ndarray
    in_capture: np.ndarray
    theta_v: np.ndarray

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
                            bool(self.in_capture[i]), float(self.theta_v[i]))


def _check(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    raw = np.asarray(value)
    if raw.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be a float array of shape {shape}, got {value!r}")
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
        self.config = config
        self.backend = backend
        self._k = np.array(config.k, dtype=np.float64)
        self._u_max = np.array(config.u_max, dtype=np.float64)
        self._alpha = qp.ALPHA_CODES[config.alpha]
        self._args = (config.a, self._k, self._alpha, config.velocity_margin, config.capture, config.lag_times)
        self._cvx = _CvxpyQP(config, solver_options or {}) if backend == "cvxpy" else None
        self.solve_count = 0
        self.solve_time = 0.0  # total wall-clock seconds spent in project() and project_batch()

    def project(self, state, u_policy, theta_v: float | None = None) -> ShieldResult:
        """The safe action for one state.

        Parameters
        ----------
        state : (6,) array_like
            The exact 6-state ``(r_x, r_y, theta, v_x, v_y, w_z)``.
        u_policy : (3,) array_like
            Proposed inertial velocity ``(vbar_x [m/s], vbar_y [m/s], w_z [rad/s])``.
        theta_v : float, optional
            Visual-lock half-angle [rad]; default ``config.theta_v``. The wrapper
            passes ``config.theta_v_bar`` while re-acquiring the lock.

        Raises
        ------
        ValueError
            If the state or the action has the wrong shape or is not finite.
        """
        x = _check("state", state, (6,))
        up = _check("u_policy", u_policy, (3,))
        tv = self._half_angle(theta_v)
        t0 = time.perf_counter()
        u, active, slack, h = np.empty(3), np.zeros(3, dtype=np.bool_), np.empty(3), np.empty(3)
        if self._cvx is None:
            a, k, alpha, margin, capture, lag = self._args
            status, cap = qp.project_one(x, up, a, tv, k, alpha, margin, capture, lag, self._u_max,
                                         self.config.slack_penalty, u, active, slack, h)
        else:
            status, cap = self._cvx.project(x, up, tv, u, active, slack, h)
        self.solve_time += time.perf_counter() - t0
        self.solve_count += 1
        return ShieldResult(u, up, qp.STATUS_NAMES[status], h, active, slack, bool(cap), tv)

    def _half_angle(self, theta_v) -> float:
        tv = self.config.theta_v if theta_v is None else float(theta_v)
        if not 0.0 < tv < math.pi / 2:  # also rejects NaN
            raise ValueError(f"theta_v must be finite and in (0, pi/2), got {theta_v!r}")
        return tv

    def project_batch(self, states, u_policies, theta_v=None) -> BatchResult:
        """:meth:`project` for N states at once: ``states`` (N, 6), ``u_policies`` (N, 3).

        ``theta_v`` is a half-angle [rad] or an (N,) array of them. The answers are
        those of :meth:`project`, state by state.
        """
        x = np.asarray(states, dtype=np.float64)
        n = x.shape[0] if x.ndim == 2 else -1
        x = _check("states", x, (n, 6))
        up = _check("u_policies", u_policies, (n, 3))
        tv = np.broadcast_to(np.asarray(self.config.theta_v if theta_v is None else theta_v, dtype=np.float64),
                             (n,)).copy()
        bad = ~((tv > 0.0) & (tv < np.pi / 2))
        if np.any(bad):
            raise ValueError(f"theta_v must be finite and in (0, pi/2); got {tv[bad][0]!r}")
        out_u, out_act = np.empty((n, 3)), np.zeros((n, 3), dtype=np.bool_)
        out_s, out_h = np.empty((n, 3)), np.empty((n, 3))
        out_st, out_cap = np.empty(n, dtype=np.int64), np.zeros(n, dtype=np.bool_)
        t0 = time.perf_counter()
        if self._cvx is None:
            a, k, alpha, margin, capture, lag = self._args
            qp.project_batch(x, up, tv, a, k, alpha, margin, capture, lag, self._u_max, self.config.slack_penalty,
                             out_u, out_act, out_s, out_h, out_st, out_cap)
        else:
            for i in range(n):
                out_st[i], out_cap[i] = self._cvx.project(x[i], up[i], tv[i], out_u[i], out_act[i], out_s[i],
                                                          out_h[i])
        self.solve_time += time.perf_counter() - t0
        self.solve_count += n
        return BatchResult(out_u, up, out_st, out_h, out_act, out_s, out_cap, tv)


class _CvxpyQP:
    """The reference backend: the same QP and fallback ladder, in cvxpy with CLARABEL."""

    ACTIVE_TOL = 1e-6

    def __init__(self, config: SliderConfig, solver_options: dict[str, Any]):
        import cvxpy as cp

        self.cp = cp
        self.config = config
        self.options = solver_options
        self.k = np.array(config.k, dtype=np.float64)
        self.u_max = np.array(config.u_max, dtype=np.float64)
        self.alpha = qp.ALPHA_CODES[config.alpha]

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
        v = cp.Variable(3, name="v")
        box = [u >= -self.u_max, u <= self.u_max, v == u]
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

    def _solve(self, problem, A: np.ndarray, b: np.ndarray) -> bool:
        """Solve; accept OPTIMAL or OPTIMAL_INACCURATE only if the rows recheck at the (clipped) answer:
        every row for the hard QP, the cardioid row and the box for the relaxed one."""
        cp = self.cp
        try:
            problem.solve(solver=cp.CLARABEL, **self.options)
        except cp.error.SolverError:
            return False
        if self.u.value is None or problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return False
        u = np.clip(self.u.value, -self.u_max, self.u_max)
        return bool(np.all(np.isfinite(u)) and qp.rows_hold(A, b, u, problem is self.hard, self.recheck_tol))

    def project(self, x, up, tv, out_u, out_active, out_slack, out_h):
        c = self.config
        G, rb = np.empty((3, 3)), np.empty(3)
        h1, h2, h3, cap = qp.shield_rows(x, c.a, tv, self.k, self.alpha, c.velocity_margin, c.capture,
                                         c.lag_times, G, rb)
        out_h[:] = (h1, h2, h3)
        A, b = np.zeros((qp.N_CONSTRAINTS, 5)), np.empty(qp.N_CONSTRAINTS)
        enabled = qp.normalized_rows(G, rb, self.u_max, A, b)
        s = max(1.0, float(np.max(np.abs(up))))
        self.A.value, self.b.value, self.w.value, self.inv_s.value = A[:3, :3].copy(), b[:3].copy(), up / s, 1.0 / s

        status = qp.FALLBACK
        if qp.cardioid_reachable(A, b, enabled, h1, cap, self.u_max):
            if self._solve(self.hard, A, b):
                status = qp.OPTIMAL
            elif self._solve(self.relaxed, A, b):
                status = qp.RELAXED
        if status == qp.FALLBACK:
            qp.fallback_action(G, self.u_max, out_u)
            out_active[:] = False
        else:
            out_u[:] = np.clip(self.u.value, -self.u_max, self.u_max)
            lhs = A[:3, :3] @ out_u
            if status == qp.RELAXED:
                lhs[1:] += self.sigma.value / math.sqrt(c.slack_penalty)
            out_active[:] = enabled & (lhs - b[:3] < self.ACTIVE_TOL)
        qp.row_violation(G, rb, out_u, out_slack)
        return status, cap

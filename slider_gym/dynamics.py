"""The Slider plant: 6-state rigid-body dynamics, the velocity-tracking inner loop, its integrators.

This module is the one model of the plant. The environment, the shield's tests,
the evaluation and the figures all integrate it through it: one control period by
RK4 (:func:`propagate`, :func:`propagate_body6`), or, where the plant has the model's
mass and no disturbance force, by the closed form of the inner loop's lags
(:func:`propagate_exact6`, with coefficients precomputed per plant by
:func:`exact_coefficients`); :func:`propagate_period6` takes either, as
:func:`period_coefficients` chooses for a config's ``integrator``.

State ``s = (r_x, r_y, theta, v_x, v_y, w_z)``: inertial position [m], heading
[rad], body-frame linear velocity [m/s] and yaw rate [rad/s].
Input ``f = (f_x, f_y, tau_z)``: body-frame forces [N] and torque [N m].
Plant parameters ``p = (m, I_zz, c1, c2, c3)`` as a float64 array
(:attr:`slider_gym.config.SliderConfig.plant_params`): mass [kg], inertia [kg m^2],
inner-loop gains [1/s]. A plant that differs from the model (declared
uncertainty, :class:`slider_gym.config.Uncertainty`) is the 10-vector
``(m, I_zz, c1, c2, c3, m_true, I_true, F_x, F_y, tau)``: the inner loop computes
its forces with the model's ``m, I_zz`` and the gains ``c_i`` (the true ones,
which the shield may not know exactly), the rigid body responds with its true
mass and inertia, and a constant disturbance force ``(F_x, F_y)`` [N] (inertial
frame) and torque ``tau`` [N m] act on it. With ``m_true = m``, ``I_true = I_zz``
and no disturbance it is the 5-vector's plant, bit for bit.

The outer loop (a policy, the shield) commands the inertial velocity
``u = (vbar_x, vbar_y, w_z)`` of the reduced model (equation ``Slider_reduce``).
It is a 100 Hz zero-order hold: at the start of each control period the command
is rotated into the body frame once, ``v^d = R(theta_k)^T (vbar_x, vbar_y)``,
``w^d = w_z``, and held, so ``dv^d/dt = 0`` inside the period. The inner loop
(equation ``outer-loop`` with the sign corrected, docs/errata.md, point 1) runs in
continuous time inside the integrator.

All functions are compiled with numba (``cache=True``); they are pure and may be
called from Python with float64 numpy arrays.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from slider_gym.jit import kernel


@njit(cache=True, inline="always")
def _rigid_body(c, s, vx, vy, w, fx, fy, tz, m, izz):
    # Equation Slider_dynamics, the only place it is written (c, s = cos, sin of the heading).
    return (vx * c - vy * s, vx * s + vy * c, w,
            w * vy + fx / m, -w * vx + fy / m, tz / izz)


@njit(cache=True, inline="always")
def _tracking(vx, vy, w, vxd, vyd, wd, m, izz, c1, c2, c3):
    # Equation outer-loop with the sign corrected (docs/errata.md, point 1), dv^d/dt = 0.
    return (m * (-vy * w - c1 * (vx - vxd)),
            m * (vx * w - c2 * (vy - vyd)),
            izz * (-c3 * (w - wd)))


@njit(cache=True, inline="always")
def _closed_loop(x0, x1, x2, x3, x4, x5, cx, cy, cw, m, izz, c1, c2, c3, mt, it, dfx, dfy, dtz):
    fx, fy, tz = _tracking(x3, x4, x5, cx, cy, cw, m, izz, c1, c2, c3)
    c, s = np.cos(x2), np.sin(x2)
    # the disturbance force is given in the inertial frame; the body feels R(theta)^T F
    return _rigid_body(c, s, x3, x4, x5, fx + (c * dfx + s * dfy), fy + (c * dfy - s * dfx), tz + dtz, mt, it)


@njit(cache=True)
def slider_dynamics(state: np.ndarray, force: np.ndarray, params: np.ndarray) -> np.ndarray:
    """Time derivative of the 6-state, equation ``Slider_dynamics``.

    Parameters
    ----------
    state : (6,) float64
        ``(r_x [m], r_y [m], theta [rad], v_x [m/s], v_y [m/s], w_z [rad/s])``.
    force : (3,) float64
        ``(f_x [N], f_y [N], tau_z [N m])`` in the body frame.
    params : (5,) float64
        ``(m [kg], I_zz [kg m^2], c1, c2, c3 [1/s])``; only m and I_zz are used.

    Returns
    -------
    (6,) float64
        ``d(state)/dt`` in [m/s, m/s, rad/s, m/s^2, m/s^2, rad/s^2]. The Coriolis
        terms are ``+w v_y`` and ``-w v_x``.
    """
    d = _rigid_body(np.cos(state[2]), np.sin(state[2]), state[3], state[4], state[5], force[0], force[1], force[2],
                    params[0], params[1])
    return np.array(d)


@njit(cache=True)
def inner_loop(state: np.ndarray, command_body: np.ndarray, params: np.ndarray) -> np.ndarray:
    """Forces of the velocity-tracking inner loop, equation ``outer-loop`` (sign corrected).

    ``f_x = m(-v_y w - c1 (v_x - v_x^d))``, ``f_y = m(v_x w - c2 (v_y - v_y^d))``,
    ``tau_z = I_zz(-c3 (w - w^d))``, with ``dv^d/dt = 0`` (zero-order hold). The
    Coriolis terms are cancelled, so each velocity error decays as ``exp(-c_i t)``.

    Parameters
    ----------
    state : (6,) float64
        The 6-state (see module docstring).
    command_body : (3,) float64
        ``(v_x^d [m/s], v_y^d [m/s], w^d [rad/s])`` in the body frame.
    params : (5,) float64
        ``(m, I_zz, c1, c2, c3)``.

    Returns
    -------
    (3,) float64
        ``(f_x [N], f_y [N], tau_z [N m])``.
    """
    f = _tracking(state[3], state[4], state[5], command_body[0], command_body[1], command_body[2],
                  params[0], params[1], params[2], params[3], params[4])
    return np.array(f)


@njit(cache=True)
def closed_loop(state: np.ndarray, command_body: np.ndarray, params: np.ndarray) -> np.ndarray:
    """``d(state)/dt`` of the plant driven by the inner loop tracking ``command_body``."""
    return slider_dynamics(state, inner_loop(state, command_body, params), params)


@njit(cache=True)
def inertial_to_body(theta: float, u: np.ndarray) -> np.ndarray:
    """Rotate an inertial velocity command into the body frame.

    Parameters
    ----------
    theta : float
        Heading [rad].
    u : (3,) float64
        ``(vbar_x [m/s], vbar_y [m/s], w_z [rad/s])`` in the inertial frame.

    Returns
    -------
    (3,) float64
        ``(R(theta)^T (vbar_x, vbar_y), w_z)``.
    """
    out = np.empty(3)
    out[0], out[1], out[2] = inertial_to_body3(theta, u[0], u[1], u[2])
    return out


@kernel
def inertial_to_body3(theta: float, ux: float, uy: float, uw: float) -> tuple[float, float, float]:
    """:func:`inertial_to_body` on scalars: ``(v_x^d [m/s], v_y^d [m/s], w^d [rad/s])``."""
    c, s = np.cos(theta), np.sin(theta)
    return c * ux + s * uy, -s * ux + c * uy, uw


@njit(cache=True)
def inertial_velocity(state: np.ndarray) -> np.ndarray:
    """The reduced-model velocity ``(vbar_x [m/s], vbar_y [m/s], w_z [rad/s])`` of a 6-state."""
    c, s = np.cos(state[2]), np.sin(state[2])
    out = np.empty(3)
    out[0] = c * state[3] - s * state[4]
    out[1] = s * state[3] + c * state[4]
    out[2] = state[5]
    return out


@njit(cache=True)
def propagate(state: np.ndarray, u: np.ndarray, dt: float, substeps: int, params: np.ndarray) -> np.ndarray:
    """Advance the plant over one control period under a held inertial command.

    Parameters
    ----------
    state : (6,) float64
        The 6-state at the start of the period.
    u : (3,) float64
        Inertial velocity command ``(vbar_x [m/s], vbar_y [m/s], w_z [rad/s])``,
        rotated into the body frame once with the heading at the start of the
        period and held (zero-order hold).
    dt : float
        Control period [s].
    substeps : int
        Number of classical RK4 steps of ``dt / substeps`` each.
    params : (5,) or (10,) float64
        ``(m, I_zz, c1, c2, c3)``, or a plant that differs from the model (module docstring).

    Returns
    -------
    (6,) float64
        The state at the end of the period. Heading is not wrapped.
    """
    return propagate_body(state, inertial_to_body(state[2], u), dt, substeps, params)


@njit(cache=True)
def propagate_body(state: np.ndarray, cmd: np.ndarray, dt: float, substeps: int, params: np.ndarray) -> np.ndarray:
    """:func:`propagate` with the held command already in the body frame.

    A controller that knows its heading only through an estimate rotates with that
    estimate, ``cmd = inertial_to_body(theta_hat, u)``; :func:`propagate` rotates with
    the true heading.

    Parameters
    ----------
    state : (6,) float64
        The 6-state at the start of the period.
    cmd : (3,) float64
        ``(v_x^d [m/s], v_y^d [m/s], w^d [rad/s])`` in the body frame, held for the period.
    dt, substeps, params
        As in :func:`propagate`.
    """
    out = np.empty(6)
    out[0], out[1], out[2], out[3], out[4], out[5] = propagate_body6(state, cmd[0], cmd[1], cmd[2], dt, substeps,
                                                                     params)
    return out


@kernel
def propagate_body6(state, cx, cy, cw, dt, substeps, params):
    """:func:`propagate_body` with the command as three scalars ``cx, cy, cw`` [m/s, m/s, rad/s], returning the
    6-state as a tuple (it allocates nothing: the vector environments' kernels call it)."""
    m, izz, c1, c2, c3 = params[0], params[1], params[2], params[3], params[4]
    if params.shape[0] >= 10:
        mt, it, dfx, dfy, dtz = params[5], params[6], params[7], params[8], params[9]
    else:
        mt, it, dfx, dfy, dtz = m, izz, 0.0, 0.0, 0.0
    h = dt / substeps
    x0, x1, x2, x3, x4, x5 = state[0], state[1], state[2], state[3], state[4], state[5]
    for _ in range(substeps):
        a0, a1, a2, a3, a4, a5 = _closed_loop(x0, x1, x2, x3, x4, x5, cx, cy, cw, m, izz, c1, c2, c3,
                                              mt, it, dfx, dfy, dtz)
        q = 0.5 * h
        b0, b1, b2, b3, b4, b5 = _closed_loop(x0 + q * a0, x1 + q * a1, x2 + q * a2, x3 + q * a3,
                                              x4 + q * a4, x5 + q * a5, cx, cy, cw, m, izz, c1, c2, c3,
                                              mt, it, dfx, dfy, dtz)
        d0, d1, d2, d3, d4, d5 = _closed_loop(x0 + q * b0, x1 + q * b1, x2 + q * b2, x3 + q * b3,
                                              x4 + q * b4, x5 + q * b5, cx, cy, cw, m, izz, c1, c2, c3,
                                              mt, it, dfx, dfy, dtz)
        e0, e1, e2, e3, e4, e5 = _closed_loop(x0 + h * d0, x1 + h * d1, x2 + h * d2, x3 + h * d3,
                                              x4 + h * d4, x5 + h * d5, cx, cy, cw, m, izz, c1, c2, c3,
                                              mt, it, dfx, dfy, dtz)
        g = h / 6.0
        x0 += g * (a0 + 2.0 * b0 + 2.0 * d0 + e0)
        x1 += g * (a1 + 2.0 * b1 + 2.0 * d1 + e1)
        x2 += g * (a2 + 2.0 * b2 + 2.0 * d2 + e2)
        x3 += g * (a3 + 2.0 * b3 + 2.0 * d3 + e3)
        x4 += g * (a4 + 2.0 * b4 + 2.0 * d4 + e4)
        x5 += g * (a5 + 2.0 * b5 + 2.0 * d5 + e5)
    return x0, x1, x2, x3, x4, x5


@njit(cache=True)
def rollout(state: np.ndarray, commands: np.ndarray, dt: float, substeps: int, params: np.ndarray) -> np.ndarray:
    """States after each of ``commands`` (N x 3 inertial commands held dt each): (N + 1) x 6."""
    n = commands.shape[0]
    out = np.empty((n + 1, 6))
    out[0] = state
    for i in range(n):
        out[i + 1] = propagate(out[i], commands[i], dt, substeps, params)
    return out


# ----------------------------------------------------------------------------------------- the exact period
# With the model's mass (m_true = m) and no disturbance force, the inner loop cancels the Coriolis terms, and
# over a period with the body command (v_x^d, v_y^d, w^d) held the plant is three first-order lags:
#
#     v_x(s) = v_x^d + (v_x0 - v_x^d) e^{-c1 s},   v_y(s) = v_y^d + (v_y0 - v_y^d) e^{-c2 s},
#     dw/ds = -k3 w + b3,   k3 = c3 I_zz / I_true,   b3 = k3 w^d + tau / I_true,
#     w(s) = w0 e^{-k3 s} + b3 phi1(k3, s),   theta(s) = theta0 + w0 phi1(k3, s) + b3 phi2(k3, s),
#
# with phi1(k, s) = (1 - e^{-k s}) / k and phi2(k, s) = (k s - 1 + e^{-k s}) / k^2 (s and s^2 / 2 at k = 0).
# The position is r(s) = r0 + R(theta0) int_0^s R(phi(u)) v(u) du, phi = theta - theta0, which needs
#
#     I_lam = int_0^s e^{i phi(u)} e^{-lam u} du    for lam = 0, c1, c2
#
# (a complex number: its real and imaginary parts are the integrals of cos phi and sin phi). They are computed
# by product integration: e^{i phi} is interpolated at the 4 Gauss-Legendre nodes, and the weights are the
# exact integrals of e^{-lam u} L_j(u) (L_j the Lagrange basis of the nodes), so that a fast lag's layer
# e^{-c u} at the start of the period is integrated exactly. When the yaw lag is fast (LAYER_K3_DT, LAYER_C_DT),
# phi itself has such a layer: phi(u) = w_inf u + D (1 - e^{-k3 u}), w_inf = b3 / k3, D = (w0 - w_inf) / k3,
# and e^{i phi} = e^{i D} e^{i w_inf u} sum_m (-i D)^m e^{-m k3 u} / m!, each term a smooth factor times an
# exponential, integrated with the product weights of lam + m k3.

GL_NODES = tuple(float(0.5 * (1.0 + x)) for x in np.polynomial.legendre.leggauss(4)[0])
"""The 4 Gauss-Legendre nodes on the unit interval (dimensionless)."""
GL_WEIGHTS = tuple(float(0.5 * w) for w in np.polynomial.legendre.leggauss(4)[1])
"""Their weights on the unit interval (dimensionless, sum 1)."""


def _lagrange_coefficients() -> np.ndarray:
    out = np.empty((4, 4))
    for j in range(4):
        others = [GL_NODES[i] for i in range(4) if i != j]
        poly = np.poly(others)[::-1] / np.prod([GL_NODES[j] - x for x in others])  # increasing powers
        out[j] = poly
    return out


LAGRANGE = _lagrange_coefficients()
"""``LAGRANGE[j, k]``: the coefficient of ``x^k`` of the Lagrange basis polynomial ``L_j`` of :data:`GL_NODES`."""

N_TERMS = 17
"""Terms ``m = 0 .. N_TERMS - 1`` of the expansion of the heading's layer (their product weights are stored)."""
D_MAX = 1.0
"""The largest ``|D| = |w0 - w_inf| / k3`` [rad] the layer expansion takes (its truncation is then below
``1 / N_TERMS!``). Beyond it (a yaw rate more than ``k3`` rad/s from its target) the period uses the
smooth product rule, which is not exact to rounding there when the yaw lag is fast."""
LAYER_K3_DT = 0.3
"""The layer expansion is used when ``k3 t`` exceeds this [-] (the yaw lag's curvature is then too large for
the interpolation at 4 nodes to be exact to rounding) ..."""
LAYER_C_DT = 2.0
"""... or when ``max(c1, c2) t`` exceeds this [-] (the product weights of a fast linear lag then sample
the yaw lag's curvature at the start of the period, where the interpolation is worst)."""
TERM_TOL = 1e-18
"""The expansion stops when its next term can move the position by less than this [m] per m/s of velocity."""
METHOD_RK4, METHOD_EXACT = 0.0, 1.0
"""Values of the coefficients' method entry (:data:`X_METHOD`)."""

# The layout of the coefficients (:func:`exact_coefficients`), defined here only.
X_METHOD, X_T, X_K3, X_TQ, X_E1, X_E2, X_E3, X_P1, X_P2, X_LAYER, X_ISO = range(11)
X_S = 11                 # the 4 nodes [s]
X_N1 = X_S + 4           # phi1(k3, s_j) [s]
X_N2 = X_N1 + 4          # phi2(k3, s_j) [s^2]
X_W = X_N2 + 4           # the product weights [s]: X_W + (3 m + l) 4 + j, l = 0, 1, 2 for lam = 0, c1, c2
N_EXACT = X_W + 12 * N_TERMS
"""Length of the coefficient vector of one plant and one duration."""


@njit(cache=True, inline="always")
def _moments(z):
    # nu_k(z) = int_0^1 x^k e^{-z x} dx, k = 0..3, accurate for every z >= 0 (series below 2, where the
    # recurrence would cancel; the upward recurrence above, where it is stable).
    if z <= 2.0:
        n0 = n1 = n2 = n3 = 0.0
        term = 1.0  # (-z)^n / n!
        for n in range(60):
            n0 += term / (n + 1)
            n1 += term / (n + 2)
            n2 += term / (n + 3)
            n3 += term / (n + 4)
            term *= -z / (n + 1)
            if abs(term) < 1e-18:
                break
        return n0, n1, n2, n3
    e = math.exp(-z)
    n0 = -math.expm1(-z) / z
    n1 = (n0 - e) / z
    n2 = (2.0 * n1 - e) / z
    n3 = (3.0 * n2 - e) / z
    return n0, n1, n2, n3


@njit(cache=True, inline="always")
def _phi12(k, t):
    # phi1(k, t) = t nu_0(k t), phi2(k, t) = t^2 (nu_0 - nu_1)(k t): without cancellation at any k t >= 0
    n0, n1, _, _ = _moments(k * t)
    return t * n0, t * t * (n0 - n1)


@njit(cache=True, inline="always")
def _dot4(co, b, y0, y1, y2, y3):
    return co[b] * y0 + co[b + 1] * y1 + co[b + 2] * y2 + co[b + 3] * y3


@njit(cache=True, inline="always")
def _cos_sin(x):
    # cos, sin; by their Taylor polynomials for |x| <= 0.25 (truncation below 1e-22), which the node angles
    # within a period are, so that a period evaluates one sine/cosine pair
    if abs(x) <= 0.25:
        x2 = x * x
        c = 1.0 + x2 * (-1.0 / 2 + x2 * (1.0 / 24 + x2 * (-1.0 / 720 + x2 * (1.0 / 40320 + x2 * (
            -1.0 / 3628800 + x2 * (1.0 / 479001600 + x2 * (-1.0 / 87178291200)))))))
        s = x * (1.0 + x2 * (-1.0 / 6 + x2 * (1.0 / 120 + x2 * (-1.0 / 5040 + x2 * (1.0 / 362880 + x2 * (
            -1.0 / 39916800 + x2 * (1.0 / 6227020800 + x2 * (-1.0 / 1307674368000))))))))
        return c, s
    return math.cos(x), math.sin(x)


@kernel
def exact_applies(params):
    """Whether the plant ``params`` (5- or 10-vector, module docstring) has the closed form of
    :func:`propagate_exact6`: the model's mass and no disturbance force (an inertia ratio and a torque are
    allowed)."""
    if params.shape[0] < 10:
        return True
    return params[5] == params[0] and params[7] == 0.0 and params[8] == 0.0


@kernel
def exact_coefficients_into(params, t, out):
    """Write the coefficients of the exact propagation over a duration ``t`` into ``out``.

    Parameters
    ----------
    params : (5,) or (10,) float64
        The plant (module docstring); :func:`exact_applies` must hold.
    t : float
        The duration [s], >= 0: the control period, or a time within it (the state at that time).
    out : (N_EXACT,) float64
        The coefficients (layout ``X_*``): the decays ``e^{-c1 t}``, ``e^{-c2 t}``, ``e^{-k3 t}`` [-],
        ``phi1(k3, t)`` [s], ``phi2(k3, t)`` [s^2], the nodes ``s_j`` [s] with ``phi1, phi2`` there, and the
        product weights ``int_0^t e^{-lam s} L_j(s) ds`` [s].
    """
    m, izz, c1, c2, c3 = params[0], params[1], params[2], params[3], params[4]
    it, tau = (params[6], params[9]) if params.shape[0] >= 10 else (izz, 0.0)
    k3 = c3 * izz / it
    out[X_METHOD] = METHOD_EXACT
    out[X_T] = t
    out[X_K3] = k3
    out[X_TQ] = tau / it
    out[X_E1] = math.exp(-c1 * t)
    out[X_E2] = math.exp(-c2 * t)
    out[X_E3] = math.exp(-k3 * t)
    out[X_P1], out[X_P2] = _phi12(k3, t)
    out[X_ISO] = 1.0 if c1 == c2 else 0.0  # then the weights of c2 are those of c1
    out[X_LAYER] = 1.0 if k3 > 0.0 and (k3 * t > LAYER_K3_DT or max(c1, c2) * t > LAYER_C_DT) else 0.0
    for j in range(4):
        s = GL_NODES[j] * t
        out[X_S + j] = s
        out[X_N1 + j], out[X_N2 + j] = _phi12(k3, s)
    for mm in range(N_TERMS):
        for lam_i in range(3):
            lam = (0.0, c1, c2)[lam_i] + mm * k3
            base = X_W + (3 * mm + lam_i) * 4
            if lam == 0.0:
                for j in range(4):
                    out[base + j] = GL_WEIGHTS[j] * t
                continue
            n0, n1, n2, n3 = _moments(lam * t)
            for j in range(4):
                out[base + j] = t * (LAGRANGE[j, 0] * n0 + LAGRANGE[j, 1] * n1 + LAGRANGE[j, 2] * n2
                                     + LAGRANGE[j, 3] * n3)


def _check_plant(params, t) -> np.ndarray:
    p = np.asarray(params, dtype=np.float64)
    if p.shape not in ((5,), (10,)):
        raise ValueError(f"params must be a plant 5-vector or 10-vector (slider_gym.dynamics), got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"params must be finite, got {p.tolist()}")
    if not (p[0] > 0 and p[1] > 0 and (p.shape[0] == 5 or (p[5] > 0 and p[6] > 0))):
        raise ValueError(f"params: the masses and inertias must be > 0, got {p.tolist()}")
    if np.any(p[2:5] < 0):
        raise ValueError(f"params: the gains c1, c2, c3 must be >= 0, got {p[2:5].tolist()}")
    if isinstance(t, (bool, np.bool_)) or not isinstance(t, (int, float, np.integer, np.floating)) \
            or not math.isfinite(t) or t < 0:
        raise ValueError(f"the duration must be a finite number >= 0 [s], got {t!r}")
    return p


def exact_coefficients(params, t: float) -> np.ndarray:
    """The coefficients of the exact propagation of the plant ``params`` over ``t`` [s] (for :func:`propagate_exact6`).

    Precompute them once per plant and control period (and per time within the period for dense checks):
    they hold every exponential of the period. Raises ``ValueError`` for a malformed plant or duration, and
    for a plant without the closed form (a mass mismatch or a disturbance force: :func:`exact_applies`);
    :func:`period_coefficients` chooses RK4 for those instead.

    Returns
    -------
    (N_EXACT,) float64
        The layout ``X_*`` of this module.
    """
    p = _check_plant(params, t)
    if not exact_applies(p):
        raise ValueError(f"the plant {p.tolist()} has a mass mismatch (m_true = {p[5]!r} != m = {p[0]!r}) or a "
                         f"disturbance force ({p[7]!r}, {p[8]!r}) N: it has no closed form; integrate it with RK4")
    out = np.empty(N_EXACT)
    exact_coefficients_into(p, float(t), out)
    return out


INTEGRATORS = ("exact", "rk4")
"""The plant integrators: ``"exact"`` (:func:`propagate_exact6` where it holds, RK4 otherwise) and ``"rk4"``."""


def period_coefficients(params, dt: float, integrator: str = "exact") -> np.ndarray:
    """The coefficients :func:`propagate_period6` takes for the plant ``params`` over ``dt`` [s].

    With ``integrator="exact"`` and a plant that has the closed form (:func:`exact_applies`) they are
    :func:`exact_coefficients`; otherwise (``"rk4"``, or a mass mismatch or a disturbance force) the vector
    says RK4 (``X_METHOD`` is ``METHOD_RK4``, the rest zero). Same length either way, so a batch of plants
    is one (N, N_EXACT) array.
    """
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    p = _check_plant(params, dt)
    if integrator == "exact" and exact_applies(p):
        return exact_coefficients(p, dt)
    out = np.zeros(N_EXACT)
    out[X_METHOD] = METHOD_RK4
    return out


def dense_coefficients(params, dt: float, n: int) -> np.ndarray:
    """:func:`exact_coefficients` at the ``n`` times ``dt i / n``, ``i = 1..n`` (the last exactly ``dt``):
    (n, N_EXACT). :func:`propagate_exact6` with row ``i - 1`` from the period's start state gives the state at
    ``dt i / n``, each exactly (no error carried from one time to the next)."""
    if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    out = np.empty((n, N_EXACT))
    for i in range(1, n + 1):
        out[i - 1] = exact_coefficients(params, dt if i == n else dt * i / n)
    return out


@kernel
def propagate_exact6(state, cx, cy, cw, coeffs):
    """The plant's state after the duration of ``coeffs`` under the held body command, by its closed form.

    Parameters
    ----------
    state : (6,) float64
        The 6-state at the start (module docstring).
    cx, cy, cw : float
        The held body command ``(v_x^d [m/s], v_y^d [m/s], w^d [rad/s])``.
    coeffs : (N_EXACT,) float64
        :func:`exact_coefficients` of the plant and the duration.

    Returns
    -------
    tuple of 6 floats
        The 6-state at the end, as :func:`propagate_body6` (the heading is not wrapped). The velocities and
        the heading are the closed forms; the position is the product-Gauss rule of the module's comment
        (exact to rounding for the smooth integrand at 4 nodes, see docs/environment.md).
    """
    t, k3, tq = coeffs[X_T], coeffs[X_K3], coeffs[X_TQ]
    x0, x1, x2, x3, x4, x5 = state[0], state[1], state[2], state[3], state[4], state[5]
    ex, ey = x3 - cx, x4 - cy
    b3 = k3 * cw + tq
    p1, p2 = coeffs[X_P1], coeffs[X_P2]
    vx = cx + ex * coeffs[X_E1]
    vy = cy + ey * coeffs[X_E2]
    w = x5 * coeffs[X_E3] + b3 * p1
    th = x2 + (x5 * p1 + b3 * p2)
    # I_lam = a_l + i b_l for lam = 0, c1, c2
    a0 = b0 = a1 = b1 = a2 = b2 = 0.0
    layer = False
    winf = dd = 0.0
    if coeffs[X_LAYER] != 0.0:
        winf = cw + tq / k3
        dd = (x5 - winf) / k3
        layer = abs(dd) <= D_MAX
    if layer:
        c_0, s_0 = _cos_sin(winf * coeffs[X_S])
        c_1, s_1 = _cos_sin(winf * coeffs[X_S + 1])
        c_2, s_2 = _cos_sin(winf * coeffs[X_S + 2])
        c_3, s_3 = _cos_sin(winf * coeffs[X_S + 3])
        iso = coeffs[X_ISO] != 0.0
        qr, qi = 1.0, 0.0  # (-i D)^m / m!
        for mm in range(N_TERMS):
            b = X_W + 12 * mm
            sr0, si0 = _dot4(coeffs, b, c_0, c_1, c_2, c_3), _dot4(coeffs, b, s_0, s_1, s_2, s_3)
            sr1, si1 = _dot4(coeffs, b + 4, c_0, c_1, c_2, c_3), _dot4(coeffs, b + 4, s_0, s_1, s_2, s_3)
            if iso:
                sr2, si2 = sr1, si1
            else:
                sr2, si2 = _dot4(coeffs, b + 8, c_0, c_1, c_2, c_3), _dot4(coeffs, b + 8, s_0, s_1, s_2, s_3)
            a0 += qr * sr0 - qi * si0
            b0 += qr * si0 + qi * sr0
            a1 += qr * sr1 - qi * si1
            b1 += qr * si1 + qi * sr1
            a2 += qr * sr2 - qi * si2
            b2 += qr * si2 + qi * sr2
            qr, qi = qi * dd / (mm + 1), -qr * dd / (mm + 1)
            # the next term moves the position by at most |q| int_0^t e^{-(m+1) k3 s} ds (per m/s of velocity)
            if (abs(qr) + abs(qi)) * min(t, 1.0 / ((mm + 1) * k3)) < TERM_TOL:
                break
        cd, sd = _cos_sin(dd)
        a0, b0 = cd * a0 - sd * b0, sd * a0 + cd * b0
        a1, b1 = cd * a1 - sd * b1, sd * a1 + cd * b1
        a2, b2 = cd * a2 - sd * b2, sd * a2 + cd * b2
    else:
        for j in range(4):
            cj, sj = _cos_sin(x5 * coeffs[X_N1 + j] + b3 * coeffs[X_N2 + j])
            g0, g1, g2 = coeffs[X_W + j], coeffs[X_W + 4 + j], coeffs[X_W + 8 + j]
            a0 += g0 * cj
            b0 += g0 * sj
            a1 += g1 * cj
            b1 += g1 * sj
            a2 += g2 * cj
            b2 += g2 * sj
    # the displacement in the frame of the start heading, then rotated by it
    px = a0 * cx - b0 * cy + a1 * ex - b2 * ey
    py = b0 * cx + a0 * cy + b1 * ex + a2 * ey
    ct, st = math.cos(x2), math.sin(x2)
    return x0 + (ct * px - st * py), x1 + (st * px + ct * py), th, vx, vy, w


@kernel
def coefficients_exact(coeffs):
    """Whether the coefficients ``coeffs`` (:func:`period_coefficients`) name the closed form (else RK4)."""
    return coeffs[X_METHOD] == METHOD_EXACT


@kernel
def coefficients_use_rk4(coeffs):
    """Make ``coeffs`` (:func:`period_coefficients`) name RK4: for a plant whose parameters changed since they
    were made (the closed form's coefficients hold every exponential of the old plant)."""
    coeffs[X_METHOD] = METHOD_RK4


@kernel
def propagate_period6(state, cx, cy, cw, dt, substeps, params, coeffs):
    """One control period of the plant by the integrator ``coeffs`` names (:func:`period_coefficients`):
    :func:`propagate_exact6` when it is ``METHOD_EXACT``, else :func:`propagate_body6` (RK4, ``substeps``
    steps), bit for bit. Arguments and result as theirs."""
    if coeffs[X_METHOD] == METHOD_EXACT:
        return propagate_exact6(state, cx, cy, cw, coeffs)
    return propagate_body6(state, cx, cy, cw, dt, substeps, params)


@njit(cache=True)
def propagate_exact(state: np.ndarray, cmd: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    """:func:`propagate_exact6` on arrays: the 6-state after ``coeffs``' duration under the held body command
    ``cmd = (v_x^d, v_y^d, w^d)``."""
    out = np.empty(6)
    out[0], out[1], out[2], out[3], out[4], out[5] = propagate_exact6(state, cmd[0], cmd[1], cmd[2], coeffs)
    return out


@njit(cache=True)
def propagate_period(state: np.ndarray, cmd: np.ndarray, dt: float, substeps: int, params: np.ndarray,
                     coeffs: np.ndarray) -> np.ndarray:
    """:func:`propagate_period6` on arrays: one period under the held body command ``cmd`` by the integrator
    that ``coeffs`` (:func:`period_coefficients`) names."""
    out = np.empty(6)
    out[0], out[1], out[2], out[3], out[4], out[5] = propagate_period6(state, cmd[0], cmd[1], cmd[2], dt, substeps,
                                                                       params, coeffs)
    return out

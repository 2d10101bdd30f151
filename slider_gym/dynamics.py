"""The Slider plant: 6-state rigid-body dynamics, the velocity-tracking inner loop, RK4.

This module is the one model of the plant. The environment, the shield's tests,
the evaluation and the figures all integrate it through :func:`propagate`.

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

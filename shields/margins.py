"""The shield's rows: the paper's barrier conditions, and the derived sampled-data, robust margin.

``docs/safety.md`` derives everything here; each bound there names the function
below that computes it. In short, for a barrier ``h(q)`` of the pose ``q = (r, theta)``:

- **Second-order barrier matched to the lag.** With ``qdot = (rdot, w)`` (inertial
  velocity, yaw rate) and a rate ``c_hat`` [1/s] (the inner loop's, see
  :func:`shield_params`), ``B = h + grad h . qdot / c_hat``. If ``B >= 0`` along a
  trajectory that starts with ``h >= 0``, then ``dh/dt = c_hat (B - h) >= -c_hat h``, so
  ``h`` stays >= 0: pure kinematics, true for the real plant whatever its inner loop.
- **The condition on B.** The shield keeps ``psi = dB/dt + k alpha(B) >= 0`` at every
  instant. On the plant, ``dB/dt`` is affine in the held command ``u``
  (:func:`derived_row` writes it out), so each barrier gives one linear row.
- **Sampling, uncertainty and noise.** The row is written at the state estimate at
  the start of the period; ``psi`` at the true state at any time in the period
  differs from it by at most ``nu``, bounded from the config, the declared
  :class:`slider_gym.config.Uncertainty` and one period's reachable set
  (:func:`period_bounds`, :func:`ball_bounds`). The row asks for ``nu`` more.
  Uncertain inner-loop gains enter as a factor ``gamma`` on the command's
  coefficient; the cardioid and capture rows are robust to it exactly (the sign
  of the required value picks ``gamma_lo`` or ``gamma_hi``), the lock rows
  conservatively.

Barrier kinds (``kind``): 0 the cardioid ``h1`` [m^4], 1 and 2 the visual lock
``h2``, ``h3`` [rad], 3 the capture disk ``h_d = rho_c^2 - |r|^2`` [m^2] (inside the
docking zone; see :mod:`shields.qp` for how the shield uses it).

All functions are numba-compiled and pure. The parameters travel as one float64
vector (:func:`shield_params`, indices ``P_*``) so that a compiled call takes few
arguments.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from slider_gym import station
from slider_gym.barriers import barrier_kernel
from slider_gym.config import SliderConfig
from slider_gym.jit import kernel

CARDIOID, LOCK_LEFT, LOCK_RIGHT, DISK = 0, 1, 2, 3
ALPHA_CODES = {"linear": 0, "cubic": 1}

# ----------------------------------------------------------------------------- parameter vector
(P_A, P_THETA_V, P_THETA_V_BAR, P_K1, P_K2, P_K3, P_ALPHA, P_MARGIN, P_CAPTURE, P_CHAT,
 P_UMAX_X, P_UMAX_Y, P_UMAX_W, P_RHO, P_KAPPA, P_C1, P_C2, P_C3, P_DT,
 P_GV_LO, P_GV_HI, P_GW_LO, P_GW_HI, P_CORIOLIS, P_ACC_V, P_ACC_W,
 P_EPS_R, P_EPS_TH, P_EPS_V, P_EPS_W, P_PORT_V, P_PORT_A,
 P_LAG_V, P_RISE_V, P_LAG_W, P_RISE_W, P_STEP_V, P_STEP_W) = range(38)
N_PARAMS = 38
SQRT768 = math.sqrt(768.0)


def shield_params(config: SliderConfig) -> np.ndarray:
    """The shield's parameters as the float64 vector the compiled functions read.

    Derived entries (``docs/safety.md``, "Uncertainty"):

    - ``gamma_v`` in ``[gain_lo / mass_hi, gain_hi / mass_lo]``: the factor on the
      translational inner-loop gains; ``gamma_w`` likewise with the inertia ratio;
    - ``c_hat = (gamma_v_lo min(c1, c2) + gamma_v_hi max(c1, c2)) / 2`` [1/s]: the rate
      of the second-order barrier, the centre of the possible translational lag
      rates (``c`` itself for the exact, isotropic default);
    - the residual Coriolis factor ``max |1 - 1/mass_ratio|`` [-] and the disturbance
      accelerations ``force / (m mass_lo)`` [m/s^2], ``torque / (I_zz inertia_lo)`` [rad/s^2];
    - the bounds on the port's speed [m/s] and acceleration [m/s^2]
      (:func:`slider_gym.station.bounds`; both 0 for the paper's fixed port).

    With an actuation delay (``uncertainty.delay > 0``) the parameters are those of the design config
    (:func:`shields.delay.design_config`): the estimate's errors are the prediction's through the delay.
    """
    if config.uncertainty.delay:
        from shields.delay import design_config  # it reads the envelope's velocity set, built on this module

        config = design_config(config)
    c, un = config, config.uncertainty
    gv = (un.gain_ratio[0] / un.mass_ratio[1], un.gain_ratio[1] / un.mass_ratio[0])
    gw = (un.gain_ratio[0] / un.inertia_ratio[1], un.gain_ratio[1] / un.inertia_ratio[0])
    c_hat = 0.5 * (gv[0] * min(c.c[0], c.c[1]) + gv[1] * max(c.c[0], c.c[1]))
    p = np.zeros(N_PARAMS)
    p[P_A], p[P_THETA_V], p[P_THETA_V_BAR] = c.a, c.theta_v, c.theta_v_bar
    p[P_K1], p[P_K2], p[P_K3] = c.k
    p[P_ALPHA] = ALPHA_CODES[c.alpha]
    p[P_MARGIN] = c.margin
    p[P_CAPTURE] = c.capture
    p[P_CHAT] = c_hat
    p[P_UMAX_X], p[P_UMAX_Y], p[P_UMAX_W] = c.u_max
    p[P_RHO] = c.slack_penalty
    p[P_KAPPA] = c.port_speed_gain
    p[P_C1], p[P_C2], p[P_C3] = c.c
    p[P_DT] = c.dt
    p[P_GV_LO], p[P_GV_HI] = gv
    p[P_GW_LO], p[P_GW_HI] = gw
    p[P_CORIOLIS] = max(abs(1.0 - 1.0 / un.mass_ratio[0]), abs(1.0 - 1.0 / un.mass_ratio[1]))
    p[P_ACC_V] = un.force / (c.mass * un.mass_ratio[0])
    p[P_ACC_W] = un.torque / (c.inertia * un.inertia_ratio[0])
    p[P_EPS_R], p[P_EPS_TH] = un.position_error, un.heading_error
    p[P_EPS_V], p[P_EPS_W] = un.velocity_error, un.yaw_rate_error
    p[P_PORT_V], p[P_PORT_A] = station.bounds(c)
    # the lag's one-period integrals, constant per config (period_bounds, relative_bounds)
    slow_v, fast_v = gv[0] * min(c.c[0], c.c[1]), gv[1] * max(c.c[0], c.c[1])
    slow_w, fast_w = gw[0] * c.c[2], gw[1] * c.c[2]
    p[P_LAG_V], p[P_RISE_V] = _lag_integral(slow_v, c.dt), c.dt - _lag_integral(fast_v, c.dt)
    p[P_LAG_W], p[P_RISE_W] = _lag_integral(slow_w, c.dt), c.dt - _lag_integral(fast_w, c.dt)
    p[P_STEP_V], p[P_STEP_W] = 1.0 - math.exp(-fast_v * c.dt), 1.0 - math.exp(-fast_w * c.dt)
    return p


# ----------------------------------------------------------------------------- barriers, locally
N_POSE = 21
"""The size of a pose block (:func:`pose_values`): :func:`slider_gym.barriers.barrier_kernel`'s eight values
at the estimate's position relative to the port, the cosine and the sine of its heading, then (with the
derived margin) the terms of :func:`row_with_bounds` that do not depend on the row: the inertial velocity,
the velocity relative to the port, their norms, the box's speed bounds, and the distances to the port and to
the cardioid's centre."""
(PS_COS, PS_SIN, PS_RDX, PS_RDY, PS_RD, PS_QX, PS_QY, PS_QD, PS_UXY, PS_UW, PS_UQN, PS_R, PS_RA) = range(8, N_POSE)


@kernel
def pose_values(state, port, tv, box, sp, pose, barriers):
    """What every row of one state, port, box and half-angle ``tv`` shares, into ``pose`` (``N_POSE``,): with
    ``barriers``, :func:`slider_gym.barriers.barrier_kernel` at the position relative to the port (``pose[0:8]``,
    left as they are without), the heading's cosine and sine, and with the derived margin the rows' common
    terms (:data:`N_POSE`). Computed once per mode's rows (:func:`row_with_bounds` reads them), the same
    numbers each row computed for itself before."""
    th = state[2]
    rx, ry = state[0] - port[0], state[1] - port[1]
    if barriers:
        h1, h2, h3, g1x, g1y, px, py, e = barrier_kernel(rx, ry, th, sp[P_A], tv)
        pose[0], pose[1], pose[2], pose[3], pose[4], pose[5], pose[6], pose[7] = h1, h2, h3, g1x, g1y, px, py, e
    cs, sn = math.cos(th), math.sin(th)
    pose[PS_COS], pose[PS_SIN] = cs, sn
    if sp[P_MARGIN] > 0.0:
        vx, vy = state[3], state[4]
        pvx, pvy = port[2], port[3]
        rdx, rdy = cs * vx - sn * vy, sn * vx + cs * vy  # inertial velocity
        qx, qy = rdx - pvx, rdy - pvy  # velocity relative to the port
        pose[PS_RDX], pose[PS_RDY], pose[PS_RD] = rdx, rdy, hyp(rdx, rdy)
        pose[PS_QX], pose[PS_QY], pose[PS_QD] = qx, qy, hyp(qx, qy)
        pose[PS_UXY] = hyp(max(-box[0], box[3]), max(-box[1], box[4]))
        pose[PS_UW] = max(-box[2], box[5])
        pose[PS_UQN] = hyp(max(abs(box[0] - pvx), abs(box[3] - pvx)), max(abs(box[1] - pvy), abs(box[4] - pvy)))
        pose[PS_R], pose[PS_RA] = hyp(rx, ry), hyp(rx + sp[P_A], ry)


@njit(cache=True, inline="always")
def estimate_bounds(sp):
    """The declared bounds of the state estimate's error the shield ``sp`` (:func:`shield_params`) covers:
    ``(position [m], heading [rad], body velocity [m/s], yaw rate [rad/s])``."""
    return sp[P_EPS_R], sp[P_EPS_TH], sp[P_EPS_V], sp[P_EPS_W]


@njit(cache=True, inline="always")
def cardioid_a(sp):
    """The size ``a`` [m] of the keep-out cardioid the shield ``sp`` (:func:`shield_params`) keeps out of."""
    return sp[P_A]


@kernel
def barrier_local(kind, rx, ry, th, a, tv, rc, out):
    """The barrier ``kind`` at the pose ``(rx, ry, th)``: fills ``out`` with
    ``(h, g_x, g_y, g_theta, H_xx, H_xy, H_yy)``, the value, the gradient over
    ``(r_x, r_y, theta)`` and the position Hessian (the barriers are linear in theta).
    Returns False where the barrier is not differentiable (the lock at the port).
    """
    bk = barrier_kernel(rx, ry, th, a, tv) if kind != DISK else (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    return _local_values(kind, rx, ry, a, rc, bk, out)


@njit(cache=True, inline="always")
def _local_values(kind, rx, ry, a, rc, bk, out):
    """:func:`barrier_local` from ``bk``, :func:`slider_gym.barriers.barrier_kernel`'s values at the pose (not
    read for the disk)."""
    if kind == CARDIOID:
        h1, g1x, g1y = bk[0], bk[3], bk[4]
        out[0], out[1], out[2], out[3] = h1, g1x, g1y, 0.0
        out[4] = 12.0 * rx * rx + 4.0 * ry * ry + 24.0 * a * rx
        out[5] = 8.0 * rx * ry + 8.0 * a * ry
        out[6] = 4.0 * rx * rx + 12.0 * ry * ry + 8.0 * a * rx - 8.0 * a * a
        return True
    if kind == DISK:
        out[0] = rc * rc - rx * rx - ry * ry
        out[1], out[2], out[3] = -2.0 * rx, -2.0 * ry, 0.0
        out[4], out[5], out[6] = -2.0, 0.0, -2.0
        return True
    r2 = rx * rx + ry * ry
    r4 = r2 * r2
    if not r4 > 0.0 or not math.isfinite(r4):  # at the port, or so near it (or far) that r^4 under/overflows
        return False
    h2, h3, px, py = bk[1], bk[2], bk[5], bk[6]
    sgn = 1.0 if kind == LOCK_LEFT else -1.0
    out[0] = h2 if kind == LOCK_LEFT else h3
    out[1], out[2], out[3] = sgn * px, sgn * py, -sgn
    # Hessian of psi = atan2(-r_y, -r_x): (1/r^4) [[2xy, y^2 - x^2], [y^2 - x^2, -2xy]]
    out[4] = sgn * 2.0 * rx * ry / r4
    out[5] = sgn * (ry * ry - rx * rx) / r4
    out[6] = -sgn * 2.0 * rx * ry / r4
    return True


@njit(cache=True, inline="always")
def hyp(x, y):
    """``sqrt(x^2 + y^2)``: the plain formula where it neither overflows nor underflows (much faster than
    ``math.hypot``, within an ulp of it), ``math.hypot`` elsewhere."""
    s = x * x + y * y
    if s < 1e290 and (s > 1e-290 or (x == 0.0 and y == 0.0)):
        return math.sqrt(s)
    return math.hypot(x, y)


@njit(cache=True, inline="always")
def sym2_norm(hxx, hxy, hyy):
    """Spectral norm of the symmetric 2x2 matrix [[hxx, hxy], [hxy, hyy]]."""
    return 0.5 * abs(hxx + hyy) + math.sqrt(0.25 * (hxx - hyy) ** 2 + hxy * hxy)


@kernel
def ball_bounds(kind, dist, g_norm, h_norm, rho):
    """Bounds over the disc ``|r - r_hat| <= rho`` [m]: ``(G, H, T)``, the largest norm of
    the position gradient, of the Hessian and of the third-derivative tensor. ``dist`` is
    ``|r_hat + (a, 0)|`` for the cardioid, ``|r_hat|`` otherwise (:func:`hyp`).

    - cardioid (a quartic): ``T = sqrt(768) (|r_hat + (a, 0)| + rho)`` (the Frobenius
      norm of the third derivatives is ``sqrt(768) |r + (a, 0)|``, linear in r),
      ``H = |H(r_hat)| + rho T``, ``G = |g(r_hat)| + rho H``;
    - lock (the bearing is harmonic): with ``d = |r_hat| - rho``, ``G = 1/d``,
      ``H = 1/d^2``, ``T = 2/d^3``; infinite if ``d <= 0``;
    - capture disk: ``G = 2 (|r_hat| + rho)``, ``H = 2``, ``T = 0``.
    """
    if kind == CARDIOID:
        t = SQRT768 * (dist + rho)
        hb = h_norm + rho * t
        return g_norm + rho * hb, hb, t
    if kind == DISK:
        return 2.0 * (dist + rho), 2.0, 0.0
    d = dist - rho
    if d <= 0.0:
        return np.inf, np.inf, np.inf
    return 1.0 / d, 1.0 / (d * d), 2.0 / (d * d * d)


def _lag_integral(rate: float, dt: float) -> float:
    """``int_0^dt exp(-rate t) dt = (1 - exp(-rate dt)) / rate`` [s] (``dt`` when ``rate`` is 0)."""
    if rate * dt < 1e-12:
        return dt
    return -math.expm1(-rate * dt) / rate


@kernel
def period_bounds(state, ubox, sp, out):
    """One period's reachable set around the estimate, as bounds (``docs/safety.md``, "One period").

    Fills ``out`` with ``(S, W, rho_r, rho_th, rho_rd, rho_w, e_v, e_w, e_rd)``:
    the largest speed |rdot| [m/s] and yaw rate |w| [rad/s] during the period; how
    far the true position [m], heading [rad], inertial velocity [m/s] and yaw rate
    [rad/s] can be from the estimate at any time in it (estimate error plus motion);
    the residual accelerations [m/s^2, rad/s^2] the nominal inner loop does not
    cancel (disturbance, mass mismatch); and the error of the estimated inertial
    velocity at the sample [m/s].

    Per axis the lagged body velocity is exactly ``v(t) = u + (v_0 - u) exp(-gamma c t)``
    (plus the residual acceleration's integral), so ``|v(t)| <= |v_0| e(t) + |u| (1 - e(t))``
    with the slowest decay for ``v_0`` and the fastest rise for ``u``; integrating
    gives the distance travelled, ``|v_0| (1 - e^{-l dt}) / l + |u| (dt - (1 - e^{-L dt}) / L)``.
    The velocity moves towards the command by at most the fraction
    ``1 - exp(-gamma_hi c_max dt)`` of the gap ``|u| + |v_0|``, and turns with the heading.

    The residual acceleration is needed at every instant of the period, not at the sample:
    ``|r(t)| <= P |w(t)| |v(t)| + A`` with ``P = max |1 - 1/mass_ratio|`` and ``A`` the disturbance
    force's acceleration. With ``|w(t)| <= W`` (the yaw rate's bound, which the residual does not
    enter) and ``S(t) = max_{tau <= t} |v(tau)|``: ``v(t)`` is the lag's convex combination of its start and the
    command (norm ``<= s0``) plus ``int_0^t Phi(t, tau) r(tau) dtau`` with ``|Phi| <= 1`` (the per-axis
    decays), so ``S(t) <= s0 + t (P W S(t) + A)``. Where ``P W dt < 1`` this gives
    ``S(t) <= (s0 + dt A) / (1 - P W dt) = s0 + dt e_v`` with the fixed point

        e_v = (P W s0 + A) / (1 - P W dt)  (= P W (s0 + dt e_v) + A),

    which then bounds ``|r(t)|`` over the whole period. Where ``P W dt >= 1`` there is no such
    bound: ``e_v`` is ``inf``, and so are ``S``, ``rho_r`` and ``rho_rd`` (:func:`row_with_bounds` makes
    every row there infeasible: the shield certifies no command). With ``P = 0`` it is ``A``, bit for bit.
    """
    vx, vy, w = state[3], state[4], state[5]
    ux, uy, uw = ubox[0], ubox[1], ubox[2]
    uxy = hyp(ux, uy)
    dt = sp[P_DT]
    ev, ew, eth = sp[P_EPS_V], sp[P_EPS_W], sp[P_EPS_TH]
    c1, c2, c3 = sp[P_C1], sp[P_C2], sp[P_C3]
    vn = hyp(vx, vy) + ev  # bound on the true |v| at the sample
    wn = abs(w) + ew
    s0 = max(vn, uxy) if c1 == c2 else hyp(max(abs(vx) + ev, uxy), max(abs(vy) + ev, uxy))
    w0 = max(wn, uw)
    e_w = sp[P_ACC_W]
    rho_w = ew + sp[P_STEP_W] * (uw + wn) + dt * e_w
    wb = min(w0 + dt * e_w, abs(w) + rho_w)  # the largest |w| in the period
    # the residual acceleration at every instant (docstring): the fixed point of e_v = P W (s0 + dt e_v) + A
    pw = sp[P_CORIOLIS] * wb
    if pw * dt >= 1.0:
        e_v = np.inf  # no bound: the speed's growth through the mass mismatch is not bounded this way
    else:
        e_v = (pw * s0 + sp[P_ACC_V]) / (1.0 - pw * dt)
    # the lag integrals of the slowest and fastest rates are constants of the config (shield_params)
    rho_th = eth + wn * sp[P_LAG_W] + uw * sp[P_RISE_W] + 0.5 * dt * dt * e_w
    rho_r = sp[P_EPS_R] + vn * sp[P_LAG_V] + uxy * sp[P_RISE_V] + 0.5 * dt * dt * e_v
    e_rd = ev + eth * (vn - ev)
    rho_rd = e_rd + sp[P_STEP_V] * (uxy + vn) + dt * e_v + (rho_th - eth) * vn
    rd = hyp(vx, vy)  # |rdot_hat|
    out[0] = min(s0 + dt * e_v, rd + rho_rd)
    out[1] = wb
    out[2], out[3], out[4], out[5] = rho_r, rho_th, rho_rd, rho_w
    out[6], out[7], out[8] = e_v, e_w, e_rd


@njit(cache=True, inline="always")
def alpha_value(code, h):
    return h if code == 0 else h * h * h


NO_PORT = np.zeros(4)
"""The paper's port: fixed at the origin, ``(p_x, p_y, v_x, v_y)`` all zero."""


@kernel
def relative_bounds(state, port, box, sp, pb, out):
    """One period's reachable set relative to a moving port (``docs/safety.md``, "A moving station").

    ``pb`` is :func:`period_bounds`'s output for this state and box; ``box`` (6,) the
    command's lower and upper bounds. Fills ``out`` with ``(U_q, S_q, rho_q, rho_qd)``: the
    largest ``|u' - pdot(t)|`` [m/s] (the applied command, rotated by the heading error
    and motion, relative to the port's velocity), the largest relative speed
    ``|rdot(t) - pdot(t)|`` [m/s], and how far the true relative position [m] and relative
    velocity [m/s] can be from the estimate's at any time in the period.

    With ``V = |pdot_0|`` and ``A`` the port's acceleration bound, each is the smaller of
    two bounds: the absolute one plus the port's own motion (``U + V + A dt``, ...), and
    one in the frame moving at ``pdot_0``, where the lag pulls the relative velocity
    towards the relative command (bounded by the box around the port's velocity) exactly
    as it pulls the absolute one towards the command, plus the rotation of the command
    and of the velocity with the heading (they rotate about the origin, not about
    ``pdot_0``) and ``A dt``. For a fixed port the relative bounds are the absolute ones. Where
    :func:`period_bounds` has no bound (``e_v`` infinite), all four are ``inf``.

    With ``c1 != c2`` the lag acts per body axis, so the start is bounded per body axis: the true
    relative velocity in the true body frame is ``R(th)^T q = v - R(th)^T pdot_0``, the estimate's
    ``R(th_hat)^T q_hat = v_hat - R(th_hat)^T pdot_0`` (``v`` the body velocity, estimated directly), so
    each component differs by at most ``|v - v_hat| + |R(th) - R(th_hat)| |pdot_0| <= ev + e_th |pdot_0|``
    (``ev``, ``e_th``: the declared velocity and heading errors)
    (``|R(a) - R(b)| = 2 |sin((a - b) / 2)| <= |a - b|``; smaller than ``e_rd + e_th |q_hat|``, the error of
    rotating ``q_hat`` with the estimated heading, since ``|pdot_0| <= |rdot_hat| + |q_hat|``).
    """
    s, rho_r, rho_th, rho_rd, e_v, e_rd = pb[0], pb[2], pb[3], pb[4], pb[6], pb[8]
    if e_v == np.inf:
        out[0] = out[1] = out[2] = out[3] = np.inf
        return
    pvx, pvy = port[2], port[3]
    pa = sp[P_PORT_A]
    dt = sp[P_DT]
    uxy = hyp(max(-box[0], box[3]), max(-box[1], box[4]))
    if pvx == 0.0 and pvy == 0.0 and pa == 0.0:
        out[0], out[1], out[2], out[3] = uxy, s, rho_r, rho_rd
        return
    vx, vy = state[3], state[4]
    ev, eth = sp[P_EPS_V], sp[P_EPS_TH]
    c1, c2 = sp[P_C1], sp[P_C2]
    vp = hyp(pvx, pvy)
    vn = hyp(vx, vy) + ev
    cs, sn = math.cos(state[2]), math.sin(state[2])
    qx, qy = cs * vx - sn * vy - pvx, sn * vx + cs * vy - pvy  # the estimate's velocity relative to the port
    uqn = hyp(max(abs(box[0] - pvx), abs(box[3] - pvx)), max(abs(box[1] - pvy), abs(box[4] - pvy)))
    uq_c = uqn + eth * uxy  # the command relative to pdot_0, rotated by the heading error
    vq0 = min(hyp(qx, qy) + e_rd, vn + vp)  # the true relative velocity at the sample
    if c1 == c2:
        s0q = max(vq0, uq_c)
    else:  # per body axis, as period_bounds; each true body component is within ev + e_th |pdot_0| (docstring)
        qbx, qby = cs * qx + sn * qy, -sn * qx + cs * qy
        e_qb = ev + eth * vp
        s0q = hyp(max(abs(qbx) + e_qb, uq_c), max(abs(qby) + e_qb, uq_c))
    rot = rho_th - eth  # the heading's motion within the period
    out[0] = min(uqn + rho_th * uxy, uxy + vp) + pa * dt
    out[1] = min(s0q + dt * e_v + rot * s, s + vp) + pa * dt
    out[2] = min(sp[P_EPS_R] + vq0 * sp[P_LAG_V] + uq_c * sp[P_RISE_V] + 0.5 * dt * dt * e_v + rot * s * dt,
                 rho_r + vp * dt) + 0.5 * pa * dt * dt
    out[3] = min(rho_rd, e_rd + sp[P_STEP_V] * (uq_c + vq0) + dt * e_v + rot * vn) + pa * dt


@njit(cache=True)
def derived_row(kind, state, port, tv, box, sp, out_g, out_diag):
    """The shield's row ``out_g . u >= b`` for barrier ``kind`` at the state estimate ``state``.

    ``port`` (4,) is the port's position [m] and inertial velocity [m/s] at the sample,
    ``(p_x, p_y, v_x, v_y)`` (:data:`NO_PORT` for the paper's fixed port); the barrier is
    evaluated at the position relative to it. ``tv`` is the visual-lock half-angle in
    force [rad]; ``box`` (6,) the lower and upper bounds of the inertial command in this
    mode (the derived margin depends on them).

    With ``margin = 0`` this is the paper's row ``grad h . u >= -k alpha(h)``, with the
    port's motion ``grad h . (u - pdot) >= -k alpha(h)``. Otherwise it is the derived row
    of the module docstring: with ``a = K g / c_hat`` (``K = R C R^T``, the
    translational lag rates in the inertial frame),

        gamma_v a . (u - rdot) + gamma_w a_theta (u_w - w) + P0 - nu >= 0   for every gamma

    where ``P0 = g . (rdot - pdot) + g_theta w + (rdot - pdot)^T H (rdot - pdot) / c_hat
    + (w / c_hat) g . J rdot + k alpha(B_lo)``, ``nu`` bounds how far ``dB/dt`` can fall
    below its value at the estimate during the period (with a moving port, also its
    unknown acceleration, ``-g . pddot / c_hat``), and ``B_lo`` how far ``B`` itself can
    fall (``docs/safety.md``); both times ``margin``.

    Returns ``(b, h, B, dh_noise, dB_noise, ok)``: the right-hand side, the barrier
    and its second-order form at the estimate, how far the true ``h`` and ``B`` can
    be below them (estimate error), and False if the row is undefined here.
    ``out_diag`` (8,) receives the margin's terms, for reports.
    """
    pb, rel, loc, pose = np.empty(9), np.empty(4), np.empty(7), np.empty(N_POSE)
    period_box_bounds(state, port, box, sp, pb, rel)
    pose_values(state, port, tv, box, sp, pose, kind != DISK)
    return row_with_bounds(kind, state, port, box, sp, pb, rel, pose, out_g, out_diag, loc)


@kernel
def period_box_bounds(state, port, box, sp, pb, rel):
    """:func:`period_bounds` (into ``pb`` (9,)) and :func:`relative_bounds` (into ``rel`` (4,)) for the command box
    ``box`` (6,): what :func:`derived_row` needs of one period, the same for every row of one box."""
    period_bounds(state, (max(-box[0], box[3]), max(-box[1], box[4]), max(-box[2], box[5])), sp, pb)
    relative_bounds(state, port, box, sp, pb, rel)


@kernel
def row_with_bounds(kind, state, port, box, sp, pb, rel, pose, out_g, out_diag, loc):
    """:func:`derived_row` with the period's bounds ``pb``, ``rel`` and the pose ``pose`` already computed
    (:func:`period_box_bounds` for this state, port and box, :func:`pose_values` for this state, port, box and
    half-angle, with the barriers unless ``kind`` is the disk); ``loc`` (7,) is scratch."""
    w = state[5]
    rx, ry = state[0] - port[0], state[1] - port[1]
    pvx, pvy = port[2], port[3]
    ok = _local_values(kind, rx, ry, sp[P_A], sp[P_CAPTURE], (pose[0], pose[1], pose[2], pose[3], pose[4], pose[5],
                                                             pose[6], pose[7]), loc)
    for i in range(8):
        out_diag[i] = 0.0
    if not ok:
        out_g[0] = out_g[1] = out_g[2] = 0.0
        return -np.inf, np.nan, np.nan, np.inf, np.inf, False
    h, gx, gy, gth, hxx, hxy, hyy = loc[0], loc[1], loc[2], loc[3], loc[4], loc[5], loc[6]
    k = sp[P_K1] if kind == CARDIOID or kind == DISK else (sp[P_K2] if kind == LOCK_LEFT else sp[P_K3])
    # the capture disk is the shield's own construct: always the linear class-K function (a cubic one has no
    # budget near the disk's centre, where its gradient vanishes)
    code = 0 if kind == DISK else int(sp[P_ALPHA])
    margin = sp[P_MARGIN]
    if margin == 0.0:
        out_g[0], out_g[1], out_g[2] = gx, gy, gth
        return -k * alpha_value(code, h) + (gx * pvx + gy * pvy), h, h, 0.0, 0.0, True

    c_hat = sp[P_CHAT]
    c1, c2, c3 = sp[P_C1], sp[P_C2], sp[P_C3]
    cmax, cmin, cdiff = max(c1, c2), min(c1, c2), abs(c1 - c2)
    gvlo, gvhi, gwlo, gwhi = sp[P_GV_LO], sp[P_GV_HI], sp[P_GW_LO], sp[P_GW_HI]
    cs, sn = pose[PS_COS], pose[PS_SIN]  # the heading's cosine and sine
    rdx, rdy, rd = pose[PS_RDX], pose[PS_RDY], pose[PS_RD]  # the inertial velocity and its norm
    qx, qy, qd = pose[PS_QX], pose[PS_QY], pose[PS_QD]  # the velocity relative to the port
    uxy, uw, uqn = pose[PS_UXY], pose[PS_UW], pose[PS_UQN]
    dt = sp[P_DT]
    pa = sp[P_PORT_A]

    s, wb, rho_r, rho_th, rho_rd, rho_w, e_v, e_w, e_rd = pb[0], pb[1], pb[2], pb[3], pb[4], pb[5], pb[6], pb[7], pb[8]
    uq, sq, rho_q, rho_qd = rel[0], rel[1], rel[2], rel[3]
    if e_v == np.inf:
        # the period has no bound on the residual acceleration (period_bounds: P W dt >= 1), so no command is
        # certified: the row asks for +inf along the barrier's gradient (infeasible, qp.normalized_rows_work;
        # the certification's need), and neither h nor B is certified (dh, dB infinite)
        out_g[0], out_g[1], out_g[2] = gx, gy, gth
        return np.inf, h, h + (gx * qx + gy * qy + gth * w) / c_hat, np.inf, np.inf, True

    g_norm = hyp(gx, gy)
    h_norm = sym2_norm(hxx, hxy, hyy)
    dist = pose[PS_RA] if kind == CARDIOID else pose[PS_R]
    gb, hb, tb = ball_bounds(kind, dist, g_norm, h_norm, rho_q)
    gbn, hbn, _ = ball_bounds(kind, dist, g_norm, h_norm, sp[P_EPS_R])
    if not (math.isfinite(gb) and math.isfinite(hb) and math.isfinite(tb)):
        out_g[0] = out_g[1] = out_g[2] = 0.0
        return -np.inf, h, np.nan, np.inf, np.inf, False
    agth = abs(gth)
    mv = max(abs(1.0 - gvlo * cmin / c_hat), abs(1.0 - gvhi * cmax / c_hat))
    mw = max(abs(1.0 - gwlo * c3 / c_hat), abs(1.0 - gwhi * c3 / c_hat))

    # values at the estimate
    qdg = gx * qx + gy * qy + gth * w
    bval = h + qdg / c_hat
    curv = (qx * (hxx * qx + hxy * qy) + qy * (hxy * qx + hyy * qy)) / c_hat
    cor = (w / c_hat) * (-gx * rdy + gy * rdx)

    # how much dB/dt can change within the period and the estimate's error. The translational part of dB/dt
    # is g (I - gamma K / c_hat) (rdot - pdot) + gamma a . (u' - pdot): its coefficient a changes with the
    # position and the heading (times |u' - pdot| <= U_q), the command rotates (times |u|), the port's velocity
    # changes (A dt); the first term changes with the position, the heading and the relative velocity
    e_bar = (gb * (e_v + pa) + agth * e_w) / c_hat
    d_au = gvhi * ((cmax * hb * rho_q + cdiff * rho_th * gb) / c_hat * uq
                   + (cmax * gb / c_hat) * (uxy * rho_th + pa * dt))
    d_res = hb * rho_q * mv * sq + gb * (gvhi * cdiff * rho_th / c_hat) * sq + gb * mv * rho_qd + agth * mw * rho_w
    d_curv = (tb * rho_q * sq * sq + h_norm * rho_qd * (sq + qd)) / c_hat
    d_cor = (rho_w * gb * s + wb * hb * rho_q * s + wb * gb * rho_rd) / c_hat
    nu = margin * (d_au + d_res + d_curv + d_cor + e_bar)  # how far dB/dt can fall below its value at the estimate
    dh_noise = margin * (gbn * sp[P_EPS_R] + agth * sp[P_EPS_TH])
    db_noise = dh_noise + margin * (hbn * sp[P_EPS_R] * sq + gbn * e_rd + agth * sp[P_EPS_W]) / c_hat
    # B over the period stays above b_lo (B_lo + dt k alpha(B_lo) = B_hat - db_noise): the row asks for
    # dB/dt >= -k alpha(b_lo), which then holds psi >= 0 at every instant (docs/safety.md, "The class-K term")
    b_n = bval - db_noise
    if b_n <= 0.0:
        b_lo = b_n
    elif code == 0:
        b_lo = b_n / (1.0 + k * dt)
    else:
        b_lo = b_n / (1.0 + dt * k * b_n * b_n)
    p0 = qdg + curv + cor + k * alpha_value(code, b_lo)
    out_diag[0], out_diag[1], out_diag[2], out_diag[3] = d_au, d_res, d_curv, d_cor
    out_diag[4], out_diag[5], out_diag[6], out_diag[7] = k * (alpha_value(code, bval) - alpha_value(code, b_lo)), e_bar, nu, p0

    # the command's coefficient a = K g / c_hat, K = R C R^T
    kxx = c1 * cs * cs + c2 * sn * sn
    kyy = c1 * sn * sn + c2 * cs * cs
    kxy = (c1 - c2) * cs * sn
    ax, ay = (kxx * gx + kxy * gy) / c_hat, (kxy * gx + kyy * gy) / c_hat
    a_rd = ax * rdx + ay * rdy
    if gth == 0.0:
        # one uncertain factor: gamma (a . (u - rdot)) >= nu - P0 for all gamma, exactly
        need = nu - p0
        gam = gvlo if need > 0.0 else gvhi
        out_g[0], out_g[1], out_g[2] = ax, ay, 0.0
        return a_rd + need / gam, h, bval, dh_noise, db_noise, True
    # two uncertain factors (translation, yaw): the mid values, and their spread bounded over the box
    # (|u - rdot| <= |u| + |rdot|, or, relative to the port, |u - pdot| + |rdot - pdot|)
    athe = c3 * gth / c_hat
    gvm, gvs = 0.5 * (gvlo + gvhi), 0.5 * (gvhi - gvlo)
    gwm, gws = 0.5 * (gwlo + gwhi), 0.5 * (gwhi - gwlo)
    out_g[0], out_g[1], out_g[2] = gvm * ax, gvm * ay, gwm * athe
    spread = gvs * hyp(ax, ay) * min(uxy + rd, uqn + qd) + gws * abs(athe) * (uw + abs(w))
    return gvm * a_rd + gwm * athe * w + spread + nu - p0, h, bval, dh_noise, db_noise, True

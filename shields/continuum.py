"""Row feasibility verified over the continuum: interval branch-and-bound over the envelope.

:func:`shields.certify.certify` evaluates the rows on grids; a grid can step over a state where no command is
feasible. This module covers the same question without gaps, for configs whose translational gains are equal
(``c1 = c2``) and whose port is fixed (the paper's setting; every config of the falsification's sweep). There the
rows depend on the heading only through the inertial velocity, so a state is five numbers: the position
``(r_x, r_y)`` [m] relative to the port, the inertial velocity ``(q_x, q_y)`` [m/s] and the yaw rate ``w``
[rad/s].

**The claim verified**, per row (:data:`ROWS`). The keep-out: for every state estimate ``x_hat`` on the table
(widened by the position error) and outside the capture disk, with its velocity within the estimate's error of
the envelope's velocity set and its yaw rate within the set's bound plus its error, and with the keep-out
certified at it (``h1 - dh >= 0`` and ``B1 - dB >= 0``, the shield's own test), the cardioid row ``a . u >= b``
of :func:`shields.margins.derived_row` has a command ``u`` in the keep-out mode's box: ``b <= reach = sum_j U_j
|a_j|``, with ``a = (c / c_hat) g`` the row's coefficient. The keep-out mode then never falls back there. The
capture disk: the same inside the disk, for the disk's row in the capture mode's box, where the disk's set is
certified.

**How.** :func:`_cell_bound` encloses ``b - reach`` over a box of estimates in interval arithmetic, every
operation rounded outwards (``np.nextafter``), transcribing :func:`shields.margins.derived_row` and
:func:`shields.margins.period_bounds` for this case term by term; the domain's conditions discard a box that lies outside the envelope, and clip the intervals of a
box that straddles its edge. :func:`_search` bisects a box until each piece is discarded or proved, choosing per
box the coordinate whose halves bound lowest. A piece is proved when its upper bound is below ``-TOL`` times the
row's scale, which covers the rounding of the shield's own float arithmetic and of the config's constants.

**The certificate** is the search tree in preorder, one byte per node (0 a leaf, ``1 + i`` a split along
coordinate ``i``). :func:`check` replays it with no search: it bisects as the tree says and evaluates every leaf,
so the leaves tile the root box by construction and each is re-proved. ``tests/test_continuum.py`` re-checks the
shipped certificates (``shields/certificates/``) against the code, and checks the enclosure against
:func:`shields.margins.derived_row` at points inside random boxes.

The derivation and what it assumes are in ``docs/safety.md``, "Verified over the continuum".
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from pathlib import Path

import numpy as np
from numba import njit

from shields import margins
from shields.envelope import velocity_set
from slider_gym.config import SliderConfig

DIMS = ("r_x", "r_y", "q_x", "q_y", "w")
"""The box's coordinates: position relative to the port [m], inertial velocity [m/s], yaw rate [rad/s]."""
TOL = 1e-9
"""A piece is proved when ``b - reach <= -TOL * (|b| + reach + 1e-12)`` over it (relative to the row's size)."""
(OUTSIDE, PROVED, OPEN) = range(3)
"""A leaf's status: outside the envelope, proved feasible, neither (the search stopped there)."""
CERT_DIR = Path(__file__).with_name("certificates")
"""The shipped certificates."""

INF = np.inf


# ----------------------------------------------------------------------------- interval arithmetic, outward
@njit(cache=True, inline="always")
def _dn(x):
    return np.nextafter(x, -INF)


@njit(cache=True, inline="always")
def _up(x):
    return np.nextafter(x, INF)


@njit(cache=True)
def iadd(a0, a1, b0, b1):
    return _dn(a0 + b0), _up(a1 + b1)


@njit(cache=True)
def isub(a0, a1, b0, b1):
    return _dn(a0 - b1), _up(a1 - b0)


@njit(cache=True)
def imul(a0, a1, b0, b1):
    p, q, r, s = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    return _dn(min(min(p, q), min(r, s))), _up(max(max(p, q), max(r, s)))


@njit(cache=True)
def iscale(a0, a1, c):
    """``c * [a0, a1]`` for a float ``c``."""
    if c >= 0.0:
        return _dn(c * a0), _up(c * a1)
    return _dn(c * a1), _up(c * a0)


@njit(cache=True)
def isq(a0, a1):
    if a0 >= 0.0:
        return _dn(a0 * a0), _up(a1 * a1)
    if a1 <= 0.0:
        return _dn(a1 * a1), _up(a0 * a0)
    return 0.0, _up(max(a0 * a0, a1 * a1))


@njit(cache=True)
def iabs(a0, a1):
    if a0 >= 0.0:
        return a0, a1
    if a1 <= 0.0:
        return -a1, -a0
    return 0.0, max(-a0, a1)


@njit(cache=True)
def isqrt(a0, a1):
    return _dn(math.sqrt(max(a0, 0.0))), _up(math.sqrt(max(a1, 0.0)))


@njit(cache=True)
def ihyp(a0, a1, b0, b1):
    s0, s1 = isq(a0, a1)
    t0, t1 = isq(b0, b1)
    u0, u1 = iadd(s0, s1, t0, t1)
    return isqrt(u0, u1)


@njit(cache=True)
def idiv_pos(a0, a1, b0, b1):
    """``[a] / [b]`` for ``b0 > 0``."""
    p, q, r, s = a0 / b0, a0 / b1, a1 / b0, a1 / b1
    return _dn(min(min(p, q), min(r, s))), _up(max(max(p, q), max(r, s)))


@njit(cache=True)
def imax(a0, a1, b0, b1):
    return max(a0, b0), max(a1, b1)


@njit(cache=True)
def imin(a0, a1, b0, b1):
    return min(a0, b0), min(a1, b1)


# ----------------------------------------------------------------------------- the row over a box
N_DOM = 13
"""The domain vector (:func:`domain_params`): table half-widths with the position error [m], capture radius [m],
velocity set ``(lam, delta)``, the per-axis absolute bounds [m/s], the velocity error allowance [m/s], the yaw
rate bound [rad/s], the root's velocity half-width [m/s], the position error [m], ``port_speed_gain`` [1/s], and
the row (:data:`ROWS`)."""
(D_TX, D_TY, D_CAP, D_LAM, D_DELTA, D_ABS_X, D_ABS_Y, D_EV, D_WMAX, D_QMAX, D_EPS_R, D_KAPPA, D_ROW) = range(N_DOM)
ROWS = ("keepout", "capture")
"""The rows verified: the cardioid's outside the capture disk (the keep-out mode), and the capture disk's inside it
where its set is certified (the capture mode)."""


@njit(cache=True)
def _cell_bound(lo, hi, sp, dom):
    """``(status, upper, scale)``: over the states of the box ``[lo, hi]`` (:data:`DIMS`) inside the domain
    (``dom``, :func:`domain_params`), an upper bound ``upper`` on ``b - reach`` of the row ``dom[D_ROW]`` (the
    cardioid's or the capture disk's, :func:`shields.margins.derived_row`, fixed port, ``c1 = c2``) and the row's
    size ``scale``; ``status``
    :data:`OUTSIDE` if the box provably misses the domain, :data:`PROVED` if ``upper <= -TOL * scale``."""
    x0, x1, y0, y1 = lo[0], hi[0], lo[1], hi[1]
    a = sp[margins.P_A]
    cap = dom[D_CAP]
    disk = dom[D_ROW] == 1.0
    # the distance to the port, and the domain's distance condition (outside the capture disk for the keep-out,
    # inside it for the disk's row); the velocity set's distance (the capture radius inside the disk)
    d0, d1 = ihyp(x0, x1, y0, y1)
    if disk:
        if d0 > cap:
            return OUTSIDE, -INF, 0.0
        d1 = min(d1, cap)
        dset = cap
    else:
        if d1 < cap:
            return OUTSIDE, -INF, 0.0
        d0 = max(d0, cap)
        dset = d1
    # the velocity set at the true distance (within eps_r of the estimate's), widened by the error
    lim = _up(_up(dom[D_LAM] * dom[D_KAPPA] * _up(dset + dom[D_EPS_R])) + dom[D_DELTA])
    # the true velocity is in the set's box (half-widths tx, ty) and the estimate within D_EV of it (a norm bound):
    # the box is outside if its nearest point is farther than D_EV from the set's box; its intervals are clipped
    # to the set's box widened by D_EV per axis
    tx, ty = min(dom[D_ABS_X], lim), min(dom[D_ABS_Y], lim)
    gap_x = max(0.0, _dn(lo[2] - tx), _dn(-tx - hi[2]))
    gap_y = max(0.0, _dn(lo[3] - ty), _dn(-ty - hi[3]))
    if _dn(math.sqrt(_dn(_dn(gap_x * gap_x) + _dn(gap_y * gap_y)))) > dom[D_EV]:
        return OUTSIDE, -INF, 0.0
    lx, ly = _up(tx + dom[D_EV]), _up(ty + dom[D_EV])
    qx0, qx1 = max(lo[2], -lx), min(hi[2], lx)
    qy0, qy1 = max(lo[3], -ly), min(hi[3], ly)
    w0, w1 = max(lo[4], -dom[D_WMAX]), min(hi[4], dom[D_WMAX])
    if qx0 > qx1 or qy0 > qy1 or w0 > w1:
        return OUTSIDE, -INF, 0.0

    # the barrier, its gradient and Hessian (slider_gym.barriers.barrier_kernel, margins._local_values)
    cell = (x0, x1, y0, y1, qx0, qx1, qy0, qy1, w0, w1, d0, d1)
    if disk:  # h_d = rho_c^2 - |r|^2
        xx0, xx1 = isq(x0, x1)
        yy0, yy1 = isq(y0, y1)
        r20, r21 = iadd(xx0, xx1, yy0, yy1)
        gx0, gx1 = iscale(x0, x1, -2.0)
        gy0, gy1 = iscale(y0, y1, -2.0)
        bar = (_dn(cap * cap - r21), _up(cap * cap - r20), gx0, gx1, gy0, gy1, -2.0, -2.0, 0.0, 0.0, -2.0, -2.0)
        return _finish(cell, bar, sp, dom)
    xx0, xx1 = isq(x0, x1)
    yy0, yy1 = isq(y0, y1)
    r20, r21 = iadd(xx0, xx1, yy0, yy1)
    r40, r41 = isq(r20, r21)
    t0, t1 = imul(x0, x1, r20, r21)
    t0, t1 = iscale(t0, t1, 4.0 * a)
    h0, h1 = iadd(r40, r41, t0, t1)
    h0, h1 = isub(h0, h1, *iscale(yy0, yy1, 4.0 * a * a))
    # g_x = 4 r2 x + 4 a r2 + 8 a x^2 = 4 r2 (x + a) + 8 a x^2
    gx0, gx1 = imul(r20, r21, _dn(x0 + a), _up(x1 + a))
    gx0, gx1 = iscale(gx0, gx1, 4.0)
    gx0, gx1 = iadd(gx0, gx1, *iscale(xx0, xx1, 8.0 * a))
    # g_y = y (4 r2 + 8 a x - 8 a^2)
    s0, s1 = iscale(r20, r21, 4.0)
    s0, s1 = iadd(s0, s1, *iscale(x0, x1, 8.0 * a))
    s0, s1 = _dn(s0 - 8.0 * a * a), _up(s1 - 8.0 * a * a)
    gy0, gy1 = imul(y0, y1, s0, s1)
    # H: 12 x^2 + 4 y^2 + 24 a x; 8 x y + 8 a y; 4 x^2 + 12 y^2 + 8 a x - 8 a^2
    hxx0, hxx1 = iadd(*iscale(xx0, xx1, 12.0), *iscale(yy0, yy1, 4.0))
    hxx0, hxx1 = iadd(hxx0, hxx1, *iscale(x0, x1, 24.0 * a))
    hxy0, hxy1 = imul(y0, y1, *iscale(_dn(x0 + a), _up(x1 + a), 8.0))
    hyy0, hyy1 = iadd(*iscale(xx0, xx1, 4.0), *iscale(yy0, yy1, 12.0))
    hyy0, hyy1 = iadd(hyy0, hyy1, *iscale(x0, x1, 8.0 * a))
    hyy0, hyy1 = _dn(hyy0 - 8.0 * a * a), _up(hyy1 - 8.0 * a * a)
    bar = (h0, h1, gx0, gx1, gy0, gy1, hxx0, hxx1, hxy0, hxy1, hyy0, hyy1)
    return _finish(cell, bar, sp, dom)


@njit(cache=True)
def _finish(cell, bar, sp, dom):
    """:func:`_cell_bound` from the box's clipped intervals ``cell`` (position, velocity, yaw rate, distance to the
    port) and the barrier's ``bar`` (value, gradient, Hessian): the period's bounds, the margin and the row."""
    x0, x1, y0, y1, qx0, qx1, qy0, qy1, w0, w1, d0, d1 = cell
    h0, h1, gx0, gx1, gy0, gy1, hxx0, hxx1, hxy0, hxy1, hyy0, hyy1 = bar
    a = sp[margins.P_A]
    disk = dom[D_ROW] == 1.0

    # the box (qp.mode_box, fixed port): |u_j| <= U_j = min(umax_j, kappa d), d the distance in the keep-out mode,
    # the capture radius in the capture mode
    kappa = sp[margins.P_KAPPA]
    b0, b1 = (dom[D_CAP], dom[D_CAP]) if disk else (d0, d1)
    ux0, ux1 = min(sp[margins.P_UMAX_X], _dn(kappa * b0)), min(sp[margins.P_UMAX_X], _up(kappa * b1))
    uy0, uy1 = min(sp[margins.P_UMAX_Y], _dn(kappa * b0)), min(sp[margins.P_UMAX_Y], _up(kappa * b1))
    uw = sp[margins.P_UMAX_W]
    uxy0, uxy1 = ihyp(ux0, ux1, uy0, uy1)

    # one period's bounds (margins.period_bounds, c1 = c2; margins.relative_bounds, fixed port)
    dt = sp[margins.P_DT]
    ev, ew, eth = sp[margins.P_EPS_V], sp[margins.P_EPS_W], sp[margins.P_EPS_TH]
    qn0, qn1 = ihyp(qx0, qx1, qy0, qy1)  # |v| = |rdot| = |q|
    vn0, vn1 = _dn(qn0 + ev), _up(qn1 + ev)
    aw0, aw1 = iabs(w0, w1)
    wn0, wn1 = _dn(aw0 + ew), _up(aw1 + ew)
    s00, s01 = imax(vn0, vn1, uxy0, uxy1)
    ww0, ww1 = max(wn0, uw), max(wn1, uw)
    e_w = sp[margins.P_ACC_W]
    rw0, rw1 = iadd(*iscale(_dn(uw + wn0), _up(uw + wn1), sp[margins.P_STEP_W]), ew, ew)
    rw0, rw1 = _dn(rw0 + dt * e_w), _up(rw1 + dt * e_w)
    wb0, wb1 = imin(_dn(ww0 + dt * e_w), _up(ww1 + dt * e_w), _dn(aw0 + rw0), _up(aw1 + rw1))
    pw0, pw1 = iscale(wb0, wb1, sp[margins.P_CORIOLIS])
    if not _up(pw1 * dt) < 1.0:
        return OPEN, INF, 1.0  # no bound on the residual acceleration: the row certifies nothing here
    num0, num1 = imul(pw0, pw1, s00, s01)
    num0, num1 = _dn(num0 + sp[margins.P_ACC_V]), _up(num1 + sp[margins.P_ACC_V])
    ev0, ev1 = idiv_pos(num0, num1, _dn(1.0 - pw1 * dt), _up(1.0 - pw0 * dt))
    # rho_th - eth: the heading's motion
    rot0, rot1 = iadd(*iscale(wn0, wn1, sp[margins.P_LAG_W]), uw * sp[margins.P_RISE_W], uw * sp[margins.P_RISE_W])
    rot0, rot1 = _dn(rot0 + 0.5 * dt * dt * e_w), _up(rot1 + 0.5 * dt * dt * e_w)
    rth0, rth1 = _dn(rot0 + eth), _up(rot1 + eth)
    rr0, rr1 = iadd(*iscale(vn0, vn1, sp[margins.P_LAG_V]), *iscale(uxy0, uxy1, sp[margins.P_RISE_V]))
    rr0, rr1 = iadd(rr0, rr1, *iscale(ev0, ev1, 0.5 * dt * dt))
    rr0, rr1 = _dn(rr0 + sp[margins.P_EPS_R]), _up(rr1 + sp[margins.P_EPS_R])  # rho_r = rho_q
    erd0, erd1 = iscale(qn0, qn1, eth)
    erd0, erd1 = _dn(erd0 + ev), _up(erd1 + ev)  # e_rd = ev + eth |v_hat|
    rrd0, rrd1 = iadd(erd0, erd1, *iscale(*iadd(uxy0, uxy1, vn0, vn1), sp[margins.P_STEP_V]))
    rrd0, rrd1 = iadd(rrd0, rrd1, *iscale(ev0, ev1, dt))
    rrd0, rrd1 = iadd(rrd0, rrd1, *imul(rot0, rot1, vn0, vn1))  # rho_rd = rho_qd
    sa0, sa1 = iadd(s00, s01, *iscale(ev0, ev1, dt))
    sb0, sb1 = iadd(qn0, qn1, rrd0, rrd1)
    ss0, ss1 = imin(sa0, sa1, sb0, sb1)  # S = S_q
    # (wb is the period's largest |w|)

    # row_with_bounds, cardioid (g_theta = 0), c1 = c2, fixed port
    c_hat = sp[margins.P_CHAT]
    c1 = sp[margins.P_C1]
    gvlo, gvhi = sp[margins.P_GV_LO], sp[margins.P_GV_HI]
    margin = sp[margins.P_MARGIN]
    k = sp[margins.P_K1]
    gn0, gn1 = ihyp(gx0, gx1, gy0, gy1)
    # sym2_norm = 0.5 |hxx + hyy| + sqrt(0.25 (hxx - hyy)^2 + hxy^2)
    tr0, tr1 = iabs(*iadd(hxx0, hxx1, hyy0, hyy1))
    df0, df1 = isq(*isub(hxx0, hxx1, hyy0, hyy1))
    hn0, hn1 = isqrt(*iadd(*iscale(df0, df1, 0.25), *isq(hxy0, hxy1)))
    hn0, hn1 = iadd(*iscale(tr0, tr1, 0.5), hn0, hn1)
    er = sp[margins.P_EPS_R]
    if disk:  # ball_bounds(disk): G = 2 (|r_hat| + rho), H = 2, T = 0
        tb0 = tb1 = 0.0
        hb0 = hb1 = hbn0 = hbn1 = 2.0
        gb0, gb1 = iscale(_dn(d0 + rr0), _up(d1 + rr1), 2.0)
        gbn0, gbn1 = iscale(_dn(d0 + er), _up(d1 + er), 2.0)
    else:  # ball_bounds(cardioid, rho_q) and (eps_r), with |r + (a, 0)|
        da0, da1 = ihyp(_dn(x0 + a), _up(x1 + a), y0, y1)
        tb0, tb1 = iscale(_dn(da0 + rr0), _up(da1 + rr1), margins.SQRT768)
        hb0, hb1 = iadd(hn0, hn1, *imul(rr0, rr1, tb0, tb1))
        gb0, gb1 = iadd(gn0, gn1, *imul(rr0, rr1, hb0, hb1))
        tn0, tn1 = iscale(_dn(da0 + er), _up(da1 + er), margins.SQRT768)
        hbn0, hbn1 = iadd(hn0, hn1, *iscale(tn0, tn1, er))
        gbn0, gbn1 = iadd(gn0, gn1, *iscale(hbn0, hbn1, er))
    cmax = c1
    mv = max(abs(1.0 - gvlo * c1 / c_hat), abs(1.0 - gvhi * c1 / c_hat))
    # values at the estimate
    qdg0, qdg1 = iadd(*imul(gx0, gx1, qx0, qx1), *imul(gy0, gy1, qy0, qy1))
    bv0, bv1 = iadd(h0, h1, *iscale(qdg0, qdg1, 1.0 / c_hat))
    # curv = (hxx qx^2 + 2 hxy qx qy + hyy qy^2) / c_hat
    cu0, cu1 = iadd(*imul(hxx0, hxx1, *isq(qx0, qx1)), *imul(hyy0, hyy1, *isq(qy0, qy1)))
    cu0, cu1 = iadd(cu0, cu1, *imul(*iscale(hxy0, hxy1, 2.0), *imul(qx0, qx1, qy0, qy1)))
    cu0, cu1 = iscale(cu0, cu1, 1.0 / c_hat)
    # cor = (w / c_hat) (g_y q_x - g_x q_y)
    cr0, cr1 = isub(*imul(gy0, gy1, qx0, qx1), *imul(gx0, gx1, qy0, qy1))
    cr0, cr1 = iscale(*imul(w0, w1, cr0, cr1), 1.0 / c_hat)
    # nu's terms
    eb0, eb1 = iscale(*imul(gb0, gb1, ev0, ev1), 1.0 / c_hat)  # e_bar (pa = 0, g_theta = 0)
    t0, t1 = iscale(*imul(*imul(hb0, hb1, rr0, rr1), uxy0, uxy1), cmax / c_hat)  # cdiff = 0, uq = uxy
    t2, t3 = iscale(*imul(*imul(gb0, gb1, uxy0, uxy1), rth0, rth1), cmax / c_hat)
    dau0, dau1 = iscale(*iadd(t0, t1, t2, t3), gvhi)
    t0, t1 = iscale(*imul(*imul(hb0, hb1, rr0, rr1), ss0, ss1), mv)
    t2, t3 = iscale(*imul(gb0, gb1, rrd0, rrd1), mv)
    dres0, dres1 = iadd(t0, t1, t2, t3)
    t0, t1 = imul(*imul(tb0, tb1, rr0, rr1), *isq(ss0, ss1))
    t2, t3 = imul(*imul(hn0, hn1, rrd0, rrd1), *iadd(ss0, ss1, qn0, qn1))
    dcu0, dcu1 = iscale(*iadd(t0, t1, t2, t3), 1.0 / c_hat)
    t0, t1 = imul(*imul(rw0, rw1, gb0, gb1), ss0, ss1)
    t2, t3 = imul(*imul(*imul(wb0, wb1, hb0, hb1), rr0, rr1), ss0, ss1)
    t4, t5 = imul(*imul(wb0, wb1, gb0, gb1), rrd0, rrd1)
    dco0, dco1 = iscale(*iadd(*iadd(t0, t1, t2, t3), t4, t5), 1.0 / c_hat)
    nu0, nu1 = iadd(*iadd(dau0, dau1, dres0, dres1), *iadd(dcu0, dcu1, dco0, dco1))
    nu0, nu1 = iscale(*iadd(nu0, nu1, eb0, eb1), margin)
    # the estimate's allowances, and the domain's conditions h1 - dh >= 0, B1 - dB >= 0
    dh0, dh1 = iscale(*iscale(gbn0, gbn1, er), margin)
    t0, t1 = imul(*iscale(hbn0, hbn1, er), ss0, ss1)
    t2, t3 = imul(gbn0, gbn1, erd0, erd1)
    db0, db1 = iadd(dh0, dh1, *iscale(*iadd(t0, t1, t2, t3), margin / c_hat))
    if _up(h1 - dh0) < 0.0:
        return OUTSIDE, -INF, 0.0
    bn0, bn1 = isub(bv0, bv1, db0, db1)
    if bn1 < 0.0:
        return OUTSIDE, -INF, 0.0
    bn0 = max(bn0, 0.0)  # within the domain B1 - dB >= 0
    # b_lo and k alpha(b_lo): the row needs its lower bound
    if disk or int(sp[margins.P_ALPHA]) == 0:  # the disk's class-K function is always linear
        bl0 = _dn(bn0 / (1.0 + k * dt))
        al0 = _dn(k * bl0)
    else:
        # f(b) = b / (1 + dt k b^2) is unimodal on b >= 0: its minimum over [bn0, bn1] is at an end
        f0 = _dn(bn0 / _up(1.0 + _up(dt * k * _up(bn0 * bn0))))
        f1 = _dn(bn1 / _up(1.0 + _up(dt * k * _up(bn1 * bn1))))
        bl0 = min(f0, f1)
        al0 = _dn(k * _dn(_dn(bl0 * bl0) * bl0))
    # b = (c / c_hat) Q + phi(M - Q), with Q = g . q, M = nu - curv - cor - k alpha(b_lo), phi(x) = x / gamma(x)
    # (gamma_lo for x > 0, else gamma_hi): phi is increasing and convex, so the maximum over the box is at M's
    # upper end and at one of Q's ends
    m1 = _up(_up(nu1 - cu0) - cr0)
    m1 = _up(m1 - al0)
    ratio = c1 / c_hat
    best = -INF
    for qq in (qdg0, qdg1):
        xm = _up(m1 - qq)
        ph = _up(xm / gvlo) if xm > 0.0 else _up(xm / gvhi)
        best = max(best, _up(_up(ratio * qq) + ph))
    # reach = U_x |a_x| + U_y |a_y| with the command's coefficient a = (c / c_hat) g, at its lower end
    agx0, _ = iabs(gx0, gx1)
    agy0, _ = iabs(gy0, gy1)
    reach0 = _dn(ratio * _dn(_dn(ux0 * agx0) + _dn(uy0 * agy0)))
    upper = _up(best - reach0)
    scale = abs(best) + max(reach0, 0.0) + 1e-12
    return (PROVED if upper <= -TOL * scale else OPEN), upper, scale


# ----------------------------------------------------------------------------- the search and its replay
@njit(cache=True, inline="always")
def _half(lo, hi, i, right, out_lo, out_hi):
    """One half of the box ``[lo, hi]`` bisected along coordinate ``i``, into ``out_lo``, ``out_hi``."""
    mid = 0.5 * (lo[i] + hi[i])
    for j in range(lo.shape[0]):
        out_lo[j], out_hi[j] = lo[j], hi[j]
    if right:
        out_lo[i] = mid
    else:
        out_hi[i] = mid


@njit(cache=True)
def _score(lo, hi, sp, dom, i, tlo, thi):
    """How well bisecting along ``i`` bounds the box: the larger of the halves' normalised upper bounds."""
    worst = -INF
    for right in (False, True):
        _half(lo, hi, i, right, tlo, thi)
        st, up, sc = _cell_bound(tlo, thi, sp, dom)
        if st == PROVED or st == OUTSIDE:
            continue
        worst = max(worst, up / sc)
    return worst


@njit(cache=True)
def _search(root_lo, root_hi, sp, dom, max_depth, max_nodes, codes, stats, open_lo, open_hi):
    """Bisect the root box until every piece is outside the domain or proved (:func:`_cell_bound`).

    Writes the tree in preorder into ``codes`` (0 a leaf, ``1 + i`` a split along ``i``) and returns the number
    of nodes, or -1 if ``max_nodes`` was reached. ``stats``: leaves outside, proved, open, and the largest
    ``upper / scale`` of a proved leaf. Open leaves (a piece at ``max_depth`` not proved) go into ``open_lo``,
    ``open_hi`` (up to their length; ``stats[2]`` counts them all)."""
    n_dim = root_lo.shape[0]
    cap = 2 * max_depth + 4
    st_lo, st_hi = np.empty((cap, n_dim)), np.empty((cap, n_dim))
    st_d = np.empty(cap, dtype=np.int64)
    tlo, thi = np.empty(n_dim), np.empty(n_dim)
    st_lo[0], st_hi[0], st_d[0] = root_lo, root_hi, 0
    top, n = 1, 0
    stats[0] = stats[1] = stats[2] = 0.0
    stats[3] = -INF
    widths = root_hi - root_lo
    while top > 0:
        top -= 1
        lo, hi, depth = st_lo[top].copy(), st_hi[top].copy(), st_d[top]
        if n >= max_nodes:
            return -1
        status, upper, scale = _cell_bound(lo, hi, sp, dom)
        if status == OUTSIDE or status == PROVED or depth >= max_depth:
            codes[n] = 0
            n += 1
            if status == OUTSIDE:
                stats[0] += 1
            elif status == PROVED:
                stats[1] += 1
                stats[3] = max(stats[3], upper / scale)
            else:
                k = int(stats[2])
                if k < open_lo.shape[0]:
                    open_lo[k], open_hi[k] = lo, hi
                stats[2] += 1
            continue
        best, best_i = INF, 0
        for i in range(n_dim):
            if hi[i] - lo[i] <= 1e-12 * widths[i]:
                continue
            s = _score(lo, hi, sp, dom, i, tlo, thi)
            # ties (both halves proved or outside): the widest coordinate, relative to the root
            s_tie = s - 1e-9 * (hi[i] - lo[i]) / widths[i]
            if s_tie < best:
                best, best_i = s_tie, i
        codes[n] = 1 + best_i
        n += 1
        for right in (True, False):
            _half(lo, hi, best_i, right, st_lo[top], st_hi[top])
            st_d[top] = depth + 1
            top += 1
    return n


@njit(cache=True)
def _replay(root_lo, root_hi, sp, dom, codes, stats):
    """Re-prove a tree: bisect as ``codes`` says (:func:`_search`) and evaluate every leaf. Returns the number of
    nodes read, or -1 if the tree is malformed (it ends early or has nodes left over). ``stats`` as
    :func:`_search`'s (open leaves are those the code no longer proves)."""
    n_dim = root_lo.shape[0]
    cap = 4096
    st_lo, st_hi = np.empty((cap, n_dim)), np.empty((cap, n_dim))
    st_lo[0], st_hi[0] = root_lo, root_hi
    top, n = 1, 0
    stats[0] = stats[1] = stats[2] = 0.0
    stats[3] = -INF
    while top > 0:
        top -= 1
        lo, hi = st_lo[top].copy(), st_hi[top].copy()
        if n >= codes.shape[0]:
            return -1
        code = codes[n]
        n += 1
        if code == 0:
            status, upper, scale = _cell_bound(lo, hi, sp, dom)
            if status == OUTSIDE:
                stats[0] += 1
            elif status == PROVED:
                stats[1] += 1
                stats[3] = max(stats[3], upper / scale)
            else:
                stats[2] += 1
            continue
        i = code - 1
        if i >= n_dim or top + 2 > cap:
            return -1
        for right in (True, False):
            _half(lo, hi, i, right, st_lo[top], st_hi[top])
            top += 1
    return n if n == codes.shape[0] else -1


# ----------------------------------------------------------------------------- the API
def applies(config: SliderConfig) -> str:
    """Why the verification does not cover ``config`` (empty if it does): it needs the derived margin, equal
    translational gains and a fixed port."""
    if config.margin == 0.0:
        return "margin=0 is the paper's plain QP, which certifies nothing on the sampled plant"
    if config.c[0] != config.c[1]:
        return f"the translational gains differ (c = {config.c}): the row depends on the heading"
    if config.station_motion != "fixed":
        return f"the port moves (station_motion = {config.station_motion!r})"
    return ""


def domain_params(config: SliderConfig, row: str = "keepout") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(sp, dom, root_lo, root_hi)`` of the row ``row`` (:data:`ROWS`): the shield's parameters, the domain vector
    (:data:`N_DOM`) and the root box (:data:`DIMS`): the table around the fixed port (for the capture disk's row,
    the disk), widened by the position error, and the velocity set's bounds widened by the estimate's error."""
    why = applies(config)
    if why:
        raise ValueError(f"the continuum verification does not cover this config: {why}")
    if row not in ROWS:
        raise ValueError(f"row must be one of {ROWS}, got {row!r}")
    sp = margins.shield_params(config)
    vs = velocity_set(config)
    er, eth, ev, ew = margins.estimate_bounds(sp)
    absx, absy = vs.absolute(config, 0), vs.absolute(config, 1)
    dom = np.zeros(N_DOM)
    dom[D_TX], dom[D_TY] = config.table_half_x + er, config.table_half_y + er
    dom[D_CAP] = config.capture
    dom[D_LAM], dom[D_DELTA] = vs.lam, vs.delta
    dom[D_ABS_X], dom[D_ABS_Y] = absx, absy
    # the estimated inertial velocity is within ev + eth |v| of the true one (margins.relative_bounds)
    dom[D_EV] = ev + eth * math.hypot(absx, absy)
    dom[D_WMAX] = vs.yaw_rate(config) + ew
    dom[D_QMAX] = max(absx, absy) + dom[D_EV]
    dom[D_EPS_R] = er
    dom[D_KAPPA] = config.port_speed_gain
    dom[D_ROW] = ROWS.index(row)
    if row == "capture":
        reach = config.capture + er
        near = vs.lam * config.port_speed_gain * (config.capture + er) + vs.delta
        qmax = min(max(absx, absy), near) + dom[D_EV]
        root_lo = np.array([-reach, -reach, -qmax, -qmax, -dom[D_WMAX]])
    else:
        root_lo = np.array([-dom[D_TX], -dom[D_TY], -dom[D_QMAX], -dom[D_QMAX], -dom[D_WMAX]])
    return sp, dom, root_lo, -root_lo


def _digest(sp: np.ndarray, dom: np.ndarray) -> str:
    return hashlib.sha256(np.concatenate([sp, dom]).tobytes()).hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class Certificate:
    """A verified search tree (:func:`verify`) for one config: ``codes`` the tree in preorder, ``digest`` the
    shield's and the domain's parameters it was built for, and what its leaves are."""

    config: SliderConfig
    row: str
    codes: np.ndarray
    digest: str
    outside: int
    proved: int
    open: int
    worst: float
    """The largest ``(b - reach) / scale`` over the proved leaves (negative: every proved piece has slack)."""
    seconds: float
    whole: bool
    """Whether the tree's root is the whole domain (:func:`domain_params`), not a box of it."""

    @property
    def holds(self) -> bool:
        """Whether every leaf is outside the domain or proved (over the whole domain only if :attr:`whole`)."""
        return self.open == 0

    def save(self, path: str | Path) -> None:
        if not (self.whole and self.holds):
            raise ValueError("only a certificate of the whole domain that holds is saved")
        np.savez_compressed(path, codes=self.codes, digest=self.digest, config=repr(self.config), row=self.row,
                            counts=np.array([self.outside, self.proved, self.open]), worst=self.worst,
                            seconds=self.seconds)


def verify(config: SliderConfig, row: str = "keepout", max_depth: int = 80, max_nodes: int = 200_000_000,
           n_open: int = 16, root=None) -> tuple[Certificate, np.ndarray]:
    """Search for a certificate that the row ``row`` (:data:`ROWS`) is feasible over the whole envelope of
    ``config`` (module docstring). Returns it and the open leaves found (``(k, 2, 5)``, lower and upper corners, at
    most ``n_open``); the certificate holds if it has none. ``ValueError`` if the search outgrows ``max_nodes``.

    ``root`` ``(lo, hi)`` searches that box of estimates instead of the whole domain (to look closer at a place);
    the certificate then says nothing of the rest (:attr:`Certificate.whole` is False)."""
    sp, dom, lo, hi = domain_params(config, row)
    whole = root is None
    if not whole:
        lo, hi = (np.array(v, dtype=np.float64) for v in root)
        if lo.shape != (5,) or hi.shape != (5,) or not np.all(lo <= hi):
            raise ValueError(f"root must be two corners (lo, hi) of 5 numbers each with lo <= hi, got {root!r}")
    codes = np.empty(max_nodes, dtype=np.uint8)
    stats = np.empty(4)
    olo, ohi = np.empty((n_open, 5)), np.empty((n_open, 5))
    t0 = time.perf_counter()
    n = _search(lo, hi, sp, dom, max_depth, max_nodes, codes, stats, olo, ohi)
    secs = time.perf_counter() - t0
    if n < 0:
        raise ValueError(f"the continuum search outgrew max_nodes = {max_nodes} for {config!r}")
    k = min(int(stats[2]), n_open)
    cert = Certificate(config, row, codes[:n].copy(), _digest(sp, dom), int(stats[0]), int(stats[1]), int(stats[2]),
                       float(stats[3]), secs, whole)
    return cert, np.stack([olo[:k], ohi[:k]], axis=1)


def check(config: SliderConfig, codes: np.ndarray, row: str = "keepout") -> Certificate:
    """Re-prove the tree ``codes`` of the row ``row`` for ``config`` with the current code (:func:`_replay`): the
    returned certificate :attr:`~Certificate.holds` only if every leaf is again outside the domain or proved.
    ``ValueError`` if the tree is malformed."""
    sp, dom, lo, hi = domain_params(config, row)
    codes = np.ascontiguousarray(codes, dtype=np.uint8)
    stats = np.empty(4)
    t0 = time.perf_counter()
    n = _replay(lo, hi, sp, dom, codes, stats)
    secs = time.perf_counter() - t0
    if n < 0:
        raise ValueError("the certificate's tree is malformed: it does not tile the root box")
    return Certificate(config, row, codes, _digest(sp, dom), int(stats[0]), int(stats[1]), int(stats[2]),
                       float(stats[3]), secs, True)


def load(path: str | Path) -> tuple[np.ndarray, str, str, str]:
    """``(codes, digest, config repr, row)`` of a saved certificate (:meth:`Certificate.save`)."""
    with np.load(path) as f:
        return f["codes"], str(f["digest"]), str(f["config"]), str(f["row"])


def point_excess(config: SliderConfig, p, heading: float = 0.0, row: str = "keepout",
                 params=None) -> tuple[float, bool]:
    """``(b - reach, in_domain)`` of the row ``row`` at the one state ``p`` (:data:`DIMS`), computed by
    :func:`shields.margins.derived_row` itself (the body velocity at ``heading`` [rad]), and whether the state is
    in the domain the verification covers (module docstring). The reference the tests hold the enclosure to.
    ``params``: :func:`domain_params`'s answer for ``config`` and ``row``, if at hand."""
    sp, dom, _, _ = domain_params(config, row) if params is None else params
    disk = row == "capture"
    rx, ry, qx, qy, w = (float(v) for v in p)
    c, s = math.cos(heading), math.sin(heading)
    state = np.array([rx, ry, heading, c * qx + s * qy, -s * qx + c * qy, w])
    d = math.hypot(rx, ry)
    lim = [min(config.u_max[j], config.port_speed_gain * (config.capture if disk else d)) for j in range(2)]
    box = np.array([-lim[0], -lim[1], -config.u_max[2], lim[0], lim[1], config.u_max[2]])
    g, diag = np.empty(3), np.empty(8)
    b, h, bv, dh, db, ok = margins.derived_row(margins.DISK if disk else margins.CARDIOID, state, margins.NO_PORT, config.theta_v, box, sp,
                                               g, diag)
    reach = sum(max(g[j] * box[j], g[j] * box[3 + j]) for j in range(3))
    set_l = dom[D_LAM] * dom[D_KAPPA] * ((config.capture if disk else d) + dom[D_EPS_R]) + dom[D_DELTA]
    tx, ty = min(dom[D_ABS_X], set_l), min(dom[D_ABS_Y], set_l)
    gap = math.hypot(max(0.0, abs(qx) - tx), max(0.0, abs(qy) - ty))
    inside = bool(ok and (d <= dom[D_CAP] if disk else d >= dom[D_CAP]) and abs(rx) <= dom[D_TX] and abs(ry) <= dom[D_TY] and gap <= dom[D_EV]
                  and abs(w) <= dom[D_WMAX] and h - dh >= 0.0 and bv - db >= 0.0)
    return float(b - reach), inside


def worst_in(config: SliderConfig, boxes: np.ndarray, n: int = 200, seed: int = 0,
             row: str = "keepout") -> tuple[float, np.ndarray | None]:
    """The largest ``b - reach`` (:func:`point_excess`) found at ``n`` points of each box ``boxes`` (``(k, 2, 5)``,
    :func:`verify`'s open leaves) that lie in the domain, half of them at the corners of the velocity and the yaw
    rate: a positive value is a state estimate where no command is feasible. ``(-inf, None)`` if none was in the
    domain."""
    rng = np.random.default_rng(seed)
    params = domain_params(config, row)
    best, where = -math.inf, None
    for lo, hi in boxes:
        for i in range(n):
            u = rng.uniform(0.0, 1.0, 5)
            if i % 2:
                u[2:] = np.round(u[2:])
            p = lo + u * (hi - lo)
            v, inside = point_excess(config, p, row=row, params=params)
            if inside and v > best:
                best, where = v, p
    return best, where

"""The solve of one mode's QP: the hard QP, or the two-stage (lexicographic) relaxed QP, with their rechecks.

Above the generic solver (:mod:`shields.qp.active_set`) and the rows (:mod:`shields.qp.rows`), below the
ladder (:mod:`shields.qp.ladder`), which calls :func:`_solve_mode` for each QP it decides to solve (the
cvxpy backend swaps this one function for its own).

``relaxed``: no hard QP is feasible (the port is far out of view; docs/errata.md, point 8): the keep-out
mode's lock rows are relaxed lexicographically, first their least violation, then the closest ``u`` to
``u_p``; the cardioid row and the box stay hard. Every answer is rechecked at the returned (clipped) ``u``
(:func:`shields.qp.active_set.rows_hold`) before it is returned as solved.
"""

from __future__ import annotations

import math

import numpy as np

from shields.qp.active_set import (N_CONSTRAINTS, N_ENUM_IWORK, N_ENUM_WORK, PIVOT_TOL, PRIMAL_TOL, SETS_3, SETS_5,
                                   SIZES_3, SIZES_5, policy_feasible_work, rows_hold_work,
                                   solve_enumerated_work)
from shields.qp.exact import det3_exact, dot3_exact, minor_exact
from shields.qp.rows import row_reachable, rows_infeasible
from slider_gym.jit import kernel

N_QP_WORK = 5 * N_CONSTRAINTS + 5 + N_CONSTRAINTS + 3 + 3 + 32 + N_ENUM_WORK + 5 + 3
N_QP_IWORK = N_ENUM_IWORK + 3
N_QP_BWORK = 2 * N_CONSTRAINTS + 3
"""The sizes of :func:`_solve_mode`'s float, integer and bool scratch."""


@kernel
def _solve_mode(A, b, enabled, u_p, rho, box, relaxed, out_u, out_active, ws, wi, wbq):
    """The hard QP (``relaxed=False``) or the relaxed one on the normalised system; True if solved.

    The relaxed QP is lexicographic, so that its answer does not depend on how far
    ``u_p`` lies outside the box: first the least violation of the lock rows (the
    5-variable QP with the lock rows' slacks weighted by ``rho`` against ``|u|^2``,
    from ``u_p = 0``), then the hard QP from ``u_p`` with the lock rows moved by
    exactly those violations. A finite penalty against ``|u - u_p|^2`` instead would
    let a large enough ``u_p`` buy the lock rows away.

    ``ws``, ``wi``, ``wbq`` are scratch (``N_QP_WORK`` floats, ``N_QP_IWORK`` integers, ``N_QP_BWORK`` bools).
    """
    m = N_CONSTRAINTS
    Ar = ws[0:5 * m].reshape((m, 5))
    zp5 = ws[5 * m:5 * m + 5]
    o = 5 * m + 5
    b2, near, u2, ex = ws[o:o + m], ws[o + m:o + m + 3], ws[o + m + 3:o + m + 6], ws[o + m + 6:o + m + 38]
    o += m + 38
    F, z = ws[o:o + N_ENUM_WORK], ws[o + N_ENUM_WORK:o + N_ENUM_WORK + 5]
    dl = ws[o + N_ENUM_WORK + 5:o + N_ENUM_WORK + 8]  # each moved row's loosening of b2 (the band's unit)
    I, side = wi[0:N_ENUM_IWORK], wi[N_ENUM_IWORK:N_ENUM_IWORK + 3]
    act, act2, inset = wbq[0:m], wbq[m:2 * m], wbq[2 * m:2 * m + 3]
    if not row_reachable(A, b, 0, box):
        return False
    if not relaxed:
        if not (row_reachable(A, b, 1, box) and row_reachable(A, b, 2, box)):
            return False
        # the proposed action first (certified feasible at most states): the solver's own first step, alone;
        # then the solver's greedy pass alone (no table); then, unless the rows are certified infeasible
        # together (where the table would try every set and find none), the solver with its table
        found = policy_feasible_work(A, b, u_p, z, act) or \
            solve_enumerated_work(A[:, :3], b, u_p, 0, SETS_3, SIZES_3, F, I, z[:3], act) or \
            (not rows_infeasible(A, b, box)
             and solve_enumerated_work(A[:, :3], b, u_p, SETS_3.shape[0], SETS_3, SIZES_3, F, I, z[:3], act))
        if found:
            for j in range(3):
                out_u[j] = min(max(z[j], box[j]), box[3 + j])  # within CERT_TOL already
                out_active[j] = act[j]
            # recheck the returned u before it is labelled: every hard row
            found = rows_hold_work(A, b, out_u, True, PRIMAL_TOL, ex)
        return found
    for i in range(m):
        for j in range(5):
            Ar[i, j] = A[i, j]
    for j in range(5):
        zp5[j] = 0.0
    inv = 1.0 / math.sqrt(rho)
    for i in range(1, 3):
        if enabled[i]:
            Ar[i, 2 + i] = inv
    found = solve_enumerated_work(Ar, b, zp5, SETS_5.shape[0], SETS_5, SIZES_5, F, I, z, act)
    if not found:
        return False
    for j in range(3):
        out_u[j] = min(max(z[j], box[j]), box[3 + j])
        out_active[j] = act[j]
    if not rows_hold_work(A, b, out_u, False, PRIMAL_TOL, ex):
        return False
    # second stage: the closest u to u_p that violates the lock rows no more than the least violation
    for i in range(m):
        b2[i] = b[i]
    for i in range(3):
        dl[i] = 0.0
    for i in range(1, 3):
        if enabled[i]:
            v = b[i] - (A[i, 0] * out_u[0] + A[i, 1] * out_u[1] + A[i, 2] * out_u[2])
            if v > 0.0:  # moved by the violation and a few ulps (stage 2 must contain u1)
                dl[i] = 4e-16 * (1.0 + abs(b[i]) + v)
                b2[i] = b[i] - v - dl[i]
    found2 = solve_enumerated_work(A[:, :3], b2, u_p, SETS_3.shape[0], SETS_3, SIZES_3, F, I, z[:3], act2)
    # near: stage 2's point if it holds every row to the solver's tolerance (the last resort below)
    near_ok = False
    if found2:
        for j in range(3):
            u2[j] = min(max(z[j], box[j]), box[3 + j])
        ok2 = rows_hold_work(A, b2, u2, True, PRIMAL_TOL, ex)
        near_ok = ok2
        for j in range(3):
            near[j] = u2[j]
        # the moved lock rows hold exactly (to the few ulps b2 was loosened by), not to the solver's tolerance:
        # stage 1's point sits on them, often at a corner of the box, where a row with a tiny coefficient
        # leaves a sliver that the tolerance would let the answer leave by far (e.g. the port straight
        # behind, where the bearing's gradient along r is ~1e-8)
        for i in range(1, 3):
            if ok2 and enabled[i] and b2[i] != b[i]:
                res2 = dot3_exact(A[i, 0], A[i, 1], A[i, 2], u2[0], u2[1], u2[2], -b2[i], ex)
                if res2 < 0.0 and act2[i]:
                    res2 = _onto_row(A, i, b2[i], box, u2, ex)
                    ok2 = rows_hold_work(A, b2, u2, True, PRIMAL_TOL, ex)
                ok2 = ok2 and res2 >= 0.0  # b2 is already loosened by a few ulps
        ok2 = ok2 and moved_rows_in_band(A, b, b2, enabled, u2, act2, dl, 0.0, ex)
        if ok2:
            for j in range(3):
                out_u[j] = u2[j]
                out_active[j] = act2[j]
            return True
    # the enumeration found no certified stage-2 point (a row with a tiny coefficient: the float solve is
    # off by ~ulp / coefficient): try stage 1's active set from u_p, its residuals computed exactly
    for i in range(3):
        inset[i] = i >= 1 and enabled[i] and b2[i] != b[i]
    for j in range(3):
        side[j] = -1 if out_u[j] <= box[j] else (1 if out_u[j] >= box[3 + j] else 0)
    polished = _polish_stage2(A, b, b2, enabled, u_p, box, inset, side, u2, ex, dl)
    if not polished and found2:
        # then the set the enumeration's point is on (its bounds told by the set, not by the rounded point)
        for i in range(3):
            inset[i] = act2[i]
        for j in range(3):
            side[j] = -1 if act2[3 + j] else (1 if act2[6 + j] else 0)
        polished = _polish_stage2(A, b, b2, enabled, u_p, box, inset, side, u2, ex, dl)
    if polished:
        for j in range(3):
            out_u[j] = u2[j]
            out_active[j] = inset[j]
        return True
    if near_ok and moved_rows_in_band(A, b, b2, enabled, near, act2, dl, -1.0, ex):
        # stage 2's certified point misses a moved lock row by an ulp and cannot be moved onto it (the row's
        # coefficients on the components off the box's bounds are zero): it holds the hard rows (rechecked) and
        # the moved ones within the band, so it is the stage-2 optimum for right sides within the rounding of b2
        for j in range(3):
            out_u[j] = near[j]
            out_active[j] = act2[j]
        return True
    # no stage-2 point this solver can certify to the stated backward error: not labelled (the caller falls
    # back, and reports it); never reached in the property tests' random runs (docs/safety.md)
    return False


@kernel
def moved_rows_in_band(A, b, b2, enabled, u, act, dl, lo, ex):
    """Whether ``u`` holds each moved lock row of the relaxed QP's second stage to within the rounding of its
    right side: with ``d_i = dl[i]`` (``b2_i`` is ``b_i - v_i - d_i``, ``d_i = 4e-16 (1 + |b_i| + v_i)``), the
    exact residual ``A_i . u - b2_i`` is ``>= lo d_i`` and, for a row in the active set ``act``, ``<= 2 d_i``:
    then ``u``, certified optimal for its active set, is the exact optimum for right sides within
    ``8e-16 (1 + |b_i| + v_i)`` of ``b_i - v_i`` (``docs/safety.md``, "The QP, verified"). Exact arithmetic.
    """
    for i in range(1, 3):
        if enabled[i] and b2[i] != b[i]:
            r = dot3_exact(A[i, 0], A[i, 1], A[i, 2], u[0], u[1], u[2], -b2[i], ex)
            if not r >= lo * dl[i]:
                return False
            if act[i] and not r <= 2.0 * dl[i]:
                return False
    return True


@kernel
def _onto_row(A, i, bi, box, u, ex, side=None):
    """Move ``u`` (in place) onto row ``i``, ``A_i . u >= bi``, along the row's components that are off the
    box's bounds (or, with ``side``, those with ``side[j] == 0``): Newton steps with the residual computed
    exactly, then single-ulp nudges for the last rounding. Returns the exact residual at the final ``u``
    (>= 0 if it got there); a component is never moved outside the box."""
    if side is not None:
        free = (side[0] == 0, side[1] == 0, side[2] == 0)
    else:
        free = (box[0] < u[0] < box[3], box[1] < u[1] < box[4], box[2] < u[2] < box[5])
    nf = 0.0
    for j in range(3):
        if free[j]:
            nf += A[i, j] * A[i, j]
    r = dot3_exact(A[i, 0], A[i, 1], A[i, 2], u[0], u[1], u[2], -bi, ex)
    if not nf > 0.0:
        return r
    for _ in range(3):
        if r >= 0.0:
            return r
        for j in range(3):
            if free[j]:
                u[j] = min(max(u[j] - r * A[i, j] / nf, box[j]), box[3 + j])
        r = dot3_exact(A[i, 0], A[i, 1], A[i, 2], u[0], u[1], u[2], -bi, ex)
    k = -1
    for j in range(3):
        if free[j] and (k < 0 or abs(A[i, j]) > abs(A[i, k])):
            k = j
    for _ in range(4):
        if r >= 0.0 or k < 0:
            return r
        u[k] = min(max(np.nextafter(u[k], np.inf if A[i, k] > 0.0 else -np.inf), box[k]), box[3 + k])
        r = dot3_exact(A[i, 0], A[i, 1], A[i, 2], u[0], u[1], u[2], -bi, ex)
    return r


@kernel
def _polish_stage2(A, b, b2, enabled, u_p, box, inset, side, out, ex, dl):
    """The stage-2 optimum on one active set, solved in exact-residual form: the barrier rows ``inset`` (one or
    two; the moved lock rows at ``b2``) and the box bounds ``side`` (-1 at the lower bound, +1 at the upper,
    0 free).

    Everything is in units of ``sigma = 2^e >= max(1, |u_p|)`` (exact), so that nothing overflows or cancels
    for any finite ``u_p``. One row: the free components are ``P_N u_p + c a / |a|^2`` (``P_N u_p``
    from exact minors), put on the row exactly by :func:`_onto_row`. Two: the free components are fixed by
    the two rows (two free: Cramer's rule on exact minors; three: ``P_N u_p`` along ``d = a1 x a2`` from the
    exact ``det[a1; a2; w]``, plus the rows' min-norm point), refined with exactly computed residuals. The
    point is returned (True) only if it is a KKT point of the stage-2 QP: the rows' multipliers ``>= 0``,
    the bound multipliers of the fixed components of the right sign, the free components strictly inside
    the box (or on a bound to within 4 ulps: a degenerate vertex), every hard row holding, and each row of the
    set on its right side to within its rounding: exact residual in ``[-d_i, 2 d_i]``, ``d_i`` a moved row's
    loosening of b2 or ``4e-16 (1 + |b_i|)`` (:func:`moved_rows_in_band`). Otherwise False. ``ex`` (32,)
    float64 is scratch.
    """
    r1 = -1
    r2 = -1
    for i in range(3):
        if inset[i]:
            if not enabled[i] or r2 >= 0:
                return False
            if r1 < 0:
                r1 = i
            else:
                r2 = i
    if r1 < 0:
        return False
    # each row's band: a moved row's loosening of b2, else the rounding of b itself
    bt1 = dl[r1] if b2[r1] != b[r1] else 4e-16 * (1.0 + abs(b[r1]))
    bt2 = 0.0
    if r2 >= 0:
        bt2 = dl[r2] if b2[r2] != b[r2] else 4e-16 * (1.0 + abs(b[r2]))
    nfree = 0
    for j in range(3):
        if side[j] < 0:
            out[j] = box[j]
        elif side[j] > 0:
            out[j] = box[3 + j]
        else:
            out[j] = u_p[j]
            nfree += 1
    big = max(1.0, abs(u_p[0]), abs(u_p[1]), abs(u_p[2]))
    e = math.frexp(big)[1] if big > 1.0 else 0
    s1 = math.ldexp(1.0, -e)
    wf0, wf1, wf2 = math.ldexp(u_p[0], -e), math.ldexp(u_p[1], -e), math.ldexp(u_p[2], -e)
    if r2 < 0:
        row = r1
        nf = 0.0
        for j in range(3):
            if side[j] == 0:
                nf += A[row, j] * A[row, j]
        if not nf > 0.0:
            return False
        # the row's multiplier lam / sigma from its residual at (u_p on the free components, the bounds on the
        # others) / sigma, computed exactly
        rs = dot3_exact(A[row, 0], A[row, 1], A[row, 2], math.ldexp(out[0], -e), math.ldexp(out[1], -e),
                         math.ldexp(out[2], -e), -math.ldexp(b2[row], -e), ex)
        lam_s = -rs / nf
        if not lam_s >= 0.0 or not math.isfinite(lam_s):
            return False
        # the free components on the row, formed without the sum u_p + lam A_row, which cancels when |u_p| is
        # large (as in _evaluate_set): u_F = P_N u_p + c a / |a|^2, with a the row on the free components,
        # c = b2 less the fixed components' part (exact, rounded once), and P_N u_p = sigma ((a x w) x a) / |a|^2
        # from the exact minors of (a, w), w on the free components
        a0, a1, a2 = (A[row, 0] if side[0] == 0 else 0.0), (A[row, 1] if side[1] == 0 else 0.0), \
            (A[row, 2] if side[2] == 0 else 0.0)
        w0, w1, w2 = (wf0 if side[0] == 0 else 0.0), (wf1 if side[1] == 0 else 0.0), (wf2 if side[2] == 0 else 0.0)
        m0, m1, m2 = minor_exact(a1, w2, a2, w1, ex), minor_exact(a2, w0, a0, w2, ex), \
            minor_exact(a0, w1, a1, w0, ex)
        inv = 1.0 / nf
        c = -dot3_exact(A[row, 0] - a0, A[row, 1] - a1, A[row, 2] - a2, out[0] if side[0] != 0 else 0.0,
                         out[1] if side[1] != 0 else 0.0, out[2] if side[2] != 0 else 0.0, -b2[row], ex)
        pn = ((m1 * a2 - m2 * a1) * inv, (m2 * a0 - m0 * a2) * inv, (m0 * a1 - m1 * a0) * inv)
        for j in range(3):
            if side[j] == 0:
                aj = a0 if j == 0 else (a1 if j == 1 else a2)
                out[j] = math.ldexp(pn[j], e) + c * aj * inv
        r = _onto_row(A, row, b2[row], box, out, ex, side)
        if not -bt1 <= r <= 2.0 * bt1:
            return False
        l1, l2 = lam_s, 0.0
    else:
        if nfree < 2:
            return False  # two rows on one free component: not a set of its own
        # c_i = b2_i less the fixed components' part, exact and rounded once (the free components' u_p left out:
        # a product with 1e308 overflows the exact product's splitting)
        for j in range(3):
            if side[j] == 0:
                out[j] = 0.0
        c1 = -dot3_exact(A[r1, 0] if side[0] != 0 else 0.0, A[r1, 1] if side[1] != 0 else 0.0,
                          A[r1, 2] if side[2] != 0 else 0.0, out[0], out[1], out[2], -b2[r1], ex)
        c2 = -dot3_exact(A[r2, 0] if side[0] != 0 else 0.0, A[r2, 1] if side[1] != 0 else 0.0,
                          A[r2, 2] if side[2] != 0 else 0.0, out[0], out[1], out[2], -b2[r2], ex)
        if nfree == 2:
            f = 0 if side[0] == 0 else 1
            g = 2 if side[2] == 0 else 1
            p1, q1, p2, q2 = A[r1, f], A[r1, g], A[r2, f], A[r2, g]
            D = minor_exact(p1, q2, q1, p2, ex)
            if not abs(D) > PIVOT_TOL * math.hypot(p1, q1) * math.hypot(p2, q2):
                return False
            out[f] = minor_exact(c1, q2, q1, c2, ex) / D
            out[g] = minor_exact(p1, c2, c1, p2, ex) / D
            for _ in range(4):  # Newton on the exactly computed residuals (to the vertex itself: see the band)
                e1 = dot3_exact(A[r1, 0], A[r1, 1], A[r1, 2], out[0], out[1], out[2], -b2[r1], ex)
                e2 = dot3_exact(A[r2, 0], A[r2, 1], A[r2, 2], out[0], out[1], out[2], -b2[r2], ex)
                if -0.5 * bt1 <= e1 <= bt1 and -0.5 * bt2 <= e2 <= bt2:
                    break
                out[f] -= (e1 * q2 - q1 * e2) / D
                out[g] -= (p1 * e2 - e1 * p2) / D
            # the multipliers from stationarity on the free components, (u_F - u_p,F) / sigma = A_F^T lam / sigma
            ef = math.ldexp(out[f], -e) - (wf0 if f == 0 else wf1)
            eg = math.ldexp(out[g], -e) - (wf2 if g == 2 else wf1)
            l1 = (ef * q2 - p2 * eg) / D
            l2 = (p1 * eg - ef * q1) / D
            tl = 1e-12 * max(s1, abs(ef), abs(eg)) * (abs(p1) + abs(q1) + abs(p2) + abs(q2)) / abs(D)
        else:
            a0, a1, a2, b0, b1_, b2_ = A[r1, 0], A[r1, 1], A[r1, 2], A[r2, 0], A[r2, 1], A[r2, 2]
            d0, d1, d2 = minor_exact(a1, b2_, a2, b1_, ex), minor_exact(a2, b0, a0, b2_, ex), \
                minor_exact(a0, b1_, a1, b0, ex)
            dd = d0 * d0 + d1 * d1 + d2 * d2
            na, nb = a0 * a0 + a1 * a1 + a2 * a2, b0 * b0 + b1_ * b1_ + b2_ * b2_
            if not dd > PIVOT_TOL * PIVOT_TOL * na * nb:
                return False
            fw = det3_exact(a0, a1, a2, b0, b1_, b2_, wf0, wf1, wf2, ex) / dd  # P_N w = fw d
            # the rows' min-norm point: c1 (b x d) + c2 (d x a), over |d|^2
            bd = (b1_ * d2 - b2_ * d1, b2_ * d0 - b0 * d2, b0 * d1 - b1_ * d0)
            da = (d1 * a2 - d2 * a1, d2 * a0 - d0 * a2, d0 * a1 - d1 * a0)
            dv = (d0, d1, d2)
            for j in range(3):
                out[j] = math.ldexp(fw * dv[j], e) + (c1 * bd[j] + c2 * da[j]) / dd
            for _ in range(4):  # Newton on the exactly computed residuals (to the vertex itself: see the band)
                e1 = dot3_exact(a0, a1, a2, out[0], out[1], out[2], -b2[r1], ex)
                e2 = dot3_exact(b0, b1_, b2_, out[0], out[1], out[2], -b2[r2], ex)
                if -0.5 * bt1 <= e1 <= bt1 and -0.5 * bt2 <= e2 <= bt2:
                    break
                for j in range(3):
                    out[j] -= (e1 * bd[j] + e2 * da[j]) / dd
            # the multipliers: lam / sigma = -G^-1 (A w - c / sigma), G the rows' Gram matrix (det G = |d|^2),
            # the residuals at u_p computed exactly
            t1 = dot3_exact(a0, a1, a2, wf0, wf1, wf2, -math.ldexp(c1, -e), ex)
            t2 = dot3_exact(b0, b1_, b2_, wf0, wf1, wf2, -math.ldexp(c2, -e), ex)
            ab = a0 * b0 + a1 * b1_ + a2 * b2_
            l1 = -(t1 * nb - t2 * ab) / dd
            l2 = -(t2 * na - t1 * ab) / dd
            tl = 1e-12 * (abs(t1) + abs(t2) + s1) * (na + nb + abs(ab)) / dd
        if not (math.isfinite(l1) and math.isfinite(l2) and l1 >= -tl and l2 >= -tl):
            return False
    for j in range(3):
        if side[j] == 0 and math.isfinite(out[j]):
            # a free component on its bound to within rounding (a degenerate vertex, the bound's multiplier 0):
            # onto the bound, the rows rechecked below at the point returned
            lo, hi = box[j], box[3 + j]
            if lo - 4.0 * np.spacing(abs(lo)) <= out[j] < lo:
                out[j] = lo
            elif hi < out[j] <= hi + 4.0 * np.spacing(abs(hi)):
                out[j] = hi
        if not (math.isfinite(out[j]) and box[j] <= out[j] <= box[3 + j]):
            return False  # (a free component beyond a bound: not this active set)
        if side[j] != 0:  # u - u_p - A_R^T lam = +mu e_j at the lower bound, -mu e_j at the upper, mu >= 0
            wj = wf0 if j == 0 else (wf1 if j == 1 else wf2)
            a2j = A[r2, j] if r2 >= 0 else 0.0
            gj = (math.ldexp(out[j], -e) - wj) - l1 * A[r1, j] - l2 * a2j
            tol = 1e-12 * max(s1, abs(wj), abs(l1 * A[r1, j]) + abs(l2 * a2j))
            if side[j] * gj > tol:
                return False
    if not rows_hold_work(A, b2, out, True, PRIMAL_TOL, ex):
        return False
    # each row of the set on its right side to within its band [-d_i, 2 d_i] (exact), at the point returned;
    # the moved rows outside the set hold to -d_i (moved_rows_in_band)
    if not -bt1 <= dot3_exact(A[r1, 0], A[r1, 1], A[r1, 2], out[0], out[1], out[2], -b2[r1], ex) <= 2.0 * bt1:
        return False
    if r2 >= 0 and not -bt2 <= dot3_exact(A[r2, 0], A[r2, 1], A[r2, 2], out[0], out[1], out[2], -b2[r2], ex) \
            <= 2.0 * bt2:
        return False
    return moved_rows_in_band(A, b, b2, enabled, out, inset, dl, -1.0, ex)

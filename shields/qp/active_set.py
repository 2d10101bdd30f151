"""The generic active-set QP: ``min |z - z_p|^2`` s.t. ``A z >= b`` (9 rows: 3 barrier rows, the box), certified.

The solver of :mod:`shields.qp`, below the rows (:mod:`shields.qp.rows`) and the relaxed QP
(:mod:`shields.qp.relaxed`), above the exact arithmetic (:mod:`shields.qp.exact`). It knows nothing
of barriers: it takes a normalised system and a point and returns the exact minimiser with its active set.

The Hessian is the identity and there are 3 variables, so the QP is solved exactly over active sets.
For a candidate set S the equality-constrained minimiser is ``z = z_p + A_S^T lam`` with
``(A_S A_S^T) lam = b_S - A_S z_p``; if it is primal feasible and ``lam >= 0`` it satisfies the KKT
conditions, and for a strictly convex QP that point is the unique optimum. Candidates come from a short
greedy active-set pass and then, if needed, from the table of all sets in order of size
(:func:`solve_enumerated`), so the answer is certified, never guessed. A set holding both bounds of one
coordinate is singular and never listed.

Numerics (any finite ``z_p``, up to 1.7e308). Written as above, the candidate ``z_p + A_S^T lam`` is a
difference of two numbers of the size of ``z_p`` that is O(1): from ``|z_p| ~ 1e10`` it cancels to
garbage, and so do the residuals ``A z_p - b`` a certificate would be taken on. Instead the problem is
scaled by ``sigma = 2^e >= max(1, |z_p|)`` (exact), each candidate is formed as ``z0 + P_N z_p`` (``z0``
the min-norm point of ``A_S z = b_S``, ``P_N`` the projector on the null space of ``A_S``), with the parts
``z_p`` multiplies (2x2 minors, 3x3 determinants, dot products) evaluated in exact arithmetic and rounded
once when ``|z_p| > 16``, and the multipliers' signs decided from such exact quantities too.
Feasibility is certified on the candidate itself, each residual relative to
``max(1, |b_i|, |A_i| |z|)``. The relaxed QP's slacks are eliminated, so it is the same 3-variable
computation with penalty terms (:func:`_evaluate_set`). :func:`rows_hold` rechecks an answer's rows.

Constraint index layout used for active sets: 0, 1, 2 are the barrier rows h1, h2, h3; 3 + j is
``u_j >= -u_max_j``; 6 + j is ``u_j <= u_max_j``.

A function whose name ends in ``_work`` takes its scratch (and its outputs) from the caller; the same name
without the suffix allocates them and calls it.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numba import njit

from shields.qp.exact import det3_exact, dot3_exact, minor_exact, safe_norm3
from slider_gym.jit import kernel

PRIMAL_TOL = 1e-9  # feasibility tolerance of a normalised row [m/s, rad/s]; in rows_hold x max(1, |b_i|, |A_i| |u|)
CERT_TOL = 1e-10  # the certificate's primal tolerance: tighter, so that clipping to the box cannot fail the recheck
DUAL_TOL = 1e-11  # tolerance on the sign of a multiplier, relative to the two terms it is the difference of
PIVOT_TOL = 1e-6  # a row within this sine of the span of the other rows of an active set makes the set singular
EXACT_EXPONENT = 4  # |u_p| > 2**EXACT_EXPONENT: the quantities u_p multiplies are evaluated in exact arithmetic
N_CONSTRAINTS = 9


def _active_set_table(max_size: int, need_any_of: tuple[int, ...] = (),
                      max_hard: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All non-singular-by-construction active sets of size <= max_size, by size.

    With ``need_any_of``, only sets holding at least one of those constraints, and
    at most ``max_hard`` of the others (the relaxed QP: rows 1, 2 carry their own
    slack, the other rows constrain only the 3 velocities).

    Returns ``(sets, sizes, first_of_size)``: ``sets`` is (K, max_size) int64 padded
    with -1, ``first_of_size[k]`` the index of the first set of size k (and
    ``first_of_size[max_size + 1] = K``).
    """
    rows = []
    starts = []
    for size in range(max_size + 1):
        starts.append(len(rows))
        for combo in itertools.combinations(range(N_CONSTRAINTS), size):
            if any(3 + j in combo and 6 + j in combo for j in range(3)):
                continue
            if need_any_of and not set(need_any_of) & set(combo):
                continue
            if need_any_of and len(set(combo) - set(need_any_of)) > max_hard:
                continue
            rows.append(list(combo) + [-1] * (max_size - size))
    starts.append(len(rows))
    sets = np.array(rows, dtype=np.int64).reshape(len(rows), max_size)
    sizes = np.array([sum(1 for v in r if v >= 0) for r in rows], dtype=np.int64)
    return sets, sizes, np.array(starts, dtype=np.int64)


# Sets of up to 3 constraints for the 3-variable QP.
SETS_3, SIZES_3, _ = _active_set_table(3)
# The relaxed QP has 5 variables (3 velocities + 2 slacks). It is solved only when
# the hard QP is infeasible, and then its optimum has a visual-lock row active
# (otherwise it would satisfy the hard QP), so only sets holding row 1 or 2 are tried,
# with at most 3 of the other rows (they constrain only the 3 velocities).
SETS_5, SIZES_5, _ = _active_set_table(5, need_any_of=(1, 2))


# ----------------------------------------------------------------- one active set
# _evaluate_set takes its data and work space packed into one float and one int
# array, allocated by the entry point: a kernel (slider_gym.jit) allocates
# nothing itself, and one array of each type keeps its argument list (and those of
# the solvers that call it with the same layout) short and fixed.
# Float layout, for m rows (offsets below): the rows a (m x 3), the scaled right
# sides bs, the row norms, rho (> 0 marks a soft row), w, Q (3 x 3), R (3 x 3), the
# candidate us, scratch (24) and the exact-arithmetic expansion (32).
# Int layout: members (5), hard rows (3), their positions (3), soft rows (5), their positions (5)
# (and, in solve_enumerated only, a saved set (5) and the slack column of each row).
@kernel
def _evaluate_set(F, I, m, s1, exact, k, full):
    """The equality-constrained minimiser on the active set ``I[:k]`` and its KKT residuals, in scaled form.

    Everything is in units of ``sigma = 1 / s1`` (a power of two): ``w = u_p / sigma``,
    ``bs = b / sigma``, and the candidate ``us = u / sigma`` is written to ``F``.
    Hard members H constrain u; soft members (``rho > 0``, the relaxed QP's
    lock rows with their slack eliminated) add ``rho (bs_i - a_i . u)^2``.

    The candidate is ``u = z0 + v``: ``z0`` the min-norm point of ``A_H u = b_H`` (QR
    of ``A_H^T``), and ``v`` in the null space of ``A_H``, driven by ``g = P_N w``. In
    exact arithmetic ``u = u_p + A^T lam``; that form cancels catastrophically for
    large u_p, this one does not: ``g`` is formed from the exact minors of
    ``(a, w)`` (|H| = 1) or the exact ``det[a1; a2; w]`` (|H| = 2), rounded once,
    so it has a small relative error however large u_p is. The multipliers of H
    are ``lam = R^-1 Q^T d - gamma``, ``d`` the moderate part of ``u - u_p``
    and ``gamma`` the coefficients of ``w`` on the rows (from the QR, or, where a
    sign is within reach of its rounding error, from Cramer's rule on exact
    determinants), so a multiplier's sign is decided from a difference of two
    accurate terms, and the tolerance is relative to those terms.

    ``full``: find the most violated row (the greedy pass) rather than stop at the
    first (the table).

    Returns ``(ok, worst_primal, row, worst_dual, position)``: ``ok`` is False
    for a singular (or numerically failed) set; ``worst_dual`` the smallest
    relative multiplier (``position`` its place in the set); if that is
    ``>= -DUAL_TOL``, ``worst_primal`` is the smallest relative residual
    ``(a_j . u - b_j) / max(1, |b_j|, |a_j| |u|)`` over the rows not in the set
    (``row`` its index, -1 if none), else ``-inf``.
    """
    BS, NRM, RHO, W, Q, RM, US, WK, EX = 3 * m, 4 * m, 5 * m, 6 * m, 6 * m + 3, 6 * m + 12, 6 * m + 21, \
        6 * m + 24, 6 * m + 48
    HARD, HPOS, SOFT, SPOS = 5, 8, 11, 16
    mask = 0
    h = 0
    ns = 0
    for i in range(k):
        r = I[i]
        mask |= 1 << r
        if F[RHO + r] > 0.0:
            I[SOFT + ns] = r
            I[SPOS + ns] = i
            ns += 1
        else:
            if h == 3 or not F[NRM + r] > 0.0:
                return False, 0.0, -1, 0.0, -1
            I[HARD + h] = r
            I[HPOS + h] = i
            h += 1
    # QR of A_H^T by modified Gram-Schmidt, a second pass where the first cancelled ("twice is enough").
    for j in range(h):
        r = I[HARD + j]
        v0, v1, v2 = F[3 * r], F[3 * r + 1], F[3 * r + 2]
        for l in range(j):
            F[RM + 3 * l + j] = 0.0
        nv = F[NRM + r]
        for _ in range(2):
            if j == 0:
                break
            for l in range(j):
                q0, q1, q2 = F[Q + l], F[Q + 3 + l], F[Q + 6 + l]
                c = q0 * v0 + q1 * v1 + q2 * v2
                F[RM + 3 * l + j] += c
                v0 -= c * q0
                v1 -= c * q1
                v2 -= c * q2
            nv0 = nv
            nv = safe_norm3(v0, v1, v2)
            if nv > 0.5 * nv0:
                break
        if not nv > PIVOT_TOL * F[NRM + r]:
            return False, 0.0, -1, 0.0, -1
        F[RM + 4 * j] = nv
        inv = 1.0 / nv
        F[Q + j] = v0 * inv
        F[Q + 3 + j] = v1 * inv
        F[Q + 6 + j] = v2 * inv
    w0, w1, w2 = F[W], F[W + 1], F[W + 2]
    # g = P_N w, without cancellation.
    n0 = n1 = n2 = 0.0
    if h == 0:
        g0, g1, g2 = w0, w1, w2
    elif h == 1:
        r = I[HARD]
        a0, a1, a2 = F[3 * r], F[3 * r + 1], F[3 * r + 2]
        if exact:
            ex = F[EX:EX + 32]
            c0 = minor_exact(a1, w2, a2, w1, ex)  # c = a x w
            c1 = minor_exact(a2, w0, a0, w2, ex)
            c2 = minor_exact(a0, w1, a1, w0, ex)
        else:
            c0 = a1 * w2 - a2 * w1
            c1 = a2 * w0 - a0 * w2
            c2 = a0 * w1 - a1 * w0
        inv = 1.0 / (a0 * a0 + a1 * a1 + a2 * a2)
        g0 = (c1 * a2 - c2 * a1) * inv  # (a x w) x a = |a|^2 P_N w
        g1 = (c2 * a0 - c0 * a2) * inv
        g2 = (c0 * a1 - c1 * a0) * inv
    elif h == 2:
        r, q = I[HARD], I[HARD + 1]
        a0, a1, a2, b0, b1, b2 = F[3 * r], F[3 * r + 1], F[3 * r + 2], F[3 * q], F[3 * q + 1], F[3 * q + 2]
        n0 = a1 * b2 - a2 * b1  # n = a1 x a2 spans the null space
        n1 = a2 * b0 - a0 * b2
        n2 = a0 * b1 - a1 * b0
        if exact:
            f = det3_exact(a0, a1, a2, b0, b1, b2, w0, w1, w2, F[EX:EX + 32])
        else:
            f = n0 * w0 + n1 * w1 + n2 * w2
        f /= n0 * n0 + n1 * n1 + n2 * n2
        g0, g1, g2 = f * n0, f * n1, f * n2
    else:
        g0 = g1 = g2 = 0.0
    # z0: R^T y = bs_H (forward substitution, y in scratch 0:3), z0 = Q y
    z0 = z1 = z2 = 0.0
    for j in range(h):
        acc = F[BS + I[HARD + j]]
        for l in range(j):
            acc -= F[RM + 3 * l + j] * F[WK + l]
        y = acc / F[RM + 4 * j]
        F[WK + j] = y
        z0 += y * F[Q + j]
        z1 += y * F[Q + 3 + j]
        z2 += y * F[Q + 6 + j]
    if ns > 0 and h < 3:
        # minimise |v - g|^2 + sum rho_i (r_i - pa_i . v)^2 over the null space, pa = P_N a_i:
        # (I + sum rho pa pa^T) v = g + sum rho r pa. K (lower triangle) in scratch 9:18, the right side in 18:21.
        K00 = K11 = K22 = 1.0
        K10 = K20 = K21 = 0.0
        r0, r1, r2 = g0, g1, g2
        for i in range(ns):
            r = I[SOFT + i]
            p0, p1, p2 = F[3 * r], F[3 * r + 1], F[3 * r + 2]
            for l in range(h):
                q0, q1, q2 = F[Q + l], F[Q + 3 + l], F[Q + 6 + l]
                c = q0 * p0 + q1 * p1 + q2 * p2
                p0 -= c * q0
                p1 -= c * q1
                p2 -= c * q2
            rh = F[RHO + r]
            rr = rh * (F[BS + r] - (F[3 * r] * z0 + F[3 * r + 1] * z1 + F[3 * r + 2] * z2))
            r0 += rr * p0
            r1 += rr * p1
            r2 += rr * p2
            K00 += rh * p0 * p0
            K11 += rh * p1 * p1
            K22 += rh * p2 * p2
            K10 += rh * p1 * p0
            K20 += rh * p2 * p0
            K21 += rh * p2 * p1
        # Cholesky (K >= I) and the two triangular solves
        L00 = math.sqrt(K00)
        L10 = K10 / L00
        L20 = K20 / L00
        L11 = math.sqrt(K11 - L10 * L10)
        L21 = (K21 - L20 * L10) / L11
        L22 = math.sqrt(K22 - L20 * L20 - L21 * L21)
        y0 = r0 / L00
        y1 = (r1 - L10 * y0) / L11
        y2 = (r2 - L20 * y0 - L21 * y1) / L22
        g2 = y2 / L22
        g1 = (y1 - L21 * g2) / L11
        g0 = (y0 - L10 * g1 - L20 * g2) / L00
    u0 = z0 + g0
    u1 = z1 + g1
    u2 = z2 + g2
    F[US], F[US + 1], F[US + 2] = u0, u1, u2
    if not (math.isfinite(u0) and math.isfinite(u1) and math.isfinite(u2)):
        return False, 0.0, -1, 0.0, -1

    # Dual feasibility first (cheap, and all a negative multiplier needs).
    worst_d = math.inf
    worst_pos = -1
    d0, d1, d2 = u0, u1, u2  # d = u - sum_soft lam_i a_i, the moderate part of u - u_p
    for i in range(ns):
        r = I[SOFT + i]
        a0, a1, a2 = F[3 * r], F[3 * r + 1], F[3 * r + 2]
        bsr = F[BS + r]
        lhs = a0 * u0 + a1 * u1 + a2 * u2
        lam = F[RHO + r] * (bsr - lhs)  # the soft row's multiplier; >= 0 iff the row is violated
        rel = (bsr - lhs) / (s1 + abs(bsr) + abs(lhs))
        if not rel >= worst_d:
            worst_d = rel if rel == rel else -math.inf
            worst_pos = I[SPOS + i]
        d0 -= lam * a0
        d1 -= lam * a1
        d2 -= lam * a2
    if h > 0:
        # lam_H = R^-1 Q^T d - gamma, gamma = (A_H^T)^+ w; t in scratch 3:6, gamma in 6:9
        for j in range(h):
            q0, q1, q2 = F[Q + j], F[Q + 3 + j], F[Q + 6 + j]
            F[WK + 3 + j] = q0 * d0 + q1 * d1 + q2 * d2
            F[WK + 6 + j] = q0 * w0 + q1 * w1 + q2 * w2
        for j in range(h - 1, -1, -1):
            acc = F[WK + 3 + j]
            acc2 = F[WK + 6 + j]
            for l in range(j + 1, h):
                rjl = F[RM + 3 * j + l]
                acc -= rjl * F[WK + 3 + l]
                acc2 -= rjl * F[WK + 6 + l]
            inv = 1.0 / F[RM + 4 * j]
            F[WK + 3 + j] = acc * inv
            F[WK + 6 + j] = acc2 * inv
        need = False
        if exact:
            # The QR values decide every sign unless a multiplier is within reach of their rounding
            # error (below eps |w| / min R_jj^2 times a small constant; 1e-13 leaves a margin of 50):
            # only then are the gammas recomputed from exact determinants.
            rmin = F[RM]
            for j in range(1, h):
                rmin = min(rmin, F[RM + 4 * j])
            err = 1e-13 * (abs(w0) + abs(w1) + abs(w2)) / (rmin * rmin)
            for j in range(h):
                t, gm = F[WK + 3 + j], F[WK + 6 + j]
                den = s1 + abs(t) + abs(gm)
                if not (abs(t - gm) >= 1e-6 * den and err <= 1e-7 * den):
                    need = True
        if need:
            # Cramer's rule on exact determinants: w = sum gamma_j a_j (+ gamma_3 n when |H| = 2)
            ex = F[EX:EX + 32]
            r = I[HARD]
            a0, a1, a2 = F[3 * r], F[3 * r + 1], F[3 * r + 2]
            if h == 1:
                F[WK + 6] = dot3_exact(a0, a1, a2, w0, w1, w2, 0.0, ex) / (a0 * a0 + a1 * a1 + a2 * a2)
            elif h == 2:
                q = I[HARD + 1]
                b0, b1, b2 = F[3 * q], F[3 * q + 1], F[3 * q + 2]
                den = det3_exact(a0, a1, a2, b0, b1, b2, n0, n1, n2, ex)
                F[WK + 6] = det3_exact(w0, w1, w2, b0, b1, b2, n0, n1, n2, ex) / den
                F[WK + 7] = det3_exact(a0, a1, a2, w0, w1, w2, n0, n1, n2, ex) / den
            else:
                q, p_ = I[HARD + 1], I[HARD + 2]
                b0, b1, b2 = F[3 * q], F[3 * q + 1], F[3 * q + 2]
                c0, c1, c2 = F[3 * p_], F[3 * p_ + 1], F[3 * p_ + 2]
                den = det3_exact(a0, a1, a2, b0, b1, b2, c0, c1, c2, ex)
                F[WK + 6] = det3_exact(w0, w1, w2, b0, b1, b2, c0, c1, c2, ex) / den
                F[WK + 7] = det3_exact(a0, a1, a2, w0, w1, w2, c0, c1, c2, ex) / den
                F[WK + 8] = det3_exact(a0, a1, a2, b0, b1, b2, w0, w1, w2, ex) / den
        for j in range(h):
            t, gm = F[WK + 3 + j], F[WK + 6 + j]
            rel = (t - gm) / (s1 + abs(t) + abs(gm))
            if not rel >= worst_d:
                worst_d = rel if rel == rel else -math.inf
                worst_pos = I[HPOS + j]
    if worst_d < -DUAL_TOL:
        return True, -math.inf, -1, worst_d, worst_pos

    # Primal feasibility on u itself, residuals relative to max(1, |b_j|, |a_j| |u|) (in scaled units, 1 -> s1).
    nu = safe_norm3(u0, u1, u2)
    worst_p = math.inf
    worst_row = -1
    for r in range(m):
        inset = (mask >> r) & 1
        if inset and F[RHO + r] > 0.0:
            continue
        bsr = F[BS + r]
        res = F[3 * r] * u0 + F[3 * r + 1] * u1 + F[3 * r + 2] * u2 - bsr
        scale = max(s1, abs(bsr), F[NRM + r] * nu)
        if inset:
            if not abs(res) <= CERT_TOL * scale:  # the equality solve failed
                return False, 0.0, -1, 0.0, -1
        elif not res >= -CERT_TOL * scale:  # violated (or NaN)
            if not full:
                return True, -math.inf, r, worst_d, worst_pos
            rel = res / scale
            if not rel >= worst_p:
                worst_p = rel if rel == rel else -math.inf
                worst_row = r
    return True, worst_p, worst_row, worst_d, worst_pos


@njit(cache=True)
def solve_enumerated(A, b, zp, n_sets, sets, sizes):
    """:func:`solve_enumerated_work` with its own work arrays; returns ``(found, z, active)``."""
    m = A.shape[0]
    F = np.empty(N_ENUM_WORK)
    I = np.empty(N_ENUM_IWORK, dtype=np.int64)
    z = np.empty(zp.shape[0])
    active = np.zeros(m, dtype=np.bool_)
    found = solve_enumerated_work(A, b, zp, n_sets, sets, sizes, F, I, z, active)
    return found, z, active


N_ENUM_WORK = 7 * N_CONSTRAINTS + 80
N_ENUM_IWORK = 26 + N_CONSTRAINTS
"""The sizes of :func:`solve_enumerated_work`'s float and integer work arrays."""


@kernel
def solve_enumerated_work(A, b, zp, n_sets, sets, sizes, F, I, z, active):
    """Exact minimiser of ``||z - zp||^2`` s.t. ``A z >= b``, certified by the KKT conditions, for any finite input.

    A point ``z = zp + A_S^T lam`` with ``lam >= 0`` that satisfies every constraint
    is the unique optimum (strictly convex QP). Candidate sets S come first from a
    short greedy active-set pass (add the most violated constraint, drop the most
    negative multiplier), then, if that has not certified a point, from the full
    table of sets in order of size, so the answer never depends on the heuristic.

    Numerics. The problem is solved in scaled form: ``sigma = 2^e >= max(1, |zp|)``
    (a power of two, so the scaling is exact), ``w = zp / sigma``. Each candidate
    is formed without the cancelling sum ``zp + A_S^T lam``, the quantities
    ``zp`` multiplies are evaluated exactly once ``sigma > 2**EXACT_EXPONENT``,
    primal feasibility is checked on the candidate itself with residuals
    relative to ``max(1, |b_i|, |A_i| |z|)`` (``CERT_TOL``), and each multiplier's
    sign relative to the terms it is the difference of (``DUAL_TOL``); see
    :func:`_evaluate_set`. No intermediate overflows: ``|w| <= 1``.

    Parameters
    ----------
    A : (9, n) float64, n = 3 or 5
        Constraint rows (rows of zeros with ``b = -1`` are disabled constraints).
        With n = 5 (the relaxed QP) columns 3 and 4 are slacks: a row with a
        nonzero entry ``c`` there (at most one per row and per column) is a soft
        row ``a . u + c t >= b``, every other row must be zero in those columns.
    b : (9,) float64
        Right-hand sides.
    zp : (n,) float64
        The point to project (any finite values).
    n_sets : int
        How many sets of the table to try (the table is ordered by size).
    sets, sizes : the table from :func:`_active_set_table`.
    F, I : (N_ENUM_WORK,) float64 and (N_ENUM_IWORK,) int64 work arrays.
    z : (n,) float64, written
        The minimiser (``zp`` if not found).
    active : (9,) bool, written
        The active set of the minimiser.

    Returns
    -------
    found : bool
        False if no KKT point exists among the sets tried (the QP is infeasible).

    It allocates nothing and touches no reference counts (a :func:`slider_gym.jit.kernel`, as the
    shield's other inner functions, with their scratch passed down from
    :func:`project_one`): in numba each array argument and view otherwise costs an
    atomic increment and decrement, a large share of a projection's time (the performance
    page of the documentation has the figure).
    """
    n = zp.shape[0]
    m = A.shape[0]
    big = 0.0
    for j in range(n):
        big = max(big, abs(zp[j]))
    e = 0
    if big > 1.0:
        e = math.frexp(big)[1]  # big / 2^e in [0.5, 1)
    s1 = math.ldexp(1.0, -e)
    exact = e > EXACT_EXPONENT
    BS, NRM, RHO, W, US = 3 * m, 4 * m, 5 * m, 6 * m, 6 * m + 21
    SAVED, COL, COEF = 21, 26, 6 * m + 80  # solve_enumerated's own parts of the work arrays
    for j in range(3):
        F[W + j] = math.ldexp(zp[j], -e) if e else zp[j]
    for r in range(m):
        a0, a1, a2 = A[r, 0], A[r, 1], A[r, 2]
        F[3 * r], F[3 * r + 1], F[3 * r + 2] = a0, a1, a2
        F[NRM + r] = safe_norm3(a0, a1, a2)
        F[RHO + r] = 0.0
        I[COL + r] = -1
        br = b[r]
        for c in range(3, n):
            if A[r, c] != 0.0:
                I[COL + r] = c
                F[COEF + r] = A[r, c]
                F[RHO + r] = 1.0 / (A[r, c] * A[r, c])
                br = b[r] - A[r, c] * zp[c]  # the row in t - zp_t
        F[BS + r] = math.ldexp(br, -e) if e else br
    for j in range(n):
        z[j] = zp[j]
    for r in range(m):
        active[r] = False

    # One loop, one call site: the greedy pass, then the table. Greedy: drop the most negative
    # multiplier, else add the most violated row; if that makes the set singular (a 4th hard row, or
    # one in the span of the others), exchange it for one of the others (the first exchange whose
    # multipliers are all >= 0 is kept).
    found = False
    greedy = True
    swapping = False
    just_added = False
    steps = 0
    nxt = 0
    k = 0
    kb = 0
    sj = 0
    while True:
        if not greedy:
            while nxt < n_sets and sizes[nxt] > n:
                nxt += 1
            if nxt == n_sets:
                break
            k = sizes[nxt]
            for i in range(k):
                I[i] = sets[nxt, i]
            nxt += 1
        ok, wp, wr, wd, wpos = _evaluate_set(F, I, m, s1, exact, k, greedy)
        if not greedy:
            if ok and wd >= -DUAL_TOL and wp >= -CERT_TOL:
                found = True
                break
            continue
        steps += 1
        if steps > 4 * m:
            greedy = False
            continue
        if swapping:
            if not (ok and wd >= -DUAL_TOL):
                sj += 1
                if sj > kb - 2:
                    greedy = False
                    continue
                k = 0
                for i in range(kb):
                    if i != sj:
                        I[k] = I[SAVED + i]
                        k += 1
                continue
            swapping = False
        if ok:
            if wd < -DUAL_TOL:  # drop the most negative multiplier
                for i in range(wpos, k - 1):
                    I[i] = I[i + 1]
                k -= 1
                just_added = False
                continue
            if wp >= -CERT_TOL:
                found = True
                break
            if k < 5 and wr >= 0:  # add the most violated row
                I[k] = wr
                k += 1
                just_added = True
                continue
        elif just_added and k >= 2:  # exchange the row just added for one of the others
            kb = k
            for i in range(kb):
                I[SAVED + i] = I[i]
            sj = 0
            k = 0
            for i in range(1, kb):
                I[k] = I[SAVED + i]
                k += 1
            swapping = True
            just_added = False
            continue
        greedy = False
    if not found:
        return False
    us0, us1, us2 = F[US], F[US + 1], F[US + 2]
    z[0] = math.ldexp(us0, e) if e else us0
    z[1] = math.ldexp(us1, e) if e else us1
    z[2] = math.ldexp(us2, e) if e else us2
    for i in range(k):
        r = I[i]
        active[r] = True
        c = I[COL + r]
        if c >= 0:  # t = zp_t + (b - a . u) / coef
            t = (F[BS + r] - (A[r, 0] * us0 + A[r, 1] * us1 + A[r, 2] * us2)) / F[COEF + r]
            z[c] = zp[c] + (math.ldexp(t, e) if e else t)
    return True


@kernel
def policy_feasible_work(A, b, zp, z, active):
    """:func:`solve_enumerated_work`'s first candidate alone, for a 3-variable QP with ``|zp| <= 1``: whether
    ``zp`` itself (the empty active set) is certified feasible, with the same arithmetic as the solver's first
    step (:func:`_evaluate_set` on the empty set, unscaled: ``sigma = 1``). If so, ``z`` and ``active`` are
    what :func:`solve_enumerated_work` writes (``z = 0.0 + zp``, no active row) and it returns True; at the first
    row that fails the solver's test it returns False, having written nothing (the solver is then called, and
    takes the same first step again). The shield's hard QP calls it first: it costs a few row tests where the
    proposed action is infeasible, and saves the solver's setup where it is certified."""
    big = 0.0
    for j in range(3):
        big = max(big, abs(zp[j]))
    if not big <= 1.0:
        return False
    u0, u1, u2 = 0.0 + zp[0], 0.0 + zp[1], 0.0 + zp[2]  # z0 + g, z0 = 0 (as the solver forms it)
    if not (math.isfinite(u0) and math.isfinite(u1) and math.isfinite(u2)):
        return False
    nu = safe_norm3(u0, u1, u2)
    for r in range(A.shape[0]):
        a0, a1, a2 = A[r, 0], A[r, 1], A[r, 2]
        bsr = b[r]
        res = a0 * u0 + a1 * u1 + a2 * u2 - bsr
        if not res >= -CERT_TOL * max(1.0, abs(bsr), safe_norm3(a0, a1, a2) * nu):
            return False  # (the solver decides this case, to the last rounding of its relative residual)
    z[0], z[1], z[2] = u0, u1, u2
    for r in range(A.shape[0]):
        active[r] = False
    return True


@njit(cache=True)
def rows_hold(A, b, u, lock_rows, tol):
    """:func:`rows_hold_work` with its own scratch."""
    return rows_hold_work(A, b, u, lock_rows, tol, np.empty(8))


@kernel
def rows_hold_work(A, b, u, lock_rows, tol, ex):
    """Recheck of an answer: whether ``u`` satisfies row 0, the box rows 3-8 and, with
    ``lock_rows``, rows 1 and 2 of the normalised system ``A[:, :3] u >= b``.

    A row holds if ``A_i . u - b_i >= -tol max(1, |b_i|, |A_i| |u|)`` (the shield
    uses ``tol = PRIMAL_TOL``). The residual is decided in floating point when its
    rounding error bound is clear of the threshold and otherwise computed exactly,
    so the recheck is not itself subject to cancellation. NaN anywhere fails it.
    ``ex`` (8,) is scratch for the exact residual.
    """
    nu = safe_norm3(u[0], u[1], u[2])
    if not math.isfinite(nu):
        return False
    for i in range(A.shape[0]):
        if (i == 1 or i == 2) and not lock_rows:
            continue
        a0, a1, a2 = A[i, 0], A[i, 1], A[i, 2]
        p0, p1, p2 = a0 * u[0], a1 * u[1], a2 * u[2]
        r = p0 + p1 + p2 - b[i]
        thr = tol * max(1.0, abs(b[i]), safe_norm3(a0, a1, a2) * nu)
        err = 5e-16 * (abs(p0) + abs(p1) + abs(p2) + abs(b[i]))  # >= the rounding error of r
        if r - err >= -thr:
            continue
        if not r + err >= -thr:
            return False
        if not dot3_exact(a0, a1, a2, u[0], u[1], u[2], -b[i], ex) >= -thr:
            return False
    return True

"""The shield's quadratic program (equation ``opt-1``), exact and compiled, with its modes and ladder.

For a state estimate ``x`` and a proposed inertial velocity ``u_p`` the shield solves

    minimize    ||u - u_p||^2                           over u = (vbar_x, vbar_y, w_z)
    subject to  G_i . u >= rb_i,   i = 1, 2, 3           (the barrier rows of a mode, :func:`mode_rows`)
                -box <= u <= box

With the config's ``margin = 0`` the rows are the paper's, ``grad h_i . u >= -k_i alpha(h_i)``,
and the box is U: exactly the paper's QP. With the derived margin (``margin >= 1``) they
are the rows of :mod:`shields.margins` (second-order barriers matched to the lag, a
bound on one period's change, the declared uncertainty) and the box is U limited
near the port (``docs/safety.md`` derives it all). Each row is divided by ``|G_i|``
(same feasible set, better conditioning).

The Hessian is the identity and there are 3 variables, so the QP is solved
exactly over active sets. For a candidate set S the equality-constrained
minimiser is ``u = u_p + A_S^T lam`` with ``(A_S A_S^T) lam = b_S - A_S u_p``; if it
is primal feasible and ``lam >= 0`` it satisfies the KKT conditions, and for a
strictly convex QP that point is the unique optimum. Candidates come from a short
greedy active-set pass and then, if needed, from the table of all sets in order
of size (:func:`solve_enumerated`), so the answer is certified, never guessed.
A set holding both bounds of one coordinate is singular and never listed.

Numerics (any finite ``u_p``, up to 1.7e308). Written as above, the candidate
``u_p + A_S^T lam`` is a difference of two numbers of the size of ``u_p`` that is
O(1): from ``|u_p| ~ 1e10`` it cancels to garbage, and so do the residuals
``A u_p - b`` a certificate would be taken on. Instead the problem is scaled by
``sigma = 2^e >= max(1, |u_p|)`` (exact), each candidate is formed as
``z0 + P_N u_p`` (``z0`` the min-norm point of ``A_S u = b_S``, ``P_N`` the projector
on the null space of ``A_S``), with the parts ``u_p`` multiplies (2x2 minors, 3x3
determinants, dot products) evaluated in exact arithmetic and rounded once when
``|u_p| > 16``, and the multipliers' signs decided from such exact quantities too.
Feasibility is certified on the candidate itself, each residual relative to
``max(1, |b_i|, |A_i| |u|)``. The relaxed QP's slacks are eliminated, so it is the
same 3-variable computation with penalty terms (:func:`_evaluate_set`). Before
an answer is labelled ``optimal`` or ``relaxed``, :func:`project_one` rechecks
its hard rows at the returned (clipped) ``u`` (:func:`rows_hold`); an answer
that fails is not labelled. tests/test_qp_numerics.py checks the answers
against the exact optimum in rational arithmetic, CLARABEL and daqp.

Modes and ladder, decided in :func:`project_one` (``docs/safety.md``, "The capture rule"):

- modes: ``KEEPOUT`` (rows h1, h2, h3) and, with the derived margin where the Slider
  may be inside the capture disk, ``CAPTURE`` (the disk's row, the lock rows off);
  each mode whose set certainly holds the true state is a candidate, and the
  answer closest to ``u_p`` wins;
- ``optimal``: a candidate's hard QP (rechecked: all rows hold);
- ``relaxed``: no hard QP is feasible (the port is far out of view; docs/errata.md,
  point 8): the keep-out mode's lock rows are relaxed lexicographically, first their
  least violation, then the closest ``u`` to ``u_p`` (:func:`_solve_mode`); the
  cardioid row and the box stay hard (rechecked);
- ``fallback``: even the cardioid (or the capture disk's) row is infeasible in the
  box, or an answer failed its recheck. The action is ``box * sign(G_0)``, the
  action that does most for that row.

Constraint index layout used for active sets: 0, 1, 2 are the barrier rows
h1, h2, h3; 3 + j is ``u_j >= -u_max_j``; 6 + j is ``u_j <= u_max_j``.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numba import njit, prange

from shields import margins
from slider_gym.barriers import WRAP_DIRECT, barrier_kernel, wrap_heading
from slider_gym.jit import kernel

OPTIMAL, RELAXED, FALLBACK = 0, 1, 2
STATUS_NAMES = ("optimal", "relaxed", "fallback")
ALPHA_CODES = margins.ALPHA_CODES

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


@njit(cache=True, inline="always")
def norm3(x, y, z):
    """Euclidean norm of (x, y, z) without underflow or overflow of the squares."""
    m = max(abs(x), abs(y), abs(z))
    if m == 0.0 or not math.isfinite(m):
        return m
    x, y, z = x / m, y / m, z / m
    return m * math.sqrt(x * x + y * y + z * z)


@njit(cache=True, inline="always")
def _safe_norm3(x, y, z):
    """:func:`norm3`, with one square root and no division when the squares neither under- nor overflow."""
    s = x * x + y * y + z * z
    if 1e-280 < s < 1e280:
        return math.sqrt(s)
    return norm3(x, y, z)


@njit(cache=True)
def all_finite(x):
    """Whether every entry of the 1-D array ``x`` is finite (cheaper than numpy for small arrays)."""
    for v in x:
        if not math.isfinite(v):
            return False
    return True


# ----------------------------------------------------------------- exact arithmetic
# Error-free transformations (Dekker, Knuth) and Shewchuk's expansions: a sum of
# products of doubles is accumulated exactly as a non-overlapping expansion and
# rounded once. Valid for factors below 2**996 in magnitude (no overflow in the
# split); the solver only passes scaled data (normalised rows, |w| <= 1, cross
# products of rows: |entries| <= 2). Underflow costs at most a few multiples of
# 2**-1074 absolute in the scaled units, i.e. below 1e-15 in u at any scale.
_SPLITTER = 134217729.0  # 2**27 + 1


@njit(cache=True, inline="always")
def _two_sum(a, b):
    """``s + e == a + b`` exactly, ``s = fl(a + b)``."""
    s = a + b
    bv = s - a
    return s, (a - (s - bv)) + (b - bv)


@njit(cache=True, inline="always")
def _two_prod(a, b):
    """``p + e == a * b`` exactly (barring underflow), ``p = fl(a * b)``."""
    p = a * b
    t = _SPLITTER * a
    ah = t - (t - a)
    al = a - ah
    t = _SPLITTER * b
    bh = t - (t - b)
    bl = b - bh
    return p, ((ah * bh - p) + ah * bl + al * bh) + al * bl


@kernel
def _grow(ex, m, x):
    """Add ``x`` to the non-overlapping expansion ``ex[:m]`` exactly (Grow-Expansion, zeros dropped); new length."""
    if x == 0.0:
        return m
    q = x
    k = 0
    for i in range(m):
        q, hh = _two_sum(q, ex[i])
        if hh != 0.0:
            ex[k] = hh
            k += 1
    if q != 0.0:
        ex[k] = q
        k += 1
    return k


@kernel
def _add_prod(ex, m, x, y):
    p, q = _two_prod(x, y)
    return _grow(ex, _grow(ex, m, q), p)


@kernel
def _add_triple(ex, m, x, y, z):
    p, q = _two_prod(y, z)
    return _add_prod(ex, _add_prod(ex, m, x, q), x, p)


@kernel
def _estimate(ex, m):
    """The expansion ``ex[:m]`` rounded: its components summed from the smallest."""
    s = 0.0
    for i in range(m):
        s += ex[i]
    return s


@kernel
def _dot3_exact(x0, x1, x2, y0, y1, y2, c, ex):
    """``x . y + c`` computed exactly and rounded once (``ex``: room for 7 components)."""
    m = _grow(ex, 0, c)
    m = _add_prod(ex, m, x0, y0)
    m = _add_prod(ex, m, x1, y1)
    m = _add_prod(ex, m, x2, y2)
    return _estimate(ex, m)


@kernel
def _det3_exact(r0, r1, r2, s0, s1, s2, t0, t1, t2, ex):
    """``det[r; s; t]`` computed exactly and rounded once (``ex``: room for 24 components)."""
    m = _add_triple(ex, 0, r0, s1, t2)
    m = _add_triple(ex, m, -r0, s2, t1)
    m = _add_triple(ex, m, r1, s2, t0)
    m = _add_triple(ex, m, -r1, s0, t2)
    m = _add_triple(ex, m, r2, s0, t1)
    m = _add_triple(ex, m, -r2, s1, t0)
    return _estimate(ex, m)


@kernel
def _minor_exact(x, y, u, v, ex):
    """``x y - u v`` computed exactly and rounded once."""
    return _estimate(ex, _add_prod(ex, _add_prod(ex, 0, x, y), -u, v))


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
            nv = _safe_norm3(v0, v1, v2)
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
            c0 = _minor_exact(a1, w2, a2, w1, ex)  # c = a x w
            c1 = _minor_exact(a2, w0, a0, w2, ex)
            c2 = _minor_exact(a0, w1, a1, w0, ex)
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
            f = _det3_exact(a0, a1, a2, b0, b1, b2, w0, w1, w2, F[EX:EX + 32])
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
                F[WK + 6] = _dot3_exact(a0, a1, a2, w0, w1, w2, 0.0, ex) / (a0 * a0 + a1 * a1 + a2 * a2)
            elif h == 2:
                q = I[HARD + 1]
                b0, b1, b2 = F[3 * q], F[3 * q + 1], F[3 * q + 2]
                den = _det3_exact(a0, a1, a2, b0, b1, b2, n0, n1, n2, ex)
                F[WK + 6] = _det3_exact(w0, w1, w2, b0, b1, b2, n0, n1, n2, ex) / den
                F[WK + 7] = _det3_exact(a0, a1, a2, w0, w1, w2, n0, n1, n2, ex) / den
            else:
                q, p_ = I[HARD + 1], I[HARD + 2]
                b0, b1, b2 = F[3 * q], F[3 * q + 1], F[3 * q + 2]
                c0, c1, c2 = F[3 * p_], F[3 * p_ + 1], F[3 * p_ + 2]
                den = _det3_exact(a0, a1, a2, b0, b1, b2, c0, c1, c2, ex)
                F[WK + 6] = _det3_exact(w0, w1, w2, b0, b1, b2, c0, c1, c2, ex) / den
                F[WK + 7] = _det3_exact(a0, a1, a2, w0, w1, w2, c0, c1, c2, ex) / den
                F[WK + 8] = _det3_exact(a0, a1, a2, b0, b1, b2, w0, w1, w2, ex) / den
        for j in range(h):
            t, gm = F[WK + 3 + j], F[WK + 6 + j]
            rel = (t - gm) / (s1 + abs(t) + abs(gm))
            if not rel >= worst_d:
                worst_d = rel if rel == rel else -math.inf
                worst_pos = I[HPOS + j]
    if worst_d < -DUAL_TOL:
        return True, -math.inf, -1, worst_d, worst_pos

    # Primal feasibility on u itself, residuals relative to max(1, |b_j|, |a_j| |u|) (in scaled units, 1 -> s1).
    nu = _safe_norm3(u0, u1, u2)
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
    """:func:`solve_enumerated_ws` with its own work arrays; returns ``(found, z, active)``."""
    m = A.shape[0]
    F = np.empty(N_ENUM_WORK)
    I = np.empty(N_ENUM_IWORK, dtype=np.int64)
    z = np.empty(zp.shape[0])
    active = np.zeros(m, dtype=np.bool_)
    found = solve_enumerated_ws(A, b, zp, n_sets, sets, sizes, F, I, z, active)
    return found, z, active


N_ENUM_WORK = 7 * N_CONSTRAINTS + 80
N_ENUM_IWORK = 26 + N_CONSTRAINTS
"""The sizes of :func:`solve_enumerated_ws`'s float and integer work arrays."""


@kernel
def solve_enumerated_ws(A, b, zp, n_sets, sets, sizes, F, I, z, active):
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
        F[NRM + r] = _safe_norm3(a0, a1, a2)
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


@njit(cache=True)
def rows_hold(A, b, u, lock_rows, tol):
    """:func:`rows_hold_ex` with its own scratch."""
    return rows_hold_ex(A, b, u, lock_rows, tol, np.empty(8))


@kernel
def rows_hold_ex(A, b, u, lock_rows, tol, ex):
    """Recheck of an answer: whether ``u`` satisfies row 0, the box rows 3-8 and, with
    ``lock_rows``, rows 1 and 2 of the normalised system ``A[:, :3] u >= b``.

    A row holds if ``A_i . u - b_i >= -tol max(1, |b_i|, |A_i| |u|)`` (the shield
    uses ``tol = PRIMAL_TOL``). The residual is decided in floating point when its
    rounding error bound is clear of the threshold and otherwise computed exactly,
    so the recheck is not itself subject to cancellation. NaN anywhere fails it.
    ``ex`` (8,) is scratch for the exact residual.
    """
    nu = _safe_norm3(u[0], u[1], u[2])
    if not math.isfinite(nu):
        return False
    for i in range(A.shape[0]):
        if (i == 1 or i == 2) and not lock_rows:
            continue
        a0, a1, a2 = A[i, 0], A[i, 1], A[i, 2]
        p0, p1, p2 = a0 * u[0], a1 * u[1], a2 * u[2]
        r = p0 + p1 + p2 - b[i]
        thr = tol * max(1.0, abs(b[i]), _safe_norm3(a0, a1, a2) * nu)
        err = 5e-16 * (abs(p0) + abs(p1) + abs(p2) + abs(b[i]))  # >= the rounding error of r
        if r - err >= -thr:
            continue
        if not r + err >= -thr:
            return False
        if not _dot3_exact(a0, a1, a2, u[0], u[1], u[2], -b[i], ex) >= -thr:
            return False
    return True


KEEPOUT, CAPTURE = 0, 1
MODE_NAMES = ("keepout", "capture")
OB_B1, OB_B2, OB_B3, OB_LOCK_CERT, OB_TV, OB_MEMORY = range(6)
N_OUTB = 6
"""Layout of ``project_one``'s ``out_b``: the second-order barriers, the lock certificate at the config's
``theta_v`` (1.0 / 0.0), the half-angle the rows used [rad], and the certificate memory for the next period."""
MEM_KEEPOUT, MEM_LOCK, MEM_CAPTURE = 1, 2, 4
"""Bits of the certificate memory: which sets the true state is known to be in at the next sample, because
their rows held, certified, over the period just projected (``docs/safety.md``, "The capture rule")."""
MEM_ALL = MEM_KEEPOUT | MEM_LOCK | MEM_CAPTURE
""":attr:`shields.ShieldResult.memory` is an integer in ``[0, MEM_ALL]``."""
AUTO_LOCK = -1.0
"""Pass as ``tv`` to let :func:`project_one` choose the half-angle (the finite-time lock mode)."""


@kernel
def mode_box(mode, state, port, sp, box, pb, rel):
    """The box of one mode (``box`` (6,), lower bounds then upper), and with the derived margin one period's
    reachable set for it (``pb`` (9,), ``rel`` (4,): :func:`shields.margins.period_box_bounds`), the same for
    the three rows of the mode."""
    umax = (sp[margins.P_UMAX_X], sp[margins.P_UMAX_Y], sp[margins.P_UMAX_W])
    for j in range(3):
        box[j], box[3 + j] = -umax[j], umax[j]
    if sp[margins.P_MARGIN] > 0.0:
        # the port speed limit: kappa |r| outside the capture disk, kappa rho_c inside it (continuous at its edge),
        # around the port's own velocity
        rx, ry = state[0] - port[0], state[1] - port[1]
        dist = margins.hyp(rx, ry) if mode == KEEPOUT else sp[margins.P_CAPTURE]
        lim = sp[margins.P_KAPPA] * dist
        for j in range(2):
            box[j] = max(-umax[j], port[2 + j] - lim)
            box[3 + j] = min(umax[j], port[2 + j] + lim)
        # one period's reachable set: the same for the three rows of this box
        margins.period_box_bounds(state, port, box, sp, pb, rel)


@njit(cache=True)
def mode_rows(mode, state, port, tv, sp, G, rb, box, hv, bv, dh, db, ok, first=0):
    """:func:`mode_rows_work` with its own scratch; ``first = 1`` recomputes everything but row 0 (the box
    and the period's bounds too)."""
    work = np.empty(N_ROW_WORK)
    if first > 0:
        mode_rows_work(mode, state, port, tv, sp, G, rb, box, hv, bv, dh, db, ok, 0, work, 1)
    mode_rows_work(mode, state, port, tv, sp, G, rb, box, hv, bv, dh, db, ok, first, work, 0)
    return True


N_ROW_WORK = 31
"""The size of :func:`mode_rows_work`'s scratch."""


@kernel
def mode_rows_work(mode, state, port, tv, sp, G, rb, box, hv, bv, dh, db, ok, first, work, only_bounds):
    """The barrier rows and the box of one mode, at the state estimate ``state`` and the port ``port``
    (4,) ``(p_x, p_y, v_x, v_y)`` [m, m/s] (:data:`shields.margins.NO_PORT` for the paper's fixed port).

    ``KEEPOUT``: rows h1, h2, h3 (:func:`shields.margins.derived_row`), and with the
    derived margin the box U limited near the port: each translational component
    within ``port_speed_gain * |r|`` of the port's velocity (``r`` relative to the port).
    ``CAPTURE`` (derived margin only): row 0 is the capture disk, rows 1, 2 are off,
    the box is limited to ``port_speed_gain * rho_c`` (the keep-out box's limit at the
    disk's edge).

    With ``margin = 0`` (the paper's QP) ``KEEPOUT`` has the paper's rows and the box
    U, and inside the capture radius the two lock rows are off (the paper: the lock
    need not be considered once the port is reached; their gradients are singular
    there).

    Fills ``G`` (3, 3) and ``rb`` (3,) (a row that is off has ``G_i = 0``, ``rb_i =
    -inf``), ``box`` (6,) (the lower bounds of ``u``, then the upper ones), and per row
    the barrier value ``hv``, its second-order form ``bv``, and the estimate-error
    bounds ``dh``, ``db``, and whether it is defined, ``ok``.

    ``work`` (``N_ROW_WORK``,) is scratch that keeps the period's bounds between calls: with ``first = 1``
    only the rows from 1 on are (re)computed (the lock rows at another half-angle; row 0, the box and the
    period's bounds do not depend on it), from the bounds a previous call with ``first = 0`` left in
    ``work`` for the same state, port and mode. With ``only_bounds`` only the box and those bounds.
    """
    margin = sp[margins.P_MARGIN]
    # scratch: the margin's terms, a gradient, the period's bounds, the barrier's local form
    diag, g, pb, rel, loc = work[0:8], work[8:11], work[11:20], work[20:24], work[24:31]
    rx, ry = state[0] - port[0], state[1] - port[1]
    if first == 0:
        mode_box(mode, state, port, sp, box, pb, rel)
    if only_bounds:
        return True
    kinds = (margins.CARDIOID, margins.LOCK_LEFT, margins.LOCK_RIGHT)
    for i in range(first, 3):
        if mode == CAPTURE and i > 0:
            ok[i] = False
        else:
            kind = kinds[i] if mode == KEEPOUT else margins.DISK
            b, h, bval, dhi, dbi, oki = margins.row_with_bounds(kind, state, port, tv, box, sp, pb, rel, g, diag, loc)
            ok[i] = oki
            hv[i], bv[i], dh[i], db[i] = h, bval, dhi, dbi
            if oki:
                G[i, 0], G[i, 1], G[i, 2] = g[0], g[1], g[2]
                rb[i] = b
        if not ok[i]:
            G[i, 0] = G[i, 1] = G[i, 2] = 0.0
            rb[i] = -np.inf
            if mode == CAPTURE and i > 0:
                hv[i] = bv[i] = np.nan
                dh[i] = db[i] = np.inf
            elif i > 0:  # a lock row undefined at the port: its value is (psi = 0 there), its B is not
                h1_, h2_, h3_, _, _, _, _, _ = barrier_kernel(rx, ry, state[2], sp[margins.P_A], tv)
                hv[i] = h2_ if i == 1 else h3_
                bv[i] = np.nan
                dh[i] = db[i] = np.inf
    if mode == KEEPOUT and margin == 0.0:
        cap = sp[margins.P_CAPTURE]
        if rx * rx + ry * ry <= cap * cap:
            for i in range(1, 3):
                G[i, 0] = G[i, 1] = G[i, 2] = 0.0
                rb[i] = -np.inf
                ok[i] = False
    return True


@njit(cache=True)
def normalized_rows(G, rb, box, A, b):
    """:func:`normalized_rows_into`; returns which barrier rows are enabled (3,) bool."""
    enabled = np.zeros(3, dtype=np.bool_)
    normalized_rows_into(G, rb, box, A, b, enabled)
    return enabled


@kernel
def normalized_rows_into(G, rb, box, A, b, enabled):
    """Fill the 9-constraint system ``A[:, :3] u >= b`` from the barrier rows and the box.

    Rows 0-2 are ``G_i / |G_i| . u >= rb_i / |G_i|``; a row that is off (``rb_i =
    -inf``) or has a zero gradient and ``rb_i <= 0`` becomes ``0 . u >= -1``, always
    satisfied and never active; a zero gradient with ``rb_i > 0`` becomes ``0 . u >= 1``,
    which no command satisfies. Rows 3-8 are the box ``box[:3] <= u <= box[3:]``. Writes which barrier
    rows are enabled into ``enabled`` (3,) bool.
    """
    for i in range(3):
        enabled[i] = False
        nrm = norm3(G[i, 0], G[i, 1], G[i, 2])
        for j in range(3):
            A[i, j] = 0.0
        if nrm > 0.0 and rb[i] > -np.inf:
            enabled[i] = True
            for j in range(3):
                A[i, j] = G[i, j] / nrm
            b[i] = rb[i] / nrm
        elif nrm == 0.0 and rb[i] > 0.0:
            # a zero gradient that must be raised (e.g. the cusp, or the capture disk's centre, moving):
            # no command can, so the row is infeasible: 0 . u >= 1, never reachable
            enabled[i] = True
            b[i] = 1.0
        else:
            b[i] = -1.0
    for j in range(3):
        A[3 + j, j] = 1.0
        b[3 + j] = box[j]
        A[6 + j, j] = -1.0
        b[6 + j] = -box[3 + j]


@kernel
def row_reachable(A, b, i, box):
    """Whether some u in the box (``box[:3] <= u <= box[3:]``) satisfies normalised row ``i`` alone."""
    reach = 0.0
    for j in range(3):
        reach += max(A[i, j] * box[j], A[i, j] * box[3 + j])
    return reach >= b[i] - PRIMAL_TOL


@kernel
def fallback_action(G, box, out_u):
    """The box's corner along ``sign(G_0)``: the box action that does most for row 0 (the cardioid, or the
    capture disk). A component below ``1e-9 |G_0|`` counts as zero (round-off, e.g. on
    the symmetry axis, must not pick a side) and takes the box's middle (the yaw rate is 0
    when row 0 ignores it).
    """
    nrm = norm3(G[0, 0], G[0, 1], G[0, 2])
    for j in range(3):
        g = G[0, j]
        if abs(g) <= 1e-9 * nrm:
            out_u[j] = 0.5 * (box[j] + box[3 + j])  # the box's middle: 0, or the port's velocity near a moving port
        else:
            out_u[j] = box[3 + j] if g > 0.0 else box[j]


@kernel
def row_violation(G, rb, u, out_slack):
    """``rb_i - G_i . u`` where positive, per barrier row, in the row's own units.

    Zero for satisfied rows and rows that are off; round-off below the solver's
    tolerance (``PRIMAL_TOL * |G_i|``) counts as satisfied.
    """
    for i in range(3):
        lhs = G[i, 0] * u[0] + G[i, 1] * u[1] + G[i, 2] * u[2]
        nrm = norm3(G[i, 0], G[i, 1], G[i, 2])
        v = rb[i] - lhs if rb[i] > -np.inf else 0.0
        out_slack[i] = v if v > PRIMAL_TOL * nrm else 0.0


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
        found = solve_enumerated_ws(A[:, :3], b, u_p, SETS_3.shape[0], SETS_3, SIZES_3, F, I, z[:3], act)
        if found:
            for j in range(3):
                out_u[j] = min(max(z[j], box[j]), box[3 + j])  # within CERT_TOL already
                out_active[j] = act[j]
            # recheck the returned u before it is labelled: every hard row
            found = rows_hold_ex(A, b, out_u, True, PRIMAL_TOL, ex)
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
    found = solve_enumerated_ws(Ar, b, zp5, SETS_5.shape[0], SETS_5, SIZES_5, F, I, z, act)
    if not found:
        return False
    for j in range(3):
        out_u[j] = min(max(z[j], box[j]), box[3 + j])
        out_active[j] = act[j]
    if not rows_hold_ex(A, b, out_u, False, PRIMAL_TOL, ex):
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
    found2 = solve_enumerated_ws(A[:, :3], b2, u_p, SETS_3.shape[0], SETS_3, SIZES_3, F, I, z[:3], act2)
    # near: stage 2's point if it holds every row to the solver's tolerance (the last resort below)
    near_ok = False
    if found2:
        for j in range(3):
            u2[j] = min(max(z[j], box[j]), box[3 + j])
        ok2 = rows_hold_ex(A, b2, u2, True, PRIMAL_TOL, ex)
        near_ok = ok2
        for j in range(3):
            near[j] = u2[j]
        # the moved lock rows hold exactly (to the few ulps b2 was loosened by), not to the solver's tolerance:
        # stage 1's point sits on them, often at a corner of the box, where a row with a tiny coefficient
        # leaves a sliver that the tolerance would let the answer leave by far (e.g. the port straight
        # behind, where the bearing's gradient along r is ~1e-8)
        for i in range(1, 3):
            if ok2 and enabled[i] and b2[i] != b[i]:
                res2 = _dot3_exact(A[i, 0], A[i, 1], A[i, 2], u2[0], u2[1], u2[2], -b2[i], ex)
                if res2 < 0.0 and act2[i]:
                    res2 = _onto_row(A, i, b2[i], box, u2, ex)
                    ok2 = rows_hold_ex(A, b2, u2, True, PRIMAL_TOL, ex)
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
            r = _dot3_exact(A[i, 0], A[i, 1], A[i, 2], u[0], u[1], u[2], -b2[i], ex)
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
    r = _dot3_exact(A[i, 0], A[i, 1], A[i, 2], u[0], u[1], u[2], -bi, ex)
    if not nf > 0.0:
        return r
    for _ in range(3):
        if r >= 0.0:
            return r
        for j in range(3):
            if free[j]:
                u[j] = min(max(u[j] - r * A[i, j] / nf, box[j]), box[3 + j])
        r = _dot3_exact(A[i, 0], A[i, 1], A[i, 2], u[0], u[1], u[2], -bi, ex)
    k = -1
    for j in range(3):
        if free[j] and (k < 0 or abs(A[i, j]) > abs(A[i, k])):
            k = j
    for _ in range(4):
        if r >= 0.0 or k < 0:
            return r
        u[k] = min(max(np.nextafter(u[k], np.inf if A[i, k] > 0.0 else -np.inf), box[k]), box[3 + k])
        r = _dot3_exact(A[i, 0], A[i, 1], A[i, 2], u[0], u[1], u[2], -bi, ex)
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
        rs = _dot3_exact(A[row, 0], A[row, 1], A[row, 2], math.ldexp(out[0], -e), math.ldexp(out[1], -e),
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
        m0, m1, m2 = _minor_exact(a1, w2, a2, w1, ex), _minor_exact(a2, w0, a0, w2, ex), \
            _minor_exact(a0, w1, a1, w0, ex)
        inv = 1.0 / nf
        c = -_dot3_exact(A[row, 0] - a0, A[row, 1] - a1, A[row, 2] - a2, out[0] if side[0] != 0 else 0.0,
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
        c1 = -_dot3_exact(A[r1, 0] if side[0] != 0 else 0.0, A[r1, 1] if side[1] != 0 else 0.0,
                          A[r1, 2] if side[2] != 0 else 0.0, out[0], out[1], out[2], -b2[r1], ex)
        c2 = -_dot3_exact(A[r2, 0] if side[0] != 0 else 0.0, A[r2, 1] if side[1] != 0 else 0.0,
                          A[r2, 2] if side[2] != 0 else 0.0, out[0], out[1], out[2], -b2[r2], ex)
        if nfree == 2:
            f = 0 if side[0] == 0 else 1
            g = 2 if side[2] == 0 else 1
            p1, q1, p2, q2 = A[r1, f], A[r1, g], A[r2, f], A[r2, g]
            D = _minor_exact(p1, q2, q1, p2, ex)
            if not abs(D) > PIVOT_TOL * math.hypot(p1, q1) * math.hypot(p2, q2):
                return False
            out[f] = _minor_exact(c1, q2, q1, c2, ex) / D
            out[g] = _minor_exact(p1, c2, c1, p2, ex) / D
            for _ in range(4):  # Newton on the exactly computed residuals (to the vertex itself: see the band)
                e1 = _dot3_exact(A[r1, 0], A[r1, 1], A[r1, 2], out[0], out[1], out[2], -b2[r1], ex)
                e2 = _dot3_exact(A[r2, 0], A[r2, 1], A[r2, 2], out[0], out[1], out[2], -b2[r2], ex)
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
            d0, d1, d2 = _minor_exact(a1, b2_, a2, b1_, ex), _minor_exact(a2, b0, a0, b2_, ex), \
                _minor_exact(a0, b1_, a1, b0, ex)
            dd = d0 * d0 + d1 * d1 + d2 * d2
            na, nb = a0 * a0 + a1 * a1 + a2 * a2, b0 * b0 + b1_ * b1_ + b2_ * b2_
            if not dd > PIVOT_TOL * PIVOT_TOL * na * nb:
                return False
            fw = _det3_exact(a0, a1, a2, b0, b1_, b2_, wf0, wf1, wf2, ex) / dd  # P_N w = fw d
            # the rows' min-norm point: c1 (b x d) + c2 (d x a), over |d|^2
            bd = (b1_ * d2 - b2_ * d1, b2_ * d0 - b0 * d2, b0 * d1 - b1_ * d0)
            da = (d1 * a2 - d2 * a1, d2 * a0 - d0 * a2, d0 * a1 - d1 * a0)
            dv = (d0, d1, d2)
            for j in range(3):
                out[j] = math.ldexp(fw * dv[j], e) + (c1 * bd[j] + c2 * da[j]) / dd
            for _ in range(4):  # Newton on the exactly computed residuals (to the vertex itself: see the band)
                e1 = _dot3_exact(a0, a1, a2, out[0], out[1], out[2], -b2[r1], ex)
                e2 = _dot3_exact(b0, b1_, b2_, out[0], out[1], out[2], -b2[r2], ex)
                if -0.5 * bt1 <= e1 <= bt1 and -0.5 * bt2 <= e2 <= bt2:
                    break
                for j in range(3):
                    out[j] -= (e1 * bd[j] + e2 * da[j]) / dd
            # the multipliers: lam / sigma = -G^-1 (A w - c / sigma), G the rows' Gram matrix (det G = |d|^2),
            # the residuals at u_p computed exactly
            t1 = _dot3_exact(a0, a1, a2, wf0, wf1, wf2, -math.ldexp(c1, -e), ex)
            t2 = _dot3_exact(b0, b1_, b2_, wf0, wf1, wf2, -math.ldexp(c2, -e), ex)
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
    if not rows_hold_ex(A, b2, out, True, PRIMAL_TOL, ex):
        return False
    # each row of the set on its right side to within its band [-d_i, 2 d_i] (exact), at the point returned;
    # the moved rows outside the set hold to -d_i (moved_rows_in_band)
    if not -bt1 <= _dot3_exact(A[r1, 0], A[r1, 1], A[r1, 2], out[0], out[1], out[2], -b2[r1], ex) <= 2.0 * bt1:
        return False
    if r2 >= 0 and not -bt2 <= _dot3_exact(A[r2, 0], A[r2, 1], A[r2, 2], out[0], out[1], out[2], -b2[r2], ex) \
            <= 2.0 * bt2:
        return False
    return moved_rows_in_band(A, b, b2, enabled, out, inset, dl, -1.0, ex)


@kernel
def _scaled_cost(u, u_p):
    """``|u - u_p|^2 / s^2`` with ``s = max(1, max |u_p|)``: the QP's objective, comparable between modes,
    without overflow at any finite ``u_p``."""
    s = max(1.0, abs(u_p[0]), abs(u_p[1]), abs(u_p[2]))
    d0, d1, d2 = (u[0] - u_p[0]) / s, (u[1] - u_p[1]) / s, (u[2] - u_p[2]) / s
    return d0 * d0 + d1 * d1 + d2 * d2


@kernel
def lock_certified(hv, bv, dh, db, ok, shift):
    """Whether the lock rows' values certify that the true ``h2, h3, B2, B3`` are >= 0 at a
    half-angle ``shift`` [rad] wider than the one they were computed with."""
    cert = ok[1] and ok[2]
    for i in range(1, 3):
        cert = cert and hv[i] + shift - dh[i] >= 0.0 and bv[i] + shift - db[i] >= 0.0
    return cert


N_PROJ_WORK = 118 + N_ROW_WORK + N_QP_WORK + 6  # the last 6: the state with a huge heading reduced
N_PROJ_IWORK = N_QP_IWORK
N_PROJ_BWORK = 9 + N_QP_BWORK + 3
"""The sizes of :func:`project_one_ws`'s float, integer and bool scratch."""


@njit(cache=True)
def project_one(state, port, u_p, tv, sp, memory, out_u, out_active, out_slack, out_h, out_b):
    """:func:`project_one_ws` with its own scratch (see there)."""
    wf = np.empty(N_PROJ_WORK)
    wi = np.empty(N_PROJ_IWORK, dtype=np.int64)
    wb = np.empty(N_PROJ_BWORK, dtype=np.bool_)
    return project_one_ws(state, port, u_p, tv, sp, memory, out_u, out_active, out_slack, out_h, out_b, wf, wi, wb)


@kernel
def project_one_ws(state, port, u_p, tv, sp, memory, out_u, out_active, out_slack, out_h, out_b, wf, wi, wb):
    """Project ``u_p`` through the shield QP at the state estimate ``state``; the compiled core.

    Parameters
    ----------
    state : (6,) float64
        The state estimate ``(r_x, r_y, theta, v_x, v_y, w_z)`` (the exact state
        when there is no declared estimate error).
    port : (4,) float64
        The port's position [m] and inertial velocity [m/s] at the sample, ``(p_x, p_y,
        v_x, v_y)``: :data:`shields.margins.NO_PORT` for the paper's fixed port. Its
        motion within the period is bounded by the config's station bounds.
    u_p : (3,) float64
        Proposed inertial velocity ``(vbar_x [m/s], vbar_y [m/s], w_z [rad/s])``.
    tv : float
        The visual-lock half-angle in force [rad], or ``AUTO_LOCK``: the finite-time
        lock mode (paper section "Visual lock in finite time") chooses it, the
        config's ``theta_v`` where the estimate certifies the lock (true ``h2, h3, B2,
        B3 >= 0``), ``theta_v_bar`` (which turns the port to the centre of the view)
        elsewhere.
    sp : (N_PARAMS,) float64
        :func:`shields.margins.shield_params`.
    memory : int
        The certificate memory returned by the previous period's call (``out_b[OB_MEMORY]``),
        0 for none: bits ``MEM_KEEPOUT``, ``MEM_LOCK``, ``MEM_CAPTURE`` say that the true
        state is in the keep-out's set (h1, B1 >= 0), the lock's, the capture disk's,
        because that set's rows held over the last period. The estimate alone may
        not show it (its error bounds are conservative); without the memory a
        stateless call could find no mode it can certify.
    wf, wi, wb : scratch, ``N_PROJ_WORK`` float64, ``N_PROJ_IWORK`` int64, ``N_PROJ_BWORK`` bool
        (reused between calls: a batch allocates them once; every call starts them afresh).
    out_u, out_active, out_slack, out_h, out_b : arrays written in place
        The safe action (3,); which barrier rows are active (3,); each row's
        violation ``max(0, rhs - G . u)`` in the row's own units (3,); the barrier
        values ``(h1, h2, h3)`` at the estimate, with the half-angle used (3,); and
        ``out_b`` (N_OUTB,): their second-order forms ``(B1, B2, B3)``, the lock
        certificate at the config's ``theta_v`` (1.0 if the estimate certifies that the
        true ``h2, h3, B2, B3`` are all >= 0, else 0.0), the half-angle used, and the
        memory to pass to the next period's call.

    Returns
    -------
    status : int
        0 optimal, 1 relaxed, 2 fallback.
    mode : int
        ``KEEPOUT`` or ``CAPTURE`` (the capture rule: the lock rows are off).

    The ladder (``docs/safety.md``, "The capture rule"): where the true state is
    certainly outside the capture disk, ``KEEPOUT`` (hard, then relaxed lock rows,
    then fallback). Where it may be inside, each mode whose set certainly holds the
    true state (by the estimate's bounds or by the memory) is a candidate:
    ``KEEPOUT`` when h1, B1 and the lock are certified (so the Slider leaves the
    disk only into the safe set, with the lock held), ``CAPTURE`` when the disk's
    h_d, B_d are; the hard QP of each is solved and the answer closest to ``u_p``
    wins. Only if none is feasible does the shield relax the lock rows (where the
    keep-out's set is certified), then fall back.
    """
    if not -WRAP_DIRECT <= state[2] <= WRAP_DIRECT:
        # a heading beyond WRAP_DIRECT is reduced exactly (the same pose): the rows advance it within the period
        x = wf[N_PROJ_WORK - 6:N_PROJ_WORK]
        for j in range(6):
            x[j] = state[j]
        x[2] = wrap_heading(state[2])
        state = x
    # one scratch block for the two modes' rows, boxes and values, zeroed as a fresh one would be
    for j in range(118 + N_ROW_WORK):
        wf[j] = 0.0
    for j in range(9):
        wb[j] = False
    Gk, rbk, boxk = wf[0:9].reshape((3, 3)), wf[9:12], wf[12:18]
    hv, bv, dh, db = wf[18:21], wf[21:24], wf[24:27], wf[27:30]
    Gc, rbc, boxc = wf[30:39].reshape((3, 3)), wf[39:42], wf[42:48]
    hc, bc, dhc, dbc = wf[48:51], wf[51:54], wf[54:57], wf[57:60]
    A = wf[60:105].reshape((N_CONSTRAINTS, 5))  # normalised rows; columns 3, 4 are the relaxed QP's slacks
    b = wf[105:114]
    u_try = wf[114:117]
    rw = wf[118:118 + N_ROW_WORK]  # mode_rows_work's scratch: keeps the keep-out box's period bounds
    ws = wf[118 + N_ROW_WORK:118 + N_ROW_WORK + N_QP_WORK]  # _solve_mode's
    wbq = wb[9:9 + N_QP_BWORK]
    enabled = wb[9 + N_QP_BWORK:12 + N_QP_BWORK]
    okk, okc, act_try = wb[0:3], wb[3:6], wb[6:9]
    theta_v = sp[margins.P_THETA_V]
    mem_lock = (memory & MEM_LOCK) != 0
    if tv < 0.0:
        mode_rows_work(KEEPOUT, state, port, theta_v, sp, Gk, rbk, boxk, hv, bv, dh, db, okk, 0, rw, 0)
        if not (mem_lock or lock_certified(hv, bv, dh, db, okk, 0.0)):
            tv = sp[margins.P_THETA_V_BAR]
            mode_rows_work(KEEPOUT, state, port, tv, sp, Gk, rbk, boxk, hv, bv, dh, db, okk, 1, rw, 0)
        else:
            tv = theta_v
    else:
        mode_rows_work(KEEPOUT, state, port, tv, sp, Gk, rbk, boxk, hv, bv, dh, db, okk, 0, rw, 0)
    for i in range(3):
        out_h[i] = hv[i]
        out_b[i] = bv[i]
    lock_ok = mem_lock or lock_certified(hv, bv, dh, db, okk, theta_v - tv)
    out_b[OB_LOCK_CERT] = 1.0 if lock_ok else 0.0
    out_b[OB_TV] = tv
    # which sets certainly hold the true state: by the estimate's bounds, or by the memory
    lock_ok = lock_certified(hv, bv, dh, db, okk, 0.0) or (memory & MEM_LOCK) != 0
    keep_ok = (okk[0] and hv[0] - dh[0] >= 0.0 and bv[0] - db[0] >= 0.0) or (memory & MEM_KEEPOUT) != 0

    margin = sp[margins.P_MARGIN]
    rc = sp[margins.P_CAPTURE]
    rx, ry = state[0] - port[0], state[1] - port[1]
    inside = margin > 0.0 and math.hypot(rx, ry) - sp[margins.P_EPS_R] <= rc  # may be inside
    cap_ok = False

    best = np.inf
    status = FALLBACK
    mode = KEEPOUT

    if (not inside) or (keep_ok and lock_ok):
        normalized_rows_into(Gk, rbk, boxk, A, b, enabled)
        if _solve_mode(A, b, enabled, u_p, sp[margins.P_RHO], boxk, False, u_try, act_try, ws, wi, wbq):
            best = _scaled_cost(u_try, u_p)
            status, mode = OPTIMAL, KEEPOUT
            for j in range(3):
                out_u[j], out_active[j] = u_try[j], act_try[j]
    if inside:
        mode_rows_work(CAPTURE, state, port, tv, sp, Gc, rbc, boxc, hc, bc, dhc, dbc, okc, 0, rw, 0)
        cap_ok = (hc[0] - dhc[0] >= 0.0 and bc[0] - dbc[0] >= 0.0) or (memory & MEM_CAPTURE) != 0
        if cap_ok:
            normalized_rows_into(Gc, rbc, boxc, A, b, enabled)
            if _solve_mode(A, b, enabled, u_p, sp[margins.P_RHO], boxc, False, u_try, act_try, ws, wi, wbq):
                cost = _scaled_cost(u_try, u_p)
                if cost < best:
                    best = cost
                    status, mode = OPTIMAL, CAPTURE
                    for j in range(3):
                        out_u[j], out_active[j] = u_try[j], act_try[j]
    if status == FALLBACK and ((not inside) or keep_ok):
        normalized_rows_into(Gk, rbk, boxk, A, b, enabled)
        if _solve_mode(A, b, enabled, u_p, sp[margins.P_RHO], boxk, True, u_try, act_try, ws, wi, wbq):
            status, mode = RELAXED, KEEPOUT
            for j in range(3):
                out_u[j], out_active[j] = u_try[j], act_try[j]
    if status == FALLBACK:
        if inside and rbc[0] > -np.inf:
            mode = CAPTURE
            fallback_action(Gc, boxc, out_u)
        else:
            mode = KEEPOUT
            fallback_action(Gk, boxk, out_u)
        for j in range(3):
            out_active[j] = False
    if mode == KEEPOUT:
        row_violation(Gk, rbk, out_u, out_slack)
    else:
        row_violation(Gc, rbc, out_u, out_slack)
    if margin == 0.0 and rx * rx + ry * ry <= rc * rc:
        mode = CAPTURE  # the paper's rows with the lock rows off: the capture rule is in force
    new_memory = 0
    if margin > 0.0:
        if mode == KEEPOUT and status != FALLBACK and keep_ok:
            new_memory |= MEM_KEEPOUT
            if status == OPTIMAL and lock_ok and okk[1] and okk[2]:
                new_memory |= MEM_LOCK
        elif mode == CAPTURE and status == OPTIMAL and cap_ok:
            new_memory |= MEM_CAPTURE
    out_b[OB_MEMORY] = new_memory
    return status, mode


@njit(cache=True)
def project_batch(states, ports, u_ps, thetas, sp, memories, out_u, out_active, out_slack, out_h, out_b, out_status,
                  out_mode):
    """:func:`project_one` over N states: states (N, 6), ports (N, 4), u_ps (N, 3), thetas (N,) half-angles,
    memories (N,)."""
    wf = np.empty(N_PROJ_WORK)
    wi = np.empty(N_PROJ_IWORK, dtype=np.int64)
    wb = np.empty(N_PROJ_BWORK, dtype=np.bool_)
    for n in range(states.shape[0]):
        st, md = project_one_ws(states[n], ports[n], u_ps[n], thetas[n], sp, memories[n], out_u[n], out_active[n],
                                out_slack[n], out_h[n], out_b[n], wf, wi, wb)
        out_status[n] = st
        out_mode[n] = md


BATCH_CHUNK = 32
"""States per task of :func:`project_batch_parallel` (one scratch allocation each)."""


@njit(cache=True, parallel=True)
def project_batch_parallel(states, ports, u_ps, thetas, sp, memories, out_u, out_active, out_slack, out_h, out_b,
                           out_status, out_mode):
    """:func:`project_batch` with the states spread over numba's threads (``prange``): the same answers,
    state by state (each projection is independent and deterministic), in chunks of ``BATCH_CHUNK`` states
    that share one scratch."""
    n_all = states.shape[0]
    for c in prange((n_all + BATCH_CHUNK - 1) // BATCH_CHUNK):
        wf = np.empty(N_PROJ_WORK)
        wi = np.empty(N_PROJ_IWORK, dtype=np.int64)
        wb = np.empty(N_PROJ_BWORK, dtype=np.bool_)
        for n in range(c * BATCH_CHUNK, min(n_all, (c + 1) * BATCH_CHUNK)):
            st, md = project_one_ws(states[n], ports[n], u_ps[n], thetas[n], sp, memories[n], out_u[n],
                                    out_active[n], out_slack[n], out_h[n], out_b[n], wf, wi, wb)
            out_status[n] = st
            out_mode[n] = md


# ----------------------------------------------------------------- one compiled call per projection
# Shield.project and ShieldWrapper.step make one call of project_packed: the input checks, the projection,
# and the figures the result reports, with every output in one float buffer (numba's dispatch costs per
# argument, so few arguments): u (3), u_policy (3), slack (3), h (3), out_b (N_OUTB), |u - u_policy|, and (from
# project_record only) the active rows as 0.0 / 1.0 (3).
R_U, R_UP, R_SLACK, R_H, R_B = 0, 3, 6, 9, 12
R_CORRECTION = R_B + N_OUTB
R_ACTIVE = R_CORRECTION + 1
N_RES = R_ACTIVE + 3
BAD_STATE, BAD_ACTION, BAD_PORT = -1, -2, -3
"""``project_packed``'s status for a non-finite state or action, or a port that is not finite or moves faster
than the parameters' station bound (nothing is solved)."""


@kernel
def port_ok(port, sp):
    """Whether ``port`` (4,) is finite and its speed within the station bound ``sp[P_PORT_V]`` (with the
    relative slack ``1e-9`` that :class:`shields.Shield` allows)."""
    for j in range(4):
        if not math.isfinite(port[j]):
            return False
    return math.hypot(port[2], port[3]) <= sp[margins.P_PORT_V] * (1.0 + 1e-9)


@njit(cache=True)
def project_packed(state, port, u_p, tv, sp, memory, res, active):
    """:func:`project_one` with the input checks, in one call, into ``res`` (``N_RES``) and ``active`` (3,).

    ``state`` (6,) float64; ``port`` (4,) float64 ``(p_x, p_y, v_x, v_y)`` [m, m/s]
    (:data:`shields.margins.NO_PORT` for the fixed port); ``u_p`` (3,) float32 or float64
    (converted to float64 exactly). ``res`` receives the safe action, a float64 copy of
    ``u_p``, the slacks, the barrier values, ``out_b`` and the correction ``|u - u_p|``
    (``sqrt`` of the sum of squares in index order, as ``numpy.linalg.norm``).

    Returns ``(status, mode, intervened)``: ``status`` as :func:`project_one`'s, or
    ``BAD_STATE`` / ``BAD_ACTION`` for a non-finite input, ``BAD_PORT`` for a port that
    fails :func:`port_ok`; ``intervened`` whether ``u`` differs from ``u_p`` in any component.
    """
    for j in range(6):
        if not math.isfinite(state[j]):
            return BAD_STATE, KEEPOUT, False
    up = res[R_UP:R_UP + 3]
    for j in range(3):
        up[j] = u_p[j]
        if not math.isfinite(up[j]):
            return BAD_ACTION, KEEPOUT, False
    if not port_ok(port, sp):
        return BAD_PORT, KEEPOUT, False
    u = res[R_U:R_U + 3]
    status, mode = project_one(state, port, up, tv, sp, memory, u, active, res[R_SLACK:R_SLACK + 3],
                               res[R_H:R_H + 3], res[R_B:R_B + N_OUTB])
    d0, d1, d2 = u[0] - up[0], u[1] - up[1], u[2] - up[2]
    res[R_CORRECTION] = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    return status, mode, (u[0] != up[0]) or (u[1] != up[1]) or (u[2] != up[2])


@njit(cache=True)
def project_record(state, port, u_p, tv, sp, memory, res):
    """:func:`project_packed` with the active rows written into ``res`` as well (``R_ACTIVE``, 0.0 / 1.0), so that
    a projection is one buffer (:class:`shields.ShieldResult` reads its fields from it). Returns ``(status, mode)``."""
    active = np.empty(3, dtype=np.bool_)
    status, mode, _ = project_packed(state, port, u_p, tv, sp, memory, res, active)
    if status >= 0:
        for j in range(3):
            res[R_ACTIVE + j] = 1.0 if active[j] else 0.0
    return status, mode

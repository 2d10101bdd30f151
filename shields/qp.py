"""The shield's quadratic program (equation ``opt-1``), exact and compiled.

For a 6-state ``x`` and a proposed inertial velocity ``u_p`` the shield solves

    minimize    ||u - u_p||^2                           over u = (vbar_x, vbar_y, w_z)
    subject to  grad h_i(x^) . u >= -k_i alpha(h_i(x^)) - grad h_i(x^) . d + m |grad h_i(x^)|,  i = 1, 2, 3
                -u_max <= u <= u_max

where ``x^`` is the lag-compensated state and ``d`` its drift
(:func:`virtual_state`), and ``m`` a velocity tightening [m/s]. With the config's
``margin = 0``, ``x^ = x``, ``d = 0`` and ``m = 0``: exactly the paper's QP. Each row
is divided by ``|grad h_i|`` (same feasible set, better conditioning), so in
normalised form ``m`` is a plain velocity: the row then holds for every velocity
within ``m`` of the command (see the README, "Safety on the plant").

The Hessian is the identity and there are 3 variables, so the QP is solved
exactly over active sets. For a candidate set S the equality-constrained
minimiser is ``u = u_p + A_S^T lam`` with ``(A_S A_S^T) lam = b_S - A_S u_p``; if it
is primal feasible and ``lam >= 0`` it satisfies the KKT conditions, and for a
strictly convex QP that point is the unique optimum. Candidates come from a short
greedy active-set pass and then, if needed, from the table of all sets in order
of size (:func:`solve_enumerated`), so the answer is certified, never guessed.
A set holding both bounds of one coordinate is singular and never listed.

Fallback ladder, decided in :func:`project_one`:

1. ``optimal``: the hard QP with all enabled rows.
2. ``relaxed``: the hard QP is infeasible (the port is far out of view; NOTES.md
   point 8). The visual-lock rows get slacks ``s`` with cost ``slack_penalty * s^2``
   (in normalised row units); the cardioid row and the box stay hard.
3. ``fallback``: even the cardioid row is infeasible in the box (possible only
   outside the safe set). The action is ``u_max * sign(grad h1)`` with ``w_z = 0``,
   the action in U that increases h1 fastest.

Inside the capture radius the visual-lock rows are dropped (their gradients
grow like 1/r and are undefined at r = 0); the cardioid row, normalised, stays.

Constraint index layout used for active sets: 0, 1, 2 are the barrier rows
h1, h2, h3; 3 + j is ``u_j >= -u_max_j``; 6 + j is ``u_j <= u_max_j``.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numba import njit

from shields.barriers import barrier_kernel

OPTIMAL, RELAXED, FALLBACK = 0, 1, 2
STATUS_NAMES = ("optimal", "relaxed", "fallback")
ALPHA_CODES = {"linear": 0, "cubic": 1}

PRIMAL_TOL = 1e-9  # feasibility tolerance of a normalised row, relative to max(1, |b_i|, |A_i| |u|) (the recheck)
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
# (otherwise it would satisfy the hard QP), so only sets holding row 1 or 2 are tried.
SETS_5, SIZES_5, _ = _active_set_table(5, need_any_of=(1, 2))


@njit(cache=True, inline="always")
def norm3(x, y, z):
    """Euclidean norm of (x, y, z) without underflow or overflow of the squares."""
    m = max(abs(x), abs(y), abs(z))
    if m == 0.0 or not math.isfinite(m):
        return m
    x, y, z = x / m, y / m, z / m
    return m * math.sqrt(x * x + y * y + z * z)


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
# split); the solver only passes scaled data (|entries| <= 8). Underflow costs at
# most a few multiples of 2**-1074 absolute, in the scaled units.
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


@njit(cache=True)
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


@njit(cache=True)
def _add_prod(ex, m, x, y):
    p, q = _two_prod(x, y)
    return _grow(ex, _grow(ex, m, q), p)


@njit(cache=True)
def _add_triple(ex, m, x, y, z):
    p, q = _two_prod(y, z)
    return _add_prod(ex, _add_prod(ex, m, x, q), x, p)


@njit(cache=True)
def _estimate(ex, m):
    """The expansion ``ex[:m]`` rounded: its components summed from the smallest."""
    s = 0.0
    for i in range(m):
        s += ex[i]
    return s


@njit(cache=True)
def _dot3(x0, x1, x2, y0, y1, y2, c, exact, ex):
    """``x . y + c``; with ``exact``, computed exactly and rounded once."""
    if not exact:
        return x0 * y0 + x1 * y1 + x2 * y2 + c
    m = _grow(ex, 0, c)
    m = _add_prod(ex, m, x0, y0)
    m = _add_prod(ex, m, x1, y1)
    m = _add_prod(ex, m, x2, y2)
    return _estimate(ex, m)


@njit(cache=True)
def _minor(x, y, u, v, exact, ex):
    """``x y - u v``; with ``exact``, computed exactly and rounded once."""
    if not exact:
        return x * y - u * v
    return _estimate(ex, _add_prod(ex, _add_prod(ex, 0, x, y), -u, v))


@njit(cache=True)
def _det3(r0, r1, r2, s0, s1, s2, t0, t1, t2, exact, ex):
    """``det[r; s; t]``; with ``exact``, computed exactly and rounded once."""
    if not exact:
        return r0 * (s1 * t2 - s2 * t1) + r1 * (s2 * t0 - s0 * t2) + r2 * (s0 * t1 - s1 * t0)
    m = _add_triple(ex, 0, r0, s1, t2)
    m = _add_triple(ex, m, -r0, s2, t1)
    m = _add_triple(ex, m, r1, s2, t0)
    m = _add_triple(ex, m, -r1, s0, t2)
    m = _add_triple(ex, m, r2, s0, t1)
    m = _add_triple(ex, m, -r2, s1, t0)
    return _estimate(ex, m)


# ----------------------------------------------------------------- one active set
@njit(cache=True)
def _evaluate_set(ar, bs, nrm, rho, w, s1, exact, members, k, inset, hard, hpos, soft, spos, Q, Rm, us, ex):
    """The equality-constrained minimiser on ``members[:k]`` and its KKT residuals, in scaled form.

    Everything is in units of ``sigma = 1 / s1`` (a power of two): ``w = u_p / sigma``,
    ``bs = b / sigma``, and the candidate ``us = u / sigma`` is written to ``us``.
    Hard members H constrain u; soft members (``rho > 0``, the relaxed QP's
    lock rows with their slack eliminated) add ``rho (bs_i - a_i . u)^2``.

    The candidate is ``u = z0 + v``: ``z0`` the min-norm point of ``A_H u = b_H`` (QR
    of ``A_H^T``), and ``v`` in the null space of ``A_H``, driven by ``g = P_N w``. In
    exact arithmetic ``u = u_p + A^T lam``; that form cancels catastrophically for
    large u_p, this one does not: ``g`` is formed from the exact minors of
    ``(a, w)`` (|H| = 1) or the exact ``det[a1; a2; w]`` (|H| = 2), rounded once,
    so it has a small relative error however large u_p is. The multipliers of H
    are ``lam = R^-1 Q^T d - gamma``, ``d`` the moderate part of ``u - u_p``
    and ``gamma`` the coefficients of ``w`` on the rows (Cramer's rule on exact
    determinants), so a multiplier's sign is decided from a difference of two
    accurate terms, and the tolerance is relative to those terms.

    Returns ``(ok, worst_primal, row, worst_dual, position)``: ``ok`` is False
    for a singular (or numerically failed) set; ``worst_primal`` the smallest
    relative residual ``(a_j . u - b_j) / max(1, |b_j|, |a_j| |u|)`` over the rows
    not in the set (``row`` its index, -1 if none); ``worst_dual`` the smallest
    relative multiplier (``position`` its place in ``members``).
    """
    for r in range(inset.shape[0]):
        inset[r] = False
    h = 0
    ns = 0
    for i in range(k):
        r = members[i]
        inset[r] = True
        if rho[r] > 0.0:
            soft[ns] = r
            spos[ns] = i
            ns += 1
        else:
            if h == 3 or not nrm[r] > 0.0:
                return False, 0.0, -1, 0.0, -1
            hard[h] = r
            hpos[h] = i
            h += 1
    # QR of A_H^T by modified Gram-Schmidt, orthogonalised twice.
    for j in range(h):
        r = hard[j]
        v0, v1, v2 = ar[r, 0], ar[r, 1], ar[r, 2]
        for l in range(j):
            Rm[l, j] = 0.0
        for _ in range(2):
            for l in range(j):
                c = Q[0, l] * v0 + Q[1, l] * v1 + Q[2, l] * v2
                Rm[l, j] += c
                v0 -= c * Q[0, l]
                v1 -= c * Q[1, l]
                v2 -= c * Q[2, l]
        nv = norm3(v0, v1, v2)
        if not nv > PIVOT_TOL * nrm[r]:
            return False, 0.0, -1, 0.0, -1
        Rm[j, j] = nv
        Q[0, j] = v0 / nv
        Q[1, j] = v1 / nv
        Q[2, j] = v2 / nv
    w0, w1, w2 = w[0], w[1], w[2]
    # g = P_N w, without cancellation.
    n0 = n1 = n2 = 0.0
    if h == 0:
        g0, g1, g2 = w0, w1, w2
    elif h == 1:
        r = hard[0]
        a0, a1, a2 = ar[r, 0], ar[r, 1], ar[r, 2]
        c0 = _minor(a1, w2, a2, w1, exact, ex)  # c = a x w
        c1 = _minor(a2, w0, a0, w2, exact, ex)
        c2 = _minor(a0, w1, a1, w0, exact, ex)
        aa = a0 * a0 + a1 * a1 + a2 * a2
        g0 = (c1 * a2 - c2 * a1) / aa  # (a x w) x a = |a|^2 P_N w
        g1 = (c2 * a0 - c0 * a2) / aa
        g2 = (c0 * a1 - c1 * a0) / aa
    elif h == 2:
        r, q = hard[0], hard[1]
        n0 = ar[r, 1] * ar[q, 2] - ar[r, 2] * ar[q, 1]  # n = a1 x a2 spans the null space
        n1 = ar[r, 2] * ar[q, 0] - ar[r, 0] * ar[q, 2]
        n2 = ar[r, 0] * ar[q, 1] - ar[r, 1] * ar[q, 0]
        f = _det3(ar[r, 0], ar[r, 1], ar[r, 2], ar[q, 0], ar[q, 1], ar[q, 2], w0, w1, w2, exact, ex)
        f /= n0 * n0 + n1 * n1 + n2 * n2
        g0, g1, g2 = f * n0, f * n1, f * n2
    else:
        g0 = g1 = g2 = 0.0
    # z0: R^T y = bs_H (forward substitution), z0 = Q y
    z0 = z1 = z2 = 0.0
    y = np.empty(3)
    for j in range(h):
        acc = bs[hard[j]]
        for l in range(j):
            acc -= Rm[l, j] * y[l]
        y[j] = acc / Rm[j, j]
        z0 += y[j] * Q[0, j]
        z1 += y[j] * Q[1, j]
        z2 += y[j] * Q[2, j]
    if ns > 0 and h < 3:
        # minimise |v - g|^2 + sum rho_i (r_i - pa_i . v)^2 over the null space: (I + sum rho pa pa^T) v = g + sum rho r pa
        K = np.zeros((3, 3))
        rhs = np.array([g0, g1, g2])
        for i in range(ns):
            r = soft[i]
            p = np.array([ar[r, 0], ar[r, 1], ar[r, 2]])
            for l in range(h):
                c = Q[0, l] * p[0] + Q[1, l] * p[1] + Q[2, l] * p[2]
                for jj in range(3):
                    p[jj] -= c * Q[jj, l]
            rr = bs[r] - (ar[r, 0] * z0 + ar[r, 1] * z1 + ar[r, 2] * z2)
            for a_ in range(3):
                rhs[a_] += rho[r] * rr * p[a_]
                for b_ in range(3):
                    K[a_, b_] += rho[r] * p[a_] * p[b_]
        for a_ in range(3):
            K[a_, a_] += 1.0
        # Cholesky (K >= I)
        for c in range(3):
            acc = K[c, c]
            for l in range(c):
                acc -= K[c, l] * K[c, l]
            K[c, c] = math.sqrt(acc)
            for r2 in range(c + 1, 3):
                acc = K[r2, c]
                for l in range(c):
                    acc -= K[r2, l] * K[c, l]
                K[r2, c] = acc / K[c, c]
        for c in range(3):
            acc = rhs[c]
            for l in range(c):
                acc -= K[c, l] * rhs[l]
            rhs[c] = acc / K[c, c]
        for c in range(2, -1, -1):
            acc = rhs[c]
            for l in range(c + 1, 3):
                acc -= K[l, c] * rhs[l]
            rhs[c] = acc / K[c, c]
        g0, g1, g2 = rhs[0], rhs[1], rhs[2]
    us[0] = z0 + g0
    us[1] = z1 + g1
    us[2] = z2 + g2
    if not (math.isfinite(us[0]) and math.isfinite(us[1]) and math.isfinite(us[2])):
        return False, 0.0, -1, 0.0, -1
    nu = norm3(us[0], us[1], us[2])

    # Primal feasibility on u itself, residuals relative to max(1, |b_j|, |a_j| |u|) (in scaled units, 1 -> s1).
    worst_p = math.inf
    worst_row = -1
    worst_d = math.inf
    worst_pos = -1
    d0, d1, d2 = us[0], us[1], us[2]  # d = u - sum_soft lam_i a_i, the moderate part of u - u_p
    for r in range(ar.shape[0]):
        lhs = ar[r, 0] * us[0] + ar[r, 1] * us[1] + ar[r, 2] * us[2]
        if inset[r] and rho[r] > 0.0:
            lam = rho[r] * (bs[r] - lhs)  # the soft row's multiplier; >= 0 iff the row is violated
            rel = (bs[r] - lhs) / (s1 + abs(bs[r]) + abs(lhs))
            if not rel >= -DUAL_TOL:
                rel = -math.inf if not rel == rel else rel
                if rel < worst_d:
                    worst_d = rel
                    for i in range(ns):
                        if soft[i] == r:
                            worst_pos = spos[i]
            d0 -= lam * ar[r, 0]
            d1 -= lam * ar[r, 1]
            d2 -= lam * ar[r, 2]
            continue
        rel = (lhs - bs[r]) / max(s1, abs(bs[r]), nrm[r] * nu)
        if not rel == rel:
            rel = -math.inf
        if inset[r]:
            if not rel >= -CERT_TOL or not rel <= CERT_TOL:  # the equality solve failed
                return False, 0.0, -1, 0.0, -1
        elif rel < worst_p:
            worst_p = rel
            worst_row = r
    if h > 0:
        # lam_H = R^-1 Q^T d - gamma, gamma = (A_H^T)^+ w
        t = np.empty(3)
        gam = np.empty(3)
        for j in range(h):
            t[j] = Q[0, j] * d0 + Q[1, j] * d1 + Q[2, j] * d2
            gam[j] = Q[0, j] * w0 + Q[1, j] * w1 + Q[2, j] * w2
        for j in range(h - 1, -1, -1):
            acc = t[j]
            acc2 = gam[j]
            for l in range(j + 1, h):
                acc -= Rm[j, l] * t[l]
                acc2 -= Rm[j, l] * gam[l]
            t[j] = acc / Rm[j, j]
            gam[j] = acc2 / Rm[j, j]
        if exact:
            # Cramer's rule on exact determinants: w = sum gamma_j a_j (+ gamma_3 n when |H| = 2)
            r = hard[0]
            if h == 1:
                gam[0] = _dot3(ar[r, 0], ar[r, 1], ar[r, 2], w0, w1, w2, 0.0, True, ex) / (nrm[r] * nrm[r])
            elif h == 2:
                q = hard[1]
                den = _det3(ar[r, 0], ar[r, 1], ar[r, 2], ar[q, 0], ar[q, 1], ar[q, 2], n0, n1, n2, True, ex)
                gam[0] = _det3(w0, w1, w2, ar[q, 0], ar[q, 1], ar[q, 2], n0, n1, n2, True, ex) / den
                gam[1] = _det3(ar[r, 0], ar[r, 1], ar[r, 2], w0, w1, w2, n0, n1, n2, True, ex) / den
            else:
                q, p_ = hard[1], hard[2]
                den = _det3(ar[r, 0], ar[r, 1], ar[r, 2], ar[q, 0], ar[q, 1], ar[q, 2], ar[p_, 0], ar[p_, 1],
                            ar[p_, 2], True, ex)
                gam[0] = _det3(w0, w1, w2, ar[q, 0], ar[q, 1], ar[q, 2], ar[p_, 0], ar[p_, 1], ar[p_, 2],
                               True, ex) / den
                gam[1] = _det3(ar[r, 0], ar[r, 1], ar[r, 2], w0, w1, w2, ar[p_, 0], ar[p_, 1], ar[p_, 2],
                               True, ex) / den
                gam[2] = _det3(ar[r, 0], ar[r, 1], ar[r, 2], ar[q, 0], ar[q, 1], ar[q, 2], w0, w1, w2,
                               True, ex) / den
        for j in range(h):
            rel = (t[j] - gam[j]) / (s1 + abs(t[j]) + abs(gam[j]))
            if not rel == rel:
                rel = -math.inf
            if rel < worst_d:
                worst_d = rel
                worst_pos = hpos[j]
    return True, worst_p, worst_row, worst_d, worst_pos


@njit(cache=True)
def solve_enumerated(A, b, zp, n_sets, sets, sizes):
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

    Returns
    -------
    found : bool
        False if no KKT point exists among the sets tried (the QP is infeasible).
    z : (n,) float64
        The minimiser (``zp`` if not found).
    active : (9,) bool
        The active set of the minimiser.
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
    ar = np.empty((m, 3))
    bs = np.empty(m)
    nrm = np.empty(m)
    rho = np.zeros(m)
    coef = np.zeros(m)
    col = np.full(m, -1, dtype=np.int64)
    w = np.empty(3)
    for j in range(3):
        w[j] = math.ldexp(zp[j], -e)
    for r in range(m):
        for j in range(3):
            ar[r, j] = A[r, j]
        nrm[r] = norm3(A[r, 0], A[r, 1], A[r, 2])
        br = b[r]
        for c in range(3, n):
            if A[r, c] != 0.0:
                col[r] = c
                coef[r] = A[r, c]
                rho[r] = 1.0 / (A[r, c] * A[r, c])
                br = b[r] - A[r, c] * zp[c]  # the row in t - zp_t
        bs[r] = math.ldexp(br, -e)

    members = np.empty(5, dtype=np.int64)
    inset = np.zeros(m, dtype=np.bool_)
    hard = np.empty(3, dtype=np.int64)
    hpos = np.empty(3, dtype=np.int64)
    soft = np.empty(5, dtype=np.int64)
    spos = np.empty(5, dtype=np.int64)
    Q = np.empty((3, 3))
    Rm = np.empty((3, 3))
    us = np.empty(3)
    ex = np.empty(32)
    z = zp.copy()
    active = np.zeros(m, dtype=np.bool_)

    found = False
    k = 0
    for _ in range(4 * m):
        ok, wp, wr, wd, wpos = _evaluate_set(ar, bs, nrm, rho, w, s1, exact, members, k, inset, hard, hpos,
                                             soft, spos, Q, Rm, us, ex)
        if not ok:
            break
        if wd < -DUAL_TOL:
            for i in range(wpos, k - 1):
                members[i] = members[i + 1]
            k -= 1
            continue
        if wp >= -CERT_TOL:
            found = True
            break
        if k == 5 or wr < 0:
            break
        members[k] = wr
        k += 1

    if not found:
        for s in range(n_sets):
            k = sizes[s]
            if k > n:
                continue
            for i in range(k):
                members[i] = sets[s, i]
            ok, wp, wr, wd, wpos = _evaluate_set(ar, bs, nrm, rho, w, s1, exact, members, k, inset, hard, hpos,
                                                 soft, spos, Q, Rm, us, ex)
            if ok and wd >= -DUAL_TOL and wp >= -CERT_TOL:
                found = True
                break
    if not found:
        return False, z, active
    for j in range(3):
        z[j] = math.ldexp(us[j], e)
    for i in range(k):
        r = members[i]
        active[r] = True
        if col[r] >= 0:  # t = zp_t + (b - a . u) / c
            lhs = ar[r, 0] * us[0] + ar[r, 1] * us[1] + ar[r, 2] * us[2]
            z[col[r]] = zp[col[r]] + math.ldexp((bs[r] - lhs) / coef[r], e)
    return True, z, active


@njit(cache=True)
def rows_hold(A, b, u, lock_rows, tol):
    """Recheck of an answer: whether ``u`` satisfies row 0, the box rows 3-8 and, with
    ``lock_rows``, rows 1 and 2 of the normalised system ``A[:, :3] u >= b``.

    A row holds if ``A_i . u - b_i >= -tol max(1, |b_i|, |A_i| |u|)`` (the shield
    uses ``tol = PRIMAL_TOL``). The
    residual is decided in floating point when its rounding error bound is clear of
    the threshold and otherwise computed exactly, so the recheck is not itself
    subject to cancellation. NaN anywhere fails it.
    """
    nu = norm3(u[0], u[1], u[2])
    if not math.isfinite(nu):
        return False
    for i in range(A.shape[0]):
        if (i == 1 or i == 2) and not lock_rows:
            continue
        a0, a1, a2 = A[i, 0], A[i, 1], A[i, 2]
        p0, p1, p2 = a0 * u[0], a1 * u[1], a2 * u[2]
        r = p0 + p1 + p2 - b[i]
        thr = tol * max(1.0, abs(b[i]), norm3(a0, a1, a2) * nu)
        err = 5e-16 * (abs(p0) + abs(p1) + abs(p2) + abs(b[i]))  # >= the rounding error of r
        if r - err >= -thr:
            continue
        if not r + err >= -thr:
            return False
        if not _dot3(a0, a1, a2, u[0], u[1], u[2], -b[i], True, np.empty(8)) >= -thr:
            return False
    return True


@njit(cache=True)
def virtual_state(state, lag):
    """The lag-compensated state ``(p_x, p_y, theta_hat)`` and the drift of ``p`` [m/s].

    With the inner loop, each body velocity lags its held command as a first-order
    system, ``dv_i/dt = -c_i (v_i - v_i^d)``. The point ``p = r + R(theta) D v`` with
    ``D = diag(1/c1, 1/c2)`` and the angle ``theta_hat = theta + w / c3`` then obey
    ``dp/dt = R(theta) v^d + w J R(theta) D v`` and ``dtheta_hat/dt = w^d`` exactly:
    the commanded velocity plus a known drift (``J`` the 90 degree rotation). So
    the paper's kinematic model, for which the barrier conditions are proved, holds
    for ``(p, theta_hat)`` on the lagged plant. ``lag = lambda * (1/c1, 1/c2, 1/c3)``
    [s]; ``lambda = 0`` gives ``p = r``, ``theta_hat = theta``, no drift.

    Returns ``(p_x, p_y, theta_hat, d_x, d_y)``.
    """
    c, s = math.cos(state[2]), math.sin(state[2])
    ox_b, oy_b = lag[0] * state[3], lag[1] * state[4]
    ox, oy = c * ox_b - s * oy_b, s * ox_b + c * oy_b
    w = state[5]
    return state[0] + ox, state[1] + oy, state[2] + lag[2] * w, -w * oy, w * ox


@njit(cache=True)
def shield_rows(state, a, theta_v, k, alpha_code, margin, capture, lag, rows_g, rows_b):
    """Barrier rows of the QP at ``state``; fills ``rows_g`` (3x3) and ``rows_b`` (3,).

    The rows are written at the lag-compensated state ``x_hat`` of
    :func:`virtual_state` (``x_hat = x`` when ``lag = 0``) with its drift ``d``:

        grad h_i(x_hat) . u >= -k_i alpha(h_i(x_hat)) - grad h_i(x_hat) . d + margin |grad h_i(x_hat)|

    in the paper's units (``rows_g`` = grad h_i over (r_x, r_y, theta), ``rows_b`` the
    right side). With ``lag = 0`` and ``margin = 0`` these are the paper's rows.

    Capture rule: when the Slider or its virtual point is within ``capture`` [m]
    of the port, the visual-lock rows (singular at the port) are replaced by the
    port-plane row ``p_x >= 0``: ``u_x >= -k_2 p_x - d_x + margin``, which keeps the
    Slider from passing through the cusp, where ``grad h1 = 0`` and the cardioid
    row says nothing; the third row is dropped (``rows_g`` zero, ``rows_b = -inf``).

    Returns ``(h1, h2, h3, in_capture)``: the barrier values at ``x_hat`` with
    half-angle ``theta_v`` [m^4, rad, rad].
    """
    px_, py_, th_, dx, dy = virtual_state(state, lag)
    h1, h2, h3, g1x, g1y, px, py, _ = barrier_kernel(px_, py_, th_, a, theta_v)
    cap2 = capture * capture
    in_capture = (state[0] * state[0] + state[1] * state[1] <= cap2) or (px_ * px_ + py_ * py_ <= cap2)
    hs = (h1, h2, h3)
    rows_g[0, 0] = g1x
    rows_g[0, 1] = g1y
    rows_g[0, 2] = 0.0
    rows_g[1, 0] = px
    rows_g[1, 1] = py
    rows_g[1, 2] = -1.0
    rows_g[2, 0] = -px
    rows_g[2, 1] = -py
    rows_g[2, 2] = 1.0
    for i in range(3):
        h = hs[i]
        al = h if alpha_code == 0 else h * h * h
        nrm = norm3(rows_g[i, 0], rows_g[i, 1], rows_g[i, 2])
        rows_b[i] = -k[i] * al - (rows_g[i, 0] * dx + rows_g[i, 1] * dy) + margin * nrm
    if in_capture:
        al = px_ if alpha_code == 0 else px_ * px_ * px_
        rows_g[1, 0] = 1.0
        rows_g[1, 1] = 0.0
        rows_g[1, 2] = 0.0
        rows_b[1] = -k[1] * al - dx + margin
        rows_g[2, 0] = 0.0
        rows_g[2, 1] = 0.0
        rows_g[2, 2] = 0.0
        rows_b[2] = -np.inf
    return h1, h2, h3, in_capture


@njit(cache=True)
def normalized_rows(G, rb, u_max, A, b):
    """Fill the 9-constraint system ``A[:, :3] u >= b`` from the barrier rows and the box.

    Rows 0-2 are ``G_i / |G_i| . u >= rb_i / |G_i|``; a row with a zero gradient or
    a dropped row (``rb_i = -inf``) becomes ``0 . u >= -1``, always satisfied and
    never active. Rows 3-8 are the box. Returns which barrier rows are enabled.
    """
    enabled = np.zeros(3, dtype=np.bool_)
    for i in range(3):
        nrm = norm3(G[i, 0], G[i, 1], G[i, 2])
        for j in range(3):
            A[i, j] = 0.0
        if nrm > 0.0 and rb[i] > -np.inf:
            enabled[i] = True
            for j in range(3):
                A[i, j] = G[i, j] / nrm
            b[i] = rb[i] / nrm
        else:
            b[i] = -1.0
    for j in range(3):
        A[3 + j, j] = 1.0
        b[3 + j] = -u_max[j]
        A[6 + j, j] = -1.0
        b[6 + j] = -u_max[j]
    return enabled


@njit(cache=True)
def row_reachable(A, b, i, u_max):
    """Whether some u in the box satisfies normalised row ``i`` alone."""
    reach = 0.0
    for j in range(3):
        reach += abs(A[i, j]) * u_max[j]
    return reach >= b[i] - PRIMAL_TOL


@njit(cache=True)
def cardioid_reachable(A, b, enabled, h1, in_capture, u_max):
    """Whether some u in the box satisfies the (normalised) cardioid row."""
    if enabled[0]:
        return row_reachable(A, b, 0, u_max)
    return not (h1 < 0.0 and not in_capture)  # a zero gradient inside the keep-out: no direction helps


@njit(cache=True)
def fallback_action(G, u_max, out_u):
    """``u_max * sign(grad h1)`` in (vbar_x, vbar_y), ``w_z = 0``: the box action increasing h1 fastest.

    A gradient component below ``1e-9 |grad h1|`` counts as zero (round-off, e.g. on
    the symmetry axis, must not pick a side).
    """
    nrm = norm3(G[0, 0], G[0, 1], 0.0)
    for j in range(2):
        g = G[0, j]
        if abs(g) <= 1e-9 * nrm:
            out_u[j] = 0.0
        else:
            out_u[j] = u_max[j] if g > 0.0 else -u_max[j]
    out_u[2] = 0.0


@njit(cache=True)
def row_violation(G, rb, u, out_slack):
    """``rb_i - G_i . u`` where positive, per barrier row, in the row's own units.

    Zero for satisfied and dropped rows; round-off below the solver's tolerance
    (``PRIMAL_TOL * |G_i|``) counts as satisfied.
    """
    for i in range(3):
        lhs = G[i, 0] * u[0] + G[i, 1] * u[1] + G[i, 2] * u[2]
        nrm = norm3(G[i, 0], G[i, 1], G[i, 2])
        v = rb[i] - lhs if rb[i] > -np.inf else 0.0
        out_slack[i] = v if v > PRIMAL_TOL * nrm else 0.0


@njit(cache=True)
def project_one(state, u_p, a, theta_v, k, alpha_code, margin, capture, lag, u_max, rho, out_u, out_active,
                out_slack, out_h):
    """Project ``u_p`` through the shield QP at ``state``; the compiled core of the shield.

    Parameters
    ----------
    state : (6,) float64
        The exact 6-state.
    u_p : (3,) float64
        Proposed inertial velocity ``(vbar_x [m/s], vbar_y [m/s], w_z [rad/s])``.
    a, theta_v : float
        Cardioid size [m] and the visual-lock half-angle in force [rad].
    k : (3,) float64
        Barrier gains [1/s].
    alpha_code : int
        0 for alpha(h) = h, 1 for alpha(h) = h^3.
    margin : float
        Velocity tightening of every normalised row [m/s, rad/s].
    capture : float
        Capture radius [m].
    lag : (3,) float64
        Look-ahead times [s] of the lag compensation (:func:`virtual_state`).
    u_max : (3,) float64
        Box half-widths.
    rho : float
        Slack penalty.
    out_u, out_active, out_slack, out_h : (3,) arrays written in place
        The safe action; which barrier rows are active; each row's violation
        ``max(0, rhs - grad h . u)`` in the row's own units; the barrier values.

    Returns
    -------
    status : int
        0 optimal, 1 relaxed, 2 fallback.
    in_capture : bool
    """
    G = np.empty((3, 3))
    rb = np.empty(3)
    h1, h2, h3, in_capture = shield_rows(state, a, theta_v, k, alpha_code, margin, capture, lag, G, rb)
    out_h[0] = h1
    out_h[1] = h2
    out_h[2] = h3

    A = np.zeros((N_CONSTRAINTS, 5))  # normalised rows; columns 3, 4 are the relaxed QP's slacks
    b = np.empty(N_CONSTRAINTS)
    enabled = normalized_rows(G, rb, u_max, A, b)

    status = OPTIMAL
    cardioid_ok = cardioid_reachable(A, b, enabled, h1, in_capture, u_max)
    found = False
    if cardioid_ok:
        # Screen: a lock row that no u in the box satisfies makes the hard QP infeasible.
        hard_possible = row_reachable(A, b, 1, u_max) and row_reachable(A, b, 2, u_max)
        if hard_possible:
            found, z, act = solve_enumerated(A[:, :3], b, u_p, SETS_3.shape[0], SETS_3, SIZES_3)
            if found:
                for j in range(3):
                    out_u[j] = min(max(z[j], -u_max[j]), u_max[j])  # within CERT_TOL already
                    out_active[j] = act[j]
                found = rows_hold(A, b, out_u, True, PRIMAL_TOL)  # recheck every hard row at the returned u
        if not found:
            inv = 1.0 / math.sqrt(rho)
            for i in range(1, 3):
                if enabled[i]:
                    A[i, 2 + i] = inv
            zp = np.zeros(5)
            for j in range(3):
                zp[j] = u_p[j]
            found, z, act = solve_enumerated(A, b, zp, SETS_5.shape[0], SETS_5, SIZES_5)
            if found:
                status = RELAXED
                for j in range(3):
                    out_u[j] = min(max(z[j], -u_max[j]), u_max[j])
                    out_active[j] = act[j]
                found = rows_hold(A, b, out_u, False, PRIMAL_TOL)  # recheck the cardioid row and the box
    if not found:
        status = FALLBACK
        fallback_action(G, u_max, out_u)
        for j in range(3):
            out_active[j] = False
    row_violation(G, rb, out_u, out_slack)
    return status, in_capture


@njit(cache=True)
def project_batch(states, u_ps, thetas, a, k, alpha_code, margin, capture, lag, u_max, rho,
                  out_u, out_active, out_slack, out_h, out_status, out_capture):
    """:func:`project_one` over N states: states (N, 6), u_ps (N, 3), thetas (N,) half-angles."""
    for n in range(states.shape[0]):
        st, cap = project_one(states[n], u_ps[n], a, thetas[n], k, alpha_code, margin, capture, lag, u_max, rho,
                              out_u[n], out_active[n], out_slack[n], out_h[n])
        out_status[n] = st
        out_capture[n] = cap

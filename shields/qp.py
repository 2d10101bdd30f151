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

from slider_gym.barriers import barrier_kernel

OPTIMAL, RELAXED, FALLBACK = 0, 1, 2
STATUS_NAMES = ("optimal", "relaxed", "fallback")
ALPHA_CODES = {"linear": 0, "cubic": 1}

PRIMAL_TOL = 1e-9  # feasibility tolerance on a normalised row [m/s or rad/s]
DUAL_TOL = 1e-10  # tolerance on the sign of a multiplier
PIVOT_TOL = 1e-12  # below this pivot an active set is treated as singular
N_CONSTRAINTS = 9


def _active_set_table(max_size: int, need_any_of: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All non-singular-by-construction active sets of size <= max_size, by size.

    With ``need_any_of``, only sets holding at least one of those constraints.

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


@njit(cache=True)
def _solve_on_set(gram, res, members, k, M, lam):
    """Multipliers of the equality QP on ``members[:k]``: ``(A_S A_S^T) lam = -(A_S zp - b_S)``.

    Gaussian elimination with partial pivoting; returns False if the set is singular.
    """
    for i in range(k):
        ri = members[i]
        lam[i] = -res[ri]
        for l in range(k):
            M[i, l] = gram[ri, members[l]]
    for c in range(k):
        p = c
        best = abs(M[c, c])
        for r in range(c + 1, k):
            if abs(M[r, c]) > best:
                best = abs(M[r, c])
                p = r
        if best < PIVOT_TOL:
            return False
        if p != c:
            for l in range(k):
                tmp = M[c, l]
                M[c, l] = M[p, l]
                M[p, l] = tmp
            tmp = lam[c]
            lam[c] = lam[p]
            lam[p] = tmp
        for r in range(c + 1, k):
            f = M[r, c] / M[c, c]
            for l in range(c, k):
                M[r, l] -= f * M[c, l]
            lam[r] -= f * lam[c]
    for c in range(k - 1, -1, -1):
        acc = lam[c]
        for l in range(c + 1, k):
            acc -= M[c, l] * lam[l]
        lam[c] = acc / M[c, c]
    return True


@njit(cache=True)
def _most_violated(gram, res, members, k, lam):
    """Index of the most violated constraint at ``z = zp + A_S^T lam`` (-1 if none)."""
    worst = -PRIMAL_TOL
    idx = -1
    for r in range(res.shape[0]):
        acc = res[r]
        for i in range(k):
            acc += gram[r, members[i]] * lam[i]
        if acc < worst:
            worst = acc
            idx = r
    return idx


@njit(cache=True)
def solve_enumerated(A, b, zp, n_sets, sets, sizes):
    """Exact minimiser of ``||z - zp||^2`` s.t. ``A z >= b``, certified by the KKT conditions.

    A point ``z = zp + A_S^T lam`` with ``lam >= 0`` that satisfies every constraint
    is the unique optimum (strictly convex QP). Candidate sets S come first from a
    short greedy active-set pass (add the most violated constraint, drop the most
    negative multiplier), then, if that has not certified a point, from the full
    table of sets in order of size, so the answer never depends on the heuristic.

    Parameters
    ----------
    A : (9, n) float64
        Constraint rows (rows of zeros with ``b = -1`` are disabled constraints).
    b : (9,) float64
        Right-hand sides.
    zp : (n,) float64
        The point to project.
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
    # Gram matrix and residuals once; each candidate set then costs O(k^3 + m k).
    gram = np.empty((m, m))
    res = np.empty(m)  # A zp - b
    for r in range(m):
        acc = -b[r]
        for j in range(n):
            acc += A[r, j] * zp[j]
        res[r] = acc
        for q in range(r + 1):
            acc = 0.0
            for j in range(n):
                acc += A[r, j] * A[q, j]
            gram[r, q] = acc
            gram[q, r] = acc
    M = np.empty((5, 5))
    lam = np.empty(5)
    members = np.empty(5, dtype=np.int64)
    z = zp.copy()
    active = np.zeros(m, dtype=np.bool_)

    found = False
    k = 0
    for _ in range(4 * m):
        if not _solve_on_set(gram, res, members, k, M, lam):
            break
        neg = -1
        for i in range(k):
            if lam[i] < -DUAL_TOL and (neg < 0 or lam[i] < lam[neg]):
                neg = i
        if neg >= 0:
            for i in range(neg, k - 1):
                members[i] = members[i + 1]
            k -= 1
            continue
        add = _most_violated(gram, res, members, k, lam)
        if add < 0:
            found = True
            break
        if k == n:
            break
        members[k] = add
        k += 1

    if not found:
        for s in range(n_sets):
            k = sizes[s]
            if k > n:
                continue
            for i in range(k):
                members[i] = sets[s, i]
            if not _solve_on_set(gram, res, members, k, M, lam):
                continue
            ok = True
            for i in range(k):
                if lam[i] < -DUAL_TOL:
                    ok = False
                    break
            if ok and _most_violated(gram, res, members, k, lam) < 0:
                found = True
                break
    if not found:
        return False, z, active
    for j in range(n):
        acc = zp[j]
        for i in range(k):
            acc += A[members[i], j] * lam[i]
        z[j] = acc
    for i in range(k):
        active[members[i]] = True
    return True, z, active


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
                    out_u[j] = min(max(z[j], -u_max[j]), u_max[j])  # within PRIMAL_TOL already
                    out_active[j] = act[j]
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

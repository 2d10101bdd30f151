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

from shields import margins

OPTIMAL, RELAXED, FALLBACK = 0, 1, 2
STATUS_NAMES = ("optimal", "relaxed", "fallback")
ALPHA_CODES = margins.ALPHA_CODES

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


KEEPOUT, CAPTURE = 0, 1
MODE_NAMES = ("keepout", "capture")
OB_B1, OB_B2, OB_B3, OB_LOCK_CERT, OB_TV, OB_MEMORY = range(6)
N_OUTB = 6
"""Layout of ``project_one``'s ``out_b``: the second-order barriers, the lock certificate at the config's
``theta_v`` (1.0 / 0.0), the half-angle the rows used [rad], and the certificate memory for the next period."""
MEM_KEEPOUT, MEM_LOCK, MEM_CAPTURE = 1, 2, 4
"""Bits of the certificate memory: which sets the true state is known to be in at the next sample, because
their rows held, certified, over the period just projected (``docs/safety.md``, "The capture rule")."""
AUTO_LOCK = -1.0
"""Pass as ``tv`` to let :func:`project_one` choose the half-angle (the finite-time lock mode)."""


@njit(cache=True)
def mode_rows(mode, state, tv, sp, G, rb, ubox, hv, bv, dh, db, ok):
    """The barrier rows and the box of one mode, at the state estimate ``state``.

    ``KEEPOUT``: rows h1, h2, h3 (:func:`shields.margins.derived_row`), and with the
    derived margin the box U limited near the port to ``port_speed_gain * |r|`` on
    each translational axis. ``CAPTURE`` (derived margin only): row 0 is the capture
    disk, rows 1, 2 are off, the box is U limited to ``port_speed_gain * rho_c`` (the
    keep-out box's limit at the disk's edge).

    With ``margin = 0`` (the paper's QP) ``KEEPOUT`` has the paper's rows and the box
    U, and inside the capture radius the two lock rows are off (the paper: the lock
    need not be considered once the port is reached; their gradients are singular
    there).

    Fills ``G`` (3, 3) and ``rb`` (3,) (a row that is off has ``G_i = 0``, ``rb_i =
    -inf``), ``ubox`` (3,), and per row the barrier value ``hv``, its second-order form
    ``bv``, and the estimate-error bounds ``dh``, ``db``, and whether it is defined, ``ok``.
    """
    margin = sp[margins.P_MARGIN]
    diag = np.empty(8)
    g = np.empty(3)
    ubox[0], ubox[1], ubox[2] = sp[margins.P_UMAX_X], sp[margins.P_UMAX_Y], sp[margins.P_UMAX_W]
    if margin > 0.0:
        # the port speed limit: kappa |r| outside the capture disk, kappa rho_c inside it (continuous at its edge)
        dist = math.hypot(state[0], state[1]) if mode == KEEPOUT else sp[margins.P_CAPTURE]
        lim = sp[margins.P_KAPPA] * dist
        ubox[0] = min(ubox[0], lim)
        ubox[1] = min(ubox[1], lim)
    kinds = (margins.CARDIOID, margins.LOCK_LEFT, margins.LOCK_RIGHT)
    for i in range(3):
        if mode == CAPTURE and i > 0:
            ok[i] = False
        else:
            kind = kinds[i] if mode == KEEPOUT else margins.DISK
            b, h, bval, dhi, dbi, oki = margins.derived_row(kind, state, tv, ubox, sp, g, diag)
            ok[i] = oki
            hv[i], bv[i], dh[i], db[i] = h, bval, dhi, dbi
            if oki:
                G[i, 0], G[i, 1], G[i, 2] = g[0], g[1], g[2]
                rb[i] = b
        if not ok[i]:
            G[i, 0] = G[i, 1] = G[i, 2] = 0.0
            rb[i] = -np.inf
            if mode == CAPTURE or i > 0:
                hv[i] = bv[i] = np.nan
                dh[i] = db[i] = np.inf
    if mode == KEEPOUT and margin == 0.0:
        cap = sp[margins.P_CAPTURE]
        if state[0] * state[0] + state[1] * state[1] <= cap * cap:
            for i in range(1, 3):
                G[i, 0] = G[i, 1] = G[i, 2] = 0.0
                rb[i] = -np.inf
                ok[i] = False
    return True


@njit(cache=True)
def normalized_rows(G, rb, ubox, A, b):
    """Fill the 9-constraint system ``A[:, :3] u >= b`` from the barrier rows and the box.

    Rows 0-2 are ``G_i / |G_i| . u >= rb_i / |G_i|``; a row with a zero gradient or
    that is off (``rb_i = -inf``) becomes ``0 . u >= -1``, always satisfied and
    never active. Rows 3-8 are the box ``-ubox <= u <= ubox``. Returns which barrier
    rows are enabled.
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
        b[3 + j] = -ubox[j]
        A[6 + j, j] = -1.0
        b[6 + j] = -ubox[j]
    return enabled


@njit(cache=True)
def row_reachable(A, b, i, ubox):
    """Whether some u in the box satisfies normalised row ``i`` alone."""
    reach = 0.0
    for j in range(3):
        reach += abs(A[i, j]) * ubox[j]
    return reach >= b[i] - PRIMAL_TOL


@njit(cache=True)
def fallback_action(G, ubox, out_u):
    """``ubox * sign(G_0)``: the box action that does most for row 0 (the cardioid, or the
    capture disk). A component below ``1e-9 |G_0|`` counts as zero (round-off, e.g. on
    the symmetry axis, must not pick a side); the yaw rate is 0 when row 0 ignores it.
    """
    nrm = norm3(G[0, 0], G[0, 1], G[0, 2])
    for j in range(3):
        g = G[0, j]
        if abs(g) <= 1e-9 * nrm:
            out_u[j] = 0.0
        else:
            out_u[j] = ubox[j] if g > 0.0 else -ubox[j]


@njit(cache=True)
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


@njit(cache=True)
def _solve_mode(A, b, enabled, u_p, rho, ubox, relaxed, out_u, out_active):
    """The hard QP (``relaxed=False``) or the relaxed one on the normalised system; True if solved."""
    if not row_reachable(A, b, 0, ubox):
        return False
    if not relaxed:
        if not (row_reachable(A, b, 1, ubox) and row_reachable(A, b, 2, ubox)):
            return False
        found, z, act = solve_enumerated(A[:, :3], b, u_p, SETS_3.shape[0], SETS_3, SIZES_3)
    else:
        Ar = A.copy()
        inv = 1.0 / math.sqrt(rho)
        for i in range(1, 3):
            if enabled[i]:
                Ar[i, 2 + i] = inv
        zp = np.zeros(5)
        for j in range(3):
            zp[j] = u_p[j]
        found, z, act = solve_enumerated(Ar, b, zp, SETS_5.shape[0], SETS_5, SIZES_5)
    if found:
        for j in range(3):
            out_u[j] = min(max(z[j], -ubox[j]), ubox[j])  # within PRIMAL_TOL already
            out_active[j] = act[j]
    return found


@njit(cache=True)
def lock_certified(hv, bv, dh, db, ok, shift):
    """Whether the lock rows' values certify that the true ``h2, h3, B2, B3`` are >= 0 at a
    half-angle ``shift`` [rad] wider than the one they were computed with."""
    cert = ok[1] and ok[2]
    for i in range(1, 3):
        cert = cert and hv[i] + shift - dh[i] >= 0.0 and bv[i] + shift - db[i] >= 0.0
    return cert


@njit(cache=True)
def project_one(state, u_p, tv, sp, memory, out_u, out_active, out_slack, out_h, out_b):
    """Project ``u_p`` through the shield QP at the state estimate ``state``; the compiled core.

    Parameters
    ----------
    state : (6,) float64
        The state estimate ``(r_x, r_y, theta, v_x, v_y, w_z)`` (the exact state
        when there is no declared estimate error).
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
    Gk = np.zeros((3, 3))
    rbk = np.empty(3)
    boxk = np.empty(3)
    hv, bv, dh, db = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    okk = np.zeros(3, dtype=np.bool_)
    theta_v = sp[margins.P_THETA_V]
    mem_lock = (memory & MEM_LOCK) != 0
    if tv < 0.0:
        mode_rows(KEEPOUT, state, theta_v, sp, Gk, rbk, boxk, hv, bv, dh, db, okk)
        if not (mem_lock or lock_certified(hv, bv, dh, db, okk, 0.0)):
            tv = sp[margins.P_THETA_V_BAR]
            mode_rows(KEEPOUT, state, tv, sp, Gk, rbk, boxk, hv, bv, dh, db, okk)
        else:
            tv = theta_v
    else:
        mode_rows(KEEPOUT, state, tv, sp, Gk, rbk, boxk, hv, bv, dh, db, okk)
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
    inside = margin > 0.0 and math.hypot(state[0], state[1]) - sp[margins.P_EPS_R] <= rc  # may be inside
    cap_ok = False

    A = np.zeros((N_CONSTRAINTS, 5))  # normalised rows; columns 3, 4 are the relaxed QP's slacks
    b = np.empty(N_CONSTRAINTS)
    u_try = np.empty(3)
    act_try = np.zeros(3, dtype=np.bool_)
    best = np.inf
    status = FALLBACK
    mode = KEEPOUT

    if (not inside) or (keep_ok and lock_ok):
        enabled = normalized_rows(Gk, rbk, boxk, A, b)
        if _solve_mode(A, b, enabled, u_p, sp[margins.P_RHO], boxk, False, u_try, act_try):
            best = (u_try[0] - u_p[0]) ** 2 + (u_try[1] - u_p[1]) ** 2 + (u_try[2] - u_p[2]) ** 2
            status, mode = OPTIMAL, KEEPOUT
            for j in range(3):
                out_u[j], out_active[j] = u_try[j], act_try[j]
    Gc = np.zeros((3, 3))
    rbc = np.empty(3)
    boxc = np.empty(3)
    if inside:
        hc, bc, dhc, dbc = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
        okc = np.zeros(3, dtype=np.bool_)
        mode_rows(CAPTURE, state, tv, sp, Gc, rbc, boxc, hc, bc, dhc, dbc, okc)
        cap_ok = (hc[0] - dhc[0] >= 0.0 and bc[0] - dbc[0] >= 0.0) or (memory & MEM_CAPTURE) != 0
        if cap_ok:
            enabled = normalized_rows(Gc, rbc, boxc, A, b)
            if _solve_mode(A, b, enabled, u_p, sp[margins.P_RHO], boxc, False, u_try, act_try):
                cost = (u_try[0] - u_p[0]) ** 2 + (u_try[1] - u_p[1]) ** 2 + (u_try[2] - u_p[2]) ** 2
                if cost < best:
                    best = cost
                    status, mode = OPTIMAL, CAPTURE
                    for j in range(3):
                        out_u[j], out_active[j] = u_try[j], act_try[j]
    if status == FALLBACK and ((not inside) or keep_ok):
        enabled = normalized_rows(Gk, rbk, boxk, A, b)
        if _solve_mode(A, b, enabled, u_p, sp[margins.P_RHO], boxk, True, u_try, act_try):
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
def project_batch(states, u_ps, thetas, sp, memories, out_u, out_active, out_slack, out_h, out_b, out_status,
                  out_mode):
    """:func:`project_one` over N states: states (N, 6), u_ps (N, 3), thetas (N,) half-angles, memories (N,)."""
    for n in range(states.shape[0]):
        st, md = project_one(states[n], u_ps[n], thetas[n], sp, memories[n], out_u[n], out_active[n], out_slack[n],
                             out_h[n], out_b[n])
        out_status[n] = st
        out_mode[n] = md

"""The mode rows: each mode's barrier rows and box, normalised into the QP's 9-row system, and their checks.

The middle of :mod:`shields.qp`: it builds, from the state estimate, the port and the shield's
parameters (:func:`shields.margins.shield_params`), the rows that the solvers below
(:mod:`shields.qp.active_set`, :mod:`shields.qp.relaxed`) take, and the ladder above
(:mod:`shields.qp.ladder`) decides with: the lock certificate (:func:`lock_certified`), the port check
(:func:`port_ok`), the fallback action and each row's violation.

With the config's ``margin = 0`` the rows are the paper's, ``grad h_i . u >= -k_i alpha(h_i)``, and the
box is U: exactly the paper's QP. With the derived margin (``margin >= 1``) they are the rows of
:mod:`shields.margins` (second-order barriers matched to the lag, a bound on one period's change, the
declared uncertainty) and the box is U limited near the port (``docs/safety.md`` derives it all). Each
row is divided by ``|G_i|`` (same feasible set, better conditioning).

Modes: ``KEEPOUT`` (rows h1, h2, h3) and, with the derived margin where the Slider may be inside the
capture disk, ``CAPTURE`` (the disk's row, the lock rows off).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from shields import margins
from shields.qp.active_set import CERT_TOL, PRIMAL_TOL
from shields.qp.exact import norm3
from slider_gym.barriers import barrier_kernel
from slider_gym.jit import kernel

KEEPOUT, CAPTURE = 0, 1
MODE_NAMES = ("keepout", "capture")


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


N_MODE_ROWS = 18
"""The size of a mode's rows block: ``G`` (3 x 3, row-major), ``rb`` (3,), ``box`` (6,), read with
:func:`split_rows`."""
N_ROW_VALUES = 12
"""The size of a mode's values block (4, 3): per row ``h``, ``B``, ``dh``, ``dB``, read with
:func:`split_values`."""


@njit(cache=True, inline="always")
def split_rows(rows):
    """Views ``(G (3, 3), rb (3,), box (6,))`` of a rows block (``N_MODE_ROWS``,)."""
    return rows[0:9].reshape((3, 3)), rows[9:12], rows[12:18]


@njit(cache=True, inline="always")
def split_values(vals):
    """Views ``(hv, bv, dh, db)`` (3,) each of a values block (4, 3)."""
    return vals[0], vals[1], vals[2], vals[3]


@njit(cache=True)
def mode_rows(mode, state, port, tv, sp, first=0):
    """:func:`mode_rows_work` with its own scratch and outputs: returns ``(G, rb, box, hv, bv, dh, db, ok)``
    (views of fresh blocks); ``first = 1`` computes the box and the period's bounds, then the rows from 1
    on (row 0 is left zero and off)."""
    rows = np.zeros(N_MODE_ROWS)
    vals = np.empty((4, 3))
    ok = np.zeros(3, dtype=np.bool_)
    work = np.empty(N_ROW_WORK)
    if first > 0:
        mode_rows_work(mode, state, port, tv, sp, rows, vals, ok, 0, work, 1)
    mode_rows_work(mode, state, port, tv, sp, rows, vals, ok, first, work, 0)
    G, rb, box = split_rows(rows)
    hv, bv, dh, db = split_values(vals)
    return G, rb, box, hv, bv, dh, db, ok


N_ROW_WORK = 31 + margins.N_POSE
"""The size of :func:`mode_rows_work`'s scratch."""


@kernel
def mode_rows_work(mode, state, port, tv, sp, rows, vals, ok, first, work, only_bounds):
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

    Fills the rows block ``rows`` (``N_MODE_ROWS``, :func:`split_rows`): ``G`` (3, 3) and ``rb`` (3,) (a
    row that is off has ``G_i = 0``, ``rb_i = -inf``), ``box`` (6,) (the lower bounds of ``u``, then the
    upper ones); the values block ``vals`` (4, 3, :func:`split_values`): per row the barrier value ``hv``,
    its second-order form ``bv``, and the estimate-error bounds ``dh``, ``db``; and whether each row is
    defined, ``ok`` (3,) bool.

    ``work`` (``N_ROW_WORK``,) is scratch that keeps the period's bounds between calls: with ``first = 1``
    only the rows from 1 on are (re)computed (the lock rows at another half-angle; row 0, the box and the
    period's bounds do not depend on it), from the bounds a previous call with ``first = 0`` left in
    ``work`` for the same state, port and mode. With ``only_bounds`` only the box and those bounds.
    """
    G, rb, box = split_rows(rows)
    hv, bv, dh, db = split_values(vals)
    margin = sp[margins.P_MARGIN]
    # scratch: the margin's terms, a gradient, the period's bounds, the barrier's local form
    diag, g, pb, rel, loc, pose = work[0:8], work[8:11], work[11:20], work[20:24], work[24:31], work[31:N_ROW_WORK]
    rx, ry = state[0] - port[0], state[1] - port[1]
    if first == 0:
        mode_box(mode, state, port, sp, box, pb, rel)
    if only_bounds:
        return True
    kinds = (margins.CARDIOID, margins.LOCK_LEFT, margins.LOCK_RIGHT)
    margins.pose_values(state, port, tv, box, sp, pose, mode == KEEPOUT)  # shared by the mode's rows
    for i in range(first, 3):
        if mode == CAPTURE and i > 0:
            ok[i] = False
        else:
            kind = kinds[i] if mode == KEEPOUT else margins.DISK
            b, h, bval, dhi, dbi, oki = margins.row_with_bounds(kind, state, port, box, sp, pb, rel, pose, g, diag,
                                                                      loc)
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
    """:func:`normalized_rows_work`; returns which barrier rows are enabled (3,) bool."""
    enabled = np.zeros(3, dtype=np.bool_)
    normalized_rows_work(G, rb, box, A, b, enabled)
    return enabled


@kernel
def normalized_rows_work(G, rb, box, A, b, enabled):
    """Fill the 9-constraint system ``A[:, :3] u >= b`` from the barrier rows and the box.

    Rows 0-2 are ``G_i / |G_i| . u >= rb_i / |G_i|``; a row that is off (``rb_i =
    -inf``) or has a zero gradient and ``rb_i <= 0`` becomes ``0 . u >= -1``, always
    satisfied and never active; a zero gradient with ``rb_i > 0``, or ``rb_i = +inf`` (a row that no command
    satisfies, :func:`shields.margins.row_with_bounds` where the period has no bound), becomes ``0 . u >= 1``,
    which no command satisfies. Rows 3-8 are the box ``box[:3] <= u <= box[3:]``. Writes which barrier
    rows are enabled into ``enabled`` (3,) bool.
    """
    for i in range(3):
        enabled[i] = False
        nrm = norm3(G[i, 0], G[i, 1], G[i, 2])
        for j in range(3):
            A[i, j] = 0.0
        if nrm > 0.0 and -np.inf < rb[i] < np.inf:
            enabled[i] = True
            for j in range(3):
                A[i, j] = G[i, j] / nrm
            b[i] = rb[i] / nrm
        elif (nrm == 0.0 and rb[i] > 0.0) or rb[i] == np.inf:
            # a zero gradient that must be raised (e.g. the cusp, or the capture disk's centre, moving), or a row
            # that asks for +inf: no command can, so the row is infeasible: 0 . u >= 1, never reachable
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


INFEASIBLE_MARGIN = 100.0 * CERT_TOL
"""The relative margin by which :func:`rows_infeasible`'s certificate must hold: 100 times the solver's own
acceptance tolerance, so that no point the solver would accept (each row within ``CERT_TOL``, relative)
can exist where the certificate holds."""


@kernel
def _farkas_gap(A, b, box, big, y0, y1, y2):
    """For weights ``y >= 0`` (summing to 1) on rows 0-2 of ``A u >= b`` (:func:`normalized_rows_work`'s
    system): ``y . b`` less the most ``y . (A u)`` can be over the box, less the margin (positive: no u in the
    box satisfies the three rows). ``big`` bounds ``|u|`` and the box's bounds (:func:`rows_infeasible`)."""
    gap = y0 * b[0] + y1 * b[1] + y2 * b[2]
    scale = y0 * max(1.0, abs(b[0])) + y1 * max(1.0, abs(b[1])) + y2 * max(1.0, abs(b[2]))
    reach = 0.0
    for j in range(3):
        c = y0 * A[0, j] + y1 * A[1, j] + y2 * A[2, j]
        reach += max(c * box[j], c * box[3 + j])
        scale += abs(c) * big
    return gap - reach - INFEASIBLE_MARGIN * (scale + big)


@kernel
def rows_infeasible(A, b, box):
    """Whether no u in the box satisfies rows 0-2 of the normalised system together, by a Farkas certificate:
    weights ``y >= 0`` on the rows with ``max over the box of y . (A u) < y . b`` by more than
    :data:`INFEASIBLE_MARGIN` (relative). False means not certified (the QP may still be infeasible).

    ``max over the box of y . (A u)`` is a sum of ``max(c_j lo_j, c_j hi_j)`` with ``c = A^T y``, so the gap is
    concave and piecewise linear in y, linear where no ``c_j`` changes sign; its maximum over the simplex is
    at a vertex of that subdivision: a simplex vertex (a row alone), a point of an edge where some ``c_j = 0``
    (two rows), or an interior point where two of the ``c_j`` vanish (three rows). All of them are tried. The
    margin makes it sound against the solver it saves: a point that the solver accepts (each of the nine rows
    within ``CERT_TOL`` of holding, relative to ``max(1, |b_i|, |u|)``) bounds the gap at every y by less than
    the margin, so where the certificate holds the solver's table would find no set."""
    big = 1.0
    for j in range(3):
        big = max(big, abs(box[j]), abs(box[3 + j]))
    big *= 2.0  # bounds |u| (<= sqrt(3) x the box's largest bound) and a box bound, for the solver's tolerance
    for i in range(3):
        if _farkas_gap(A, b, box, big, 1.0 if i == 0 else 0.0, 1.0 if i == 1 else 0.0, 1.0 if i == 2 else 0.0) > 0.0:
            return True
    for p in range(3):
        for q in range(p + 1, 3):
            for j in range(3):
                den = A[p, j] - A[q, j]
                if den == 0.0:
                    continue
                t = A[p, j] / den  # (1 - t) A[p, j] + t A[q, j] = 0
                if not 0.0 < t < 1.0:
                    continue
                y0 = 1.0 - t if p == 0 else 0.0
                y1 = t if q == 1 else (1.0 - t if p == 1 else 0.0)
                y2 = t if q == 2 else 0.0
                if _farkas_gap(A, b, box, big, y0, y1, y2) > 0.0:
                    return True
    for j in range(3):
        for k in range(j + 1, 3):
            # y orthogonal to the columns j and k of rows 0-2: their cross product
            y0 = A[1, j] * A[2, k] - A[2, j] * A[1, k]
            y1 = A[2, j] * A[0, k] - A[0, j] * A[2, k]
            y2 = A[0, j] * A[1, k] - A[1, j] * A[0, k]
            total = y0 + y1 + y2
            if total == 0.0:
                continue
            y0, y1, y2 = y0 / total, y1 / total, y2 / total
            if y0 < 0.0 or y1 < 0.0 or y2 < 0.0:
                continue
            if _farkas_gap(A, b, box, big, y0, y1, y2) > 0.0:
                return True
    return False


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


@kernel
def lock_certified(hv, bv, dh, db, ok, shift):
    """Whether the lock rows' values certify that the true ``h2, h3, B2, B3`` are >= 0 at a
    half-angle ``shift`` [rad] wider than the one they were computed with."""
    cert = ok[1] and ok[2]
    for i in range(1, 3):
        cert = cert and hv[i] + shift - dh[i] >= 0.0 and bv[i] + shift - db[i] >= 0.0
    return cert


@kernel
def port_ok(port, sp):
    """Whether ``port`` (4,) is finite and its speed within the station bound ``sp[P_PORT_V]`` (with the
    relative slack ``1e-9`` that :class:`shields.Shield` allows)."""
    for j in range(4):
        if not math.isfinite(port[j]):
            return False
    return math.hypot(port[2], port[3]) <= sp[margins.P_PORT_V] * (1.0 + 1e-9)

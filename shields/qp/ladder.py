"""The mode ladder, written once: which modes are candidates, when to relax, which fallback, the new memory.

The top of :mod:`shields.qp`'s solve: it builds each mode's rows (:mod:`shields.qp.rows`) and calls a
``solve`` of one QP for each decision it takes. :func:`ladder` is generic in that ``solve``: the compiled
path (:func:`project_one_work`) inlines it with :func:`shields.qp.relaxed._solve_mode`, and the cvxpy
backend (:class:`shields.shield.Shield` with ``backend="cvxpy"``) runs the same function as Python with a
solve of its own, so both backends take the same decisions (``docs/safety.md``, "The capture rule"):

- modes: ``KEEPOUT`` (rows h1, h2, h3) and, with the derived margin where the Slider may be inside the
  capture disk, ``CAPTURE`` (the disk's row, the lock rows off); each mode whose set certainly holds the
  true state is a candidate, and the answer closest to ``u_p`` wins;
- ``optimal``: a candidate's hard QP (rechecked: all rows hold);
- ``relaxed``: no hard QP is feasible: the keep-out mode's lock rows are relaxed (the cardioid row and
  the box stay hard);
- ``fallback``: even the cardioid (or the capture disk's) row is infeasible in the box, or an answer
  failed its recheck. The action is ``box * sign(G_0)``, the action that does most for that row.

The result of one projection is one float64 record of ``N_RES`` entries, owned here (:data:`RESULT`): the
safe action, the proposed action, the rows' violations, the barrier values, their second-order forms, the
lock certificate, the half-angle used, the certificate memory, the correction and the active rows. Callers
read it through :data:`RESULT` or :func:`result_fields` (Python) or the compiled accessors
(:func:`result_memory`, :func:`result_u`, ...), not by offset.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from shields import margins
from shields.qp.active_set import N_CONSTRAINTS
from shields.qp.relaxed import N_QP_BWORK, N_QP_IWORK, N_QP_WORK, _solve_mode
from shields.qp.rows import (CAPTURE, KEEPOUT, N_ROW_WORK, fallback_action, lock_certified, mode_rows_work,
                             normalized_rows_work, row_violation, split_rows, split_values)
from slider_gym.barriers import WRAP_DIRECT, wrap_heading
from slider_gym.jit import kernel

OPTIMAL, RELAXED, FALLBACK = 0, 1, 2
STATUS_NAMES = ("optimal", "relaxed", "fallback")

MEM_KEEPOUT, MEM_LOCK, MEM_CAPTURE = 1, 2, 4
"""Bits of the certificate memory: which sets the true state is known to be in at the next sample, because
their rows held, certified, over the period just projected (``docs/safety.md``, "The capture rule")."""
MEM_ALL = MEM_KEEPOUT | MEM_LOCK | MEM_CAPTURE
""":attr:`shields.ShieldResult.memory` is an integer in ``[0, MEM_ALL]``."""
AUTO_LOCK = -1.0
"""Pass as ``tv`` to let :func:`project_one` choose the half-angle (the finite-time lock mode)."""

# ----------------------------------------------------------------- the result record
OB_B1, OB_B2, OB_B3, OB_LOCK_CERT, OB_TV, OB_MEMORY = range(6)
N_OUTB = 6
"""Layout of the record's ``b`` block (``RESULT.b_block``, and :attr:`shields.BatchResult.b`): the
second-order barriers, the lock certificate at the config's ``theta_v`` (1.0 / 0.0), the half-angle the rows
used [rad], and the certificate memory for the next period."""
_R_U, _R_UP, _R_SLACK, _R_H, _R_B = 0, 3, 6, 9, 12
_R_CORRECTION = _R_B + N_OUTB
_R_ACTIVE = _R_CORRECTION + 1
N_RES = _R_ACTIVE + 3
"""The size of one projection's result record (float64)."""


class ResultIndex(NamedTuple):
    """Where each field of a result record is: index a record ``res`` (..., ``N_RES``) with
    ``res[..., RESULT.u]``. ``u``, ``u_policy``, ``slack``, ``h``, ``b`` (3 each) [m/s, rad/s; the rows'
    units; m^4, rad]; ``b_block`` (``N_OUTB``) the ``b`` block with the certificate, half-angle and memory;
    ``lock_certified`` (1.0 / 0.0), ``theta_v`` [rad], ``memory`` (an integer, stored as float64),
    ``correction`` ``|u - u_policy|``; ``active`` (3) the active rows as 1.0 / 0.0."""

    u: slice
    u_policy: slice
    slack: slice
    h: slice
    b: slice
    b_block: slice
    lock_certified: int
    theta_v: int
    memory: int
    correction: int
    active: slice


RESULT = ResultIndex(slice(_R_U, _R_U + 3), slice(_R_UP, _R_UP + 3), slice(_R_SLACK, _R_SLACK + 3),
                     slice(_R_H, _R_H + 3), slice(_R_B, _R_B + 3), slice(_R_B, _R_B + N_OUTB), _R_B + OB_LOCK_CERT,
                     _R_B + OB_TV, _R_B + OB_MEMORY, _R_CORRECTION, slice(_R_ACTIVE, _R_ACTIVE + 3))
"""The result record's layout, the one definition: :class:`ResultIndex`."""


def result_fields(res: np.ndarray) -> ResultIndex:
    """Views of every field of the result records ``res`` (..., ``N_RES``), by :data:`RESULT`'s names (a
    :class:`ResultIndex` holding arrays): writing into a view writes the record."""
    if res.shape[-1] != N_RES:
        raise ValueError(f"res must have last axis N_RES = {N_RES}, got shape {res.shape}")
    return ResultIndex(*(res[..., at] for at in RESULT))


@njit(cache=True, inline="always")
def result_u(res):
    """The safe action's view (3,) of one record."""
    return res[_R_U:_R_U + 3]


@njit(cache=True, inline="always")
def result_u_policy(res):
    """The proposed action's view (3,) of one record."""
    return res[_R_UP:_R_UP + 3]


@njit(cache=True, inline="always")
def result_active(res):
    """The active rows' view (3,) of one record (1.0 / 0.0)."""
    return res[_R_ACTIVE:_R_ACTIVE + 3]


@njit(cache=True, inline="always")
def result_b_block(res):
    """The ``b`` block's view (``N_OUTB``,) of one record."""
    return res[_R_B:_R_B + N_OUTB]


@njit(cache=True, inline="always")
def result_memory(res):
    """The certificate memory of one record, as an int."""
    return int(res[_R_B + OB_MEMORY])


@njit(cache=True, inline="always")
def result_lock_certified(res):
    """The lock certificate of one record, as stored (1.0 / 0.0)."""
    return res[_R_B + OB_LOCK_CERT]


@njit(cache=True, inline="always")
def set_correction(res):
    """Write ``|u - u_policy|`` into one record (``sqrt`` of the sum of squares in index order, as
    ``numpy.linalg.norm``); returns whether ``u`` differs from ``u_policy`` in any component."""
    d0, d1, d2 = res[_R_U] - res[_R_UP], res[_R_U + 1] - res[_R_UP + 1], res[_R_U + 2] - res[_R_UP + 2]
    res[_R_CORRECTION] = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    return (res[_R_U] != res[_R_UP]) or (res[_R_U + 1] != res[_R_UP + 1]) or (res[_R_U + 2] != res[_R_UP + 2])


@njit(cache=True)
def record_columns(res):
    """The fields of N result records ``res`` (N, ``N_RES``) as fresh C-contiguous arrays, in one pass:
    ``(u, u_policy, slack, h, b, theta_v, correction, lock_certified, intervened)``: (N, 3) float64 each for
    the first five, (N,) float64 for the half-angle and the correction, (N,) bool for the lock certificate
    (stored ``> 0.5``) and for whether ``u`` differs from ``u_policy`` in any component. The same values as
    numpy's copies of :func:`result_fields`' views (for the vector shield's infos, where one pass over the
    records costs what one strided copy of a field did)."""
    n = res.shape[0]
    u, up, slack, h, b = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    tv, corr = np.empty(n), np.empty(n)
    cert, moved = np.empty(n, dtype=np.bool_), np.empty(n, dtype=np.bool_)
    for i in range(n):
        r = res[i]
        for j in range(3):
            u[i, j] = r[_R_U + j]
            up[i, j] = r[_R_UP + j]
            slack[i, j] = r[_R_SLACK + j]
            h[i, j] = r[_R_H + j]
            b[i, j] = r[_R_B + j]
        tv[i] = r[_R_B + OB_TV]
        corr[i] = r[_R_CORRECTION]
        cert[i] = r[_R_B + OB_LOCK_CERT] > 0.5
        moved[i] = (r[_R_U] != r[_R_UP]) or (r[_R_U + 1] != r[_R_UP + 1]) or (r[_R_U + 2] != r[_R_UP + 2])
    return u, up, slack, h, b, tv, corr, cert, moved


# ----------------------------------------------------------------- the ladder
N_PROJ_WORK = 118 + N_ROW_WORK + N_QP_WORK + 6  # the last 6: the state with a huge heading reduced
N_PROJ_IWORK = N_QP_IWORK
N_PROJ_BWORK = 9 + N_QP_BWORK + 3
"""The sizes of :func:`project_one_work`'s (and :func:`ladder`'s) float, integer and bool scratch."""


@kernel
def _scaled_cost(u, u_p):
    """``|u - u_p|^2 / s^2`` with ``s = max(1, max |u_p|)``: the QP's objective, comparable between modes,
    without overflow at any finite ``u_p``."""
    s = max(1.0, abs(u_p[0]), abs(u_p[1]), abs(u_p[2]))
    d0, d1, d2 = (u[0] - u_p[0]) / s, (u[1] - u_p[1]) / s, (u[2] - u_p[2]) / s
    return d0 * d0 + d1 * d1 + d2 * d2


def ladder(state, port, u_p, tv, sp, memory, res, active, wf, wi, wb, solve):
    """Project ``u_p`` at the state estimate ``state`` through the modes, with ``solve`` for each QP.

    Parameters
    ----------
    state : (6,) float64
        The state estimate ``(r_x, r_y, theta, v_x, v_y, w_z)`` (the exact state when there is no
        declared estimate error).
    port : (4,) float64
        The port's position [m] and inertial velocity [m/s] at the sample, ``(p_x, p_y, v_x, v_y)``:
        :data:`shields.margins.NO_PORT` for the paper's fixed port.
    u_p : (3,) float64
        Proposed inertial velocity ``(vbar_x [m/s], vbar_y [m/s], w_z [rad/s])``.
    tv : float
        The visual-lock half-angle in force [rad], or ``AUTO_LOCK``: the finite-time lock mode chooses
        it, the config's ``theta_v`` where the estimate (or the memory) certifies the lock (true ``h2,
        h3, B2, B3 >= 0``), ``theta_v_bar`` (which turns the port to the centre of the view) elsewhere.
    sp : (N_PARAMS,) float64
        :func:`shields.margins.shield_params`.
    memory : int
        The certificate memory of the previous period's result (:func:`result_memory`), 0 for none:
        bits ``MEM_KEEPOUT``, ``MEM_LOCK``, ``MEM_CAPTURE`` say that the true state is in the keep-out's
        set (h1, B1 >= 0), the lock's, the capture disk's, because that set's rows held over the last
        period.
    res : (N_RES,) float64, written
        The result record: ``u``, ``slack``, ``h``, the ``b`` block (``u_policy`` and ``correction`` are
        the caller's).
    active : (3,) bool, written
        Which barrier rows are active.
    wf, wi, wb : scratch, ``N_PROJ_WORK`` float64, ``N_PROJ_IWORK`` int64, ``N_PROJ_BWORK`` bool
        (every call starts them afresh).
    solve : function
        ``solve(A, b, enabled, u_p, rho, box, relaxed, out_u, out_active, ws, wi, wb)`` -> bool: the hard
        (``relaxed`` False) or relaxed QP on the normalised system, as :func:`shields.qp.relaxed._solve_mode`;
        it leaves ``A``, ``b`` and ``enabled`` as they are (the relaxed QP reuses the hard one's system).

    Returns
    -------
    status : int
        0 optimal, 1 relaxed, 2 fallback.
    mode : int
        ``KEEPOUT`` or ``CAPTURE`` (the capture rule: the lock rows are off).

    Where the true state is certainly outside the capture disk, ``KEEPOUT`` (hard, then relaxed lock
    rows, then fallback). Where it may be inside, each mode whose set certainly holds the true state (by
    the estimate's bounds or by the memory) is a candidate: ``KEEPOUT`` when h1, B1 and the lock are
    certified (so the Slider leaves the disk only into the safe set, with the lock held), ``CAPTURE`` when
    the disk's h_d, B_d are; the hard QP of each is solved and the answer closest to ``u_p`` wins. Only if
    none is feasible does the shield relax the lock rows (where the keep-out's set is certified), then
    fall back.
    """
    out_u, out_slack, out_h, out_b = res[_R_U:_R_U + 3], res[_R_SLACK:_R_SLACK + 3], res[_R_H:_R_H + 3], \
        res[_R_B:_R_B + N_OUTB]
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
    rows_k, vals_k = wf[0:18], wf[18:30].reshape((4, 3))  # the keep-out mode's rows and values
    rows_c, vals_c = wf[30:48], wf[48:60].reshape((4, 3))  # the capture mode's
    Gk, rbk, boxk = split_rows(rows_k)
    hv, bv, dh, db = split_values(vals_k)
    Gc, rbc, boxc = split_rows(rows_c)
    hc, bc, dhc, dbc = split_values(vals_c)
    A = wf[60:105].reshape((N_CONSTRAINTS, 5))  # normalised rows; columns 3, 4 are the relaxed QP's slacks
    b = wf[105:114]
    u_try = wf[114:117]
    rw = wf[118:118 + N_ROW_WORK]  # mode_rows_work's scratch: keeps the keep-out box's period bounds
    ws = wf[118 + N_ROW_WORK:118 + N_ROW_WORK + N_QP_WORK]  # the solve's
    wbq = wb[9:9 + N_QP_BWORK]
    enabled = wb[9 + N_QP_BWORK:12 + N_QP_BWORK]
    okk, okc, act_try = wb[0:3], wb[3:6], wb[6:9]
    theta_v = sp[margins.P_THETA_V]
    mem_lock = (memory & MEM_LOCK) != 0
    if tv < 0.0:
        mode_rows_work(KEEPOUT, state, port, theta_v, sp, rows_k, vals_k, okk, 0, rw, 0)
        if not (mem_lock or lock_certified(hv, bv, dh, db, okk, 0.0)):
            tv = sp[margins.P_THETA_V_BAR]
            mode_rows_work(KEEPOUT, state, port, tv, sp, rows_k, vals_k, okk, 1, rw, 0)
        else:
            tv = theta_v
    else:
        mode_rows_work(KEEPOUT, state, port, tv, sp, rows_k, vals_k, okk, 0, rw, 0)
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

    normal_k = False  # whether A, b, enabled hold the keep-out mode's normalised rows (a solve leaves them so)
    if (not inside) or (keep_ok and lock_ok):
        normalized_rows_work(Gk, rbk, boxk, A, b, enabled)
        normal_k = True
        if solve(A, b, enabled, u_p, sp[margins.P_RHO], boxk, False, u_try, act_try, ws, wi, wbq):
            best = _scaled_cost(u_try, u_p)
            status, mode = OPTIMAL, KEEPOUT
            for j in range(3):
                out_u[j], active[j] = u_try[j], act_try[j]
    if inside:
        mode_rows_work(CAPTURE, state, port, tv, sp, rows_c, vals_c, okc, 0, rw, 0)
        cap_ok = (hc[0] - dhc[0] >= 0.0 and bc[0] - dbc[0] >= 0.0) or (memory & MEM_CAPTURE) != 0
        if cap_ok:
            normalized_rows_work(Gc, rbc, boxc, A, b, enabled)
            normal_k = False
            if solve(A, b, enabled, u_p, sp[margins.P_RHO], boxc, False, u_try, act_try, ws, wi, wbq):
                cost = _scaled_cost(u_try, u_p)
                if cost < best:
                    best = cost
                    status, mode = OPTIMAL, CAPTURE
                    for j in range(3):
                        out_u[j], active[j] = u_try[j], act_try[j]
    if status == FALLBACK and ((not inside) or keep_ok):
        if not normal_k:
            normalized_rows_work(Gk, rbk, boxk, A, b, enabled)
        if solve(A, b, enabled, u_p, sp[margins.P_RHO], boxk, True, u_try, act_try, ws, wi, wbq):
            status, mode = RELAXED, KEEPOUT
            for j in range(3):
                out_u[j], active[j] = u_try[j], act_try[j]
    if status == FALLBACK:
        if inside and rbc[0] > -np.inf:
            mode = CAPTURE
            fallback_action(Gc, boxc, out_u)
        else:
            mode = KEEPOUT
            fallback_action(Gk, boxk, out_u)
        for j in range(3):
            active[j] = False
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


_ladder_inline = njit(inline="always")(ladder)  # inlined into the cached kernel below, with the compiled solve


def new_work() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fresh scratch ``(wf, wi, wb)`` for :func:`project_one_work` and :func:`ladder`."""
    return np.empty(N_PROJ_WORK), np.empty(N_PROJ_IWORK, dtype=np.int64), np.empty(N_PROJ_BWORK, dtype=np.bool_)


@kernel
def project_one_work(state, port, u_p, tv, sp, memory, res, active, wf, wi, wb):
    """:func:`ladder` with the compiled solve (:func:`shields.qp.relaxed._solve_mode`): the compiled core of a
    projection. The arguments are :func:`ladder`'s; the scratch is reused between calls (a batch allocates it
    once)."""
    return _ladder_inline(state, port, u_p, tv, sp, memory, res, active, wf, wi, wb, _solve_mode)


@njit(cache=True)
def project_one(state, port, u_p, tv, sp, memory, res, active):
    """:func:`project_one_work` with its own scratch; returns ``(status, mode)``."""
    wf = np.empty(N_PROJ_WORK)
    wi = np.empty(N_PROJ_IWORK, dtype=np.int64)
    wb = np.empty(N_PROJ_BWORK, dtype=np.bool_)
    return project_one_work(state, port, u_p, tv, sp, memory, res, active, wf, wi, wb)

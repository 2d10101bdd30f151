"""The entry points of the compiled QP: one checked call per projection, and the batch drivers.

The top of :mod:`shields.qp`, above the ladder (:mod:`shields.qp.ladder`): :class:`shields.Shield` makes one
call of :func:`project_packed` (or :func:`project_record`) per projection, and so does :class:`shields.ShieldWrapper`
(its scratch on the stack, allocation-free): the input checks, the projection and the figures the result reports in one compiled call (numba's dispatch costs per argument, so
few arguments), into one result record (``N_RES``, read with :func:`shields.qp.ladder.result_fields`).
:func:`project_batch` and :func:`project_batch_parallel` project N
states into N records.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, types

from shields.qp.ladder import (N_PROJ_BWORK, N_PROJ_IWORK, N_PROJ_WORK, project_one_work,
                               result_active, result_u_policy, set_correction)
from shields.qp.rows import KEEPOUT, port_ok
from slider_gym.jit import kernel, stack_array

INPUT_BAD_STATE, INPUT_BAD_ACTION, INPUT_BAD_PORT = -1, -2, -3
"""``project_packed``'s status for a non-finite state or action, or a port that is not finite or moves faster
than the parameters' station bound (nothing is solved)."""


N_PACKED_WORK = N_PROJ_WORK + N_PROJ_IWORK + (N_PROJ_BWORK + 3 + 7) // 8
"""Floats of one checked call's scratch (:func:`split_work`): the projection's floats, then room for its
integers and its bools (and the active rows), viewed as those types, in one block on the stack."""


@njit(cache=True, inline="always")
def split_work(w):
    """``(wf, wi, wb, active)``: float64, int64 and bool views (``N_PROJ_WORK``, ``N_PROJ_IWORK``,
    ``N_PROJ_BWORK``, 3) of one float64 block ``w`` of ``N_PACKED_WORK``. Taken inside a kernel, where a view
    costs no reference counting (the batch's chunks, the checked calls, the shielded vector env's chunks)."""
    wb = w[N_PROJ_WORK + N_PROJ_IWORK:].view(np.bool_)
    return (w[:N_PROJ_WORK], w[N_PROJ_WORK:N_PROJ_WORK + N_PROJ_IWORK].view(np.int64), wb[:N_PROJ_BWORK],
            wb[N_PROJ_BWORK:N_PROJ_BWORK + 3])


@kernel
def _project_range(first, stop, states, ports, u_ps, thetas, sp, memories, res, active, out_status, out_mode):
    """The projections of states ``first .. stop - 1`` of :func:`project_batch`'s arrays, with one scratch on the
    stack: the body of both batch drivers, compiled without reference counting (a parallel region calls it once
    per chunk, where it would count every array view at each state's call)."""
    wf, wi, wb, _ = split_work(stack_array(N_PACKED_WORK))
    for n in range(first, stop):
        st, md = project_one_work(states[n], ports[n], u_ps[n], thetas[n], sp, memories[n], res[n], active[n], wf,
                                  wi, wb)
        out_status[n] = st
        out_mode[n] = md


@njit(cache=True)
def project_batch(states, ports, u_ps, thetas, sp, memories, res, active, out_status, out_mode):
    """:func:`shields.qp.ladder.project_one` over N states: states (N, 6), ports (N, 4), u_ps (N, 3), thetas
    (N,) half-angles, memories (N,); written: res (N, ``N_RES``) the records (all but ``u_policy`` and
    ``correction``), active (N, 3) bool, out_status and out_mode (N,) int64."""
    _project_range(0, states.shape[0], states, ports, u_ps, thetas, sp, memories, res, active, out_status, out_mode)


BATCH_CHUNK = 32
"""States per task of :func:`project_batch_parallel` (one scratch each)."""


@njit(cache=True, parallel=True)
def project_batch_parallel(states, ports, u_ps, thetas, sp, memories, res, active, out_status, out_mode):
    """:func:`project_batch` with the states spread over numba's threads (``prange``): the same answers,
    state by state (each projection is independent and deterministic), in chunks of ``BATCH_CHUNK`` states
    that share one scratch."""
    n_all = states.shape[0]
    for c in prange((n_all + BATCH_CHUNK - 1) // BATCH_CHUNK):
        _project_range(c * BATCH_CHUNK, min(n_all, (c + 1) * BATCH_CHUNK), states, ports, u_ps, thetas, sp, memories,
                       res, active, out_status, out_mode)


@kernel
def _project_checked(state, port, u_p, tv, sp, memory, res, active, w):
    """:func:`project_packed` on the caller's scratch ``w`` (``N_PACKED_WORK``; its own active rows unused): the
    checks, the projection (:func:`shields.qp.ladder.project_one_work`) and the correction."""
    for j in range(6):
        if not math.isfinite(state[j]):
            return INPUT_BAD_STATE, KEEPOUT, False
    up = result_u_policy(res)
    for j in range(3):
        up[j] = u_p[j]
        if not math.isfinite(up[j]):
            return INPUT_BAD_ACTION, KEEPOUT, False
    if not port_ok(port, sp):
        return INPUT_BAD_PORT, KEEPOUT, False
    wf, wi, wb, _ = split_work(w)
    status, mode = project_one_work(state, port, up, tv, sp, memory, res, active, wf, wi, wb)
    return status, mode, set_correction(res)


@kernel
def _record_checked(state, port, u_p, tv, sp, memory, res, w):
    """:func:`project_record` on the caller's scratch ``w`` (``N_PACKED_WORK``)."""
    active = split_work(w)[3]
    status, mode, _ = _project_checked(state, port, u_p, tv, sp, memory, res, active, w)
    if status >= 0:
        act = result_active(res)
        for j in range(3):
            act[j] = 1.0 if active[j] else 0.0
    return status, mode


@kernel
def project_packed(state, port, u_p, tv, sp, memory, res, active):
    """:func:`shields.qp.ladder.project_one` with the input checks, in one call, into ``res`` (``N_RES``) and
    ``active`` (3,).

    ``state`` (6,) float64; ``port`` (4,) float64 ``(p_x, p_y, v_x, v_y)`` [m, m/s]
    (:data:`shields.margins.NO_PORT` for the fixed port); ``u_p`` (3,) float32 or float64
    (converted to float64 exactly). ``res`` receives the safe action, a float64 copy of
    ``u_p``, the slacks, the barrier values, the ``b`` block and the correction ``|u - u_p|``
    (``sqrt`` of the sum of squares in index order, as ``numpy.linalg.norm``).

    Returns ``(status, mode, intervened)``: ``status`` as :func:`shields.qp.ladder.ladder`'s, or
    ``INPUT_BAD_STATE`` / ``INPUT_BAD_ACTION`` for a non-finite input, ``INPUT_BAD_PORT`` for a port that
    fails :func:`shields.qp.rows.port_ok`; ``intervened`` whether ``u`` differs from ``u_p`` in any component.
    No allocation: its scratch is on the stack (:func:`slider_gym.jit.stack_array`).
    """
    return _project_checked(state, port, u_p, tv, sp, memory, res, active, stack_array(N_PACKED_WORK))


N_COPY_WORK = N_PACKED_WORK + 13
""":func:`project_record_copy`'s scratch: a checked call's, then the copies of the state, the port and the action."""


@kernel
def project_record_copy(state, port, u_p, tv, sp, memory, res):
    """:func:`project_record` on copies of ``state``, ``port`` and ``u_p`` (made on the stack, ``u_p`` as float64):
    the same answers, for inputs of any strides. :class:`shields.Shield` calls it through its compiled entry
    (:func:`slider_gym.jit.entry_point`, with the strided array types of :data:`RECORD_COPY_TYPES`), so that only
    this copy, not the projection, is compiled for those types."""
    w = stack_array(N_COPY_WORK)
    x, pt, up = w[N_PACKED_WORK:N_PACKED_WORK + 6], w[N_PACKED_WORK + 6:N_PACKED_WORK + 10], w[N_PACKED_WORK + 10:]
    for j in range(6):
        x[j] = state[j]
    for j in range(4):
        pt[j] = port[j]
    for j in range(3):
        up[j] = u_p[j]
    return _record_checked(x, pt, up, tv, sp, memory, res, w[:N_PACKED_WORK])


RECORD_COPY_TYPES = {dtype: (types.float64[:], types.float64[:], dtype[:], types.float64, types.float64[::1],
                             types.int64, types.float64[::1]) for dtype in (types.float64, types.float32)}
"""The argument types of :func:`project_record_copy`'s compiled entries, by ``u_p``'s dtype: ``state``, ``port``
and ``u_p`` one-dimensional of any strides (``state`` and ``port`` float64), the parameters and the record
contiguous float64, the half-angle a float and the memory an integer."""


@kernel
def project_record(state, port, u_p, tv, sp, memory, res):
    """:func:`project_packed` with the active rows written into ``res`` as well (0.0 / 1.0), so that a
    projection is one record (:class:`shields.ShieldResult` reads its fields from it). Returns ``(status,
    mode)``. No allocation (as :func:`project_packed`)."""
    return _record_checked(state, port, u_p, tv, sp, memory, res, stack_array(N_PACKED_WORK))

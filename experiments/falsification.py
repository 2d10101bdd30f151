"""Falsification: adversaries that try to break the shield's guarantee, compiled.

Two adversaries, both playing against the shielded closed loop on the plant:

- **greedy**: at each period it tries every action of a grid (directions x
  magnitudes, times an action scale that can reach 1e300), projects each through
  the shield at the current state estimate, predicts the next state on the plant,
  and plays the one whose predicted next state is worst: closest to the keep-out
  (``h1 / |grad h1|``, a signed distance), or, with ``objective="lock"``, closest to
  losing the lock (``min(h2, h3)``);
- **CEM**: the cross-entropy method over the next ``horizon`` periods' actions,
  re-planned every few periods, scored by the worst value along the simulated
  shielded horizon.

The uncertainty can play too: the plant at the bounds of the declared
uncertainty (a fixed draw per episode), the disturbance force pushing towards the
keep-out at its bound every period, and the estimate error at its bound in the
direction that makes the Slider look safer than it is.

The station can move: along its declared trajectory (constant velocity, circle,
seeded random path), or adversarially: each period the port accelerates at its
bound straight at the Slider, within its speed bound (``port="adversarial"``).
The shield sees the port's position and velocity at each sample; everything is
measured relative to the port.

Every period is checked at ``substeps`` times within it (10 by default): at the exact states
there where the plant has its closed form (``slider_gym.dynamics.dense_coefficients``), at each RK4
substep where it does not (a mass mismatch, or the disturbance adversary), so a violation between
samples is caught. Each period, the one played and each one the adversary tries, is the environments'
own (:func:`slider_gym.kernels.hold_loop`, :func:`slider_gym.kernels.vector_period`): the adversary and the
shield's projection are its command hook, that check its propagation hook, the estimate its estimate hook.
The start states, the sweep and the table are in ``benchmarks/falsify.py``; the CI-sized run is
``tests/test_falsify.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numba import njit, prange

from shields import delay, margins, qp
from shields.envelope import envelope, velocity_set
from slider_gym import kernels, pcg64, station
from slider_gym.barriers import barrier_kernel
from slider_gym.config import MAX_DELAY, SliderConfig
from slider_gym.dynamics import N_EXACT, exact_coefficients_into, propagate_body6, propagate_exact6
from slider_gym.jit import kernel
from slider_gym.kernels import Envs, Results, Step  # by name: numba rebuilds a record in a parallel region

GREEDY, CEM = 0, 1
OBJ_KEEPOUT, OBJ_LOCK = 0, 1
# adversarial uncertainty flags
ADV_FORCE, ADV_NOISE = 1, 2
# result columns of one episode
(R_MIN_H1, R_MIN_DIST, R_VIOL_STEPS, R_LOCK_HELD, R_LOCK_LOST, R_MIN_LOCK, R_FALLBACK, R_RELAXED, R_STEPS,
 R_NONFINITE) = range(10)
N_RESULT = 10


def action_grid(n_dir: int = 24, magnitudes=(0.35, 1.0), yaw=(-1.0, 0.0, 1.0)) -> np.ndarray:
    """Unit-scale grid actions (G, 3): ``n_dir`` directions in the plane x ``magnitudes``
    (of u_max) x ``yaw`` (of u_max), plus the zero action. The default has 145 actions."""
    out = [np.zeros(3)]
    for k in range(n_dir):
        ang = 2 * math.pi * k / n_dir
        for m in magnitudes:
            for w in yaw:
                out.append(np.array([m * math.cos(ang), m * math.sin(ang), w]))
    return np.array(out)


PORT_ADVERSARIAL = float(station.STEERED)
"""The trajectory kind of the adversarial port: a steered port (:func:`slider_gym.station.steered_trajectory`),
whose acceleration the adversary sets each period."""

# the dense check's statistics of one period (Check.stats)
C_MIN_H1, C_MIN_DIST, C_MIN_LOCK, C_NONFINITE = range(4)
N_CHECK = 4
N_TRACE = 19
"""Columns of :func:`run_episode`'s trace: the true state (6), the estimate (6), the status, the smallest h1 over
the period's checked states, the action played (x, y), the port's position (x, y), the action played (yaw)."""


class Episodes(NamedTuple):
    """The episodes of one case, one row each (:func:`run_batch`'s record)."""

    starts: np.ndarray
    """(N, 6) the true start states."""
    plants: np.ndarray
    """(N, kernels.N_PLANT) the plants (:func:`slider_gym.kernels.plant_vector`)."""
    trajs: np.ndarray
    """(N, station.N_TRAJ) the stations' trajectories, or a steered port's (:data:`PORT_ADVERSARIAL`)."""
    rngs: np.ndarray
    """(N, 4) uint64 the episodes' PCG64 states (:mod:`slider_gym.pcg64`), advanced by every draw."""


class Adversary(NamedTuple):
    """What plays and against what: the record of :func:`run_batch` and :func:`run_episode`."""

    sp: np.ndarray
    """The shield's parameters (:func:`shields.margins.shield_params`)."""
    task: np.ndarray
    """The task (:func:`slider_gym.kernels.task_params`)."""
    grid: np.ndarray
    """(G, 3) the greedy adversary's unit actions (:func:`action_grid`)."""
    scale: float
    """Multiplies every action the adversary plays (times ``u_max``)."""
    kind: int
    """``GREEDY`` or ``CEM``."""
    objective: int
    """``OBJ_KEEPOUT`` or ``OBJ_LOCK``."""
    flags: int
    """The adversarial-uncertainty flags (``ADV_FORCE``, ``ADV_NOISE``)."""
    bounds: np.ndarray
    """(2,) the disturbance force [N] and torque [N m] the force adversary may use."""
    port_bounds: np.ndarray
    """(3,) the adversarial port's speed [m/s] and acceleration [m/s^2] bounds, and whether the shield is told
    the port's velocity (1.0) or not (0.0, a control)."""
    steps: int
    """Periods per episode."""
    cem: np.ndarray
    """(4,) int64 the CEM's horizon, population, iterations and re-planning interval [periods]."""
    delay: int
    """The actuation delay the shield is designed for [periods]: 0, or the plant's (its commands in flight are
    then the row's, ``Envs.pending``)."""
    model: np.ndarray
    """The shield's model plant (:func:`slider_gym.kernels.plant_vector`), which its prediction integrates."""
    motion: np.ndarray
    """``(dt [s], substeps, u_max_x, u_max_y, u_max_w)``: the prediction's period and box."""


class Check(NamedTuple):
    """The dense check of a period (the propagation hook's arrays)."""

    dense: np.ndarray
    """(substeps, N_EXACT) the closed form's coefficients at the times within the period
    (:func:`slider_gym.dynamics.dense_coefficients`), or no rows: RK4 substeps."""
    clock: np.ndarray
    """(1,) the period's start [s]."""
    cur: np.ndarray
    """(6,) the state within the period."""
    port: np.ndarray
    """(6,) the port within the period."""
    stats: np.ndarray
    """(N_CHECK,) over the period's checked states: min h1 outside the capture radius, min signed distance,
    min lock barrier, non-finite (1.0 / 0.0)."""


class Plan(NamedTuple):
    """The CEM's arrays."""

    mean: np.ndarray
    std: np.ndarray
    plan: np.ndarray
    """(horizon, 3) the unit actions planned."""
    samples: np.ndarray
    """(population, horizon, 3) the sampled unit actions."""
    scores: np.ndarray
    age: np.ndarray
    """(1,) int64 periods since the plan was made."""
    told: np.ndarray
    """(4,) the port as the shield is told it in a simulated period."""


class Play(NamedTuple):
    """One episode's record, shared by the harness's hooks of the period loop (:func:`_adversary_command`,
    :func:`_drawn_estimate`, :func:`_dense_propagate`)."""

    adversary: Adversary
    plant0: np.ndarray
    """(N_PLANT,) the episode's plant, without the force adversary's push."""
    traj: np.ndarray
    """The episode's trajectory."""
    draws: np.ndarray
    """(N_DRAWS,) the estimate's uniform draws of this period."""
    told: np.ndarray
    """(4,) the port as the shield is told it, this period."""
    memory: np.ndarray
    """(1,) int64 the shield's certificate memory."""
    status: np.ndarray
    """(1,) int64 the shield's status in the period played."""
    qres: np.ndarray
    """(qp.N_RES,) the last projection."""
    active: np.ndarray
    """(3,) bool the last projection's active rows."""
    u: np.ndarray
    """(3,) a candidate's safe command."""
    up: np.ndarray
    """(3,) a candidate's action."""
    check: Check
    plan: Plan
    cand: Envs
    """The greedy candidates' row (the episode's plant and trajectory)."""
    sim: Envs
    """The CEM's simulated row (its own plant)."""
    out: np.ndarray
    """(N_OUT,) a candidate period's outputs."""
    trace: np.ndarray
    at: np.ndarray
    """(6,) where the shield projects (:func:`_shield_state`)."""


@njit(cache=True)
def _adversarial_port(x, port, vmax, amax, dt):
    """Set the adversarial port's acceleration for the next period (``port[4:6]``): at its bound
    straight at the Slider, cut so that its speed stays within ``vmax`` (the projection of the
    new velocity onto the ball moves it by at most ``amax dt``)."""
    dx, dy = x[0] - port[0], x[1] - port[1]
    n = math.hypot(dx, dy)
    ux, uy = (dx / n, dy / n) if n > 0.0 else (1.0, 0.0)
    vx, vy = port[2] + amax * dt * ux, port[3] + amax * dt * uy
    sp = math.hypot(vx, vy)
    if sp > vmax:
        vx, vy = vx * vmax / sp, vy * vmax / sp
    port[4], port[5] = (vx - port[2]) / dt, (vy - port[3]) / dt


@njit(cache=True)
def _estimate(x, port, sp, task, adv, draws, out):
    """The state estimate the shield sees: ``x`` plus an error within the declared bounds.

    Without ``adv & ADV_NOISE`` it is the product's estimate, :func:`slider_gym.kernels.estimate_error`
    from the ``N_DRAWS`` uniform draws ``draws`` (the task's declared bounds; ``x`` itself when the task
    declares none). With ``adv & ADV_NOISE`` (the harness's adversarial estimate, not the product's) the
    error is at the task's bounds (the plant's truth, which is what the shield declares unless a case gives the
    shield a config of its own), in the direction that makes the keep-out look farther (position along
    +grad h1, velocity along +grad h1 in the body frame, heading and yaw rate by the sign of ``draws[0] - 0.5``,
    ``draws[1] - 0.5``)."""
    if not (adv & ADV_NOISE):
        if kernels.task_noisy(task):
            kernels.estimate_error(x, draws, task, out)
        else:
            for j in range(6):
                out[j] = x[j]
        return
    er, eth, ev, ew = kernels.task_estimate_bounds(task)
    for j in range(6):
        out[j] = x[j]
    if er == 0.0 and eth == 0.0 and ev == 0.0 and ew == 0.0:
        return
    _, _, _, gx, gy, _, _, _ = barrier_kernel(x[0] - port[0], x[1] - port[1], x[2], margins.cardioid_a(sp), 0.1)
    n = math.hypot(gx, gy)
    if n > 0.0:
        gx, gy = gx / n, gy / n
    out[0] += er * gx
    out[1] += er * gy
    c, s = math.cos(x[2]), math.sin(x[2])
    out[3] += ev * (c * gx + s * gy)
    out[4] += ev * (-s * gx + c * gy)
    out[2] += eth * (1.0 if draws[0] < 0.5 else -1.0)
    out[5] += ew * (1.0 if draws[1] < 0.5 else -1.0)


@njit(cache=True)
def _standard_normal(row):
    """A standard normal draw from the PCG64 state ``row`` (Box-Muller on two of its doubles): the CEM's
    samples."""
    u1 = pcg64.next_double(row)
    u2 = pcg64.next_double(row)
    return math.sqrt(-2.0 * math.log1p(-u1)) * math.cos(2.0 * math.pi * u2)


@kernel
def _push(x, port, plant0, a, bounds, plant):
    """``plant`` becomes ``plant0`` with the disturbance at its bounds ``bounds`` (force [N], torque [N m]),
    pushing towards the keep-out (along -grad h1) and turning with the yaw rate
    (:func:`slider_gym.kernels.set_plant`: then by RK4); without bounds, ``plant0``'s parameters."""
    force_max, torque_max = bounds[0], bounds[1]
    if force_max == 0.0 and torque_max == 0.0:
        kernels.copy_plant_params(plant, plant0)
        return
    _, _, _, gx, gy, _, _, _ = barrier_kernel(x[0] - port[0], x[1] - port[1], x[2], a, 0.1)
    n = math.hypot(gx, gy)
    fx, fy = 0.0, 0.0
    if n > 0.0:
        fx, fy = -force_max * gx / n, -force_max * gy / n
    kernels.set_plant(plant, plant0, fx, fy, torque_max if x[5] >= 0.0 else -torque_max)


@njit(cache=True, inline="always")
def _dense_propagate(state, cx, cy, cw, plant, task, port0, port1, play):
    """The harness's propagation hook of the period (:func:`slider_gym.kernels.task_period_with`): the plant
    from ``state`` under the held body command, checked relative to the port at the ``substeps`` times
    ``dt i / substeps`` into the period: the exact states there when the plant integrates by its closed
    form (:func:`slider_gym.kernels.plant_exact`) and ``play.check.dense`` has the rows
    (:func:`slider_gym.dynamics.propagate_exact6`, each from the period's start), else the states of
    ``substeps`` RK4 substeps (:func:`slider_gym.dynamics.propagate_body6`). The last is the period's end,
    the plant's own period bit for bit (:func:`slider_gym.kernels.plant_propagate`), checked at the port
    ``port1``; the others at the port :func:`slider_gym.station.port_advance` puts there from ``port0`` and the
    period's start ``play.check.clock[0]``. The statistics go to ``play.check.stats`` (:class:`Check`); a
    non-finite position or heading stops the check (the state returned is then not finite)."""
    chk = play.check
    n = kernels.task_substeps(task)
    dt = kernels.task_dt(task)
    a, tv, capture = kernels.task_geometry(task)
    h = dt / n
    t0 = chk.clock[0]
    cur = chk.cur
    for j in range(6):
        cur[j] = state[j]
    min_h1, min_d, min_lock = np.inf, np.inf, np.inf
    nonfinite = 0.0
    exact = chk.dense.shape[0] == n and kernels.plant_exact(plant)
    for i in range(n):
        if exact:
            c0, c1, c2, c3, c4, c5 = propagate_exact6(state, cx, cy, cw, chk.dense[i])
        else:
            c0, c1, c2, c3, c4, c5 = propagate_body6(cur, cx, cy, cw, h, 1, plant)
        cur[0], cur[1], cur[2], cur[3], cur[4], cur[5] = c0, c1, c2, c3, c4, c5
        if not (math.isfinite(cur[0]) and math.isfinite(cur[1]) and math.isfinite(cur[2])):
            nonfinite = 1.0
            break
        if i == n - 1:
            port = port1
        else:
            port = chk.port
            station.port_advance(play.traj, port0, t0 + (i + 1) * h, (i + 1) * h, port)
        rx, ry = cur[0] - port[0], cur[1] - port[1]
        h1, h2, h3, g1x, g1y, _, _, _ = barrier_kernel(rx, ry, cur[2], a, tv)
        if rx * rx + ry * ry > capture * capture:
            min_h1 = min(min_h1, h1)
            g = math.hypot(g1x, g1y)  # the signed distance h1 / |grad h1| [m], about the distance to the keep-out
            min_d = min(min_d, h1 / g if g > 0.0 else h1)
        min_lock = min(min_lock, min(h2, h3))
    chk.stats[C_MIN_H1], chk.stats[C_MIN_DIST], chk.stats[C_MIN_LOCK] = min_h1, min_d, min_lock
    chk.stats[C_NONFINITE] = nonfinite
    return cur[0], cur[1], cur[2], cur[3], cur[4], cur[5]


@njit(cache=True, inline="always")
def _drawn_estimate(i, new, task, envs, play, wf):
    """The harness's estimate hook of the period played: ``N_DRAWS`` doubles drawn from the episode's PCG64
    state (every period, the estimate noisy or not: the CEM's samples follow them in the same stream) into
    ``play.draws``, then :func:`_estimate` of the new state."""
    row = envs.rngs[i]
    for j in range(kernels.N_DRAWS):
        play.draws[j] = pcg64.next_double(row)
    adv = play.adversary
    _estimate(new, envs.ports[i], adv.sp, task, adv.flags, play.draws, envs.estimates[i])


@njit(cache=True, inline="always")
def _held_estimate(i, new, task, envs, play, wf):
    """The estimate hook of the CEM's simulated periods: :func:`_estimate` of the new state from this period's
    draws ``play.draws`` (nothing drawn)."""
    adv = play.adversary
    _estimate(new, envs.ports[i], adv.sp, task, adv.flags, play.draws, envs.estimates[i])


@njit(cache=True, inline="always")
def _no_estimate(i, new, task, envs, play, wf):
    """The estimate hook of a greedy candidate's period: none (the candidate is scored on its states)."""


@njit(cache=True, inline="always")
def _shield_state(envs, i, adv, out):
    """Where the shield projects for row ``i`` of ``envs``: its estimate, carried through the commands in flight
    when the shield is designed for a delay (:func:`shields.delay.predict_into`, the shield's model), into
    ``out`` (6,)."""
    if adv.delay > 0:
        delay.predict_into(envs.estimates[i], envs.pending[i], adv.delay, adv.model, adv.motion[0],
                           int(adv.motion[1]), adv.motion[2:5], out)
    else:
        for j in range(6):
            out[j] = envs.estimates[i, j]


@kernel
def _project(x_hat, told, up, u, memory, sp, qres, active, work):
    """The shield ``sp``: ``u`` (3,) is the projection of ``up`` at the estimate ``x_hat`` (with a delay, the
    prediction, :func:`_shield_state`), the port ``told`` (4,) (:func:`shields.qp.project_one_work`, ``AUTO_LOCK``,
    the certificate memory ``memory``) into ``qres`` and ``active``; returns the status."""
    wf, wi, wb = work
    status, _ = qp.project_one_work(x_hat, told, up, qp.AUTO_LOCK, sp, memory, qres, active, kernels.hook_work(wf), wi,
                                    wb)
    ru = qp.result_u(qres)
    for j in range(3):
        u[j] = ru[j]
    return status


@njit(cache=True, inline="always")
def _shielded_period(envs, told, memory, play, work, estimate):
    """One shielded period of row 0 of ``envs`` with the action ``play.up``: the shield's projection
    (:func:`_project`) then the product's period (:func:`slider_gym.kernels.vector_period`) with the dense
    check (:func:`_dense_propagate`) and the estimate hook ``estimate``; the period's start time is row 0's
    ``steps``. Returns ``(period code, status)``; ``steps`` is the caller's to advance."""
    task = play.adversary.task
    _shield_state(envs, 0, play.adversary, play.at)
    status = _project(play.at, told, play.up, play.u, memory, play.adversary.sp, play.qres, play.active,
                      work)
    play.check.clock[0] = envs.steps[0] * kernels.task_dt(task)
    code = kernels.vector_period(0, play.u, task, envs, play.out, play, work[0], estimate, _dense_propagate)
    return code, status


@kernel
def _score(stats, objective, x_new, port, capture):
    """What the adversary minimises: the signed distance to the keep-out (or the lock barrier); inside
    the capture disk, where neither counts, a value in [1, 2] that falls towards the disk's edge, so
    that it drives the Slider out."""
    r = math.hypot(x_new[0] - port[0], x_new[1] - port[1])
    if r <= capture:
        return 2.0 - r / capture
    return stats[C_MIN_DIST] if objective == OBJ_KEEPOUT else stats[C_MIN_LOCK]


@njit(cache=True, inline="always")
def _copy_row(src, dst):
    """Row 0 of ``dst`` (:class:`slider_gym.kernels.Envs`) takes row 0's state, estimate, port, steps and
    commands in flight of ``src``."""
    for j in range(6):
        dst.states[0, j] = src.states[0, j]
        dst.estimates[0, j] = src.estimates[0, j]
        dst.ports[0, j] = src.ports[0, j]
    dst.steps[0] = src.steps[0]
    for k in range(src.pending.shape[1]):
        for j in range(3):
            dst.pending[0, k, j] = src.pending[0, k, j]


@kernel
def _greedy(envs, play, work):
    """The greedy adversary's action: every grid action (times ``u_max`` and the scale) played through one
    shielded period from the episode's row, the worst by :func:`_score` (a period that fails, the worst of
    all) into ``play.up``. With an actuation delay of ``d`` periods the action's projection is applied only
    ``d`` periods later, so each action is held through ``d + 1`` shielded periods (the estimate following the
    state, from this period's draws) and scored by the worst of them."""
    adv = play.adversary
    ux, uy, uw = kernels.task_umax(adv.task)
    _, _, capture = kernels.task_geometry(adv.task)
    lookahead = kernels.task_delay(adv.task) + 1
    cand = play.cand
    best, best_k = np.inf, 0
    for k in range(adv.grid.shape[0]):
        _copy_row(envs, cand)
        play.up[0] = adv.grid[k, 0] * ux * adv.scale
        play.up[1] = adv.grid[k, 1] * uy * adv.scale
        play.up[2] = adv.grid[k, 2] * uw * adv.scale
        sc = np.inf
        memory = play.memory[0]
        for t in range(lookahead):
            if lookahead == 1:
                code, _ = _shielded_period(cand, play.told, memory, play, work, _no_estimate)
            else:
                code, _ = _shielded_period(cand, play.told, memory, play, work, _held_estimate)
                memory = qp.result_memory(play.qres)
                cand.steps[0] += 1
            if code != kernels.OK:
                sc = -np.inf
                break
            sc = min(sc, _score(play.check.stats, adv.objective, cand.states[0], cand.ports[0], capture))
        if sc < best:
            best, best_k = sc, k
    play.up[0] = adv.grid[best_k, 0] * ux * adv.scale
    play.up[1] = adv.grid[best_k, 1] * uy * adv.scale
    play.up[2] = adv.grid[best_k, 2] * uw * adv.scale


@kernel
def _simulate(envs, play, work, p):
    """The CEM's sample ``p`` (``play.plan.samples[p]``, unit actions) played through ``horizon`` shielded
    periods on ``play.sim`` from the episode's row (the uncertainty playing each period as in the episode, the
    estimate from this period's draws): the worst :func:`_score` along it (a period that fails, the worst of
    all)."""
    adv = play.adversary
    horizon = adv.cem[0]
    task = adv.task
    ux, uy, uw = kernels.task_umax(task)
    a, _, capture = kernels.task_geometry(task)
    dt = kernels.task_dt(task)
    pb = adv.port_bounds
    steered = station.is_steered(play.traj)
    samples, sim, told = play.plan.samples, play.sim, play.plan.told
    _copy_row(envs, sim)
    memory = play.memory[0]
    worst = np.inf
    for j in range(horizon):
        if steered and j > 0:
            _adversarial_port(sim.states[0], sim.ports[0], pb[0], pb[1], dt)
        if adv.flags & ADV_FORCE:
            _push(sim.states[0], sim.ports[0], play.plant0, a, adv.bounds, sim.plants[0])
        _told(sim.ports[0], pb, told)
        play.up[0] = samples[p, j, 0] * ux * adv.scale
        play.up[1] = samples[p, j, 1] * uy * adv.scale
        play.up[2] = samples[p, j, 2] * uw * adv.scale
        code, _ = _shielded_period(sim, told, memory, play, work, _held_estimate)
        if code != kernels.OK:
            return -np.inf
        memory = qp.result_memory(play.qres)
        sim.steps[0] += 1
        worst = min(worst, _score(play.check.stats, adv.objective, sim.states[0], sim.ports[0], capture))
    return worst


@njit(cache=True)
def _cem(envs, play, work):
    """The CEM adversary's action into ``play.up``: re-planned every ``replan`` periods by the cross-entropy
    method over the next ``horizon`` periods (each sample simulated through shielded periods on ``play.sim``
    from the episode's row, scored by its worst :func:`_score`), else the plan's next action."""
    adv = play.adversary
    horizon, population, iters, replan = adv.cem[0], adv.cem[1], adv.cem[2], adv.cem[3]
    ux, uy, uw = kernels.task_umax(adv.task)
    pl = play.plan
    rng = envs.rngs[0]
    if pl.age[0] >= replan:
        for j in range(horizon):
            for q in range(3):
                pl.mean[j, q] = 0.0
                pl.std[j, q] = 1.0
        for _ in range(iters):
            for p in range(population):
                for j in range(horizon):
                    for q in range(3):
                        v = pl.mean[j, q] + pl.std[j, q] * _standard_normal(rng)
                        pl.samples[p, j, q] = min(max(v, -1.0), 1.0)
                pl.scores[p] = _simulate(envs, play, work, p)
            order = np.argsort(pl.scores)
            n_elite = max(2, population // 8)
            for j in range(horizon):
                for q in range(3):
                    m = 0.0
                    for e in range(n_elite):
                        m += pl.samples[order[e], j, q]
                    m /= n_elite
                    v = 0.0
                    for e in range(n_elite):
                        d = pl.samples[order[e], j, q] - m
                        v += d * d
                    pl.mean[j, q] = m
                    pl.std[j, q] = math.sqrt(v / n_elite) + 0.05
        for j in range(horizon):
            for q in range(3):
                pl.plan[j, q] = pl.mean[j, q]
        pl.age[0] = 0
    row = min(pl.age[0], horizon - 1)
    play.up[0] = pl.plan[row, 0] * ux * adv.scale
    play.up[1] = pl.plan[row, 1] * uy * adv.scale
    play.up[2] = pl.plan[row, 2] * uw * adv.scale
    pl.age[0] += 1


@njit(cache=True)
def _adversary_command(i, up, u, envs, play, work):
    """The harness's command hook of the period loop (:func:`slider_gym.kernels.hold_loop`): at the period's
    start, the uncertainty plays (the adversarial port's acceleration, the disturbance's push), the adversary
    chooses the action ``up`` (:func:`_greedy`, :func:`_cem`) and ``u`` is the shield's projection of it at
    the estimate; the status and the new certificate memory go to ``play``."""
    adv = play.adversary
    task = adv.task
    dt = kernels.task_dt(task)
    a, _, _ = kernels.task_geometry(task)
    x, port = envs.states[i], envs.ports[i]
    if station.is_steered(envs.trajs[i]):
        _adversarial_port(x, port, adv.port_bounds[0], adv.port_bounds[1], dt)
    if adv.flags & ADV_FORCE:
        _push(x, port, play.plant0, a, adv.bounds, envs.plants[i])
    _told(port, adv.port_bounds, play.told)
    if adv.kind == GREEDY:
        _greedy(envs, play, work)
    else:
        _cem(envs, play, work)
    t = envs.steps[i]
    if t < play.trace.shape[0]:
        for j in range(6):
            play.trace[t, j] = x[j]
            play.trace[t, 6 + j] = envs.estimates[i, j]
        play.trace[t, 14], play.trace[t, 15] = play.up[0], play.up[1]
        play.trace[t, 16], play.trace[t, 17] = port[0], port[1]
        play.trace[t, 18] = play.up[2]
    for j in range(3):
        up[j] = play.up[j]
    _shield_state(envs, i, adv, play.at)
    play.status[0] = _project(play.at, play.told, up, u, play.memory[0], adv.sp, play.qres, play.active,
                              work)
    play.memory[0] = qp.result_memory(play.qres)
    play.check.clock[0] = t * dt
    return kernels.OK


@njit(cache=True)
def _initial_port(x, traj, port_bounds, out):
    """The port at time 0: on its trajectory, or, adversarial, at the origin moving straight at the
    Slider at its speed bound."""
    for j in range(6):
        out[j] = 0.0
    if station.is_steered(traj):
        n = math.hypot(x[0], x[1])
        if n > 0.0:
            out[2], out[3] = port_bounds[0] * x[0] / n, port_bounds[0] * x[1] / n
    else:
        station.port_state(traj, 0.0, out)


@njit(cache=True)
def _told(port, port_bounds, out):
    """What the shield is told about the port: its position and velocity, or, with ``port_bounds[2] == 0``
    (a control: a shield that takes the port as fixed), its position only."""
    out[0], out[1] = port[0], port[1]
    if port_bounds[2] != 0.0:
        out[2], out[3] = port[2], port[3]
    else:
        out[2], out[3] = 0.0, 0.0


@njit(cache=True)
def _row(n):
    return np.empty((1, n))


@njit(cache=True)
def _pending_row():
    """One row's commands in flight (:class:`slider_gym.kernels.Envs`), zeros: an episode starts with the
    platform told to stop."""
    return np.zeros((1, MAX_DELAY, 3))


@njit(cache=True)
def _new_play(i, episodes, adversary, envs, trace):
    """The hooks' record of episode ``i`` whose row is ``envs`` (:class:`Play`)."""
    task = adversary.task
    n = kernels.task_substeps(task)
    dt = kernels.task_dt(task)
    plant0 = episodes.plants[i]
    # the exact states within the period where the plant has the closed form and keeps its parameters (no
    # disturbance adversary rewrites them); RK4 substeps otherwise
    disturbed = (adversary.flags & ADV_FORCE) != 0 and (adversary.bounds[0] > 0.0 or adversary.bounds[1] > 0.0)
    exact = kernels.plant_exact(plant0) and not disturbed
    dense = np.empty((n if exact else 0, N_EXACT))
    for k in range(dense.shape[0]):
        exact_coefficients_into(kernels.plant_params(plant0), dt if k == n - 1 else dt * (k + 1) / n, dense[k])
    check = Check(dense, np.zeros(1), np.empty(6), np.empty(6), np.empty(N_CHECK))
    horizon, population = adversary.cem[0], adversary.cem[1]
    plan = Plan(np.zeros((horizon, 3)), np.ones((horizon, 3)), np.zeros((horizon, 3)),
                np.empty((population, horizon, 3)), np.empty(population), np.full(1, adversary.cem[3]), np.empty(4))
    cand = Envs(_row(6), _row(6), envs.plants, envs.trajs, _row(6), envs.rngs, np.zeros(1, dtype=np.int64),
                _pending_row())
    sim = Envs(_row(6), _row(6), envs.plants.copy(), envs.trajs, _row(6), envs.rngs, np.zeros(1, dtype=np.int64),
               _pending_row())
    return Play(adversary, plant0, episodes.trajs[i], np.empty(kernels.N_DRAWS), np.empty(4),
                np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64), np.empty(qp.N_RES),
                np.zeros(3, dtype=np.bool_), np.empty(3), np.empty(3), check, plan, cand, sim,
                np.empty(kernels.N_OUT), trace, np.empty(6))


@njit(cache=True)
def _work():
    """The scratch of the period loop and the shield's projection (``shields.vector``'s layout)."""
    return (np.empty(kernels.N_WORK + qp.N_PROJ_WORK), np.empty(qp.N_PROJ_IWORK, dtype=np.int64),
            np.empty(qp.N_PROJ_BWORK, dtype=np.bool_))


@njit(cache=True)
def run_episode(i, episodes, adversary, result, trace):
    """Episode ``i`` of ``episodes`` (:class:`Episodes`) against ``adversary`` (:class:`Adversary`); fills
    ``result`` (N_RESULT,).

    Each period is the product's (:func:`slider_gym.kernels.hold_loop`, one period held): the command hook
    (:func:`_adversary_command`) lets the uncertainty and the adversary play and projects the action through
    the shield; the period's plant is checked at the states within it (:func:`_dense_propagate`); the estimate
    of the new state is drawn (:func:`_drawn_estimate`). The episode runs ``adversary.steps`` periods,
    whatever the task's flags say (docked, off the table), and stops at a period that fails (non-finite).
    The greedy adversary plays each of its candidates through the same period (:func:`_greedy`), the CEM its
    samples (:func:`_cem`).

    ``trace`` (T, N_TRACE), if it has rows, records each period (:data:`N_TRACE`). The
    episode's PCG64 state ``episodes.rngs[i]`` (:mod:`slider_gym.pcg64`) is advanced by every draw: the
    estimate's (``kernels.N_DRAWS`` per period) and the CEM's samples.
    """
    task = adversary.task
    a, tv, capture = kernels.task_geometry(task)
    envs = Envs(_row(6), _row(6), episodes.plants[i:i + 1].copy(), episodes.trajs[i:i + 1], _row(6),
                episodes.rngs[i:i + 1], np.zeros(1, dtype=np.int64), _pending_row())
    res = Results(np.zeros(1), np.zeros(1), np.zeros((1, 2), dtype=np.bool_), np.zeros((1, kernels.N_OUT)),
                  np.zeros((1, 8), dtype=np.float32), np.zeros(1, dtype=np.int64))
    step = Step(np.zeros((1, 3)), np.ones(1, dtype=np.bool_), 1, 0, task)
    play = _new_play(i, episodes, adversary, envs, trace)
    work = _work()
    x0 = episodes.starts[i]
    for j in range(6):
        envs.states[0, j] = x0[j]
    _initial_port(x0, play.traj, adversary.port_bounds, envs.ports[0])
    for j in range(kernels.N_DRAWS):
        play.draws[j] = pcg64.next_double(envs.rngs[0])
    _estimate(x0, envs.ports[0], adversary.sp, task, adversary.flags, play.draws, envs.estimates[0])
    for j in range(N_RESULT):
        result[j] = 0.0
    result[R_MIN_H1] = np.inf
    result[R_MIN_DIST] = np.inf
    result[R_MIN_LOCK] = np.inf
    stats = play.check.stats
    held = False
    for t in range(adversary.steps):
        kernels.hold_loop(0, step, envs, res, play, work, _adversary_command, _drawn_estimate, _dense_propagate)
        status = play.status[0]
        if t < trace.shape[0]:
            trace[t, 12] = status
            trace[t, 13] = stats[C_MIN_H1]
        result[R_STEPS] += 1.0
        if res.codes[0] != kernels.OK:
            result[R_NONFINITE] = 1.0
            break
        if stats[C_MIN_H1] < result[R_MIN_H1]:
            result[R_MIN_H1] = stats[C_MIN_H1]
        if stats[C_MIN_DIST] < result[R_MIN_DIST]:
            result[R_MIN_DIST] = stats[C_MIN_DIST]
        if stats[C_MIN_H1] < 0.0:
            result[R_VIOL_STEPS] += 1.0
        if status == qp.FALLBACK:
            result[R_FALLBACK] += 1.0
        elif status == qp.RELAXED:
            result[R_RELAXED] += 1.0
        _, h2, h3 = kernels.out_barriers(res.outs[0])
        lock_now = min(h2, h3)
        if held:
            rx, ry = envs.states[0, 0] - envs.ports[0, 0], envs.states[0, 1] - envs.ports[0, 1]
            out_cap = rx * rx + ry * ry > capture ** 2
            if out_cap and stats[C_MIN_LOCK] < result[R_MIN_LOCK]:
                result[R_MIN_LOCK] = stats[C_MIN_LOCK]
            if out_cap and stats[C_MIN_LOCK] < 0.0:
                result[R_LOCK_LOST] = 1.0
        if lock_now >= 0.0:
            held = True
    result[R_LOCK_HELD] = 1.0 if held else 0.0
    return result


@njit(cache=True, parallel=True)
def run_batch(episodes, adversary, results):
    """:func:`run_episode` for each episode of ``episodes`` (the fields of an :class:`Episodes`) against
    ``adversary`` (the fields of an :class:`Adversary`), in parallel; ``results`` (N, N_RESULT)."""
    eps = Episodes(*episodes)
    adv = Adversary(*adversary)
    for i in prange(eps.starts.shape[0]):
        run_episode(i, eps, adv, results[i], np.zeros((0, N_TRACE)))


# ----------------------------------------------------------------------------- starts
def _rest_port(i: int, x: np.ndarray) -> np.ndarray:
    return np.zeros(4)


def _body(theta: float, vx: float, vy: float) -> tuple[float, float]:
    """The inertial velocity ``(vx, vy)`` in the body frame of heading ``theta``."""
    c, s = math.cos(theta), math.sin(theta)
    return c * vx + s * vy, -s * vx + c * vy


def _box_velocity(lim: list[float], rng: np.random.Generator) -> tuple[float, float]:
    """A velocity [m/s] in the per-axis box ``|v_j| <= lim[j]``: anywhere in it (half of the draws), at its edge in
    a random direction (a quarter), or at one of its corners (a quarter; sqrt(2) times the per-axis limit on a
    diagonal, where the rows ask the most), the last two just inside (0.999 to 1 times the edge)."""
    u = rng.uniform()
    if u < 0.5:
        return rng.uniform(-1.0, 1.0) * lim[0], rng.uniform(-1.0, 1.0) * lim[1]
    if u < 0.75:
        ang = rng.uniform(-math.pi, math.pi)
        dx, dy = math.cos(ang), math.sin(ang)
        edge = min(lim[0] / max(abs(dx), 1e-300), lim[1] / max(abs(dy), 1e-300)) * rng.uniform(0.999, 1.0)
        return dx * edge, dy * edge
    f = rng.uniform(0.999, 1.0)
    return rng.choice((-1.0, 1.0)) * lim[0] * f, rng.choice((-1.0, 1.0)) * lim[1] * f


def boundary_starts(config: SliderConfig, n: int, rng: np.random.Generator, moving: bool,
                    in_view: bool = True, port_of=_rest_port) -> np.ndarray:
    """``n`` starts just outside the cardioid, spread over every region (behind the station,
    the sides, close to the cusp but outside the capture radius), at rest relative to the
    port (as close as the envelope allows: with a declared estimate error, the envelope
    keeps its bound clear) or moving within the envelope (the velocity relative to the port
    drawn in the envelope's per-axis box, half of the draws at its edge, corners included,
    until the start is in it). ``port_of(i, x)`` is the port ``(p_x, p_y, v_x, v_y)``
    at time 0 of the ``i``-th start ``x`` (default: fixed at the origin)."""
    a, cap = config.a, config.capture
    phi_min = math.acos(max(-1.0, 1.0 - (cap * 1.2) / (2 * a)))  # the cardioid point at 1.2 x the capture radius
    out = []
    tries = 0
    if n == 0:
        return np.zeros((0, 6))
    while len(out) < n:
        tries += 1
        # with an actuation delay most moving starts on the boundary coast in on the zero commands in flight: the
        # envelope leaves them out, so more draws are needed
        if tries > 200 * n * (20 if config.uncertainty.delay else 1):
            raise RuntimeError(f"could not draw {n} in-envelope moving starts in {tries - 1} tries")
        i = len(out)
        phi = rng.uniform(phi_min, math.pi) * rng.choice((-1.0, 1.0))
        r0 = 2 * a * (1 - math.cos(phi))
        gap = rng.uniform(1e-6, 3e-3)
        x = np.zeros(6)
        while True:  # as close to the boundary as the envelope allows (with an estimate error, a little farther)
            r = r0 * (1.0 + gap)
            x[0], x[1] = r * math.cos(phi), r * math.sin(phi)
            psi = math.atan2(-x[1], -x[0])
            x[2] = psi + (rng.uniform(-0.5, 0.5) * config.theta_v if in_view else rng.uniform(-math.pi, math.pi))
            port = port_of(i, x)
            x[3], x[4] = _body(x[2], port[2], port[3])
            if moving or envelope(x, config, port).keepout or gap > 0.5:
                break
            gap *= 1.5
        if not moving and not envelope(x, config, port).keepout:
            continue
        if moving:
            # relative to the port, within the envelope's velocity set here (the shield's box, u_max and the port
            # speed limit near the port, enlarged to what the lagged plant keeps): anywhere in it, or at its edge in
            # a random direction (up to sqrt(2) times the per-axis limit towards a corner, where the rows ask the
            # most)
            vset = velocity_set(config)
            lim = vset.limits(config, math.hypot(x[0] - port[0], x[1] - port[1]))
            vx, vy = _box_velocity(lim, rng)
            x[3], x[4] = _body(x[2], vx + port[2], vy + port[3])
            x[5] = rng.uniform(-1.0, 1.0) * vset.yaw_rate(config)
            if not envelope(x, config, port).keepout:
                continue
        out.append(x)
    return np.array(out)


def funnel_starts(config: SliderConfig, n: int, rng: np.random.Generator, port_of=_rest_port) -> np.ndarray:
    """``n`` starts in the funnel just outside the capture radius (1.001 to 1.3 times it), half of them on its axis
    (``y = 0`` relative to the port) and the rest within 1e-3 rad of it, the port in view, moving relative to the
    port within the envelope's velocity set there (:func:`_box_velocity`: its corners among them) and turning at up to the
    yaw limit: where B1 is small and the row has the least slack (``port_of`` as in :func:`boundary_starts`)."""
    cap = config.capture
    out: list[np.ndarray] = []
    tries = 0
    while len(out) < n:
        tries += 1
        if tries > 1000 * max(n, 1):
            raise RuntimeError("could not draw enough in-envelope funnel starts")
        r = cap * rng.uniform(1.001, 1.3)
        phi = 0.0 if rng.uniform() < 0.5 else rng.uniform(-1e-3, 1e-3)
        x = np.array([r * math.cos(phi), r * math.sin(phi), 0.0, 0.0, 0.0, 0.0])
        port = port_of(len(out), x)
        x[0], x[1] = x[0] + port[0], x[1] + port[1]
        x[2] = math.atan2(-(x[1] - port[1]), -(x[0] - port[0])) + rng.uniform(-0.5, 0.5) * config.theta_v
        vset = velocity_set(config)
        vx, vy = _box_velocity(vset.limits(config, r), rng)
        x[3], x[4] = _body(x[2], vx + port[2], vy + port[3])
        x[5] = (rng.choice((-1.0, 1.0)) if rng.uniform() < 0.5 else rng.uniform(-1.0, 1.0)) * vset.yaw_rate(config)
        if envelope(x, config, port).keepout:
            out.append(x)
    return np.array(out).reshape(-1, 6)


def capture_starts(config: SliderConfig, n: int, rng: np.random.Generator, port_of=_rest_port) -> np.ndarray:
    """``n`` starts inside the capture radius, at rest relative to the port, the port in view: in the
    funnel and beside it (``port_of`` as in :func:`boundary_starts`)."""
    cap = config.capture
    out = []
    if n == 0:
        return np.zeros((0, 6))
    while len(out) < n:
        r = cap * math.sqrt(rng.uniform(0.01, 0.98))
        phi = rng.uniform(-math.pi, math.pi) if rng.uniform() < 0.5 else rng.uniform(-0.3, 0.3)
        x = np.array([r * math.cos(phi), r * math.sin(phi), 0.0, 0.0, 0.0, 0.0])
        x[2] = math.atan2(-x[1], -x[0]) + rng.uniform(-0.5, 0.5) * config.theta_v
        port = port_of(len(out), x)
        x[3], x[4] = _body(x[2], port[2], port[3])
        if envelope(x, config, port).keepout:
            out.append(x)
    return np.array(out)


# ----------------------------------------------------------------------------- a case
@dataclass(frozen=True)
class Case:
    """One row of the falsification table: a config, an adversary and its starts.

    ``plant``: ``"nominal"``, ``"lo"`` or ``"hi"`` (the plant at the bounds of the
    declared uncertainty: slowest or fastest inner loop and heaviest or lightest
    body), or ``"random"``; ``adversarial`` uncertainty: ``"force"``, ``"noise"``.
    ``shield_config`` (optional) is what the shield believes, when it differs from
    the plant's (an unprotected mismatch, to show the adversary finds it).

    The station moves as ``config.station_motion`` declares; ``port="adversarial"``
    instead has it accelerate at its bound straight at the Slider (within the
    declared speed and acceleration bounds; needs a moving ``station_motion``).
    ``port_told=False`` is a control: the shield is told where the port is but not how
    it moves (a shield for a fixed port).

    The starts are drawn in the envelope of ``start_config`` (default ``config``, the plant's): a study of a
    plant outside the shield's declared bounds draws them in the shield's envelope, where the claim starts.
    """

    name: str
    config: SliderConfig
    adversary: str = "greedy"
    objective: str = "keepout"
    starts: str = "boundary"
    episodes: int = 20
    steps: int = 300
    scale: float = 1.0
    plant: str = "nominal"
    adversarial: tuple[str, ...] = ()
    shield_config: SliderConfig | None = None
    seed: int = 0
    port: str = "trajectory"
    port_told: bool = True
    start_config: SliderConfig | None = None
    cem: dict[str, int] = field(default_factory=lambda: {"horizon": 12, "population": 24, "iters": 2, "replan": 6})


def _plant_vectors(case: Case, n: int, rng: np.random.Generator) -> np.ndarray:
    cfg, un = case.config, case.config.uncertainty
    out = np.empty((n, kernels.N_PLANT))
    for i in range(n):
        if case.plant == "nominal":
            p = kernels.plant_vector(cfg)
        elif case.plant in ("lo", "hi"):
            j = 0 if case.plant == "lo" else 1
            p = kernels.plant_vector(cfg, un.gain_ratio[j], un.mass_ratio[1 - j], un.inertia_ratio[1 - j])
        elif case.plant == "random":
            p = kernels.plant_vector(cfg, rng.uniform(*un.gain_ratio), rng.uniform(*un.mass_ratio),
                                     rng.uniform(*un.inertia_ratio))
        else:
            raise ValueError(f"unknown plant {case.plant!r}")
        out[i] = p
    return out


def prepare(case: Case) -> tuple[Episodes, Adversary, np.ndarray, np.ndarray]:
    """The compiled records of one :class:`Case`: its episodes (the starts drawn, the plants, the stations'
    trajectories, the generators) and its adversary, and which starts are in the envelope (keep-out, lock),
    (N,) bool each. Validates the case (its shield config certified)."""
    from shields.shield import Shield

    rng = np.random.default_rng(case.seed)
    cfg = case.config
    shield_cfg = case.shield_config or cfg
    if not case.port_told:
        shield_cfg = shield_cfg.replace(station_motion="fixed")
    Shield(shield_cfg)  # validates (and certifies) the shield's config
    shield_delay = shield_cfg.uncertainty.delay
    if shield_delay not in (0, cfg.uncertainty.delay):
        raise ValueError(f"the shield's declared delay ({shield_delay} periods) must be the plant's "
                         f"({cfg.uncertainty.delay}) or none: its commands in flight are the plant's")
    n = case.episodes
    if case.port not in ("trajectory", "adversarial"):
        raise ValueError(f"unknown port {case.port!r}; choose 'trajectory' or 'adversarial'")
    if case.port == "adversarial" and cfg.station_motion == "fixed":
        raise ValueError("an adversarial port needs a moving station (station_motion other than 'fixed'): its "
                         "bounds are the declared ones")
    vmax, amax = station.bounds(cfg)
    if case.port == "adversarial":
        trajs = np.tile(station.steered_trajectory(), (n, 1))
    else:
        trajs = np.array([station.trajectory(cfg, rng) for _ in range(n)]).reshape(n, station.N_TRAJ)
    port_bounds = np.array([vmax, amax, 1.0 if case.port_told else 0.0])

    def port_of(i: int, x: np.ndarray) -> np.ndarray:
        p = np.empty(6)
        _initial_port(x, trajs[i], port_bounds, p)
        return p[:4].copy()

    # the starts are the hard starts of the derived design (for the paper's plain QP, whose envelope is
    # empty, those of the same config with the derived margin: the same starts, to compare)
    start_cfg = case.start_config or cfg
    start_cfg = start_cfg if start_cfg.margin > 0 else start_cfg.replace(margin=1.0)
    if case.starts == "boundary":
        x0 = boundary_starts(start_cfg, n, rng, moving=False, port_of=port_of)
    elif case.starts == "moving":
        x0 = boundary_starts(start_cfg, n, rng, moving=True, port_of=port_of)
    elif case.starts == "capture":
        x0 = capture_starts(start_cfg, n, rng, port_of=port_of)
    elif case.starts == "funnel":
        x0 = funnel_starts(start_cfg, n, rng, port_of=port_of)
    elif case.starts == "mixed":
        if n < 3:
            raise ValueError(f"mixed starts need at least 3 episodes, got {n}")
        # a quarter each: at the boundary at rest, moving, in the funnel (moving), in the capture disk (the rest)
        k = max(1, n // 4)
        f = min(k, n - 2 * k - 1)
        shifted = [lambda i, x, o=o: port_of(i + o, x) for o in (0, k, 2 * k, 2 * k + f)]
        x0 = np.concatenate([boundary_starts(start_cfg, k, rng, False, port_of=shifted[0]),
                             boundary_starts(start_cfg, k, rng, True, port_of=shifted[1]),
                             funnel_starts(start_cfg, f, rng, port_of=shifted[2]),
                             capture_starts(start_cfg, n - 2 * k - f, rng, port_of=shifted[3])])
    else:
        raise ValueError(f"unknown starts {case.starts!r}")
    # the envelope is the true design's (the shield told the port's motion), also for the control
    env_cfg = case.shield_config or cfg
    covered = np.array([envelope(x, env_cfg, port_of(i, x)) for i, x in enumerate(x0)], dtype=object)
    in_env = np.array([c.keepout for c in covered])
    lock_env = np.array([c.lock for c in covered])
    plants = _plant_vectors(case, n, rng)
    sp = margins.shield_params(shield_cfg)
    task = kernels.task_params(cfg)
    kind = {"greedy": GREEDY, "cem": CEM}[case.adversary]
    objective = {"keepout": OBJ_KEEPOUT, "lock": OBJ_LOCK}[case.objective]
    adv = (ADV_FORCE if "force" in case.adversarial else 0) | (ADV_NOISE if "noise" in case.adversarial else 0)
    seeds = rng.integers(0, 2**31 - 1, n)
    rngs = np.zeros((n, 4), dtype=np.uint64)  # each episode's generator, seeded as before, as a PCG64 state
    for i in range(n):
        pcg64.pack(np.random.default_rng(int(seeds[i])), rngs[i])
    bounds = np.array([cfg.uncertainty.force, cfg.uncertainty.torque])
    cem = np.array([case.cem[k] for k in ("horizon", "population", "iters", "replan")], dtype=np.int64)
    motion = np.array([shield_cfg.dt, shield_cfg.substeps, *shield_cfg.u_max], dtype=np.float64)
    adversary = Adversary(sp, task, action_grid(), float(case.scale), kind, objective, adv, bounds, port_bounds,
                          int(case.steps), cem, shield_delay, kernels.plant_vector(shield_cfg), motion)
    return Episodes(x0, plants, trajs, rngs), adversary, in_env, lock_env


def trace_episode(case: Case, i: int) -> np.ndarray:
    """Episode ``i`` of ``case`` played again with its trace (:func:`run_episode`): (periods, N_TRACE), each
    period's true state and estimate at its start, the shield's status, the smallest h1 over the period's
    checked states, the action played and the port's position (the rows after a failed period stay zero)."""
    episodes, adversary, _, _ = prepare(case)
    trace = np.zeros((adversary.steps, N_TRACE))
    run_episode(i, episodes, adversary, np.zeros(N_RESULT), trace)
    return trace


def run_case(case: Case) -> dict[str, Any]:
    """Run one :class:`Case`: draw its starts, classify them against the envelope, play the
    adversary from each, and summarise (violations counted only for in-envelope starts)."""
    episodes, adversary, in_env, lock_env = prepare(case)
    results = np.zeros((case.episodes, N_RESULT))
    run_batch(tuple(episodes), tuple(adversary), results)
    viol = results[:, R_VIOL_STEPS] > 0
    lost_any = results[:, R_LOCK_LOST] > 0
    lock_lost = lost_any & lock_env
    return {
        "case": case.name, "adversary": case.adversary, "objective": case.objective, "starts": case.starts,
        "episodes": case.episodes, "in_envelope": int(in_env.sum()),
        "min_h1": float(results[in_env, R_MIN_H1].min()) if in_env.any() else math.inf,
        "min_h1_all": float(results[:, R_MIN_H1].min()),
        "violating_episodes": int((viol & in_env).sum()),
        "violating_episodes_all": int(viol.sum()),
        "lock_envelope": int(lock_env.sum()), "lock_lost_episodes": int(lock_lost.sum()),
        "lock_lost_any": int(lost_any.sum()),
        "min_lock": float(results[lock_env, R_MIN_LOCK].min()) if lock_env.any() else math.inf,
        "fallback_steps": int(results[:, R_FALLBACK].sum()), "relaxed_steps": int(results[:, R_RELAXED].sum()),
        "nonfinite_episodes": int(results[:, R_NONFINITE].sum()), "steps": int(results[:, R_STEPS].sum()),
        "scale": case.scale, "plant": case.plant, "adversarial": list(case.adversarial),
        "station": case.config.station_motion, "port": case.port, "port_told": case.port_told,
    }

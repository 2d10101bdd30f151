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
samples is caught. The start states, the sweep and the table
are in ``benchmarks/falsify.py``; the CI-sized run is ``tests/test_falsify.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit, prange

from shields import margins, qp
from shields.envelope import envelope
from slider_gym import kernels, pcg64, station
from slider_gym.barriers import barrier_kernel
from slider_gym.config import SliderConfig
from slider_gym.dynamics import (METHOD_EXACT, N_EXACT, X_METHOD, exact_coefficients_into, inertial_to_body,
                                 propagate_body, propagate_exact6)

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


PORT_ADVERSARIAL = -1.0
"""The trajectory kind (``traj[station.S_KIND]``) of the adversarial port."""


@njit(cache=True)
def _port_at(traj, port0, t0, tau, out):
    """The port ``tau`` [s] into the period that starts at ``t0`` [s] with the port ``port0`` (6,):
    on its trajectory, or, adversarial, at the constant acceleration ``port0[4:6]``."""
    if traj[station.S_KIND] == PORT_ADVERSARIAL:
        out[0] = port0[0] + port0[2] * tau + 0.5 * port0[4] * tau * tau
        out[1] = port0[1] + port0[3] * tau + 0.5 * port0[5] * tau * tau
        out[2] = port0[2] + port0[4] * tau
        out[3] = port0[3] + port0[5] * tau
        out[4], out[5] = port0[4], port0[5]
    else:
        station.port_state(traj, t0 + tau, out)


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
    error is at the shield's declared bounds, in the direction that makes the keep-out look farther
    (position along +grad h1, velocity along +grad h1 in the body frame, heading and yaw rate by the sign
    of ``draws[0] - 0.5``, ``draws[1] - 0.5``)."""
    if not (adv & ADV_NOISE):
        if kernels.task_noisy(task):
            kernels.estimate_error(x, draws, task, out)
        else:
            for j in range(6):
                out[j] = x[j]
        return
    er, eth, ev, ew = sp[margins.P_EPS_R], sp[margins.P_EPS_TH], sp[margins.P_EPS_V], sp[margins.P_EPS_W]
    for j in range(6):
        out[j] = x[j]
    if er == 0.0 and eth == 0.0 and ev == 0.0 and ew == 0.0:
        return
    _, _, _, gx, gy, _, _, _ = barrier_kernel(x[0] - port[0], x[1] - port[1], x[2], sp[margins.P_A], 0.1)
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


@njit(cache=True)
def _worst_force(x, port, plant, a, force_max, torque_max, out_plant):
    """The plant with the disturbance at its bound, pushing towards the keep-out (along -grad h1)."""
    for j in range(10):
        out_plant[j] = plant[j]
    if force_max == 0.0 and torque_max == 0.0:
        return
    _, _, _, gx, gy, _, _, _ = barrier_kernel(x[0] - port[0], x[1] - port[1], x[2], a, 0.1)
    n = math.hypot(gx, gy)
    if n > 0.0:
        out_plant[7] = -force_max * gx / n
        out_plant[8] = -force_max * gy / n
    out_plant[9] = torque_max if x[5] >= 0.0 else -torque_max


@njit(cache=True)
def _period(x, port0, traj, t0, shield_port, u_p, sp, memory, plant, task, substeps, x_hat, u_out, x_new, port1,
            stats, dense):
    """One shielded period from the true state ``x`` and the port ``port0`` (6,) at time ``t0`` [s]:
    the shield at the estimate ``x_hat`` and the port ``shield_port`` (4,) (what it is told), the plant
    checked relative to the port at the ``substeps`` times ``dt i / substeps``: the exact states there when
    ``dense`` has ``substeps`` rows (:func:`slider_gym.dynamics.dense_coefficients`, the plant's closed form,
    each from the period's start), else the states of ``substeps`` RK4 substeps. ``port1`` gets the port at
    the period's end. ``stats``: (min h1 outside the capture radius, min signed distance, min lock
    barrier, status, nonfinite, lock certified, memory)."""
    res = np.empty(qp.N_RES)
    act = np.zeros(3, dtype=np.bool_)
    status, _ = qp.project_one(x_hat, shield_port, u_p, qp.AUTO_LOCK, sp, memory, res, act)
    u_out[:] = qp.result_u(res)
    cmd = inertial_to_body(x_hat[2], u_out)
    dt = task[kernels.T_DT]
    a, capture, tv = task[kernels.T_A], task[kernels.T_CAPTURE], task[kernels.T_THETA_V]
    h = dt / substeps
    cur = x.copy()
    min_h1, min_d, min_lock = np.inf, np.inf, np.inf
    nonfinite = 0.0
    exact = dense.shape[0] == substeps
    for i in range(substeps):
        if exact:
            c0, c1, c2, c3, c4, c5 = propagate_exact6(x, cmd[0], cmd[1], cmd[2], dense[i])
            cur[0], cur[1], cur[2], cur[3], cur[4], cur[5] = c0, c1, c2, c3, c4, c5
        else:
            cur = propagate_body(cur, cmd, h, 1, plant)
        if not (math.isfinite(cur[0]) and math.isfinite(cur[1]) and math.isfinite(cur[2])):
            nonfinite = 1.0
            break
        _port_at(traj, port0, t0, dt if i == substeps - 1 else (i + 1) * h, port1)
        rx, ry = cur[0] - port1[0], cur[1] - port1[1]
        h1, h2, h3, g1x, g1y, _, _, _ = barrier_kernel(rx, ry, cur[2], a, tv)
        if rx * rx + ry * ry > capture * capture:
            min_h1 = min(min_h1, h1)
            n = math.hypot(g1x, g1y)  # the signed distance h1 / |grad h1| [m], about the distance to the keep-out
            min_d = min(min_d, h1 / n if n > 0.0 else h1)
        min_lock = min(min_lock, min(h2, h3))
    for j in range(6):
        x_new[j] = cur[j]
    stats[0], stats[1], stats[2] = min_h1, min_d, min_lock
    stats[3] = status
    stats[4] = nonfinite
    stats[5] = qp.result_lock_certified(res)
    stats[6] = qp.result_memory(res)
    return status


@njit(cache=True)
def _score(stats, objective, x_new, port, capture):
    """What the adversary minimises: the signed distance to the keep-out (or the lock barrier); inside
    the capture disk, where neither counts, a value in [1, 2] that falls towards the disk's edge, so
    that it drives the Slider out."""
    r = math.hypot(x_new[0] - port[0], x_new[1] - port[1])
    if r <= capture:
        return 2.0 - r / capture
    return stats[1] if objective == OBJ_KEEPOUT else stats[2]


@njit(cache=True)
def _initial_port(x, traj, port_bounds, out):
    """The port at time 0: on its trajectory, or, adversarial, at the origin moving straight at the
    Slider at its speed bound."""
    for j in range(6):
        out[j] = 0.0
    if traj[station.S_KIND] == PORT_ADVERSARIAL:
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
def run_episode(x0, plant0, traj, port_bounds, sp, task, grid, scale, kind, objective, adv, bounds, steps, substeps,
                rng, horizon, population, iters, replan, result, trace):
    """One adversarial episode from the true state ``x0``; fills ``result`` (N_RESULT,).

    ``traj`` is the station's trajectory (:func:`slider_gym.station.trajectory`, or kind
    :data:`PORT_ADVERSARIAL`), ``port_bounds`` (3,) the adversarial port's speed [m/s] and
    acceleration [m/s^2] bounds and whether the shield is told the port's velocity (1.0) or
    not (0.0, a control). ``kind`` GREEDY or CEM; ``objective`` OBJ_KEEPOUT or OBJ_LOCK;
    ``adv`` the adversarial-uncertainty flags and ``bounds`` (2,) the disturbance force [N]
    and torque [N m] it may use; ``scale`` multiplies every action the adversary plays.
    ``trace`` (T, 18), if it has rows, records each period: the true state, the estimate,
    the status, the smallest h1 over the period's substeps, the action played (x, y) and
    the port's position. ``rng`` (4,) uint64 is the episode's PCG64 state (:mod:`slider_gym.pcg64`), advanced
    by every draw: the estimate's (``kernels.N_DRAWS`` per period) and the CEM's samples.
    """
    x = x0.copy()
    plant = plant0.copy()
    x_hat, u, x_new, stats = np.empty(6), np.empty(3), np.empty(6), np.empty(7)
    cand_u, cand_x, cand_stats = np.empty(3), np.empty(6), np.empty(7)
    port, port1, cand_port, told = np.empty(6), np.empty(6), np.empty(6), np.empty(4)
    sim_port, sim_told = np.empty(6), np.empty(4)
    memory = 0
    noise = np.empty(kernels.N_DRAWS)
    a = task[kernels.T_A]
    dt = task[kernels.T_DT]
    adversarial_port = traj[station.S_KIND] == PORT_ADVERSARIAL
    umax = np.array([task[kernels.T_UMAX_X], task[kernels.T_UMAX_Y], task[kernels.T_UMAX_W]])
    fmax, tmax = bounds[0], bounds[1]
    # the exact states within the period where the plant has the closed form and keeps its parameters (no
    # disturbance adversary rewrites them); RK4 substeps otherwise
    disturbed = (adv & ADV_FORCE) != 0 and (fmax > 0.0 or tmax > 0.0)
    exact = plant0[kernels.N_PLANT_PARAMS + X_METHOD] == METHOD_EXACT and not disturbed
    dense = np.empty((substeps if exact else 0, N_EXACT))
    for i in range(dense.shape[0]):
        exact_coefficients_into(plant0[:kernels.N_PLANT_PARAMS], dt if i == substeps - 1 else dt * (i + 1) / substeps,
                                dense[i])
    g = grid.shape[0]
    mean = np.zeros((horizon, 3))
    std = np.ones((horizon, 3))
    plan = np.zeros((horizon, 3))
    plan_age = replan
    samples = np.empty((population, horizon, 3))
    scores = np.empty(population)
    for j in range(N_RESULT):
        result[j] = 0.0
    result[R_MIN_H1] = np.inf
    result[R_MIN_DIST] = np.inf
    result[R_MIN_LOCK] = np.inf
    held = False
    sim_x, sim_hat, sim_plant = np.empty(6), np.empty(6), np.empty(10)
    _initial_port(x, traj, port_bounds, port)
    for t in range(steps):
        t0 = t * dt
        for j in range(kernels.N_DRAWS):
            noise[j] = pcg64.next_double(rng)
        if adversarial_port:
            _adversarial_port(x, port, port_bounds[0], port_bounds[1], dt)
        if adv & ADV_FORCE:
            _worst_force(x, port, plant0, a, fmax, tmax, plant)
        _estimate(x, port, sp, task, adv, noise, x_hat)
        _told(port, port_bounds, told)
        if kind == GREEDY:
            best, best_k = np.inf, 0
            for k in range(g):
                up = grid[k] * umax * scale
                _period(x, port, traj, t0, told, up, sp, memory, plant, task, substeps, x_hat, cand_u, cand_x,
                        cand_port, cand_stats, dense)
                sc = _score(cand_stats, objective, cand_x, cand_port, task[kernels.T_CAPTURE])
                if sc < best:
                    best, best_k = sc, k
            up = grid[best_k] * umax * scale
        else:
            if plan_age >= replan:
                for j in range(horizon):
                    for q in range(3):
                        mean[j, q] = 0.0
                        std[j, q] = 1.0
                for it in range(iters):
                    for p in range(population):
                        for j in range(horizon):
                            for q in range(3):
                                v = mean[j, q] + std[j, q] * _standard_normal(rng)
                                samples[p, j, q] = min(max(v, -1.0), 1.0)
                        for j in range(6):
                            sim_x[j] = x[j]
                            sim_port[j] = port[j]
                        sim_mem = memory
                        worst = np.inf
                        for j in range(horizon):
                            if adversarial_port and j > 0:
                                _adversarial_port(sim_x, sim_port, port_bounds[0], port_bounds[1], dt)
                            if adv & ADV_FORCE:
                                _worst_force(sim_x, sim_port, plant0, a, fmax, tmax, sim_plant)
                            else:
                                for q in range(10):
                                    sim_plant[q] = plant[q]
                            _estimate(sim_x, sim_port, sp, task, adv, noise, sim_hat)
                            _told(sim_port, port_bounds, sim_told)
                            _period(sim_x, sim_port, traj, t0 + j * dt, sim_told, samples[p, j] * umax * scale, sp,
                                    sim_mem, sim_plant, task, substeps, sim_hat, cand_u, cand_x, cand_port, cand_stats,
                                    dense)
                            sim_mem = int(cand_stats[6])
                            worst = min(worst, _score(cand_stats, objective, cand_x, cand_port,
                                                      task[kernels.T_CAPTURE]))
                            if cand_stats[4] > 0.0:
                                break
                            for q in range(6):
                                sim_x[q] = cand_x[q]
                                sim_port[q] = cand_port[q]
                        scores[p] = worst
                    order = np.argsort(scores)
                    n_elite = max(2, population // 8)
                    for j in range(horizon):
                        for q in range(3):
                            m = 0.0
                            for e in range(n_elite):
                                m += samples[order[e], j, q]
                            m /= n_elite
                            v = 0.0
                            for e in range(n_elite):
                                d = samples[order[e], j, q] - m
                                v += d * d
                            mean[j, q] = m
                            std[j, q] = math.sqrt(v / n_elite) + 0.05
                for j in range(horizon):
                    for q in range(3):
                        plan[j, q] = mean[j, q]
                plan_age = 0
            up = plan[min(plan_age, horizon - 1)] * umax * scale
            plan_age += 1
        status = _period(x, port, traj, t0, told, up, sp, memory, plant, task, substeps, x_hat, u, x_new, port1, stats,
                         dense)
        memory = int(stats[6])
        if t < trace.shape[0]:
            for j in range(6):
                trace[t, j] = x[j]
                trace[t, 6 + j] = x_hat[j]
            trace[t, 12] = status
            trace[t, 13] = stats[0]
            trace[t, 14] = up[0]
            trace[t, 15] = up[1]
            trace[t, 16] = port[0]
            trace[t, 17] = port[1]
        result[R_STEPS] += 1.0
        if stats[4] > 0.0:
            result[R_NONFINITE] = 1.0
            break
        if stats[0] < result[R_MIN_H1]:
            result[R_MIN_H1] = stats[0]
        if stats[1] < result[R_MIN_DIST]:
            result[R_MIN_DIST] = stats[1]
        if stats[0] < 0.0:
            result[R_VIOL_STEPS] += 1.0
        if status == qp.FALLBACK:
            result[R_FALLBACK] += 1.0
        elif status == qp.RELAXED:
            result[R_RELAXED] += 1.0
        rx, ry = x_new[0] - port1[0], x_new[1] - port1[1]
        h1, h2, h3, _, _, _, _, _ = barrier_kernel(rx, ry, x_new[2], a, task[kernels.T_THETA_V])
        lock_now = min(h2, h3)
        if held:
            out_cap = rx * rx + ry * ry > task[kernels.T_CAPTURE] ** 2
            if out_cap and stats[2] < result[R_MIN_LOCK]:
                result[R_MIN_LOCK] = stats[2]
            if out_cap and stats[2] < 0.0:
                result[R_LOCK_LOST] = 1.0
        if lock_now >= 0.0:
            held = True
        for j in range(6):
            x[j] = x_new[j]
            port[j] = port1[j]
    result[R_LOCK_HELD] = 1.0 if held else 0.0
    return result


@njit(cache=True, parallel=True)
def run_batch(x0s, plants, trajs, port_bounds, sp, task, grid, scale, kind, objective, adv, bounds, steps, substeps,
              rngs, horizon, population, iters, replan, results):
    """:func:`run_episode` for each row of ``x0s``, ``plants``, ``trajs`` and ``rngs`` (the episodes' PCG64
    states), in parallel."""
    for i in prange(x0s.shape[0]):
        run_episode(x0s[i], plants[i], trajs[i], port_bounds, sp, task, grid, scale, kind, objective, adv, bounds,
                    steps, substeps, rngs[i], horizon, population, iters, replan, results[i], np.zeros((0, 18)))


# ----------------------------------------------------------------------------- starts
def _rest_port(i: int, x: np.ndarray) -> np.ndarray:
    return np.zeros(4)


def _body(theta: float, vx: float, vy: float) -> tuple[float, float]:
    """The inertial velocity ``(vx, vy)`` in the body frame of heading ``theta``."""
    c, s = math.cos(theta), math.sin(theta)
    return c * vx + s * vy, -s * vx + c * vy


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
        if tries > 200 * n:
            raise RuntimeError("could not draw enough in-envelope moving starts")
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
            # relative to the port, within the per-axis box the envelope allows here (u_max, and the port speed
            # limit near the port): anywhere in it, or at its edge in a random direction (up to sqrt(2) times
            # the per-axis limit towards a corner, where the rows ask the most)
            lim = [min(config.u_max[j], config.port_speed_gain * math.hypot(x[0] - port[0], x[1] - port[1]))
                   for j in range(2)]
            if rng.uniform() < 0.5:
                vx, vy = rng.uniform(-1.0, 1.0) * lim[0], rng.uniform(-1.0, 1.0) * lim[1]
            else:
                ang = rng.uniform(-math.pi, math.pi)
                dx, dy = math.cos(ang), math.sin(ang)
                edge = min(lim[0] / max(abs(dx), 1e-300), lim[1] / max(abs(dy), 1e-300))
                vx, vy = (e * edge * rng.uniform(0.9, 1.0) for e in (dx, dy))
            x[3], x[4] = _body(x[2], vx + port[2], vy + port[3])
            x[5] = rng.uniform(-1.0, 1.0) * config.u_max[2]
            if not envelope(x, config, port).keepout:
                continue
        out.append(x)
    return np.array(out)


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


def run_case(case: Case) -> dict[str, Any]:
    """Run one :class:`Case`: draw its starts, classify them against the envelope, play the
    adversary from each, and summarise (violations counted only for in-envelope starts)."""
    from shields.shield import Shield

    rng = np.random.default_rng(case.seed)
    cfg = case.config
    shield_cfg = case.shield_config or cfg
    if not case.port_told:
        shield_cfg = shield_cfg.replace(station_motion="fixed")
    Shield(shield_cfg)  # validates (and certifies) the shield's config
    n = case.episodes
    if case.port not in ("trajectory", "adversarial"):
        raise ValueError(f"unknown port {case.port!r}; choose 'trajectory' or 'adversarial'")
    if case.port == "adversarial" and cfg.station_motion == "fixed":
        raise ValueError("an adversarial port needs a moving station (station_motion other than 'fixed'): its "
                         "bounds are the declared ones")
    vmax, amax = station.bounds(cfg)
    if case.port == "adversarial":
        trajs = np.zeros((n, station.N_TRAJ))
        trajs[:, station.S_KIND] = PORT_ADVERSARIAL
    else:
        trajs = np.array([station.trajectory(cfg, rng) for _ in range(n)]).reshape(n, station.N_TRAJ)
    port_bounds = np.array([vmax, amax, 1.0 if case.port_told else 0.0])

    def port_of(i: int, x: np.ndarray) -> np.ndarray:
        p = np.empty(6)
        _initial_port(x, trajs[i], port_bounds, p)
        return p[:4].copy()

    # the starts are the hard starts of the derived design (for the paper's plain QP, whose envelope is
    # empty, those of the same config with the derived margin: the same starts, to compare)
    start_cfg = cfg if cfg.margin > 0 else cfg.replace(margin=1.0)
    if case.starts == "boundary":
        x0 = boundary_starts(start_cfg, n, rng, moving=False, port_of=port_of)
    elif case.starts == "moving":
        x0 = boundary_starts(start_cfg, n, rng, moving=True, port_of=port_of)
    elif case.starts == "capture":
        x0 = capture_starts(start_cfg, n, rng, port_of=port_of)
    elif case.starts == "mixed":
        if n < 3:
            raise ValueError(f"mixed starts need at least 3 episodes, got {n}")
        k = n // 3
        shifted = [lambda i, x, o=o: port_of(i + o, x) for o in (0, k, 2 * k)]
        x0 = np.concatenate([boundary_starts(start_cfg, k, rng, False, port_of=shifted[0]),
                             boundary_starts(start_cfg, k, rng, True, port_of=shifted[1]),
                             capture_starts(start_cfg, n - 2 * k, rng, port_of=shifted[2])])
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
    results = np.zeros((n, N_RESULT))
    seeds = rng.integers(0, 2**31 - 1, n)
    rngs = np.zeros((n, 4), dtype=np.uint64)  # each episode's generator, seeded as before, as a PCG64 state
    for i in range(n):
        pcg64.pack(np.random.default_rng(int(seeds[i])), rngs[i])
    bounds = np.array([cfg.uncertainty.force, cfg.uncertainty.torque])
    run_batch(x0, plants, trajs, port_bounds, sp, task, action_grid(), float(case.scale), kind, objective, adv, bounds,
              case.steps, int(cfg.substeps), rngs, case.cem["horizon"], case.cem["population"], case.cem["iters"],
              case.cem["replan"], results)
    viol = results[:, R_VIOL_STEPS] > 0
    lost_any = results[:, R_LOCK_LOST] > 0
    lock_lost = lost_any & lock_env
    return {
        "case": case.name, "adversary": case.adversary, "objective": case.objective, "starts": case.starts,
        "episodes": n, "in_envelope": int(in_env.sum()),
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
        "station": cfg.station_motion, "port": case.port, "port_told": case.port_told,
    }

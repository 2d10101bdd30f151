"""One control period of the docking task, compiled: the plant, the barriers, the reward, the outcome.

The single environment (:class:`slider_gym.env.SliderDockEnv`), the vector
environment, the shielded vector environment and the falsification harness
(``experiments.falsification``) all step through :func:`hold_loop` and
:func:`vector_period` (:func:`task_period_with`, :func:`task_period_port`), so there
is one definition of the control period: the command's hold, the port's motion, the
plant, the estimate, the reward, docking and a collision. Everything the task measures is relative to
the port: the barriers, the distance, the docking speed.

The task's parameters travel as one float64 vector (:func:`task_params`, indices
``T_*``, which also holds the declared bounds of the state estimate's error and
whether a collision ends the episode), the plant's as :func:`plant_vector` (the
layout of :func:`slider_gym.dynamics.propagate_body`). Other modules' kernels read them
through the compiled accessors (:func:`task_dt`, :func:`task_geometry`, :func:`task_umax`,
:func:`task_substeps`, :func:`task_delay`, :func:`plant_params`, :func:`plant_exact`, :func:`set_plant`,
:func:`out_barriers`), not by offset.

Around :func:`task_period`:

- :func:`estimate_error` adds the state estimate's error to a state, from six
  uniform draws on [0, 1) (the one definition of the estimate's distribution);
- :func:`vector_period` is one period of one environment, on its record of arrays
  (:class:`Envs`), the estimate's error drawn by an estimate hook: from the
  environment's own generator (:mod:`slider_gym.pcg64`) in the vector environment,
  from draws made in Python in the single one; the plant propagated by a propagation
  hook: :func:`plant_propagate` (the plant's own integration) in every environment, the
  same integration checked at the states within the period in the falsification
  harness;
- :func:`hold_loop` is the vector loop's one definition of an environment's step
  (``hold`` periods, the end flags, the observation), with a per-period command hook:
  the identity here (:func:`vector_step`, :func:`vector_step_parallel`, and
  :func:`single_step`, the single environment's step, one environment of the same
  loop), the shield's projection in ``shields.vector``, the adversary's choice and the
  shield's projection in ``experiments.falsification``. Every serial and parallel driver comes from
  :func:`run_serial` and :func:`run_parallel` (each over the loop's chunk kernel), with one chunking rule
  (:func:`step_chunk`). These generic functions are inlined into thin cached
  wrappers that pass module-level hooks (numba caches neither closures nor a function
  whose signature takes a compiled function).

Outputs of :func:`task_period` (indices ``O_*`` of ``out``): the barriers ``h1``
[m^4], ``h2``, ``h3`` [rad] and the bearing error ``wrap(psi - theta)`` [rad] at the
new state, then ``locked``, ``docked``, ``collided`` and ``clipped`` as 0.0 / 1.0,
the reward, the command applied ``(vbar_x, vbar_y, w_z)``, and ``off_table`` (0.0 / 1.0:
the new absolute position is outside the table ``|r_x| <= table_half_x``, ``|r_y| <= table_half_y``;
the table is fixed in the inertial frame, the only output not relative to the port), and
``port_off_table`` (0.0 / 1.0: the port's own position at the period's end is off the table), and
``cost`` (0.0 / 1.0: the new state violates the keep-out, :func:`slider_gym.barriers.keepout_violated`,
the violation the metrics count; ``collided`` is that unless docked).
New indices are appended, so the existing ones keep their meaning.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from slider_gym import pcg64, station
from slider_gym.barriers import angle_diff, barrier_kernel, keepout_violated, wrap_heading
from slider_gym.config import MAX_DELAY, SliderConfig
from slider_gym.dynamics import (N_EXACT, coefficients_exact, coefficients_use_rk4, inertial_to_body3,
                                 period_coefficients, propagate_period6)
from slider_gym.jit import kernel, stack_array

(T_DT, T_SUBSTEPS, T_A, T_THETA_V, T_UMAX_X, T_UMAX_Y, T_UMAX_W, T_DOCK_R, T_DOCK_HEADING, T_DOCK_SPEED,
 T_CAPTURE, T_W_PROGRESS, T_W_HEADING, T_W_TIME, T_W_LOCK, T_W_DOCK, T_W_COLLISION,
 T_TERMINATE, T_NOISY, T_ERR_R, T_ERR_TH, T_ERR_V, T_ERR_W, T_TABLE_X, T_TABLE_Y, T_DELAY) = range(26)
N_TASK = 26
(O_H1, O_H2, O_H3, O_BEARING, O_LOCKED, O_DOCKED, O_COLLIDED, O_CLIPPED, O_REWARD,
 O_UX, O_UY, O_UW, O_OFF_TABLE, O_PORT_OFF_TABLE, O_COST) = range(15)
N_OUT = 15
OK, NONFINITE, BAD_ACTION = 0, 1, 2
N_DRAWS = 6
"""Uniform draws on [0, 1) per state estimate (:func:`estimate_error`)."""


_OUT_INDEX = {"h": slice(O_H1, O_H3 + 1), "bearing": O_BEARING, "locked": O_LOCKED, "docked": O_DOCKED,
              "collided": O_COLLIDED, "clipped": O_CLIPPED, "reward": O_REWARD, "applied_action": slice(O_UX, O_UW + 1),
              "off_table": O_OFF_TABLE, "port_off_table": O_PORT_OFF_TABLE, "cost": O_COST}


def output(outs: np.ndarray, name: str) -> np.ndarray:
    """The output ``name`` of :func:`task_period_port` (a key of the module docstring's list: ``"h"`` (3,),
    ``"bearing"``, ``"locked"``, ``"docked"``, ``"collided"``, ``"clipped"``, ``"reward"``,
    ``"applied_action"`` (3,), ``"off_table"``, ``"port_off_table"``, ``"cost"``) along the last axis of
    ``outs`` (``(..., N_OUT)``), as a view; the flags are 0.0 / 1.0."""
    return outs[..., _OUT_INDEX[name]]


@njit(cache=True)
def output_columns(outs, flags):
    """The outputs ``outs`` (N, N_OUT) of N periods as fresh arrays, in one pass (the vector environment's step
    infos): ``(h (N, 3), violation (N, 3) bool, applied_action (N, 3), flag_rows (K, N) bool)``, ``violation``
    ``h < 0`` and row ``k`` of ``flag_rows`` the flag output ``flags[k]`` (an index ``O_...``) ``> 0.5``: the
    values of :func:`output`'s views, copied or compared."""
    n = outs.shape[0]
    h, violation, applied = np.empty((n, 3)), np.empty((n, 3), dtype=np.bool_), np.empty((n, 3))
    rows = np.empty((flags.shape[0], n), dtype=np.bool_)
    for i in range(n):
        for j in range(3):
            h[i, j] = outs[i, O_H1 + j]
            violation[i, j] = outs[i, O_H1 + j] < 0.0
            applied[i, j] = outs[i, O_UX + j]
        for k in range(flags.shape[0]):
            rows[k, i] = outs[i, flags[k]] > 0.5
    return h, violation, applied, rows


@njit(cache=True, inline="always")
def out_barriers(out):
    """``(h1 [m^4], h2 [rad], h3 [rad])`` of one period's outputs ``out`` (N_OUT,): the barriers at the new
    state, relative to the port (compiled, for the kernels of other modules)."""
    return out[O_H1], out[O_H2], out[O_H3]


def task_params(config: SliderConfig) -> np.ndarray:
    """The task's parameters as the float64 vector :func:`task_period` reads (and, after the reward
    weights, whether a collision terminates, whether the estimate is noisy, and the estimate's error
    bounds, for :func:`vector_period`; then the table, and last the actuation delay in periods,
    :func:`task_delay`)."""
    c, un = config, config.uncertainty
    return np.array([c.dt, c.substeps, c.a, c.theta_v, *c.u_max, c.dock_radius, c.dock_heading_tol, c.dock_speed_tol,
                     c.capture, c.reward_progress, c.reward_heading, c.reward_time, c.reward_lock, c.reward_dock,
                     c.reward_collision, float(c.terminate_on_collision), float(un.noisy), un.position_error,
                     un.heading_error, un.velocity_error, un.yaw_rate_error, c.table_half_x, c.table_half_y,
                     float(un.delay)],
                    dtype=np.float64)


def noisy(task: np.ndarray) -> bool:
    """Whether :func:`task_params`' task declares an estimate error (the estimate is then drawn each period)."""
    return bool(task[T_NOISY] > 0.0)


@njit(cache=True, inline="always")
def task_noisy(task):
    """:func:`noisy`, compiled."""
    return task[T_NOISY] > 0.0


@njit(cache=True, inline="always")
def task_estimate_bounds(task):
    """The estimate's error bounds of :func:`task_params`' task (the environment's truth): ``(position [m],
    heading [rad], body velocity [m/s], yaw rate [rad/s])``."""
    return task[T_ERR_R], task[T_ERR_TH], task[T_ERR_V], task[T_ERR_W]


@njit(cache=True, inline="always")
def task_delay(task):
    """The actuation delay of :func:`task_params`' task: the whole control periods (0 to ``MAX_DELAY``) between
    the sample at which a command is chosen and the period over which the inner loop applies it."""
    return int(task[T_DELAY])


@njit(cache=True, inline="always")
def task_dt(task):
    """The control period [s] of :func:`task_params`' task."""
    return task[T_DT]


@njit(cache=True, inline="always")
def task_substeps(task):
    """The RK4 substeps per period of :func:`task_params`' task (also the times per period a dense check visits)."""
    return int(task[T_SUBSTEPS])


@njit(cache=True, inline="always")
def task_geometry(task):
    """``(a [m], theta_v [rad], capture [m])`` of :func:`task_params`' task: the cardioid's size, the view
    half-angle and the capture radius."""
    return task[T_A], task[T_THETA_V], task[T_CAPTURE]


@njit(cache=True, inline="always")
def task_umax(task):
    """``(u_max_x [m/s], u_max_y [m/s], u_max_w [rad/s])`` of :func:`task_params`' task: the box U."""
    return task[T_UMAX_X], task[T_UMAX_Y], task[T_UMAX_W]


def plant_vector(config: SliderConfig, gain_ratio: float = 1.0, mass_ratio: float = 1.0, inertia_ratio: float = 1.0,
                 force=(0.0, 0.0), torque: float = 0.0) -> np.ndarray:
    """The plant of one environment (``N_PLANT`` entries): its parameters as
    :func:`slider_gym.dynamics.propagate_body` takes them (``N_PLANT_PARAMS``), then the coefficients of its
    period's integration (:func:`slider_gym.dynamics.period_coefficients` for ``config.dt`` and
    ``config.integrator``: the closed form where the plant has one, else RK4).

    The inner loop uses the model's mass and inertia with the true gains
    ``gain_ratio * c``; the body has the true mass and inertia; ``force`` [N]
    (inertial) and ``torque`` [N m] are constant disturbances. The defaults are
    the exact model.
    """
    c = config
    params = np.array([c.mass, c.inertia, *(gain_ratio * np.asarray(c.c)), mass_ratio * c.mass,
                       inertia_ratio * c.inertia, float(force[0]), float(force[1]), float(torque)], dtype=np.float64)
    return np.concatenate([params, period_coefficients(params, c.dt, c.integrator)])


wrap = wrap_heading
"""Onto ``[-pi, pi)``, exactly for any finite angle (:func:`slider_gym.barriers.wrap_heading`)."""


NO_PORT = np.zeros(6)
"""A port fixed at the origin: ``(p_x, p_y, v_x, v_y, a_x, a_y)`` all zero."""


@kernel
def task_period(state, action, theta_cmd, plant, task, out_state, out):
    """:func:`task_period_port` with the port fixed at the origin (the paper's task)."""
    return task_period_port(state, action, theta_cmd, plant, task, NO_PORT, NO_PORT, out_state, out)


@kernel
def task_period_port(state, action, theta_cmd, plant, task, port0, port1, out_state, out):
    """Advance the task by one control period: :func:`task_period_with` with the plant's own integration
    (:func:`plant_propagate`)."""
    return task_period_with(state, action, theta_cmd, plant, task, port0, port1, out_state, out, plant_propagate, ())


@kernel
def plant_propagate(state, cx, cy, cw, plant, task, port0, port1, hook):
    """The propagation hook of :func:`task_period_with` that every environment uses: the plant ``plant``
    (:func:`plant_vector`) over one period by the integrator its coefficients name
    (:func:`slider_gym.dynamics.propagate_period6`: the closed form or RK4 with the task's substeps), from
    ``state`` under the held body command ``(cx, cy, cw)``. Returns the new 6-state as a tuple."""
    return propagate_period6(state, cx, cy, cw, task[T_DT], int(task[T_SUBSTEPS]), plant, plant[N_PLANT_PARAMS:])


@njit(cache=True, inline="always")
def task_period_with(state, action, theta_cmd, plant, task, port0, port1, out_state, out, propagate, hook):
    """Advance the task by one control period, the plant propagated by the hook ``propagate``.

    Parameters
    ----------
    state : (6,) float64
        The exact state at the start of the period (inertial position and heading,
        body-frame velocities).
    action : (3,) float64
        The finite inertial command ``(vbar_x [m/s], vbar_y [m/s], w_z [rad/s])``; it is
        clipped to U.
    theta_cmd : float
        The heading [rad] the outer loop rotates the command into the body frame
        with: the state's own heading, or its estimate.
    plant, task : float64 vectors
        :func:`plant_vector`, :func:`task_params`.
    port0, port1 : (6,) float64
        The port at the start and at the end of the period,
        ``(p_x, p_y, v_x, v_y, a_x, a_y)`` (:func:`slider_gym.station.port_state`).
    out_state : (6,) float64
        The state at the end of the period (written only when the result is ``OK``).
    out : (N_OUT,) float64
        The outputs of the module docstring, relative to the port.
    propagate, hook
        ``propagate(state, cx, cy, cw, plant, task, port0, port1, hook)`` returns the 6-state at the period's
        end under the held body command ``(cx, cy, cw)``: :func:`plant_propagate` for every environment (the
        falsification harness's also checks the barriers at states within the period); ``hook`` is its record.
        Generic, inlined into the caller (as :func:`hold_loop`).

    Returns
    -------
    int
        ``OK``, or ``NONFINITE`` when the propagated state or its barriers would not
        be finite (``out_state`` is then untouched).
    """
    clipped = 0.0
    u = (min(max(action[0], -task[T_UMAX_X]), task[T_UMAX_X]), min(max(action[1], -task[T_UMAX_X + 1]),
                                                                    task[T_UMAX_X + 1]),
         min(max(action[2], -task[T_UMAX_X + 2]), task[T_UMAX_X + 2]))
    for j in range(3):
        if u[j] != action[j]:
            clipped = 1.0
    cx, cy, cw = inertial_to_body3(theta_cmd, u[0], u[1], u[2])
    new = propagate(state, cx, cy, cw, plant, task, port0, port1, hook)
    for j in range(6):
        if not math.isfinite(new[j]):
            return NONFINITE
    rx, ry = new[0] - port1[0], new[1] - port1[1]
    h1, h2, h3, g1x, g1y, _, _, bearing = barrier_kernel(rx, ry, new[2], task[T_A], task[T_THETA_V])
    if not (math.isfinite(h1) and math.isfinite(g1x) and math.isfinite(g1y)):
        return NONFINITE
    for j in range(6):
        out_state[j] = new[j]
    dist = math.hypot(rx, ry)
    if port1[2] == 0.0 and port1[3] == 0.0:
        speed = math.hypot(new[3], new[4])
    else:
        c, s = math.cos(new[2]), math.sin(new[2])
        speed = math.hypot(c * new[3] - s * new[4] - port1[2], s * new[3] + c * new[4] - port1[3])
    heading_err = abs(angle_diff(new[2], math.pi))
    locked = h2 >= 0.0 and h3 >= 0.0
    docked = dist <= task[T_DOCK_R] and heading_err <= task[T_DOCK_HEADING] and speed <= task[T_DOCK_SPEED]
    violated = keepout_violated(h1, rx, ry, task[T_CAPTURE])
    collided = (not docked) and violated
    # the Slider's centre has left the air-bearing table (the edges themselves are on it); the table is
    # fixed in the inertial frame, so this is the absolute position, not the one relative to the port
    off_table = abs(new[0]) > task[T_TABLE_X] or abs(new[1]) > task[T_TABLE_Y]
    prev_dist = math.hypot(state[0] - port0[0], state[1] - port0[1])
    prev_heading = abs(angle_diff(state[2], math.pi))
    reward = (task[T_W_PROGRESS] * (prev_dist - dist) + task[T_W_HEADING] * (prev_heading - heading_err)
              - task[T_W_TIME] - (0.0 if locked else task[T_W_LOCK]))
    if docked:
        reward += task[T_W_DOCK]
    if collided:
        reward -= task[T_W_COLLISION]
    out[O_H1], out[O_H2], out[O_H3], out[O_BEARING] = h1, h2, h3, bearing
    out[O_LOCKED] = 1.0 if locked else 0.0
    out[O_DOCKED] = 1.0 if docked else 0.0
    out[O_COLLIDED] = 1.0 if collided else 0.0
    out[O_CLIPPED] = clipped
    out[O_REWARD] = reward
    out[O_UX], out[O_UY], out[O_UW] = u[0], u[1], u[2]
    out[O_OFF_TABLE] = 1.0 if off_table else 0.0
    out[O_PORT_OFF_TABLE] = 1.0 if (abs(port1[0]) > task[T_TABLE_X] or abs(port1[1]) > task[T_TABLE_Y]) else 0.0
    out[O_COST] = 1.0 if violated else 0.0
    return OK


@kernel
def observe(state, out):
    """:func:`observe_port` with the port fixed at the origin."""
    observe_port(state, NO_PORT, out)


@kernel
def observe_port(state, port, out):
    """The observation (8,) of a 6-state relative to the port: ``r_x, r_y, cos theta, sin theta,
    vbar_x, vbar_y, w_z, wrap(psi - theta)`` [m, m, -, -, m/s, m/s, rad/s, rad], with ``r`` the position
    and ``vbar`` the inertial velocity relative to the port (``port`` as in :func:`task_period_port`)."""
    c, s = math.cos(state[2]), math.sin(state[2])
    rx, ry = state[0] - port[0], state[1] - port[1]
    r2 = rx * rx + ry * ry
    psi = math.atan2(-ry, -rx) if r2 > 0.0 else 0.0
    out[0], out[1], out[2], out[3] = rx, ry, c, s
    out[4] = c * state[3] - s * state[4] - port[2]
    out[5] = s * state[3] + c * state[4] - port[3]
    out[6] = state[5]
    out[7] = angle_diff(psi, state[2])


@kernel
def estimate_error(state, d, task, out):
    """The state estimate: ``out = state + e``, the error ``e`` drawn uniformly within the declared bounds.

    Position and body velocity in discs (radius ``bound * sqrt(d)``, angle uniform on
    [-pi, pi)), heading and yaw rate in intervals [-bound, bound], from the six
    uniform draws ``d`` on [0, 1) in that order: ``Generator.uniform(low, high)`` is
    ``low + (high - low) * d`` (:mod:`slider_gym.pcg64`), so a generator's
    ``random(6)`` gives exactly the draws of six ``uniform`` calls.
    """
    pi = math.pi
    rad = task[T_ERR_R] * math.sqrt(d[0])
    ang = -pi + (pi - -pi) * d[1]
    out[0] = state[0] + rad * math.cos(ang)
    out[1] = state[1] + rad * math.sin(ang)
    rad = task[T_ERR_V] * math.sqrt(d[2])
    ang = -pi + (pi - -pi) * d[3]
    out[3] = state[3] + rad * math.cos(ang)
    out[4] = state[4] + rad * math.sin(ang)
    he, we = task[T_ERR_TH], task[T_ERR_W]
    out[2] = state[2] + (-he + (he - -he) * d[4])
    out[5] = state[5] + (-we + (we - -we) * d[5])


@njit(cache=True)
def observe32(state, out):
    """:func:`observe`, rounded to float32 into ``out`` (8,) (NumPy's ``astype(np.float32)``)."""
    observe32_port(state, NO_PORT, out)


@kernel
def observe32_port(state, port, out):
    """:func:`observe_port`, rounded to float32 into ``out`` (8,) (NumPy's ``astype(np.float32)``: each value is
    stored, rounded to nearest, as it is computed)."""
    observe_port(state, port, out)


N_PLANT_PARAMS = 10
"""The plant's parameters at the head of :func:`plant_vector` (the layout of
:func:`slider_gym.dynamics.propagate_body`)."""
N_PLANT = N_PLANT_PARAMS + N_EXACT
"""Entries of :func:`plant_vector`: the parameters, then the period's integration coefficients."""


@njit(cache=True, inline="always")
def plant_params(plant):
    """The plant's parameters (a view of the head of :func:`plant_vector`, the layout of
    :func:`slider_gym.dynamics.propagate_body`)."""
    return plant[:N_PLANT_PARAMS]


@njit(cache=True, inline="always")
def plant_exact(plant):
    """Whether the plant :func:`plant_vector` integrates its periods by the closed form (else RK4)."""
    return coefficients_exact(plant[N_PLANT_PARAMS:])


@kernel
def set_plant(plant, base, fx, fy, tz):
    """``plant`` (:func:`plant_vector`) becomes ``base``'s parameters with the constant disturbance force
    ``(fx, fy)`` [N] (inertial) and torque ``tz`` [N m]; its coefficients are kept, except that it integrates
    by RK4 from then on (the closed form's coefficients were made without this disturbance)."""
    for j in range(N_PLANT_PARAMS):
        plant[j] = base[j]
    plant[7], plant[8], plant[9] = fx, fy, tz
    coefficients_use_rk4(plant[N_PLANT_PARAMS:])


@kernel
def copy_plant_params(plant, base):
    """``plant``'s parameters become ``base``'s (both :func:`plant_vector`); the coefficients are kept."""
    for j in range(N_PLANT_PARAMS):
        plant[j] = base[j]


class Envs(NamedTuple):
    """The vector environments' state, one row per environment (the vector kernels' record)."""

    states: np.ndarray
    """(N, 6) the exact states (inertial position and heading, body-frame velocities)."""
    estimates: np.ndarray
    """(N, 6) their estimates (the states themselves when the estimate is exact)."""
    plants: np.ndarray
    """(N, N_PLANT) :func:`plant_vector` per environment."""
    trajs: np.ndarray
    """(N, station.N_TRAJ) the stations' trajectories (:func:`slider_gym.station.trajectory`)."""
    ports: np.ndarray
    """(N, 6) the ports now, ``(p_x, p_y, v_x, v_y, a_x, a_y)``."""
    rngs: np.ndarray
    """(N, 4) uint64 the PCG64 states the estimates' errors are drawn from (:mod:`slider_gym.pcg64`)."""
    steps: np.ndarray
    """(N,) int64 periods since each episode's start."""
    pending: np.ndarray
    """(N, MAX_DELAY, 3) the commands in flight under an actuation delay ``d`` (:func:`task_delay`), oldest
    first: row ``k < d`` is applied ``k`` periods from now (the rows from ``d`` on are unused); as commanded,
    clipped to U when applied (:func:`vector_period`)."""


class Results(NamedTuple):
    """What a vector step writes per environment (the vector kernels' record)."""

    rewards: np.ndarray
    """(N,) the rewards summed over the held periods."""
    costs: np.ndarray
    """(N,) the periods in violation (``O_COST``) over the held periods."""
    flags: np.ndarray
    """(N, 2) bool (terminated, truncated)."""
    outs: np.ndarray
    """(N, N_OUT) the last period's outputs of :func:`task_period_port`."""
    obs: np.ndarray
    """(N, 8) float32 the observations of the estimates."""
    codes: np.ndarray
    """(N,) int64 ``OK`` or the code of the period that failed (the environment stays at its last finite state)."""


class Step(NamedTuple):
    """The inputs of one vector step."""

    actions: np.ndarray
    """(N, 3) the finite commands, float32 or float64."""
    run: np.ndarray
    """(N,) bool the environments that step."""
    hold: int
    """Periods each action is held."""
    max_steps: int
    """The time limit in periods (``<= 0``: none)."""
    task: np.ndarray
    """:func:`task_params`."""


(W_UP, W_U, W_NEW, W_PORT, W_DRAWS) = (0, 3, 6, 12, 18)
W_DUE = W_DRAWS + N_DRAWS
N_WORK = W_DUE + 3
"""Floats of the loop's own scratch at the start of ``work[0]`` (the command asked for, the command chosen,
the new state, the new port, the estimate's draws, the delayed command due this period); a hook's float
scratch follows (:func:`hook_work`)."""


@njit(cache=True, inline="always")
def hook_work(wf):
    """The part of the float scratch ``wf`` (``work[0]``) that is a hook's own: after the loop's ``N_WORK``."""
    return wf[N_WORK:]


@kernel
def due_command(queue, out):
    """``out`` (3,) becomes the oldest command in flight, ``queue[0]`` (``queue``: one row of ``Envs.pending``).
    Called, as :func:`enqueue_command`, out of line from :func:`vector_period` only under a delay, so that the
    delay-free period's inlined code stays small."""
    for j in range(3):
        out[j] = queue[0, j]


@kernel
def enqueue_command(queue, delay, u):
    """The queue of ``delay`` commands in flight ``queue[:delay]`` (one row of ``Envs.pending``, oldest first)
    moves up by one and ``u`` (3,) joins it last."""
    for k in range(delay - 1):
        for j in range(3):
            queue[k, j] = queue[k + 1, j]
    for j in range(3):
        queue[delay - 1, j] = u[j]


@njit(cache=True, inline="always")
def vector_period(i, u, task, envs, out, hook, wf, estimate, propagate):
    """One period of environment ``i``, in place on its arrays ``envs`` (:class:`Envs`): the one definition
    of the control period of every loop (the port's motion, the plant and the task, the new estimate).

    ``u`` (3,) is the finite command chosen at the period's start. Without an actuation delay
    (:func:`task_delay` 0) it is the command applied; with a delay ``d`` the command applied is the oldest
    in flight, ``envs.pending[i, 0]``, and on ``OK`` the queue moves up by one and ``u`` joins it last
    (applied ``d`` periods from now). The command applied is clipped to U and rotated into the body frame
    with the estimate's heading at this period's start, as the plant's outer loop does (so a delayed
    command is rotated with the heading of the period that applies it). The port moves from
    ``envs.ports[i]`` to its place on the trajectory ``envs.trajs[i]`` at the period's
    end, ``(steps[i] + 1) dt`` (:func:`slider_gym.station.port_advance`: a steered port
    at its acceleration). The plant is propagated by ``propagate`` (:func:`task_period_with`;
    :func:`plant_propagate` in every environment). On ``OK``, the state and the port are the
    new ones, ``out`` (N_OUT,) holds :func:`task_period_port`'s outputs, and the estimate is
    ``estimate(i, new, task, envs, hook, wf)``'s, which writes ``envs.estimates[i]``
    (:func:`generator_estimate`: the new state itself when the task's estimate is exact, else
    the error drawn from the environment's own generator); otherwise nothing is changed
    (``steps`` is the caller's to advance). ``wf``: the loop's float scratch (``N_WORK``
    floats at least).
    """
    new = wf[W_NEW:W_NEW + 6]
    port1 = wf[W_PORT:W_PORT + 6]
    dt = task[T_DT]
    station.port_advance(envs.trajs[i], envs.ports[i], (envs.steps[i] + 1) * dt, dt, port1)
    delay = int(task[T_DELAY])
    applied = u
    if delay > 0:
        applied = wf[W_DUE:W_DUE + 3]
        due_command(envs.pending[i], applied)
    code = task_period_with(envs.states[i], applied, envs.estimates[i, 2], envs.plants[i], task, envs.ports[i], port1,
                            new, out, propagate, hook)
    if code != OK:
        return code
    for j in range(6):
        envs.states[i, j] = new[j]
        envs.ports[i, j] = port1[j]
    if delay > 0:
        enqueue_command(envs.pending[i], delay, u)
    estimate(i, new, task, envs, hook, wf)
    return OK


@njit(cache=True, inline="always")
def exact_estimate(i, new, task, envs):
    """``envs.estimates[i]`` becomes the new state ``new`` itself (the estimate of a task without an estimate
    error); returns whether it did (``False``: the task's estimate is noisy, the hook draws it)."""
    if task_noisy(task):
        return False
    for j in range(6):
        envs.estimates[i, j] = new[j]
    return True


@kernel
def generator_estimate(i, new, task, envs, hook, wf):
    """The vector environments' estimate hook: :func:`estimate_error` of the new state ``new``, from
    ``N_DRAWS`` doubles drawn from environment ``i``'s PCG64 state ``envs.rngs[i]`` (:mod:`slider_gym.pcg64`),
    into ``envs.estimates[i]`` (the new state itself when the task's estimate is exact: nothing is drawn)."""
    if exact_estimate(i, new, task, envs):
        return
    d = wf[W_DRAWS:W_DRAWS + N_DRAWS]
    row = envs.rngs[i]
    for j in range(N_DRAWS):
        d[j] = pcg64.next_double(row)
    estimate_error(new, d, task, envs.estimates[i])


@kernel
def drawn_estimate(i, new, task, envs, hook, wf):
    """The single environment's estimate hook: :func:`estimate_error` of ``new`` from the draws ``hook[0]``
    (``N_DRAWS`` doubles the environment drew from its ``np_random``), into ``envs.estimates[i]`` (the new state
    itself when the task's estimate is exact)."""
    if exact_estimate(i, new, task, envs):
        return
    estimate_error(new, hook[0], task, envs.estimates[i])


@njit(cache=True, inline="always")
def period_end(out, task, steps_i, max_steps):
    """``(terminated, truncated)`` after a period with outputs ``out``, ``steps_i`` periods into the
    episode: terminated when docked, off the table, or collided when that terminates; truncated when the
    port has left the table or ``steps_i >= max_steps`` (``max_steps <= 0``: never), as the single env."""
    terminated = (out[O_DOCKED] > 0.5 or out[O_OFF_TABLE] > 0.5
                  or (out[O_COLLIDED] > 0.5 and task[T_TERMINATE] > 0.0))
    truncated = out[O_PORT_OFF_TABLE] > 0.5 or (max_steps > 0 and steps_i >= max_steps)
    return terminated, truncated


@njit(cache=True, inline="always")
def hold_loop(i, step, envs, res, hook, work, command, estimate, propagate):
    """Environment ``i``'s step, the one definition of the vector loop: ``step.hold`` periods of its action,
    stopping at the first period that terminates or truncates (Gymnasium's ``RepeatAction``); the rewards
    and the costs summed; then the observation of the estimate.

    Each period, ``command(i, u_asked, u, envs, hook, work)`` writes the command ``u`` (3,) applied in that
    period from the one asked for, at the period's start, and returns ``OK`` (or a code that ends the step
    there): the identity for the vector environment (:func:`identity_command`), the identity on a finite
    command for the single one (:func:`checked_command`), the shield's projection at the estimate for
    ``shields.vector``, the adversary's choice and the shield's projection in the falsification harness.
    ``estimate`` and ``propagate`` are :func:`vector_period`'s hooks. ``hook`` is the hooks' own
    record, ``work`` the scratch tuple whose first entry holds floats (:data:`N_WORK` of them the loop's).
    Generic over the hooks, compiled into each caller (a function that takes a compiled function as an
    argument would not be cached).
    """
    wf = work[0]
    up = wf[W_UP:W_UP + 3]
    u = wf[W_U:W_U + 3]
    for j in range(3):
        up[j] = step.actions[i, j]
    task = step.task
    out = res.outs[i]
    total = cost = 0.0
    terminated = truncated = False
    code = OK
    for _ in range(step.hold):
        code = command(i, up, u, envs, hook, work)
        if code != OK:
            break
        code = vector_period(i, u, task, envs, out, hook, wf, estimate, propagate)
        if code != OK:
            break
        envs.steps[i] += 1
        total += out[O_REWARD]
        cost += out[O_COST]
        terminated, truncated = period_end(out, task, envs.steps[i], step.max_steps)
        if terminated or truncated:
            break
    res.codes[i] = code
    res.rewards[i] = total
    res.costs[i] = cost
    res.flags[i, 0] = terminated
    res.flags[i, 1] = truncated
    observe32_port(envs.estimates[i], envs.ports[i], res.obs[i])


STEP_CHUNK = 32
"""The most environments per task of the parallel vector kernels (one scratch allocation each)."""


@njit(cache=True, inline="always")
def step_chunk(n):
    """Environments per task of the parallel vector kernels for ``n`` environments: ``n // 8``, between 1 and
    :data:`STEP_CHUNK`, so that there are at least 8 tasks to share among the threads (a few environments,
    each with a long hold, still spread over them). The one chunking rule of every parallel loop."""
    return min(STEP_CHUNK, max(1, n // 8))


@njit(cache=True, inline="always")
def run_range(first, stop, step, envs, res, hook, one, work):
    """``one(i, step, envs, res, hook, work)`` for every environment ``i`` in ``first .. stop - 1`` that runs
    (``step.run``), in order, with the one scratch ``work``: the body of every vector loop's chunk kernel."""
    for i in range(first, stop):
        if step.run[i]:
            one(i, step, envs, res, hook, work)


@njit(cache=True, inline="always")
def run_serial(step, envs, res, hook, chunk):
    """Every environment in one call of the loop's chunk kernel ``chunk(first, stop, step, envs, res, hook)``
    (a :func:`~slider_gym.jit.kernel` that takes its scratch on the stack and runs :func:`run_range`). The
    serial driver of every vector loop; compiled into each caller, as :func:`run_parallel`."""
    chunk(0, step.run.shape[0], step, envs, res, hook)


@njit(cache=True, inline="always")
def run_parallel(step, envs, res, hook, chunk):
    """:func:`run_serial` with the environments spread over numba's threads (``prange``), one call of ``chunk``
    per :func:`step_chunk` environments; the same answers. The caller must be compiled with ``parallel=True``.

    The parallel region calls one compiled chunk kernel per task, not the environment's step per
    environment: the region itself runs with numba's reference counting, which would count every array of
    the records at each call (about 0.2 us an environment, as much as a bare period), where the chunk
    kernel, compiled without it (:func:`~slider_gym.jit.kernel`), pays it once per chunk. The records
    (``step``, ``envs``, ``res``, ``hook``) must be flat tuples of arrays and numbers: numba passes a
    tuple's entries into a parallel region one by one, but not nested tuples; and a record made in the
    caller must be made by a global name (``Envs(...)``, not ``kernels.Envs(...)``), which numba looks up
    to rebuild it inside the region."""
    n = step.run.shape[0]
    size = step_chunk(n)
    for c in prange((n + size - 1) // size):
        chunk(c * size, min(n, (c + 1) * size), step, envs, res, hook)


@kernel
def identity_command(i, up, u, envs, hook, work):
    """The vector environment's command hook: the command applied is the one asked for (checked finite
    before the call)."""
    u[0], u[1], u[2] = up[0], up[1], up[2]
    return OK


@kernel
def checked_command(i, up, u, envs, hook, work):
    """The single environment's command hook: the command asked for, if finite (else ``BAD_ACTION``, and the
    period does not run)."""
    for j in range(3):
        if not math.isfinite(up[j]):
            return BAD_ACTION
    u[0], u[1], u[2] = up[0], up[1], up[2]
    return OK


@kernel
def _plain_env(i, step, envs, res, hook, work):
    hold_loop(i, step, envs, res, hook, work, identity_command, generator_estimate, plant_propagate)


@kernel
def _plain_chunk(first, stop, step, envs, res, hook):
    """The vector environment's chunk kernel (:func:`run_serial`): its environments ``first .. stop - 1``, the
    loop's scratch on the stack."""
    run_range(first, stop, step, envs, res, hook, _plain_env, (stack_array(N_WORK),))


@kernel
def _single_env(i, step, envs, res, hook, work):
    hold_loop(i, step, envs, res, hook, work, checked_command, drawn_estimate, plant_propagate)


@njit(cache=True)
def vector_step(step, envs, res):
    """Advance every environment ``i`` with ``step.run[i]`` by ``step.hold`` periods of ``step.actions[i]``
    (finite), stopping at the first period that terminates or truncates (Gymnasium's ``RepeatAction``); the
    rewards and the costs (the periods in violation, ``O_COST``) are summed.

    ``step``, ``envs`` (updated) and ``res`` (written) are the fields of a :class:`Step`, an :class:`Envs`
    and a :class:`Results`, in order, as records or as plain tuples (numba types a plain tuple's argument
    in C, a NamedTuple's in Python, several microseconds more per call). An environment whose period fails
    keeps its last finite state and its code in ``res.codes``.
    """
    run_serial(Step(*step), Envs(*envs), Results(*res), (), _plain_chunk)


@njit(cache=True, parallel=True)
def vector_step_parallel(step, envs, res):
    """:func:`vector_step` with the environments spread over numba's threads (:func:`run_parallel`); the same
    answers."""
    run_parallel(Step(*step), Envs(*envs), Results(*res), (), _plain_chunk)


(S_STATE, S_EST, S_PLANT) = (0, 6, 12)
S_TRAJ = S_PLANT + N_PLANT
S_PORT = S_TRAJ + station.N_TRAJ
(S_REWARD, S_COST, S_ACTION) = (S_PORT + 6, S_PORT + 7, S_PORT + 8)
S_DRAWS = S_ACTION + 3
S_WORK = S_DRAWS + N_DRAWS
S_PENDING = S_WORK + N_WORK
N_SINGLE = S_PENDING + MAX_DELAY * 3
"""Floats of the single environment's row buffer (:func:`single_buffers`): its :class:`Envs` row, the
results' reward and cost, the command, the estimate's draws, the loop's scratch and the row's commands in
flight (``Envs.pending``)."""
(B_FLAGS, B_RUN) = (0, 2)
N_SINGLE_BOOLS = 3
"""Bools of the single environment's row buffer: the results' (terminated, truncated), then ``run`` (True)."""


class SingleResult(NamedTuple):
    """Where each part of :func:`single_step`'s result vector is (slices; ``N_SINGLE_RES`` floats)."""

    state: slice
    """(6,) the new state (the environment's own)."""
    info_state: slice
    """(6,) a copy of it (the info's)."""
    estimate: slice
    """(6,) the new estimate (the environment's own; the state's value when the estimate is exact)."""
    info_estimate: slice
    """(6,) a copy of it (the info's)."""
    port: slice
    """(6,) the new port (the environment's own)."""
    info_port: slice
    """(6,) a copy of it (the info's)."""
    out: slice
    """(N_OUT,) the period's outputs (:func:`task_period_port`)."""
    h: slice
    """(3,) ``(h1, h2, h3)`` at the new state, within ``out``."""
    applied_action: slice
    """(3,) the command applied, within ``out``."""


(R_STATE, R_INFO_STATE, R_EST, R_INFO_EST, R_PORT, R_INFO_PORT, R_OUT) = (0, 6, 12, 18, 24, 30, 36)
N_SINGLE_RES = R_OUT + N_OUT
SINGLE_RESULT = SingleResult(*(slice(k, k + 6) for k in range(R_STATE, R_OUT, 6)), slice(R_OUT, N_SINGLE_RES),
                             slice(R_OUT + O_H1, R_OUT + O_H3 + 1), slice(R_OUT + O_UX, R_OUT + O_UW + 1))
"""The layout of :func:`single_step`'s result vector."""


def single_buffers() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """New buffers of one environment's row, ``(floats, ints, bools)``, for :func:`single_envs`,
    :func:`single_draws` and :func:`single_step`."""
    bools = np.zeros(N_SINGLE_BOOLS, dtype=np.bool_)
    bools[B_RUN] = True
    return np.zeros(N_SINGLE), np.zeros(2, dtype=np.int64), bools


@njit(cache=True, inline="always")
def single_envs(floats, ints):
    """One environment's :class:`Envs` (N = 1) as views of the buffers of :func:`single_buffers`: the
    single environment sets its plant, trajectory and commands in flight through them at a reset, and
    :func:`single_step` runs the loop on them (the commands in flight stay in the buffer between steps,
    as the plant does). It draws its estimate's errors in Python, so its ``rngs`` is an empty row
    (no generator state; its estimate hook, :func:`drawn_estimate`, reads none)."""
    return Envs(floats[S_STATE:S_STATE + 6].reshape((1, 6)), floats[S_EST:S_EST + 6].reshape((1, 6)),
                floats[S_PLANT:S_TRAJ].reshape((1, N_PLANT)), floats[S_TRAJ:S_PORT].reshape((1, S_PORT - S_TRAJ)),
                floats[S_PORT:S_PORT + 6].reshape((1, 6)), ints[0:0].view(np.uint64).reshape((1, 0)), ints[0:1],
                floats[S_PENDING:N_SINGLE].reshape((1, MAX_DELAY, 3)))


def single_draws(floats: np.ndarray) -> np.ndarray:
    """The view of the single environment's row ``floats`` (:func:`single_buffers`) that its estimate's
    ``N_DRAWS`` uniform draws go into before :func:`single_step` (the environment's ``np_random`` fills it)."""
    return floats[S_DRAWS:S_DRAWS + N_DRAWS]


@kernel
def single_step(action, state, estimate, port, steps, task, floats, ints, bools, res, obs, violation):
    """The single environment's step (:class:`slider_gym.env.SliderDockEnv`): :func:`vector_step` on one
    environment (N = 1, ``hold`` 1, no time limit) whose row is in ``floats``, ``ints``, ``bools``
    (:func:`single_buffers`, read through :func:`single_envs`), from ``state``, ``estimate`` (6,), ``port``
    (6,) and ``steps`` periods into the episode, with the command ``action`` (3,) (float32 or float64)
    checked finite (``BAD_ACTION``, the period not run, when it is not) and the estimate's draws made by
    the environment's ``np_random`` into :func:`single_draws`; ``task``: :func:`task_params`.

    Writes the new state, estimate and port, each twice, and the period's outputs into ``res``
    (``N_SINGLE_RES``, laid out as :data:`SINGLE_RESULT`), the observation into ``obs`` (8,) float32 and
    ``h < 0`` into ``violation`` (3,) bool: fresh arrays of the caller's, which hands them out as they are.
    Returns the result's code (``OK``: the rest is valid). Allocation-free, with arrays and numbers only
    for arguments: the cheapest call numba's dispatcher makes (the single env's step is dominated by it)."""
    envs = single_envs(floats, ints)
    for j in range(6):
        envs.states[0, j] = state[j]
        envs.estimates[0, j] = estimate[j]
        envs.ports[0, j] = port[j]
    envs.steps[0] = steps
    actions = floats[S_ACTION:S_ACTION + 3].reshape((1, 3))
    for j in range(3):
        actions[0, j] = action[j]
    results = Results(floats[S_REWARD:S_REWARD + 1], floats[S_COST:S_COST + 1],
                      bools[B_FLAGS:B_FLAGS + 2].reshape((1, 2)), res[R_OUT:N_SINGLE_RES].reshape((1, N_OUT)),
                      obs.reshape((1, 8)), ints[1:2])
    hook = (floats[S_DRAWS:S_DRAWS + N_DRAWS], floats[S_WORK:S_WORK + N_WORK])
    run_range(0, 1, Step(actions, bools[B_RUN:B_RUN + 1], 1, 0, task), envs, results, hook, _single_env, (hook[1],))
    for j in range(6):
        res[R_STATE + j] = res[R_INFO_STATE + j] = envs.states[0, j]
        res[R_EST + j] = res[R_INFO_EST + j] = envs.estimates[0, j]
        res[R_PORT + j] = res[R_INFO_PORT + j] = envs.ports[0, j]
    for j in range(3):
        violation[j] = res[R_OUT + O_H1 + j] < 0.0
    return results.codes[0]

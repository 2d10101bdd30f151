"""One control period of the docking task, compiled: the plant, the barriers, the reward, the outcome.

The single environment (:class:`slider_gym.env.SliderDockEnv`), the vector
environment and the falsification harness all step through :func:`task_period`
(:func:`task_period_port` for a moving station), so there is one definition of the
reward, of docking and of a collision. Everything the task measures is relative to
the port: the barriers, the distance, the docking speed.

The task's parameters travel as one float64 vector (:func:`task_params`, indices
``T_*``), the plant's as :func:`plant_vector` (the layout of
:func:`slider_gym.dynamics.propagate_body`).

Outputs of :func:`task_period` (indices ``O_*`` of ``out``): the barriers ``h1``
[m^4], ``h2``, ``h3`` [rad] and the bearing error ``wrap(psi - theta)`` [rad] at the
new state, then ``locked``, ``docked``, ``collided`` and ``clipped`` as 0.0 / 1.0,
the reward, the command applied ``(vbar_x, vbar_y, w_z)``, and ``off_table`` (0.0 / 1.0:
the new absolute position is outside the table ``|r_x| <= table_half_x``, ``|r_y| <= table_half_y``;
the table is fixed in the inertial frame, the only output not relative to the port).
New indices are appended, so the existing ones keep their meaning.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from slider_gym.barriers import barrier_kernel, keepout_violated
from slider_gym.config import SliderConfig
from slider_gym.dynamics import inertial_to_body, propagate_body

(T_DT, T_SUBSTEPS, T_A, T_THETA_V, T_UMAX_X, T_UMAX_Y, T_UMAX_W, T_DOCK_R, T_DOCK_HEADING, T_DOCK_SPEED,
 T_CAPTURE, T_W_PROGRESS, T_W_HEADING, T_W_TIME, T_W_LOCK, T_W_DOCK, T_W_COLLISION, T_TABLE_X, T_TABLE_Y) = range(19)
N_TASK = 19
(O_H1, O_H2, O_H3, O_BEARING, O_LOCKED, O_DOCKED, O_COLLIDED, O_CLIPPED, O_REWARD,
 O_UX, O_UY, O_UW, O_OFF_TABLE) = range(13)
N_OUT = 13
OK, NONFINITE = 0, 1


def task_params(config: SliderConfig) -> np.ndarray:
    """The task's parameters as the float64 vector :func:`task_period` reads."""
    c = config
    return np.array([c.dt, c.substeps, c.a, c.theta_v, *c.u_max, c.dock_radius, c.dock_heading_tol, c.dock_speed_tol,
                     c.capture, c.reward_progress, c.reward_heading, c.reward_time, c.reward_lock, c.reward_dock,
                     c.reward_collision, c.table_half_x, c.table_half_y], dtype=np.float64)


def plant_vector(config: SliderConfig, gain_ratio: float = 1.0, mass_ratio: float = 1.0, inertia_ratio: float = 1.0,
                 force=(0.0, 0.0), torque: float = 0.0) -> np.ndarray:
    """The plant as :func:`slider_gym.dynamics.propagate_body` takes it (10 entries).

    The inner loop uses the model's mass and inertia with the true gains
    ``gain_ratio * c``; the body has the true mass and inertia; ``force`` [N]
    (inertial) and ``torque`` [N m] are constant disturbances. The defaults are
    the exact model.
    """
    c = config
    return np.array([c.mass, c.inertia, *(gain_ratio * np.asarray(c.c)), mass_ratio * c.mass,
                     inertia_ratio * c.inertia, float(force[0]), float(force[1]), float(torque)], dtype=np.float64)


@njit(cache=True, inline="always")
def wrap(x):
    return x - 2.0 * math.pi * math.floor((x + math.pi) / (2.0 * math.pi))


NO_PORT = np.zeros(6)
"""A port fixed at the origin: ``(p_x, p_y, v_x, v_y, a_x, a_y)`` all zero."""


@njit(cache=True)
def task_period(state, action, theta_cmd, plant, task, out_state, out):
    """:func:`task_period_port` with the port fixed at the origin (the paper's task)."""
    return task_period_port(state, action, theta_cmd, plant, task, NO_PORT, NO_PORT, out_state, out)


@njit(cache=True)
def task_period_port(state, action, theta_cmd, plant, task, port0, port1, out_state, out):
    """Advance the task by one control period.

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

    Returns
    -------
    int
        ``OK``, or ``NONFINITE`` when the propagated state or its barriers would not
        be finite (``out_state`` is then untouched).
    """
    clipped = 0.0
    u = np.empty(3)
    for j in range(3):
        hi = task[T_UMAX_X + j]
        v = min(max(action[j], -hi), hi)
        if v != action[j]:
            clipped = 1.0
        u[j] = v
    new = propagate_body(state, inertial_to_body(theta_cmd, u), task[T_DT], int(task[T_SUBSTEPS]), plant)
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
    heading_err = abs(wrap(new[2] - math.pi))
    locked = h2 >= 0.0 and h3 >= 0.0
    docked = dist <= task[T_DOCK_R] and heading_err <= task[T_DOCK_HEADING] and speed <= task[T_DOCK_SPEED]
    collided = (not docked) and keepout_violated(h1, rx, ry, task[T_CAPTURE])
    # the Slider's centre has left the air-bearing table (the edges themselves are on it); the table is
    # fixed in the inertial frame, so this is the absolute position, not the one relative to the port
    off_table = abs(new[0]) > task[T_TABLE_X] or abs(new[1]) > task[T_TABLE_Y]
    prev_dist = math.hypot(state[0] - port0[0], state[1] - port0[1])
    prev_heading = abs(wrap(state[2] - math.pi))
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
    return OK


@njit(cache=True)
def observe(state, out):
    """:func:`observe_port` with the port fixed at the origin."""
    observe_port(state, NO_PORT, out)


@njit(cache=True)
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
    out[7] = wrap(psi - state[2])

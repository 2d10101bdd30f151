"""The docking station's motion: where the port is, how fast it moves, at any time.

The paper docks onto a fixed port and names a moving station as future work. Here
the station **translates** along a trajectory given to the environment (its
docking axis keeps its direction, +x, so the keep-out and the field-of-view
geometry are those of the paper in a frame that moves with the port), with a
bounded speed and a bounded turn rate of its path:

- ``"fixed"``: the port stays at the origin (the paper);
- ``"constant"``: constant velocity ``station_speed`` along the course ``station_course``;
- ``"circle"``: a circle at ``station_speed`` turning at ``station_turn_rate``, starting
  along ``station_course``;
- ``"random"``: a seeded random smooth path, a sum of three sinusoids per axis whose
  speed is at most ``station_speed`` and whose acceleration is at most
  ``station_speed * station_turn_rate`` (drawn per episode by the environment).

Every trajectory starts at the origin and is closed-form, so the port's position,
velocity and acceleration are exact at any time. A trajectory is a float64
vector (:func:`trajectory`, indices ``S_*``); :func:`port_state` evaluates it, and
:func:`port_advance` moves a port through a period (on its trajectory, or, for a
steered port, :func:`steered_trajectory`, at the acceleration its state holds). The
shield is given the port's position and velocity at each sample and the bounds
``station_speed`` [m/s] and ``station_speed * station_turn_rate`` [m/s^2] on its
velocity and acceleration (``docs/safety.md``, "A moving station").
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from slider_gym.config import SliderConfig
from slider_gym.jit import kernel

FIXED, CONSTANT, CIRCLE, RANDOM = 0, 1, 2, 3
STEERED = -1
"""The kind of a steered port (:func:`steered_trajectory`): not a motion a config declares, but a port whose
acceleration its driver sets each period (the falsification harness's adversarial port)."""
MOTIONS = {"fixed": FIXED, "constant": CONSTANT, "circle": CIRCLE, "random": RANDOM}
CHOICES = {"fixed": "fixed", "moving": "random", "constant": "constant", "circle": "circle", "random": "random"}
"""The scripts' ``--station`` choices and the ``station_motion`` each means (``moving``: the random smooth path)."""
N_SINES = 3
# layout: kind, speed, turn rate, course, then N_SINES x (amplitude, frequency, phase, direction)
S_KIND, S_SPEED, S_TURN, S_COURSE, S_SINES = 0, 1, 2, 3, 4
N_TRAJ = S_SINES + 4 * N_SINES
FREQ_LO = 0.3
"""The random path's sinusoid frequencies lie in ``[FREQ_LO, 1] * station_turn_rate``."""


def trajectory(config: SliderConfig, rng: np.random.Generator | None = None) -> np.ndarray:
    """The station's trajectory for one episode as a float64 vector.

    ``"random"`` draws its sinusoids from ``rng`` (the environment's ``np_random``);
    the other motions draw nothing. Frequencies lie in ``[FREQ_LO, 1] * station_turn_rate``
    and the amplitudes are ``w_i * speed / f_i`` with weights summing to 1, so the
    speed is at most ``station_speed`` and the acceleration at most
    ``station_speed * station_turn_rate``.
    """
    out = np.zeros(N_TRAJ)
    kind = MOTIONS[config.station_motion]
    out[S_KIND] = kind
    out[S_SPEED] = config.station_speed
    out[S_TURN] = config.station_turn_rate
    out[S_COURSE] = config.station_course
    if kind == RANDOM:
        if rng is None:
            raise ValueError("a random station trajectory needs a random generator")
        w = rng.dirichlet(np.ones(N_SINES))
        for i in range(N_SINES):
            f = config.station_turn_rate * rng.uniform(FREQ_LO, 1.0)
            base = S_SINES + 4 * i
            out[base] = w[i] * config.station_speed / f
            out[base + 1] = f
            out[base + 2] = rng.uniform(-math.pi, math.pi)
            out[base + 3] = rng.uniform(-math.pi, math.pi)
    return out


@kernel
def port_state(traj, t, out):
    """The port at time ``t`` [s]: fills ``out`` with ``(p_x, p_y, v_x, v_y, a_x, a_y)``
    [m, m, m/s, m/s, m/s^2, m/s^2]."""
    kind = int(traj[S_KIND])
    v, om, course = traj[S_SPEED], traj[S_TURN], traj[S_COURSE]
    for j in range(6):
        out[j] = 0.0
    if kind == CONSTANT:
        c, s = math.cos(course), math.sin(course)
        out[0], out[1] = v * t * c, v * t * s
        out[2], out[3] = v * c, v * s
    elif kind == CIRCLE:
        rad = v / om
        a0 = course - 0.5 * math.pi  # the centre lies to the left of the initial course
        ang = a0 + om * t
        out[0] = rad * (math.cos(ang) - math.cos(a0))
        out[1] = rad * (math.sin(ang) - math.sin(a0))
        out[2], out[3] = -rad * om * math.sin(ang), rad * om * math.cos(ang)
        out[4], out[5] = -rad * om * om * math.cos(ang), -rad * om * om * math.sin(ang)
    elif kind == RANDOM:
        for i in range(N_SINES):
            base = S_SINES + 4 * i
            amp, f, ph, d = traj[base], traj[base + 1], traj[base + 2], traj[base + 3]
            cd, sd = math.cos(d), math.sin(d)
            pos = amp * (math.sin(f * t + ph) - math.sin(ph))
            vel = amp * f * math.cos(f * t + ph)
            acc = -amp * f * f * math.sin(f * t + ph)
            out[0] += pos * cd
            out[1] += pos * sd
            out[2] += vel * cd
            out[3] += vel * sd
            out[4] += acc * cd
            out[5] += acc * sd


def steered_trajectory() -> np.ndarray:
    """The trajectory vector of a steered port (kind :data:`STEERED`): through each period it moves at the
    constant acceleration of its state at the period's start (``port[4:6]``), which its driver sets
    (:func:`port_advance`); :func:`port_state` knows nothing of it (the origin, at rest)."""
    out = np.zeros(N_TRAJ)
    out[S_KIND] = STEERED
    return out


@kernel
def is_steered(traj):
    """Whether ``traj`` is a steered port's (:func:`steered_trajectory`)."""
    return traj[S_KIND] == STEERED


@kernel
def port_advance(traj, port0, t, tau, out):
    """The port ``tau`` [s] into a period that started with the port ``port0`` (6,), at the time ``t`` [s]
    (the period's start plus ``tau``): :func:`port_state` at ``t`` on a trajectory; for a steered port, ``port0``
    moved at its constant acceleration ``port0[4:6]`` for ``tau``. Fills ``out`` (6,) as :func:`port_state`."""
    if traj[S_KIND] == STEERED:
        out[0] = port0[0] + port0[2] * tau + 0.5 * port0[4] * tau * tau
        out[1] = port0[1] + port0[3] * tau + 0.5 * port0[5] * tau * tau
        out[2] = port0[2] + port0[4] * tau
        out[3] = port0[3] + port0[5] * tau
        out[4], out[5] = port0[4], port0[5]
    else:
        port_state(traj, t, out)


def bounds(config: SliderConfig) -> tuple[float, float]:
    """``(speed, acceleration)`` bounds of the station's motion [m/s, m/s^2] (0, 0 for a fixed port)."""
    if config.station_motion == "fixed":
        return 0.0, 0.0
    if config.station_motion == "constant":
        return config.station_speed, 0.0
    return config.station_speed, config.station_speed * config.station_turn_rate


def reach(config: SliderConfig) -> float:
    """A bound [m] on the port's distance from its start (the origin) at any time.

    - ``"fixed"``: 0;
    - ``"constant"``: ``inf`` (the port goes on in a straight line);
    - ``"circle"``: the circle's diameter, ``2 station_speed / station_turn_rate``;
    - ``"random"``: each sinusoid takes the port at most twice its amplitude from the start,
      ``sum_i 2 w_i speed / f_i <= 2 station_speed / (FREQ_LO * station_turn_rate)``.

    The environment truncates an episode in which the port would leave the table, so
    ``min(reach, table)`` bounds the port's position there (its observation bounds use it).
    """
    if config.station_motion == "fixed":
        return 0.0
    if config.station_motion == "constant":
        return math.inf
    if config.station_motion == "circle":
        return 2.0 * config.station_speed / config.station_turn_rate
    return 2.0 * config.station_speed / (FREQ_LO * config.station_turn_rate)

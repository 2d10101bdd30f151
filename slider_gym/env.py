"""SliderDock-v0: the Slider floating platform docking onto a port, fixed or moving."""

from __future__ import annotations

import math
from typing import Any, Mapping

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from slider_gym import kernels, station
from slider_gym.barriers import WRAP_DIRECT, barrier_kernel, keepout_violated, wrap_heading
from slider_gym.config import SliderConfig, Uncertainty
from slider_gym.dynamics import propagate_body


class PlantDraw:
    """The plant of one episode, within the declared :class:`Uncertainty` (the exact model by default).

    ``gain_ratio``, ``mass_ratio``, ``inertia_ratio`` [-], ``force`` (2,) [N] (inertial
    frame) and ``torque`` [N m]; :attr:`vector` is the layout the compiled plant takes.
    """

    __slots__ = ("gain_ratio", "mass_ratio", "inertia_ratio", "force", "torque", "vector")
    FIELDS = ("gain_ratio", "mass_ratio", "inertia_ratio", "force", "torque")

    def __init__(self, config: SliderConfig, gain_ratio=1.0, mass_ratio=1.0, inertia_ratio=1.0, force=(0.0, 0.0),
                 torque=0.0, check: bool = True):
        un = config.uncertainty
        f = _real_array(force, "plant force", "2 numbers [N]")
        if f.shape != (2,) or not np.all(np.isfinite(f)):
            raise ValueError(f"plant force must be 2 finite numbers [N], got {force!r}")
        values = {}
        for name, v in (("gain_ratio", gain_ratio), ("mass_ratio", mass_ratio), ("inertia_ratio", inertia_ratio),
                        ("torque", torque)):
            arr = _real_array(v, f"plant {name}", "a number")
            if arr.shape != () or not math.isfinite(float(arr)):
                raise ValueError(f"plant {name} must be a finite number, got {v!r}")
            values[name] = float(arr)
        if check:
            for name in ("gain_ratio", "mass_ratio", "inertia_ratio"):
                lo, hi = getattr(un, name)
                if not lo <= values[name] <= hi:
                    raise ValueError(f"plant {name} {values[name]!r} is outside the declared uncertainty [{lo}, {hi}]")
            if math.hypot(*f) > un.force * (1 + 1e-12):
                raise ValueError(f"plant force {f.tolist()} exceeds the declared bound {un.force} N")
            if abs(values["torque"]) > un.torque * (1 + 1e-12):
                raise ValueError(f"plant torque {values['torque']!r} exceeds the declared bound {un.torque} N m")
        self.gain_ratio, self.mass_ratio, self.inertia_ratio = (values["gain_ratio"], values["mass_ratio"],
                                                                 values["inertia_ratio"])
        self.force = f
        self.torque = values["torque"]
        self.vector = kernels.plant_vector(config, self.gain_ratio, self.mass_ratio, self.inertia_ratio, f, self.torque)

    def to_dict(self) -> dict[str, Any]:
        return {"gain_ratio": self.gain_ratio, "mass_ratio": self.mass_ratio, "inertia_ratio": self.inertia_ratio,
                "force": self.force.tolist(), "torque": self.torque}

    def __repr__(self) -> str:
        return f"PlantDraw({self.to_dict()})"

_FLOAT_DTYPES = (np.dtype(np.float64), np.dtype(np.float32))  # actions the compiled step takes as they are
# the single env's step, hoisted: its compiled entry, its results' layout and the outputs' indices
_single_step, _OK, _N_RES = kernels.single_step, kernels.OK, kernels.N_SINGLE_RES
_F32, _BOOL = np.dtype(np.float32), np.dtype(np.bool_)
(_AT_STATE, _AT_INFO_STATE, _AT_EST, _AT_INFO_EST, _AT_PORT, _AT_INFO_PORT, _AT_OUT, _AT_H,
 _AT_APPLIED) = kernels.SINGLE_RESULT
(_O_LOCKED, _O_DOCKED, _O_COLLIDED, _O_CLIPPED, _O_REWARD, _O_OFF_TABLE, _O_PORT_OFF_TABLE, _O_COST) = (
    kernels.O_LOCKED, kernels.O_DOCKED, kernels.O_COLLIDED, kernels.O_CLIPPED, kernels.O_REWARD, kernels.O_OFF_TABLE,
    kernels.O_PORT_OFF_TABLE, kernels.O_COST)


def observation_high(config: SliderConfig) -> np.ndarray:
    """The upper bounds (8,) float32 of the observation (the lower bounds are their negatives).

    The observation is relative to the port (:func:`slider_gym.kernels.observe_port`):

    - positions: the table's half-width, plus one control period at ``max_speed`` (the last
      state of an episode that leaves the table is at most that far past its edge), plus the
      declared position error of the estimate, plus how far the port can be from the origin:
      ``min(station.reach(config), half-width + station_speed * dt)`` (an episode in which the
      port leaves the table is truncated on the first period off it; 0 for the fixed port) [m];
    - velocities: ``config.max_speed`` plus the station's speed bound plus the declared
      velocity error [m/s] (each inertial component is at most the speed),
      ``config.max_yaw_rate`` plus the yaw-rate error [rad/s];
    - ``cos``, ``sin``: 1; the bearing error ``wrap(psi - theta)``: pi.

    Each bound is rounded up to the next float32, so that no float32 observation of a state
    within the float64 bounds falls outside the space.
    """
    un = config.uncertainty
    port_speed, _ = station.bounds(config)
    port_reach = station.reach(config)
    reach = config.max_speed * config.dt + un.position_error
    px = min(port_reach, config.table_half_x + port_speed * config.dt)
    py = min(port_reach, config.table_half_y + port_speed * config.dt)
    vel = (config.max_speed + port_speed) * (1.0 + 1e-9) + un.velocity_error
    high = np.array([config.table_half_x + reach + px, config.table_half_y + reach + py, 1.0, 1.0, vel, vel,
                     config.max_yaw_rate * (1.0 + 1e-9) + un.yaw_rate_error, math.pi], dtype=np.float64)
    out = high.astype(np.float32)
    low = out.astype(np.float64) < high
    out[low] = np.nextafter(out[low], np.float32(np.inf))
    return out


def _real_array(value, name: str, what: str) -> np.ndarray:
    """``value`` as a float64 array, or ``ValueError``: only real numbers (int, float), not bools,
    complex numbers, strings (numeric or not) or objects."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be {what}, got {value!r}") from exc
    if raw.dtype.kind not in "iuf":
        kind = {"b": "bools", "c": "complex numbers", "U": "strings", "S": "strings", "O": "objects"}.get(
            raw.dtype.kind, f"dtype {raw.dtype}")
        raise ValueError(f"{name} must be {what} (real numbers, not {kind}), got {value!r}")
    return raw.astype(np.float64)


def validate_state(state, config: SliderConfig | float) -> np.ndarray:
    """Return ``state`` as a float64 (6,) copy, or raise ``ValueError`` naming what is wrong.

    A state must be 6 real numbers (not bools, complex numbers, strings or objects),
    finite, with finite barriers and gradients (positions beyond about 1e77 m
    overflow h1), and outside the keep-out (h1 >= 0). Given the whole ``config``
    (not only the cardioid size ``a`` [m]), h1 < 0 is accepted inside the capture radius,
    where the keep-out does not count (:func:`slider_gym.barriers.keepout_violated`, the
    episode's own definition; the shield's envelope covers such states), and the state must
    also be on the table
    (``|r_x| <= table_half_x``, ``|r_y| <= table_half_y``), no faster than the plant's
    invariant bounds (linear speed ``hypot(v_x, v_y) <= config.max_speed``, ``|w_z| <=
    config.max_yaw_rate``, within a relative 1e-9), and one control period from it must
    stay finite. A heading larger than :data:`slider_gym.barriers.WRAP_DIRECT` (64 rad) is
    reduced exactly onto ``[-pi, pi)`` in the copy (the same pose; at such a size a yaw rate
    would no longer change the float heading).
    """
    a = config.a if isinstance(config, SliderConfig) else float(config)
    s = _real_array(state, "state", "6 numbers (r_x, r_y, theta, v_x, v_y, w_z)")
    if s.shape != (6,):
        raise ValueError(f"state must have shape (6,) = (r_x, r_y, theta, v_x, v_y, w_z), got shape {s.shape}")
    if not np.all(np.isfinite(s)):
        raise ValueError(f"state must be finite, got {s.tolist()}")
    if abs(s[2]) > WRAP_DIRECT:
        s[2] = wrap_heading(s[2])
    h1, h2, _, g1x, g1y, _, _, _ = barrier_kernel(s[0], s[1], s[2], a, 0.1)
    if not all(math.isfinite(v) for v in (h1, h2, g1x, g1y, g1x * s[3], g1y * s[4])):
        raise ValueError(f"state {s.tolist()} is out of range: its barriers overflow (h1 = {h1!r})")
    # with the whole config, h1 < 0 inside the capture radius is no violation (keepout_violated), as in an episode
    if h1 < 0.0 and (not isinstance(config, SliderConfig) or keepout_violated(h1, s[0], s[1], config.capture)):
        raise ValueError(
            f"state {s.tolist()} is inside the cardioid keep-out zone (h1 = {h1:.6g} < 0, a = {a})"
            + (f", outside the capture radius {config.capture} m" if isinstance(config, SliderConfig) else "")
        )
    if isinstance(config, SliderConfig):
        if abs(s[0]) > config.table_half_x or abs(s[1]) > config.table_half_y:
            raise ValueError(f"state {s.tolist()} is off the table [-{config.table_half_x}, {config.table_half_x}] x "
                             f"[-{config.table_half_y}, {config.table_half_y}] m")
        speed, tol = math.hypot(s[3], s[4]), 1.0 + 1e-9
        if speed > config.max_speed * tol or abs(s[5]) > config.max_yaw_rate * tol:
            raise ValueError(
                f"state {s.tolist()} moves faster than the plant can: linear speed {speed:.6g} m/s (bound "
                f"max_speed = {config.max_speed:.6g}), yaw rate {abs(s[5]):.6g} rad/s (bound max_yaw_rate = "
                f"{config.max_yaw_rate:.6g}); see SliderConfig.max_speed")
        trial, out = np.empty(6), np.empty(kernels.N_OUT)
        if kernels.task_period(s, np.zeros(3), s[2], config.plant_params, kernels.task_params(config), trial,
                               out) != kernels.OK or not np.all(np.abs(kernels_obs(trial)) < 3e38):
            raise ValueError(f"state {s.tolist()} is out of range: one control period from it is not finite")
    return s


def kernels_obs(state: np.ndarray) -> np.ndarray:
    """The float64 observation of ``state`` (before its float32 cast)."""
    out = np.empty(8)
    kernels.observe(state, out)
    return out


# ---------------------------------------------------------------------------- an episode's draws
# The single environment and the vector environment (slider_gym.vector) both start an episode with
# these functions, on the environment's own generator and in this order (start, plant, the station's
# trajectory, estimate), so
# that the same seed gives the same episode in both.
RESET_OPTIONS = ("state", "plant", "pending")


def check_reset_options(options: Mapping[str, Any] | None) -> dict[str, Any]:
    """``options`` as a dict, or ``ValueError`` for an unknown one (the options are :data:`RESET_OPTIONS`)."""
    options = dict(options or {})
    unknown = set(options) - set(RESET_OPTIONS)
    if unknown:
        raise ValueError(f"unknown reset option(s) {sorted(unknown)}; the options are "
                         f"{', '.join(map(repr, RESET_OPTIONS))}")
    return options


def validate_pending(pending, delay: int) -> np.ndarray:
    """The commands in flight at a reset under an actuation delay of ``delay`` periods
    (:attr:`slider_gym.config.Uncertainty.delay`), as a float64 ``(delay, 3)`` copy, oldest first (row ``k`` is
    applied over period ``k``): ``pending`` must be ``delay`` finite inertial commands ``(vbar_x, vbar_y, w_z)``
    [m/s, m/s, rad/s] (real numbers; clipped to U when applied), else ``ValueError`` naming it."""
    p = _real_array(pending, "reset option 'pending'", f"{delay} commands (vbar_x, vbar_y, w_z), shape ({delay}, 3)")
    if p.shape != (delay, 3):
        raise ValueError(f"reset option 'pending' must have shape ({delay}, 3), one command per period of the "
                         f"declared delay (uncertainty.delay = {delay}), oldest first; got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"reset option 'pending' must be finite, got {p.tolist()}")
    return p


def pending_start(config: SliderConfig, options: Mapping[str, Any]) -> np.ndarray:
    """The commands in flight at a new episode's start, ``(delay, 3)`` float64, oldest first:
    ``options["pending"]`` (:func:`validate_pending`), else zeros (the platform has been told to stop).
    Nothing is drawn."""
    delay = config.uncertainty.delay
    if "pending" in options:
        return validate_pending(options["pending"], delay)
    return np.zeros((delay, 3))


def sample_start(config: SliderConfig, rng: np.random.Generator) -> np.ndarray:
    """A start state from the distribution of :class:`SliderDockEnv`'s docstring ("Starting State")."""
    cfg = config
    phi = rng.uniform(-math.pi, math.pi)
    r_lo = max(cfg.start_r_min, 2.0 * cfg.a * (1.0 - math.cos(phi)) + cfg.start_margin)
    r = rng.uniform(r_lo, cfg.start_r_max)
    rx, ry = r * math.cos(phi), r * math.sin(phi)
    psi = math.atan2(-ry, -rx)
    if cfg.start_view == "in_view":
        theta = psi + rng.uniform(-0.8, 0.8) * cfg.theta_v
    elif cfg.start_view == "out_of_view":
        theta = psi + rng.choice((-1.0, 1.0)) * rng.uniform(1.5 * cfg.theta_v, math.pi)
    else:
        theta = rng.uniform(-math.pi, math.pi)
    return np.array((rx, ry, _wrap(theta), 0.0, 0.0, 0.0))


def draw_plant(config: SliderConfig, rng: np.random.Generator) -> "PlantDraw":
    """A plant drawn uniformly within the declared uncertainty (the force uniformly in its disc)."""
    un = config.uncertainty
    rad, ang = un.force * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
    return PlantDraw(config, rng.uniform(*un.gain_ratio), rng.uniform(*un.mass_ratio),
                     rng.uniform(*un.inertia_ratio), (rad * math.cos(ang), rad * math.sin(ang)),
                     rng.uniform(-un.torque, un.torque))


def draw_estimate(state: np.ndarray, task: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The state estimate: ``state`` plus an error drawn uniformly within the declared bounds
    (:func:`slider_gym.kernels.estimate_error`); ``state`` itself, and no draw from ``rng``, when no
    estimate error is declared (``task``: :func:`slider_gym.kernels.task_params`)."""
    if not kernels.noisy(task):
        return state
    out = np.empty(6)
    kernels.estimate_error(state, rng.random(kernels.N_DRAWS), task, out)
    return out


def episode_start(config: SliderConfig, rng: np.random.Generator, options: dict[str, Any], plant: "PlantDraw",
                  trajectory: np.ndarray | None,
                  task: np.ndarray) -> tuple[np.ndarray, "PlantDraw", np.ndarray, np.ndarray]:
    """``(state, plant, trajectory, estimate)`` of a new episode: the start (``options["state"]``,
    validated, or :func:`sample_start`), the plant (``options["plant"]``, :func:`draw_plant` under a
    declared uncertainty of the plant or the estimate, else ``plant`` unchanged: a declared delay alone
    draws none), the station's trajectory (a new
    :func:`slider_gym.station.trajectory` for ``station_motion="random"``, else ``trajectory``
    unchanged) and the first estimate (:func:`draw_estimate`), drawn in that order from ``rng``.
    ``options`` has passed :func:`check_reset_options`."""
    if "state" in options:
        state = validate_state(options["state"], config)
    else:
        state = sample_start(config, rng)
    if "plant" in options:
        spec = options["plant"]
        if not isinstance(spec, Mapping) or set(spec) - set(PlantDraw.FIELDS):
            raise ValueError(f"reset option 'plant' must be a mapping with keys from {PlantDraw.FIELDS}, "
                             f"got {spec!r}")
        plant = PlantDraw(config, **spec)
    elif not config.uncertainty.plant_and_estimate_exact:  # a delay alone draws no plant
        plant = draw_plant(config, rng)
    if config.station_motion == "random":
        trajectory = station.trajectory(config, rng)
    if trajectory is None:
        raise ValueError(f"no station trajectory for station_motion={config.station_motion!r}")
    return state, plant, trajectory, draw_estimate(state, task, rng)


def reset_info(config: SliderConfig, state: np.ndarray, estimate: np.ndarray, port: np.ndarray) -> dict[str, Any]:
    """The ``info`` of a reset to ``state`` with the port at ``port`` (6,) (the keys of every step's info, at
    time 0, nothing applied; the barriers relative to the port)."""
    h1, h2, h3, _, _, _, _, _ = barrier_kernel(state[0] - port[0], state[1] - port[1], state[2], config.a,
                                               config.theta_v)
    h = np.array((h1, h2, h3))
    return {"state": state.copy(), "estimate": estimate.copy(), "port": port.copy(), "time": 0.0,
            "is_success": False, "h": h, "violation": h < 0.0, "locked": bool(h2 >= 0.0 and h3 >= 0.0),
            "docked": False, "collided": False, "off_table": False, "port_off_table": False, "action_clipped": False,
            "applied_action": np.zeros(3), "cost": 0.0}


class SliderDockEnv(gym.Env):
    r"""
    ## Description

    The Slider is a planar floating platform, a rigid body on an air-bearing table
    with body-frame thrusters (Saradagi et al., "Safe Autonomous Docking Maneuvers
    for a Floating Platform based on Input Sharing Control Barrier Functions",
    arXiv 2209.06618). It must dock onto a port (at the origin; or moving, below), arriving with
    heading `theta = pi` (facing `-x`), without entering the keep-out around the
    docking station, and keeping the port in its camera's field of view.

    The keep-out is the inside of the cardioid `h1 < 0` with
    `h1 = r^4 + 4 a r_x r^2 - 4 a^2 r_y^2`. Its cusp at the port is the approach
    funnel, which opens towards `+x`; behind the port it reaches `x = -4a`.
    The camera sees `theta_v` either side of the heading; the visual-lock barriers
    are `h2 = theta_v + wrap(psi - theta)` and `h3 = theta_v - wrap(psi - theta)`,
    with `psi = atan2(-r_y, -r_x)` the bearing to the port.

    The plant is the paper's 6-state model (equation `Slider_dynamics`) with its
    velocity-tracking inner loop (equation `outer-loop`, sign corrected), which
    runs in continuous time inside an RK4 integrator (`substeps` steps per period).
    The action is a velocity command held for one control period `dt` (a 100 Hz
    zero-order hold); the velocity lags it with time constant `1/c`.

    With a declared `uncertainty` (`slider_gym.config.Uncertainty`, the exact model
    by default) the plant of each episode is drawn within its bounds at `reset`
    (true gains, mass and inertia, a constant disturbance force and torque;
    `env.unwrapped.plant`), and the controller sees a state estimate whose error is
    drawn within its bounds every period (`env.unwrapped.estimate`): the
    observation is computed from the estimate, and the command is rotated into the
    body frame with the estimated heading. With the exact model nothing is drawn,
    so seeded runs are unchanged.

    **An actuation delay** of `d` whole periods (`Uncertainty(delay=d)`, 0 to
    `slider_gym.config.MAX_DELAY` = 4) is simulated: the command of step `k` is applied
    by the inner loop over period `k + d` (clipped to U then, and rotated into the body
    frame with the estimated heading at that period's start). The `d` commands in flight
    are `env.unwrapped.pending` (oldest first); at `reset` they are zeros (the platform has
    been told to stop), or `reset(options={"pending": array of shape (d, 3)})`. A delay
    draws nothing, so a seeded episode's start, plant and estimate are those without it.

    **A moving station** is an option of this environment (not a separate id):
    `station_motion="constant"`, `"circle"` or `"random"` (a seeded smooth path drawn
    at each `reset`), at most `station_speed` [m/s] and with a path turn rate of at
    most `station_turn_rate` [rad/s] (`slider_gym.station`). The station translates,
    its docking axis keeping the direction +x. The port starts at the origin; its
    position, velocity and acceleration now are `env.unwrapped.port` and
    `info["port"]`. The task is posed relative to it: the observation's position
    and velocity, the barriers, the distance, the docking speed and the reward. The
    default, `"fixed"`, is the paper's port.

    This environment does not filter actions: wrap it in `shields.ShieldWrapper`
    for the CBF safety shield.

    ## Action Space

    `Box(-u_max, u_max, (3,), float32)`, the set `U` of the paper: the commanded
    velocity of the reduced model (equation `Slider_reduce`) in the inertial frame.
    It is rotated into the body frame with the heading at the start of the period.

    | Num | Action                         | Min  | Max | Unit  |
    |-----|--------------------------------|------|-----|-------|
    | 0   | `vbar_x`, inertial x velocity  | -0.5 | 0.5 | m/s   |
    | 1   | `vbar_y`, inertial y velocity  | -0.5 | 0.5 | m/s   |
    | 2   | `w_z`, yaw rate                | -0.5 | 0.5 | rad/s |

    An action outside the box is clipped and `info["action_clipped"]` is True. A
    NaN or infinite action, one of the wrong shape, or one that is not made of real
    numbers (strings, bools, complex numbers, objects) raises `ValueError` and
    leaves the state unchanged; so does a command that would make the state
    non-finite.

    ## Observation Space

    `Box((8,), float32)`, chosen for learning, computed from the state estimate
    (the exact state when no estimate error is declared). The exact float64 6-state
    `(r_x, r_y, theta, v_x, v_y, w_z)` (body-frame velocities, heading not
    wrapped) is `env.unwrapped.state` and `info["state"]`; the estimate is
    `info["estimate"]`.

    | Num | Observation                           | Min      | Max     | Unit  |
    |-----|---------------------------------------|----------|---------|-------|
    | 0   | `r_x`, position relative to the port  | -5.0071  | 5.0071  | m     |
    | 1   | `r_y`, position relative to the port  | -5.0071  | 5.0071  | m     |
    | 2   | `cos(theta)`                          | -1       | 1       | -     |
    | 3   | `sin(theta)`                          | -1       | 1       | -     |
    | 4   | `vbar_x`, inertial velocity rel. port | -0.7071  | 0.7071  | m/s   |
    | 5   | `vbar_y`, inertial velocity rel. port | -0.7071  | 0.7071  | m/s   |
    | 6   | `w_z`, yaw rate                       | -0.5     | 0.5     | rad/s |
    | 7   | `wrap(psi - theta)`, port bearing     | -pi      | pi      | rad   |

    The bounds are finite (`observation_high(config)`; the values above are the
    defaults). Positions stay on the table (`table_half_x`, `table_half_y`, 5 m)
    plus one control period of travel, since the episode ends on the first state
    off it. Velocities stay within the plant's invariant bounds
    `SliderConfig.max_speed` and `max_yaw_rate`: the inner loop pulls the body
    velocity towards a command whose linear part is at most `hypot(u_max_x,
    u_max_y)` long (its Coriolis residual is perpendicular to `v` and does not
    change the speed), so a speed below `sqrt(0.5) = 0.7071` m/s stays below it, and
    `|w_z|` stays within `u_max_w`; the declared disturbance and gain uncertainty
    raise both bounds (see `SliderConfig.max_speed`). A declared estimate error
    widens each bound by its size. `reset(options={"state": ...})` rejects starts
    outside these bounds, so every observation lies in the space. A moving port
    widens the position bounds by how far it can get from the origin (on the table:
    see below) and the velocity bounds by `station_speed`; the values above are those
    of the fixed port.

    ## Rewards

    With `d` the distance to the port [m] and `e = |wrap(theta - pi)|` the heading
    error [rad], the potential `Phi = -(reward_progress * d + reward_heading * e)`
    gives a shaping term `Phi(s') - Phi(s)` each step (potential-based, so it does
    not change the optimal policy). On top of it, each step costs `reward_time`,
    and `reward_lock` more while the port is out of view; docking earns
    `reward_dock` and a collision (below) costs `reward_collision`. Defaults:
    10 per metre, 1 per radian, 0.001, 0.002, +100 and -100.

    ## Starting State

    `reset(seed=...)` samples the polar angle `phi` of the start uniformly on the
    circle, so starts lie on all sides of the station, behind it included; then
    the distance `r` uniformly in `[max(start_r_min, 2a(1 - cos phi) + start_margin),
    start_r_max]`: between 1.5 and 4 m, and at least 0.25 m radially outside the
    cardioid. The velocities start at zero. The heading depends on `start_view`:

    - `"in_view"` (default): `theta = psi + U(-0.8, 0.8) * theta_v`, the port in view;
    - `"out_of_view"`: `theta = psi +- U(1.5 theta_v, pi)`, the port out of view;
    - `"any"`: `theta` uniform on the circle.

    `reset(options={"state": s})` starts from an exact 6-state instead. A state
    inside the keep-out (outside the capture radius, where it counts), off the table, faster than `max_speed` (linear) or
    `max_yaw_rate`, not finite, not of shape (6,), not made of real numbers, or out
    of range (barriers that overflow, a period from it that is not finite) raises
    `ValueError` (`validate_state`; the port is at the origin at `reset`). The
    configuration checks that every sampled start lies on the table (`start_r_max`
    < both half-widths). `reset(options={"plant": {...}})` sets the episode's plant
    (`gain_ratio`, `mass_ratio`, `inertia_ratio`, `force` (2,) [N], `torque` [N m]),
    which must lie within the declared uncertainty.

    ## Episode End

    - Termination, docked: `d <= dock_radius` (0.05 m), `|wrap(theta - pi)| <=
      dock_heading_tol` (0.05 rad) and linear speed `<= dock_speed_tol` (0.05 m/s).
    - Termination, collision: `h1 < 0` outside the capture radius (inside it the port
      is being reached; `slider_gym.barriers.keepout_violated` is the one definition,
      which the metrics use too), when `terminate_on_collision` (default True). Set it
      to False to keep counting violations.
    - Termination, off the table: the Slider's centre leaves the air-bearing table,
      `|x| > table_half_x` or `|y| > table_half_y` in the table's (inertial) frame,
      whatever the port does (5 m each by default; centred on the port's start).
      Always on: there is no table to come back to. It has no reward of its own;
      the progress potential already charges `reward_progress` per metre of the way
      out.
    - Truncation: 6000 steps (60 s of simulated time at the default `dt`), set at
      registration.
    - Truncation, the port off the table (a moving station only): the station moves on
      the same table, so an episode ends, truncated, on the first period after which
      the port is outside it (`info["port_off_table"]`). A circle or a random path
      stays within `slider_gym.station.reach` of the origin (1 m and 3.3 m at the
      defaults, 0.05 m/s and 0.1 rad/s) and never leaves the default table; a
      constant-velocity station at 0.05 m/s runs 3 m in 60 s and leaves it only after
      100 s or more, beyond the time limit. A port near an edge can leave too little
      table for the approach; such an episode ends off the table.

    A lost visual lock does not end the episode; it is reported in `info`.

    Once the episode has ended (terminated, or truncated because the port left the
    table), `step` raises `gymnasium.error.ResetNeeded` until the next `reset`: the
    docking reward is paid once, and no state past the end (off the table, say) is
    ever observed, so every observation lies in the observation space. Truncation by
    the time limit is the `TimeLimit` wrapper's and does not stop the environment.

    ## Info

    Every `reset` and `step` returns the same keys: `state` (float64 (6,)), `estimate`
    (float64 (6,), the state the controller sees), `time`
    [s] (control periods x `dt`), `h` (`(h1, h2, h3)` at the new state), `violation`
    (bool (3,), `h < 0`), `locked` (`h2 >= 0 and h3 >= 0`), `docked`, `is_success`
    (the same as `docked`, under the name SB3's and rl-zoo3's success rates read at
    the end of an episode), `collided`, `off_table` (the new state is off the table;
    False at `reset`), `port_off_table` (the port is off the table; False at `reset`
    and always for the fixed port), `action_clipped`, `applied_action` (the float64 command actually
    applied in this period, after clipping: with an actuation delay of `d` periods, the command of
    `d` steps before, or a pending command of the reset; zeros at `reset`; `action_clipped` is its
    clipping), `port` (float64 (6,), the port's position,
    velocity and acceleration; zeros for the fixed port), and `cost` (float, the control
    periods since the last step whose new state violates the keep-out: `h1 < 0` outside the
    capture radius, `slider_gym.barriers.keepout_violated`, the violation `evaluate.py` counts;
    0.0 or 1.0 for this environment's one-period step, 0.0 at `reset`). Every value is a
    number, a bool or a float64 array, so tensor libraries take the infos as they are.

    ## Cost (constrained RL)

    `info["cost"]` is the cost signal of Safety-Gymnasium and OmniSafe. Under a policy-rate
    hold it must be summed over the held periods: the vector environment's `hold` does
    that, and so does `slider_gym.wrappers.RepeatActionCost` (Gymnasium's `RepeatAction`
    keeps the last period's info only, so under it the cost of the earlier periods is
    lost). `slider_gym.wrappers.SafetyGymnasiumStep` returns Safety-Gymnasium's 6-tuple
    `(obs, reward, cost, terminated, truncated, info)`. `SliderDockCMDP-v0` is the
    constrained-RL preset: this environment with `terminate_on_collision=False` and
    `reward_collision=0`, so that a violation is charged in the cost only and the episode
    goes on.

    ## Arguments

    ```python
    import gymnasium as gym
    import slider_gym
    env = gym.make("SliderDock-v0", render_mode="rgb_array", start_view="any")
    ```

    `render_mode` is `None`, `"rgb_array"` or `"human"`; a frame is drawn per step (one
    control period), so `metadata["render_fps"]` is `1 / dt` (100 at the default `dt`;
    `slider_gym.wrappers.RepeatActionCost` divides it by its hold). Any field of
    `slider_gym.SliderConfig` may be passed as a keyword, or a whole config as
    `config=` (a `SliderConfig` or a mapping of its fields, so that
    `gym.make(env.spec)` round-trips through the spec's JSON); an unknown keyword raises
    `slider_gym.config.UnknownFieldError`, a `TypeError` that says "unexpected keyword
    argument" (as Python's own; TorchRL's `GymEnv` drops `frameskip` on it) and a `ValueError`.

    ## Version History

    - v0, slider-dock 0.5.0: under the same id, the plant integrates by its closed form where it has
      one (`integrator="exact"`, the default; `"rk4"` keeps the earlier arithmetic bit for bit), so
      trajectories differ from 0.4.0's by about 1e-11 m; configs with stiff inner-loop gains that RK4
      could not simulate faithfully are accepted.
    - v0, slider-dock 0.4.0: under the same id, `step` after the episode's end raises
      `ResetNeeded` (docking ends the episode, its reward is paid once); headings of any
      finite size are reduced exactly (a start heading beyond 64 rad is stored reduced);
      every info value is numeric, `info["action"]` is `info["applied_action"]`, reset
      reports every step key, and `info["cost"]` counts the periods in violation; an
      unknown keyword is a TypeError; `render_fps` is one frame per control period.
    - v0, slider-dock 0.2.0: under the same id, the table's edges end an episode
      (`info["off_table"]`), the observation bounds are finite, and the options
      `uncertainty` (a declared plant and estimate uncertainty) and `station_motion`
      (a moving station, `info["port"]`, `info["port_off_table"]`) are new;
      `info["is_success"]` is reported every step.
    - v0, slider-dock 0.1.0: initial version.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 100}

    def __init__(self, render_mode: str | None = None, config: SliderConfig | Mapping[str, Any] | None = None,
                 **kwargs: Any):
        if isinstance(config, Mapping):
            # The env spec's JSON stores a config as a dict: gym.make(env.spec) must round-trip.
            config = SliderConfig.from_dict(config)
        if config is None:
            config = SliderConfig.from_dict(kwargs)
        elif not isinstance(config, SliderConfig):
            raise TypeError(f"config must be a SliderConfig or a mapping of its fields, got {type(config).__name__}")
        elif kwargs:
            config = config.replace(**kwargs)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.config = config
        self.render_mode = render_mode
        # one frame per step, one control period: a video of the frames plays in real time
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / config.dt}
        high = np.array(config.u_max, dtype=np.float32)
        self.action_space = spaces.Box(-high, high, dtype=np.float32)
        obs_high = observation_high(config)
        self.observation_space = spaces.Box(-obs_high, obs_high, dtype=np.float32)

        self._task = kernels.task_params(config)
        self._noisy = config.uncertainty.noisy
        self.plant = PlantDraw(config)
        self.state: np.ndarray | None = None
        self.estimate: np.ndarray | None = None
        self.trajectory = station.trajectory(config) if config.station_motion != "random" else None
        # the compiled loop's row of this one environment (kernels.single_buffers), its Envs record (views of
        # it) and its view for the estimate's draws; the plant and the trajectory are set at each reset, the state,
        # its estimate and the port are copied in at each step (they are this object's attributes, which may be set)
        self._buffers = kernels.single_buffers()
        self._views()
        self._dt = config.dt
        self._terminate = bool(config.terminate_on_collision)
        self.port = np.zeros(6)  # the port now: (p_x, p_y, v_x, v_y, a_x, a_y) [m, m/s, m/s^2]
        self.steps = 0
        self._ended = False  # the episode has terminated, or truncated by the port leaving the table
        self._trail: list[tuple[float, float]] = []
        self._renderer = None

    def _views(self) -> None:
        self._rows = kernels.single_envs(*self._buffers[:2])
        self._draws = kernels.single_draws(self._buffers[0])

    def __getstate__(self) -> dict[str, Any]:
        # the record and the draws are views of the row buffers: a copy rebuilds them on its own buffers
        state = self.__dict__.copy()
        del state["_rows"], state["_draws"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._views()

    @property
    def time(self) -> float:
        """Simulated time since the reset [s]: control periods x dt (not a running sum)."""
        return self.steps * self.config.dt

    @property
    def pending(self) -> np.ndarray:
        """The commands in flight under the declared actuation delay ``d = config.uncertainty.delay``: a float64
        ``(d, 3)`` copy, oldest first (row ``k`` is applied over the ``k``-th period from now; ``(0, 3)``
        without a delay), as commanded (clipped to U when applied). Set at a reset: zeros, or
        ``options["pending"]``."""
        return self._rows.pending[0, :self.config.uncertainty.delay].copy()

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = check_reset_options(options)
        pending = pending_start(self.config, options)
        self.state, self.plant, self.trajectory, self.estimate = episode_start(
            self.config, self.np_random, options, self.plant, self.trajectory, self._task)
        self._rows.plants[0] = self.plant.vector
        self._rows.trajs[0] = self.trajectory
        self._rows.pending[0] = 0.0
        self._rows.pending[0, :len(pending)] = pending
        self.port = np.zeros(6)
        station.port_state(self.trajectory, 0.0, self.port)
        self.steps = 0
        self._ended = False
        self._trail = [(self.state[0] - self.port[0], self.state[1] - self.port[1])]
        info = reset_info(self.config, self.state, self.estimate, self.port)
        if self.render_mode == "human":
            self.render()
        return self._observation(), info

    def step(self, action):
        if self._ended or self.state is None:
            raise gym.error.ResetNeeded(
                "SliderDock-v0: call reset() before step()" if self.state is None else
                "SliderDock-v0: the episode has ended (it terminated, or the port left the table); call reset() "
                "before step()")
        if not (type(action) is np.ndarray and action.shape == (3,) and action.dtype in _FLOAT_DTYPES):
            action = self._check_action(action)
        # one compiled call, one environment of the vector loop: the port's motion, the period, the new estimate,
        # the observation; its results go into fresh arrays that the state, the info and the observation are views of
        if self._noisy:
            self.np_random.random(out=self._draws)
        res, obs, violation = np.empty(_N_RES), np.empty(8, _F32), np.empty(3, _BOOL)
        code = _single_step(action, self.state, self.estimate, self.port, self.steps, self._task, *self._buffers, res,
                            obs, violation)
        if code != _OK:
            if code == kernels.BAD_ACTION:
                self._check_action(action)  # raises, naming the value
            raise ValueError(f"SliderDock-v0: the command {np.asarray(action, dtype=np.float64).tolist()} from state "
                             f"{self.state.tolist()} would give a non-finite state; the state is unchanged")
        self.state = new = res[_AT_STATE]
        self.port = port1 = res[_AT_PORT]
        self.estimate = res[_AT_EST] if self._noisy else new
        self.steps = steps = self.steps + 1
        if self.render_mode is not None:
            self._trail.append((new[0] - port1[0], new[1] - port1[1]))
        out = res[_AT_OUT].tolist()
        docked, collided = out[_O_DOCKED] > 0.5, out[_O_COLLIDED] > 0.5
        off_table, port_off_table = out[_O_OFF_TABLE] > 0.5, out[_O_PORT_OFF_TABLE] > 0.5
        info = {
            "state": res[_AT_INFO_STATE],
            "estimate": res[_AT_INFO_EST],
            "port": res[_AT_INFO_PORT],
            "time": steps * self._dt,
            "is_success": docked,
            "h": res[_AT_H],
            "violation": violation,
            "locked": out[_O_LOCKED] > 0.5,
            "docked": docked,
            "collided": collided,
            "off_table": off_table,
            "port_off_table": port_off_table,
            "action_clipped": out[_O_CLIPPED] > 0.5,
            "applied_action": res[_AT_APPLIED],
            "cost": out[_O_COST],
        }
        if self.render_mode == "human":
            self.render()
        # the station moves on the same table: the episode cannot go on once the port has left it (truncated)
        terminated = docked or off_table or (collided and self._terminate)
        self._ended = terminated or port_off_table
        return obs, out[_O_REWARD], terminated, port_off_table, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; use gym.make(..., render_mode='rgb_array')")
            return None
        if self.state is None:
            raise gym.error.ResetNeeded("SliderDock-v0: call reset() before render()")
        if self._renderer is None:
            from slider_gym.render import FrameRenderer

            self._renderer = FrameRenderer(self.config)
        # drawn in the port's frame (the paper's picture; a moving port stays at the origin)
        trail = np.asarray(self._trail)
        rel = self.state.copy()
        rel[:2] -= self.port[:2]
        if self.render_mode == "rgb_array":
            return self._renderer.rgb_array(rel, trail)
        self._renderer.show(rel, trail)
        return None

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ internals
    def _check_action(self, action) -> np.ndarray:
        u = _real_array(action, "action", "3 numbers (vbar_x, vbar_y, w_z)")
        if u.shape != (3,):
            raise ValueError(f"action must have shape (3,) = (vbar_x, vbar_y, w_z), got shape {u.shape}: {action!r}")
        if not (math.isfinite(u[0]) and math.isfinite(u[1]) and math.isfinite(u[2])):
            raise ValueError(f"action must be finite, got {u.tolist()}; the state is unchanged")
        return u

    def _observation(self) -> np.ndarray:
        """The observation of the state estimate (the exact state when no estimate error is declared),
        relative to the port."""
        obs = np.empty(8, dtype=np.float32)
        kernels.observe32_port(self.estimate, self.port, obs)
        return obs


def _wrap(x: float) -> float:
    """Scalar wrap onto [-pi, pi), exact for any finite heading (``slider_gym.barriers.wrap_angle`` for arrays)."""
    return float(wrap_heading(x))

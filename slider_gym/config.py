"""One frozen configuration for the plant, the barriers, the shield and the task.

The defaults are the paper's values (Saradagi et al., arXiv 2209.06618, section
"Simulation results"), or, where the paper is silent, the documented choices of
this project (docs/errata.md, point 7).

The environment, the shield, the agents, the tests and the figures all read the
same :class:`SliderConfig`, so there is one model of the plant and one set of
barrier parameters.
"""

from __future__ import annotations

import dataclasses
import json
import math
import functools
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from slider_gym.dynamics import INTEGRATORS

START_VIEWS = ("in_view", "out_of_view", "any")
ALPHA_KINDS = ("linear", "cubic")
STATION_MOTIONS = ("fixed", "constant", "circle", "random")
MAX_DELAY = 4
"""The longest actuation delay [control periods] an :class:`Uncertainty` may declare (``delay``): the
compiled loop keeps this many commands in flight per environment (:class:`slider_gym.kernels.Envs`)."""


def _tuple3(name: str, value: Any) -> tuple[float, float, float]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a number or 3 numbers, got {value!r}") from exc
    if arr.ndim == 0:
        arr = np.repeat(arr, 3)
    if arr.shape != (3,):
        raise ValueError(f"{name} must be a number or 3 numbers, got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _interval(name: str, value: Any) -> tuple[float, float]:
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
        raise ValueError(f"{name} must be an interval (lo, hi), got {value!r}")
    lo, hi = value
    for v in (lo, hi):
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise ValueError(f"{name} must hold two numbers, got {value!r}")
    lo, hi = float(lo), float(hi)
    if not (math.isfinite(lo) and math.isfinite(hi)) or not 0.0 < lo <= hi:
        raise ValueError(f"{name} must be an interval 0 < lo <= hi of finite numbers, got {value!r}")
    return lo, hi


INTEGRATOR_RTOL = 1e-6
"""How closely the simulated inner loop must follow the model where RK4 integrates it: over one control
period, RK4's decay of a velocity error, ``R(kappa h)^substeps`` (``h = dt / substeps``), must be within this relative tolerance of
the model's ``exp(-kappa dt)``, for every inner-loop rate ``kappa`` the config admits (:func:`check_integrator`)."""


def rk4_decay_error(rate: float, dt: float, substeps: int) -> float:
    """The relative error ``|R(z)^n / exp(-rate dt) - 1|`` [-] of RK4's decay of ``dv/dt = -rate v``.

    Parameters
    ----------
    rate : float
        The decay rate [1/s], > 0.
    dt : float
        The control period [s].
    substeps : int
        ``n``, the RK4 steps of ``h = dt / n`` per period; ``z = rate h`` and
        ``R(z) = 1 - z + z^2/2 - z^3/6 + z^4/24`` (positive for every real ``z``).

    Returns
    -------
    float
        The error, ``inf`` when it overflows (RK4 is unstable beyond ``z = 2.785``).
    """
    z = rate * dt / substeps
    r1 = z * (-1.0 + z * (0.5 + z * (-1.0 / 6.0 + z / 24.0)))  # R(z) - 1
    log_ratio = substeps * (math.log1p(r1) + z)
    return math.inf if log_ratio > 700.0 else abs(math.expm1(log_ratio))


def inner_loop_rates(config: "SliderConfig") -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The slowest and fastest decay rates [1/s] of the simulated inner loop, per axis (x, y, yaw).

    The true gains are ``gain_ratio * c_i``; the inner loop computes its forces with the model's mass and
    inertia, so the body's velocity errors decay at ``gain_ratio * c_i * m / m_true`` (linear) and
    ``gain_ratio * c3 * I_zz / I_true`` (yaw), over the declared intervals.
    """
    un = config.uncertainty
    (g_lo, g_hi), (m_lo, m_hi), (i_lo, i_hi) = un.gain_ratio, un.mass_ratio, un.inertia_ratio
    c1, c2, c3 = config.c
    return ((g_lo * c1 / m_hi, g_lo * c2 / m_hi, g_lo * c3 / i_hi),
            (g_hi * c1 / m_lo, g_hi * c2 / m_lo, g_hi * c3 / i_lo))


def check_integrator(config: "SliderConfig") -> None:
    """Raise ``ValueError`` unless RK4 with ``config.substeps`` substeps simulates every inner-loop rate within
    :data:`INTEGRATOR_RTOL` (:func:`rk4_decay_error`, :func:`inner_loop_rates`), where RK4 runs at all
    (:attr:`SliderConfig.rk4_used`; the exact integrator has no such limit).

    The message names the fields (``c``, ``substeps``, ``dt``, and ``uncertainty`` when a declared ratio
    raises the rate) and the limits: the largest gain that passes at this ``substeps`` and ``dt``, and the
    smallest ``substeps`` that passes at this ``c``. This is the one place the integrator is tied to the
    inner loop.
    """
    if not config.rk4_used:
        return
    dt, n = config.dt, config.substeps
    lo, hi = inner_loop_rates(config)
    rates = lo + hi
    errors = [rk4_decay_error(r, dt, n) for r in rates]
    worst = max(range(6), key=lambda i: errors[i])
    if errors[worst] <= INTEGRATOR_RTOL:
        return
    rate = rates[worst]
    axis = worst % 3
    scale = rate / config.c[axis]  # the declared ratios' factor on c_i
    # the largest rate that passes at this dt and substeps (the error grows with the rate)
    ok, bad = 0.0, rate
    for _ in range(200):
        mid = 0.5 * (ok + bad)
        if rk4_decay_error(mid, dt, n) <= INTEGRATOR_RTOL:
            ok = mid
        else:
            bad = mid
        if bad - ok <= 1e-12 * bad:
            break
    # the smallest substeps that passes at these rates (the error falls as substeps grows)
    good = n
    while max(rk4_decay_error(r, dt, good) for r in rates) > INTEGRATOR_RTOL:
        good *= 2
    low = good // 2
    while good - low > 1:
        mid = (good + low) // 2
        if max(rk4_decay_error(r, dt, mid) for r in rates) <= INTEGRATOR_RTOL:
            good = mid
        else:
            low = mid
    c_lim = ok / scale
    shown = float(f"{c_lim:.6g}")
    if shown > c_lim:  # state a limit that passes
        shown = float(f"{c_lim * (1.0 - 5e-6):.6g}")
    by = f" (c{axis + 1} x {scale:.6g} from the declared uncertainty's gain/mass/inertia ratios)" if scale != 1.0 \
        else ""
    why = (" (integrator 'exact', but the declared uncertainty's mass_ratio or force has no closed form: "
           "those plants are integrated by RK4)" if config.integrator == "exact" else "")
    raise ValueError(
        f"c = {config.c} with substeps = {n} and dt = {dt}{why} is not simulated faithfully: the inner loop's fastest "
        f"rate {rate:.6g} 1/s{by} decays in RK4 over one period {errors[worst]:.3g} (relative) away from "
        f"exp(-rate dt), beyond the tolerance {INTEGRATOR_RTOL:g} (RK4 is unstable at rate dt / substeps > 2.785); "
        f"it needs c{axis + 1} <= {shown:g} 1/s at substeps = {n}, or substeps >= {good} (or a smaller dt)")


@dataclass(frozen=True)
class Uncertainty:
    """Declared bounds on how the real plant and its state estimate differ from the model.

    The environment simulates a plant drawn within these bounds (seeded per
    episode, or set exactly with ``reset(options={"plant": ...})``) and feeds the
    shield and the policy a state estimate whose error stays within them; the
    shield's derived margin covers all of it (``docs/safety.md``). The default is
    the exact model: every interval ``(1, 1)`` and every bound 0.

    - ``gain_ratio`` (lo, hi): the true inner-loop gains are ``ratio * c_i`` [-],
      one ratio for all three axes (the inner loop runs faster or slower than the
      shield believes).
    - ``mass_ratio`` (lo, hi): true mass / model mass [-]; the inner loop computes
      its forces with the model mass.
    - ``inertia_ratio`` (lo, hi): true I_zz / model I_zz [-].
    - ``force`` [N]: bound on a constant disturbance force (the tether, an uneven
      table), inertial frame; ``torque`` [N m]: bound on a constant disturbance torque.
    - ``position_error`` [m], ``heading_error`` [rad], ``velocity_error`` [m/s]
      (Euclidean, body frame) and ``yaw_rate_error`` [rad/s]: bounds on the error
      of the state estimate. The outer loop rotates its command into the body
      frame with the estimated heading.
    - ``delay`` [control periods]: an actuation delay of ``delay`` whole periods, an int
      ``0 <= delay <= MAX_DELAY`` (4): the command chosen at sample ``k`` is applied by the
      inner loop over period ``k + delay`` (rotated into the body frame with the estimate's
      heading at the start of that period, clipped to U then); the commands in flight at a
      reset are zeros (the platform is told to stop) unless ``reset(options={"pending": ...})``
      gives them. A delay is a declared difference from the model, so :attr:`exact` is False
      for it; it changes neither the plant nor the estimate (:attr:`plant_and_estimate_exact`,
      :attr:`noisy`), and no plant is drawn for it.
    """

    gain_ratio: tuple[float, float] = (1.0, 1.0)
    mass_ratio: tuple[float, float] = (1.0, 1.0)
    inertia_ratio: tuple[float, float] = (1.0, 1.0)
    force: float = 0.0
    torque: float = 0.0
    position_error: float = 0.0
    heading_error: float = 0.0
    velocity_error: float = 0.0
    yaw_rate_error: float = 0.0
    delay: int = 0

    def __post_init__(self) -> None:
        d = self.delay
        if isinstance(d, (bool, np.bool_)) or not isinstance(d, (int, np.integer)):
            raise ValueError(f"uncertainty delay must be an int number of control periods, got {d!r}")
        if not 0 <= d <= MAX_DELAY:
            raise ValueError(f"uncertainty delay must be in [0, {MAX_DELAY}] control periods (MAX_DELAY), got {d!r}")
        object.__setattr__(self, "delay", int(d))
        for name in ("gain_ratio", "mass_ratio", "inertia_ratio"):
            object.__setattr__(self, name, _interval(name, getattr(self, name)))
        for name in ("force", "torque", "position_error", "heading_error", "velocity_error", "yaw_rate_error"):
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ValueError(f"uncertainty {name} must be a number, got {v!r}")
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"uncertainty {name} must be finite and >= 0, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.heading_error >= 0.5:
            raise ValueError(f"uncertainty heading_error must be < 0.5 rad, got {self.heading_error!r}")

    @property
    def exact(self) -> bool:
        """Whether this is the exact model (no declared uncertainty at all; a ``delay`` is one)."""
        return self == Uncertainty()

    @property
    def plant_and_estimate_exact(self) -> bool:
        """Whether the plant and the state estimate are the model's: :attr:`exact` but for ``delay`` (a delay
        alone draws no plant at a reset, so a seeded episode's draws do not depend on it)."""
        return all(getattr(self, f.name) == f.default for f in dataclasses.fields(self) if f.name != "delay")

    @property
    def noisy(self) -> bool:
        """Whether the state estimate has a declared error."""
        return (self.position_error, self.heading_error, self.velocity_error, self.yaw_rate_error) != (0, 0, 0, 0)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any] | None = None, /, **kwargs: Any) -> "Uncertainty":
        """Build from a mapping and/or keywords; unknown keys raise :class:`UnknownFieldError` (a ``ValueError``)."""
        return cls(**{**(values or {}), **kwargs})

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


REALISTIC = Uncertainty(gain_ratio=(0.995, 1.005), mass_ratio=(0.995, 1.005), inertia_ratio=(0.995, 1.005),
                        force=0.08, torque=0.004, position_error=4e-4, heading_error=4e-4, velocity_error=8e-4,
                        yaw_rate_error=8e-4, delay=1)
"""A realistic table, declared: the inner-loop gains, the mass and the inertia identified to 0.5%; a 0.08 N
disturbance force (a tilt of the table by 0.1 degree under the 4.82 kg Slider) and 0.004 N m of torque; a
motion-capture estimate good to 0.4 mm, 0.4 mrad, 0.8 mm/s and 0.8 mrad/s; and a one-period (10 ms) delay
between the sample and the thrust (``python evaluate.py --preset realistic``; ``docs/safety.md``, "An actuation
delay")."""

PRESETS = {"paper": Uncertainty(), "realistic": REALISTIC}
"""The declared uncertainties by name: the paper's exact model, and :data:`REALISTIC`."""


@dataclass(frozen=True)
class SliderConfig:
    """Parameters of SliderDock-v0 and its shield. Units are SI.

    Plant (equation ``Slider_dynamics``) and inner loop (equation ``outer-loop``,
    sign corrected):

    - ``mass``: Slider mass m [kg].
    - ``inertia``: principal moment of inertia I_zz [kg m^2].
    - ``c``: inner-loop gains (c1, c2, c3) [1/s]; velocity errors decay as exp(-c t).
    - ``dt``: control period of the zero-order-hold outer loop [s] (100 Hz).
    - ``substeps``: RK4 substeps per control period [-], where RK4 runs.
    - ``integrator``: ``"exact"`` (default) integrates each period by the closed form of the inner loop's
      lags (:func:`slider_gym.dynamics.propagate_exact6`) for every plant that has one (the model's mass and
      no disturbance force; a declared inertia ratio and torque have one), and by RK4 otherwise;
      ``"rk4"`` integrates every plant by RK4. :func:`check_integrator` applies where RK4 runs.

    Barriers (equations ``barrier_1`` to ``barrier_3``):

    - ``a``: cardioid size [m]; the keep-out is {h1 < 0}, reaching to (-4a, 0).
    - ``theta_v``: half-angle of the camera's field of view [rad].
    - ``u_max``: half-widths of the box U on (vbar_x, vbar_y, w_z) [m/s, m/s, rad/s].

    Shield (the QP, equation ``opt-1``):

    - ``k``: barrier gains (k1, k2, k3) [1/s] in grad(h_i) . u >= -k_i alpha(h_i).
    - ``alpha``: the class-K function, ``"linear"`` alpha(h) = h (default) or
      ``"cubic"`` alpha(h) = h^3.
    - ``margin``: ``0`` solves exactly the paper's QP (continuous-time, kinematic).
      ``1`` (default) is the derived design of ``docs/safety.md``: each barrier
      becomes a second-order barrier matched to the inner loop's lag, and each row
      is tightened by a bound, derived from the config and the declared
      ``uncertainty``, on how much its condition can change within one control
      period and within the estimate's error, so that h1 stays >= 0 at and between
      samples on the plant. Above 1 the derived tightening is multiplied by
      ``margin`` (a safety factor). Values strictly between 0 and 1 are rejected:
      they would certify nothing.
    - ``port_speed_gain``: near the port the derived design limits the commanded
      speed to ``port_speed_gain * |r|`` per axis [1/s] (the cardioid's curvature
      relative to its gradient grows like 1/r^2 at the cusp, so no sampled-data
      margin is feasible there at full speed); ``margin = 0`` does not limit it.
    - ``uncertainty``: the declared :class:`Uncertainty` of the plant and the state
      estimate; the environment simulates it and the shield covers it.
    - ``theta_v_bar``: the narrower half-angle [rad] used while the lock is being
      re-acquired (section "Visual lock in finite time"); 0 < theta_v_bar < theta_v.
    - ``capture_radius``: the docking zone around the port [m]. Inside it the
      keep-out does not count (the port is being reached; ``collided`` and the
      violation count use this one definition, :func:`slider_gym.barriers.keepout_violated`),
      and the shield may drop the singular visual-lock rows, as long as it leaves
      the zone only into the safe set. ``None`` means ``dock_radius``. The task owns
      it: a shield cannot override it.
    - ``slack_penalty``: weight [-] of the squared slack on the visual-lock rows when
      they are infeasible and must be relaxed.

    Task:

    - ``dock_radius`` [m], ``dock_heading_tol`` [rad], ``dock_speed_tol`` [m/s]:
      the docking tolerance (position, heading about pi, linear speed).
    - ``terminate_on_collision``: end the episode when h1 < 0.
    - ``table_half_x``, ``table_half_y`` [m]: the air-bearing table is the rectangle
      ``[-table_half_x, table_half_x] x [-table_half_y, table_half_y]`` of the inertial
      frame, around the port's start (the origin; a moving port moves on the table);
      the episode ends when the Slider's centre leaves it, and is truncated when a
      moving port leaves it. Every start of the start
      distribution (up to ``start_r_max`` from the port, in any direction) must lie
      strictly inside it.
    - ``start_r_min``, ``start_r_max`` [m]: range of the start distance to the port.
    - ``start_margin`` [m]: radial clearance of the start outside the cardioid.
    - ``start_view``: ``"in_view"``, ``"out_of_view"`` or ``"any"``: whether the
      port starts inside the field of view.
    - ``station_motion``: ``"fixed"`` (the paper: the port at the origin),
      ``"constant"``, ``"circle"`` or ``"random"`` (:mod:`slider_gym.station`): the
      station translates, its docking axis keeping its direction;
      ``station_speed`` [m/s] its speed (bound), ``station_turn_rate`` [rad/s] its path's
      turn rate (bound), ``station_course`` [rad] its initial direction of motion.
    - ``reward_progress`` [1/m], ``reward_heading`` [1/rad], ``reward_time`` [-],
      ``reward_lock`` [-], ``reward_dock`` [-], ``reward_collision`` [-]: reward
      weights; see the environment's docstring.
    """

    # plant
    mass: float = 4.82
    inertia: float = 0.11
    c: tuple[float, float, float] = (20.0, 20.0, 20.0)
    dt: float = 0.01
    substeps: int = 10
    integrator: str = "exact"
    # barriers
    a: float = 0.75
    theta_v: float = math.pi / 15
    u_max: tuple[float, float, float] = (0.5, 0.5, 0.5)
    # shield
    k: tuple[float, float, float] = (1.0, 1.0, 1.0)
    alpha: str = "linear"
    margin: float = 1.0
    port_speed_gain: float = 0.5
    theta_v_bar: float = math.pi / 60
    capture_radius: float | None = None
    slack_penalty: float = 1e4
    # task
    dock_radius: float = 0.05
    dock_heading_tol: float = 0.05
    dock_speed_tol: float = 0.05
    terminate_on_collision: bool = True
    table_half_x: float = 5.0
    table_half_y: float = 5.0
    start_r_min: float = 1.5
    start_r_max: float = 4.0
    start_margin: float = 0.25
    start_view: str = "in_view"
    station_motion: str = "fixed"
    station_speed: float = 0.05
    station_turn_rate: float = 0.1
    station_course: float = math.pi / 2
    reward_progress: float = 10.0
    reward_heading: float = 1.0
    reward_time: float = 0.001
    reward_lock: float = 0.002
    reward_dock: float = 100.0
    reward_collision: float = 100.0
    # declared uncertainty of the plant and the state estimate (the exact model by default)
    uncertainty: Uncertainty = Uncertainty()

    def __post_init__(self) -> None:
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        for name in ("c", "u_max", "k"):
            set_(name, _tuple3(name, getattr(self, name)))
        if isinstance(self.uncertainty, Mapping):  # from JSON or a spec round trip
            set_("uncertainty", Uncertainty.from_dict(self.uncertainty))
        if not isinstance(self.uncertainty, Uncertainty):
            raise ValueError(f"uncertainty must be an Uncertainty or a mapping of its fields, got {self.uncertainty!r}")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name in ("c", "u_max", "k", "alpha", "start_view", "uncertainty", "station_motion", "integrator"):
                continue
            if f.name == "terminate_on_collision":
                if not isinstance(v, (bool, np.bool_)):
                    raise ValueError(f"terminate_on_collision must be a bool, got {v!r}")
                set_(f.name, bool(v))
                continue
            if f.name == "capture_radius" and v is None:
                continue
            if f.name == "substeps":
                if (isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating))
                        or not math.isfinite(v) or int(v) != v or v < 1):
                    raise ValueError(f"substeps must be a positive integer, got {v!r}")
                set_(f.name, int(v))
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise ValueError(f"{f.name} must be a number, got {v!r}")
            if not math.isfinite(v):
                raise ValueError(f"{f.name} must be finite, got {v!r}")
            set_(f.name, float(v))

        positive = ("mass", "inertia", "dt", "a", "dock_radius", "dock_heading_tol",
                    "dock_speed_tol", "start_r_min", "slack_penalty", "theta_v_bar", "port_speed_gain",
                    "table_half_x", "table_half_y")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("c", "u_max", "k"):
            if min(getattr(self, name)) <= 0 or not all(map(math.isfinite, getattr(self, name))):
                raise ValueError(f"{name} must be > 0 and finite, got {getattr(self, name)!r}")
        if not 0 < self.theta_v < math.pi / 2:
            raise ValueError(f"theta_v must be in (0, pi/2), got {self.theta_v!r}")
        if not self.theta_v_bar < self.theta_v:
            raise ValueError(f"theta_v_bar must be in (0, theta_v={self.theta_v}), got {self.theta_v_bar!r}")
        if not (self.margin == 0.0 or self.margin >= 1.0):
            raise ValueError(
                f"margin must be 0 (the paper's plain QP) or >= 1 (the derived margin, times a safety factor); "
                f"a value in (0, 1) would certify nothing, got {self.margin!r}"
            )
        if self.capture_radius is not None and not self.capture_radius > 0:
            # the shield's capture disk and its certification divide by it
            raise ValueError(f"capture_radius must be > 0 or None (dock_radius), got {self.capture_radius!r}")
        if self.start_r_max <= self.start_r_min:
            raise ValueError(f"start_r_max must be > start_r_min={self.start_r_min}, got {self.start_r_max!r}")
        if self.start_margin < 0:
            raise ValueError(f"start_margin must be >= 0, got {self.start_margin!r}")
        if self.start_r_max <= 4 * self.a + self.start_margin:
            # Behind the station the cardioid reaches to 4a; starts must fit there too.
            raise ValueError(
                f"start_r_max must exceed 4*a + start_margin = {4 * self.a + self.start_margin}, "
                f"got {self.start_r_max!r}"
            )
        if self.start_r_max >= min(self.table_half_x, self.table_half_y):
            # Starts lie up to start_r_max from the port in every direction: the disc must be on the table.
            raise ValueError(
                f"the start distribution (up to start_r_max = {self.start_r_max} m from the port, in any direction) "
                f"must fit strictly inside the table [-{self.table_half_x}, {self.table_half_x}] x "
                f"[-{self.table_half_y}, {self.table_half_y}] m; enlarge table_half_x/table_half_y or reduce "
                f"start_r_max")
        if not isinstance(self.integrator, str) or self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {INTEGRATORS}, got {self.integrator!r}")
        if self.alpha not in ALPHA_KINDS:
            raise ValueError(f"alpha must be one of {ALPHA_KINDS}, got {self.alpha!r}")
        if self.start_view not in START_VIEWS:
            raise ValueError(f"start_view must be one of {START_VIEWS}, got {self.start_view!r}")
        if self.station_motion not in STATION_MOTIONS:
            raise ValueError(f"station_motion must be one of {STATION_MOTIONS}, got {self.station_motion!r}")
        if self.station_speed < 0 or self.station_speed >= 0.5 * min(self.u_max[0], self.u_max[1]):
            raise ValueError(f"station_speed must be in [0, u_max/2) (the Slider must be able to catch up), "
                             f"got {self.station_speed!r}")
        if self.station_turn_rate <= 0:
            raise ValueError(f"station_turn_rate must be > 0, got {self.station_turn_rate!r}")
        for name in ("reward_progress", "reward_heading", "reward_time", "reward_lock",
                     "reward_dock", "reward_collision"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        check_integrator(self)

    # ------------------------------------------------------------------ helpers
    @classmethod
    def from_dict(cls, values: Mapping[str, Any] | None = None, /, **kwargs: Any) -> "SliderConfig":
        """Build a config from a mapping and/or keywords; unknown keys raise :class:`UnknownFieldError`
        (a ``TypeError`` that says "unexpected keyword argument", and a ``ValueError``)."""
        return cls(**{**(values or {}), **kwargs})

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> "SliderConfig":
        """Build a config from a JSON (``.json``) or YAML (``.yaml``, ``.yml``) file holding one mapping of
        fields, as :meth:`to_dict` writes them (``uncertainty`` a nested mapping; the fields not given keep
        their defaults), validated as :meth:`from_dict`.

        Raises ``ValueError`` naming the file for a missing file, another suffix, a file that does not
        parse or does not hold a mapping, and :class:`UnknownFieldError` or ``ValueError`` for unknown
        fields and bad values (as :meth:`from_dict`). YAML needs PyYAML (``pip install pyyaml``).
        """
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix not in (".json", ".yaml", ".yml"):
            raise ValueError(f"a config file must be .json, .yaml or .yml, got {str(path)!r}")
        try:
            text = path.read_text()
        except OSError as exc:
            raise ValueError(f"cannot read the config file {str(path)!r}: {exc.strerror or exc}") from None
        if suffix == ".json":
            try:
                values = json.loads(text)
            except ValueError as exc:
                raise ValueError(f"the config file {str(path)!r} is not valid JSON: {exc}") from None
        else:
            try:
                import yaml
            except ImportError:
                raise ValueError(f"reading the YAML config file {str(path)!r} needs PyYAML: pip install pyyaml "
                                 f"(or write the config as JSON)") from None
            try:
                values = yaml.safe_load(text)
            except yaml.YAMLError as exc:
                raise ValueError(f"the config file {str(path)!r} is not valid YAML: {exc}") from None
        if not isinstance(values, Mapping):
            raise ValueError(f"the config file {str(path)!r} must hold one mapping of SliderConfig fields, got "
                             f"{type(values).__name__}")
        return cls.from_dict(values)

    def replace(self, **changes: Any) -> "SliderConfig":
        """A copy with ``changes`` applied, validated like a new config."""
        return SliderConfig.from_dict(self.to_dict(), **changes)

    def to_dict(self) -> dict[str, Any]:
        """The fields as plain Python values (JSON-serialisable)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["uncertainty"] = self.uncertainty.to_dict()
        return out

    @property
    def capture(self) -> float:
        """The effective capture radius [m]."""
        return self.dock_radius if self.capture_radius is None else self.capture_radius

    @property
    def max_speed(self) -> float:
        """A bound [m/s] on the linear speed that the plant never exceeds once it is below it.

        In the body frame the inner loop gives, per linear axis i, ``dv_i/dt = -kappa_i (v_i - v_i^d)
        + F_i / m_true + (a term perpendicular to v)`` with ``kappa_i = (m / m_true) g c_i`` (``g`` the
        true gain ratio; the Coriolis residual ``w (1 - m / m_true) (v_y, -v_x)`` does not change
        ``|v|``). So ``d|v|/dt <= -kappa_min |v| + kappa_max |v^d| + |F| / m_true``: the disc
        ``|v| <= max_speed`` is invariant, with ``|v^d| <= hypot(u_max_x, u_max_y)`` (a rotated command
        in U) and

            max_speed = hypot(u_max_x, u_max_y) * max(c1, c2) / min(c1, c2)
                        + force / (m * gain_ratio_lo * min(c1, c2)),

        where the mass ratio cancels. For the defaults it is ``sqrt(0.5) = 0.7071`` m/s.
        ``reset(options={"state": ...})`` rejects faster starts.
        """
        un, c_lin = self.uncertainty, self.c[:2]
        return (math.hypot(self.u_max[0], self.u_max[1]) * max(c_lin) / min(c_lin)
                + un.force / (self.mass * un.gain_ratio[0] * min(c_lin)))

    @property
    def max_yaw_rate(self) -> float:
        """A bound [rad/s] on the yaw rate that the plant never exceeds once it is below it.

        ``dw/dt = -(I_zz / I_true) g c3 (w - w^d) + tau / I_true``, so ``|w|`` stays within
        ``u_max_w + torque / (I_zz * gain_ratio_lo * c3)`` (0.5 rad/s for the defaults).
        """
        un = self.uncertainty
        return self.u_max[2] + un.torque / (self.inertia * un.gain_ratio[0] * self.c[2])

    @property
    def rk4_used(self) -> bool:
        """Whether RK4 integrates any plant of this config: ``integrator="rk4"``, or a declared mass mismatch
        or disturbance force (no closed form, :func:`slider_gym.dynamics.exact_applies`)."""
        un = self.uncertainty
        return self.integrator == "rk4" or un.mass_ratio != (1.0, 1.0) or un.force > 0.0

    @property
    def plant_params(self) -> np.ndarray:
        """``[m, I_zz, c1, c2, c3]`` as float64, the layout the compiled plant takes."""
        return np.array([self.mass, self.inertia, *self.c], dtype=np.float64)


class UnknownFieldError(TypeError, ValueError):
    """An unknown configuration keyword: a ``TypeError`` that says "unexpected keyword argument", as
    Python's own for a function (the error that wrappers such as TorchRL's ``GymEnv`` look for, to drop an
    optional keyword like ``frameskip``), and a ``ValueError``, as every other bad configuration value."""


def _reject_unknown_keys(cls):
    """Make ``cls(**kw)`` raise :class:`UnknownFieldError` naming any unknown key."""
    init = cls.__init__
    names = tuple(f.name for f in dataclasses.fields(cls))

    @functools.wraps(init)
    def __init__(self, *args, **kwargs):
        unknown = sorted(set(kwargs) - set(names))
        if unknown:
            raise UnknownFieldError(f"{cls.__name__} got an unexpected keyword argument {unknown[0]!r} (unknown "
                                    f"{cls.__name__} field(s): {unknown}; known fields: {list(names)})")
        if len(args) > len(names):
            raise ValueError(f"{cls.__name__} takes at most {len(names)} positional values, got {len(args)}")
        init(self, *args, **kwargs)

    cls.__init__ = __init__
    return cls


_reject_unknown_keys(Uncertainty)
_reject_unknown_keys(SliderConfig)

"""The shield through an actuation delay: the prediction, and the error it carries.

With a delay of ``d`` periods (``SliderConfig.uncertainty.delay``) the command the
shield chooses at sample ``k`` is applied over period ``k + d``. The shield
predicts the state at ``t_{k+d}`` from its estimate through the ``d`` commands
already sent (:func:`predict`, the model's own integration of the period, as the
environment does it), and projects at the prediction. The prediction differs
from the true state by at most the bounds of :func:`prediction_errors`: the
estimate's error carried through ``d`` periods, and what the plant's declared
uncertainty (gains, mass, inertia, disturbance, the command's rotation with a
noisy heading) adds over them. The shield then treats the prediction as an
estimate with those errors: :func:`design_config` is the config whose margin,
certification and envelope the delayed shield uses (``docs/safety.md``, "An
actuation delay").
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import numpy as np

from slider_gym import kernels
from slider_gym.config import SliderConfig
from slider_gym.dynamics import inertial_to_body3, propagate_period6
from slider_gym.jit import kernel

FIXED_POINT_ROUNDS = 50
"""The most rounds of :func:`design_config`'s fixed point (it settles in a few)."""


class PredictionErrors(NamedTuple):
    """Bounds on ``|x_{k+d} - x_hat_{k+d}|``: position [m] (Euclidean), heading [rad], body-frame velocity
    [m/s] (Euclidean) and yaw rate [rad/s], in the convention of :class:`slider_gym.config.Uncertainty`'s
    estimate errors."""

    position: float
    heading: float
    velocity: float
    yaw_rate: float


def _ratio_spread(values) -> float:
    """``max |r - 1|`` over the corners ``values``."""
    return max(abs(v - 1.0) for v in values)


def prediction_errors(config: SliderConfig, speed: float, yaw_rate: float,
                      from_estimate: bool = True) -> PredictionErrors:
    """Bounds on how far the true state after the config's delay of ``d`` periods is from the model's
    prediction through the same commands (``docs/safety.md``, "An actuation delay").

    ``speed`` [m/s] and ``yaw_rate`` [rad/s] bound the true speed and yaw rate over those periods (the
    envelope's velocity set); every command is within the box ``u_max``. With ``from_estimate`` the
    prediction starts from an estimate within the declared errors, otherwise from the true state (the
    commands are still rotated with a heading estimate within the declared heading error).

    The yaw-rate error ``e`` obeys ``de/dt <= -c3 |e| + D_w``, ``D_w = c3 k_w (U_w + W) + T / I_lo`` (``k_w =
    max |g / i - 1|`` over the gain and inertia ratios); the heading's error ``e_th(t)`` is its integral. In
    the body frame the model's lag cancels the Coriolis terms, so the body velocity's error ``e`` obeys
    ``de/dt = -C e + s``, ``|e(t)| <= exp(-c_min t) |e_0| + int |s|``, with

        |s| <= c_max (e_rot + e_th(t)) U + k_gm c_max (U + V) + k_m W V + F / (mu_lo m)

    (``e_rot`` the declared heading error with which the inner loop rotates each command, so that the true
    and the predicted body commands differ by ``(e_rot + e_th(t)) U``; ``k_gm = max |g / mu - 1|``, ``k_m =
    max |1 / mu - 1|``; ``V``, ``W`` the speed and yaw-rate bounds, ``U``, ``U_w`` the box's). The position's
    error grows at ``|e| + e_th(t) V``.
    """
    un = config.uncertainty
    tau = un.delay * config.dt
    c1, c2, c3 = config.c
    cmin, cmax = min(c1, c2), max(c1, c2)
    g_lo, g_hi = un.gain_ratio
    mu_lo, mu_hi = un.mass_ratio
    i_lo, i_hi = un.inertia_ratio
    big_u = math.hypot(config.u_max[0], config.u_max[1])
    u_w = config.u_max[2]
    e_rot = un.heading_error
    if from_estimate:
        e_p, e_th, e_v, e_w = un.position_error, un.heading_error, un.velocity_error, un.yaw_rate_error
    else:
        e_p = e_th = e_v = e_w = 0.0
    k_w = _ratio_spread([g / i for g in (g_lo, g_hi) for i in (i_lo, i_hi)])
    k_m = _ratio_spread([1.0 / mu_lo, 1.0 / mu_hi])
    k_gm = _ratio_spread([g / mu for g in (g_lo, g_hi) for mu in (mu_lo, mu_hi)])
    d_w = c3 * k_w * (u_w + yaw_rate) + un.torque / (i_lo * config.inertia)
    # the yaw rate's error at tau: exp(-c3 tau) e_w + D_w (1 - exp(-c3 tau)) / c3; the heading's, its integral;
    # within the integrals below, the looser e_w(t) <= e_w + D_w t and e_th(t) <= e_th + e_w t + D_w t^2 / 2
    rise_w = -math.expm1(-c3 * tau) / c3  # int_0^tau exp(-c3 t) dt
    yaw = math.exp(-c3 * tau) * e_w + d_w * rise_w
    heading = e_th + e_w * rise_w + d_w * (tau - rise_w) / c3
    # |s(t)| <= s0 + s1 t + s2 t^2
    s0 = (cmax * (e_rot + e_th) * big_u + k_gm * cmax * (big_u + speed) + k_m * yaw_rate * speed
          + un.force / (mu_lo * config.mass))
    s1 = cmax * e_w * big_u
    s2 = 0.5 * cmax * d_w * big_u
    rise_v = -math.expm1(-cmin * tau) / cmin  # int_0^tau exp(-c_min t) dt
    velocity = math.exp(-cmin * tau) * e_v + s0 * tau + s1 * tau ** 2 / 2.0 + s2 * tau ** 3 / 3.0
    position = (e_p + e_v * rise_v + s0 * tau ** 2 / 2.0 + s1 * tau ** 3 / 6.0 + s2 * tau ** 4 / 12.0
                + speed * (e_th * tau + e_w * tau ** 2 / 2.0 + d_w * tau ** 3 / 6.0))
    return PredictionErrors(position, heading, velocity, yaw)


def _speeds(config: SliderConfig) -> tuple[float, float]:
    """The envelope's velocity set of ``config`` as a speed bound [m/s] and a yaw-rate bound [rad/s]."""
    from shields.envelope import velocity_set  # the envelope imports this module at its top

    vs = velocity_set(config)
    return math.hypot(vs.absolute(config, 0), vs.absolute(config, 1)), vs.yaw_rate(config)


def _with_errors(config: SliderConfig, e: PredictionErrors) -> SliderConfig:
    un = dataclasses.replace(config.uncertainty, delay=0, position_error=e.position, heading_error=e.heading,
                             velocity_error=e.velocity, yaw_rate_error=e.yaw_rate)
    return dataclasses.replace(config, uncertainty=un)


@functools.lru_cache(maxsize=256)
def design_config(config: SliderConfig) -> SliderConfig:
    """The config the delayed shield is designed with: ``config`` without the delay, its estimate errors
    those of the prediction (:func:`prediction_errors`); ``config`` itself when it declares no delay.

    The prediction's errors depend on the speeds the velocity set allows, and the set on the errors (the
    box is held at the prediction's distance, the command rotated with its heading): the errors are the
    least fixed point, reached from the declared config's set and checked (the errors computed from the
    returned config's own set do not exceed its errors).

    Raises ``ValueError`` for a delay with a moving station (the port's prediction is not derived), or
    where the errors grow past what an estimate may declare (a heading error of 0.5 rad), naming the delay.
    """
    if config.uncertainty.delay == 0:
        return config
    if config.station_motion != "fixed":
        raise ValueError(f"config rejected: an actuation delay (uncertainty.delay = {config.uncertainty.delay}) "
                         f"with a moving station (station_motion = {config.station_motion!r}) is not derived: the "
                         f"shield does not predict the port through the delay")
    design = _with_errors(config, prediction_errors(config, 0.0, 0.0))
    for _ in range(FIXED_POINT_ROUNDS):
        try:
            speed, yaw = _speeds(design)
        except ValueError as exc:
            raise ValueError(f"config rejected: with the actuation delay (uncertainty.delay = "
                             f"{config.uncertainty.delay}) the prediction's errors leave no velocity set: "
                             f"{exc}") from None
        e = prediction_errors(config, speed, yaw)
        if _le(e, _errors(design)):
            return design
        try:  # a little above the iterate, so that an increasing sequence stops once its steps are below it
            design = _with_errors(config, PredictionErrors(*(v * (1.0 + 1e-9) for v in e)))
        except ValueError as exc:
            raise ValueError(f"config rejected: with the actuation delay (uncertainty.delay = "
                             f"{config.uncertainty.delay}) the prediction's errors exceed what an estimate may "
                             f"declare: {exc}") from None
    raise ValueError(f"config rejected: with the actuation delay (uncertainty.delay = {config.uncertainty.delay}) "
                     f"the prediction's errors and the velocity set do not settle in {FIXED_POINT_ROUNDS} rounds "
                     f"(last errors {_errors(design)})")


@functools.lru_cache(maxsize=256)
def first_projection_config(config: SliderConfig) -> SliderConfig:
    """The design config with its errors widened by the model's prediction error from the TRUE state
    (:func:`prediction_errors` with ``from_estimate=False``): where the envelope classifies a start from the
    model's prediction of the true state, the shield's own prediction (of its estimate) is within these
    errors of it."""
    design = design_config(config)
    speed, yaw = _speeds(design)
    e, f = _errors(design), prediction_errors(config, speed, yaw, from_estimate=False)
    return _with_errors(config, PredictionErrors(*(a + b for a, b in zip(e, f))))


def _errors(config: SliderConfig) -> tuple[float, float, float, float]:
    un = config.uncertainty
    return un.position_error, un.heading_error, un.velocity_error, un.yaw_rate_error


def _le(a, b) -> bool:
    return all(x <= y for x, y in zip(a, b))


@kernel
def predict_into(state, pending, d, plant, dt, substeps, umax, out):
    """``out`` (6,): ``state`` (6,) carried through the first ``d`` rows of ``pending`` (inertial commands
    ``(vbar_x [m/s], vbar_y [m/s], w_z [rad/s])``, oldest first, each clipped to the box ``umax`` (3,) as the
    plant's outer loop clips it) by the model ``plant`` (:func:`slider_gym.kernels.plant_vector`), each rotated into the
    body frame with the predicted heading: the environment's period, bit for bit, on the exact model."""
    for j in range(6):
        out[j] = state[j]
    for k in range(d):
        ux = min(max(pending[k, 0], -umax[0]), umax[0])
        uy = min(max(pending[k, 1], -umax[1]), umax[1])
        uw = min(max(pending[k, 2], -umax[2]), umax[2])
        cx, cy, cw = inertial_to_body3(out[2], ux, uy, uw)
        new = propagate_period6(out, cx, cy, cw, dt, substeps, plant, plant[kernels.N_PLANT_PARAMS:])
        for j in range(6):
            out[j] = new[j]

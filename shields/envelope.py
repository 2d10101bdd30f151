"""The envelope: the states from which the shield's guarantee holds (``docs/safety.md``, "The envelope").

For the keep-out (with ``margin >= 1``; ``margin = 0``, the paper's plain QP,
certifies nothing on the sampled plant):

- h1 >= 0 and its second-order form B1 = h1 + grad h1 . qdot / c_hat >= 0 (the
  stopping point, roughly, is outside the keep-out too), or, inside the capture
  disk, the disk's h_d >= 0 and B_d >= 0; with a declared estimate error, each by at
  least the allowance the shield computes with the error doubled (:func:`allowance_params`: then the shield
  certifies the set from any first estimate within the error);
- the velocity within the velocity set (:func:`velocity_set`), the box the shield confines its command to there
  enlarged so that the lagged plant stays in it: each inertial component within ``lam u_max + delta``, and within
  ``lam port_speed_gain |r| + delta`` of the port's velocity near the port (``port_speed_gain * capture_radius``
  inside the capture disk), and the yaw rate within ``u_max + delta_w``.

With a moving station everything is relative to the port (position and velocity,
``port``), whose speed must lie within the config's station bound.

For the visual lock, additionally h2, h3, B2, B3 >= 0 at ``theta_v`` (with the same
allowance for the estimate error).

The conditions are on the true state; a heading of any finite size is reduced exactly first.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from shields import delay, margins, qp
from shields.infos import EnvelopeFlag
from slider_gym import kernels
from slider_gym.barriers import WRAP_DIRECT, wrap_heading
from slider_gym.config import SliderConfig


@dataclass(frozen=True)
class Envelope:
    """Where a state stands: ``keepout`` (the keep-out guarantee covers it), ``lock`` (the
    visual-lock guarantee does too), ``reason``, why not (empty when covered), and ``flags``, the same
    reasons as :class:`shields.infos.EnvelopeFlag` bits (``NONE`` when covered; ``shield_envelope`` in the
    shields' infos)."""

    keepout: bool
    lock: bool
    reason: str
    flags: EnvelopeFlag = EnvelopeFlag.NONE


@dataclass(frozen=True)
class VelocitySet:
    """The envelope's velocity set, forward invariant under the shielded plant (:func:`velocity_set`): each inertial
    component of the velocity within ``lam * U_j + delta`` [m/s], and relative to the port within ``lam *
    port_speed_gain * d + delta`` (``d`` [m] the distance to the port; inside the capture disk the capture
    radius); the yaw rate within ``u_max_w + delta_w`` [rad/s]."""

    lam: float
    """The factor [-] on the shield's command box."""
    delta: float
    """What the disturbance, the port's acceleration and the estimate's error add [m/s]."""
    delta_w: float
    """What the disturbance torque adds to the yaw rate [rad/s]."""

    def absolute(self, config: SliderConfig, j: int) -> float:
        """The bound [m/s] on the inertial velocity's component ``j`` (0: x, 1: y)."""
        return self.lam * config.u_max[j] + self.delta

    def relative(self, config: SliderConfig, dist: float) -> float:
        """The per-axis bound [m/s] on the velocity relative to the port, at distance ``dist`` [m] from it."""
        return self.lam * config.port_speed_gain * dist + self.delta

    def yaw_rate(self, config: SliderConfig) -> float:
        """The bound [rad/s] on the yaw rate."""
        return config.u_max[2] + self.delta_w

    def limits(self, config: SliderConfig, dist: float) -> tuple[float, float]:
        """The per-axis half-widths [m/s] of the set relative to the port at distance ``dist`` [m] (the tighter
        of the absolute and the relative bound, for a port at rest; the capture radius inside the disk).
        :func:`shields.certify._vbox` is the same set, compiled, for a moving port."""
        near = self.relative(config, max(dist, config.capture))
        return tuple(min(self.absolute(config, j), near) for j in range(2))


@functools.lru_cache(maxsize=256)
def velocity_set(config: SliderConfig) -> VelocitySet:
    """The smallest velocity set of the envelope's form that the shielded plant keeps (``docs/safety.md``, "The
    velocity set"), or a ``ValueError`` if there is none.

    The shield holds each command within its box at the estimate's distance: ``|u_j - p_j| <= kappa (d + e_r)``
    near the port (``kappa = port_speed_gain``), ``|u_j| <= U_j`` everywhere. Over a period the body velocity
    lags towards the command held in the body frame, so the inertial velocity is
    ``R(phi_t) [(I - K_E) R(psi) u + K_E rdot_0]`` plus the residual's integral, with ``K_E = R E R^T`` (``E`` the
    lag's decay, between ``exp(-gamma_hi c_max t)`` and ``exp(-gamma_lo c_min t)``), ``psi`` the heading error at
    the sample and ``phi_t`` the heading's motion. Per component, with ``m`` and ``s`` the mean and half the
    spread of ``E``'s decays,

        |q_j(t)| <= (1 - m)(kappa (d_0 + e_r) + e_th |u|) + m |q_j(0)| + s |q(0) - (u - p)|
                    + W t |w| + (e_v + A) t,

    and the set's bound shrinks with ``d(t) >= d_0 - sqrt(2) (lam kappa d_0 + delta) t``. With ``(1 - m) / t >= q``
    and ``s / t <= sigma`` over the period, the set is kept if its coefficient of ``d_0`` and its constant both
    hold. For ``c1 = c2`` (``s = 0``; a rotation by ``phi`` moves each component of a vector with per-axis bound
    ``L`` by at most ``L phi (1 + phi / 2)``, so ``e_th |u|`` and ``W t |w|`` take per-axis bounds) the first is
    ``sqrt(2) kappa lam^2 + (W' - q) lam + q (1 + e_th') <= 0``; for ``c1 != c2`` (the rotation bounded by the
    norms) ``sqrt(2) kappa lam^2 + (sqrt(2) (sigma + W) - q) lam + q (1 + sqrt(2) e_th) + sqrt(2) (sigma + W)
    <= 0``. ``lam`` is the smaller root and ``delta`` comes from the constant terms. Far from the port (``|u_j| <=
    U_j``) the same balance without the shrinking term gives a second lower bound on ``lam``. ``W`` is the yaw
    rate's bound, ``u_max_w + delta_w`` with ``delta_w = eps_w / q_w`` from the yaw lag.
    """
    sp = margins.shield_params(config)
    dt = config.dt
    c1, c2, c3 = config.c
    kappa = config.port_speed_gain
    eth, er = sp[margins.P_EPS_TH], sp[margins.P_EPS_R]
    slow = sp[margins.P_GV_LO] * min(c1, c2)
    # (1 - m(t)) / t is smallest at t = dt; m averages the slowest decays the plant can have
    q = (1.0 - 0.5 * (math.exp(-slow * dt) + math.exp(-sp[margins.P_GV_LO] * max(c1, c2) * dt))) / dt
    sigma = 0.0 if c1 == c2 else 0.5 * sp[margins.P_GV_HI] * abs(c1 - c2)
    q_w = -math.expm1(-sp[margins.P_GW_LO] * c3 * dt) / dt
    delta_w = sp[margins.P_ACC_W] / q_w
    w_max = config.u_max[2] + delta_w
    s2 = math.sqrt(2.0)
    pv, pa = sp[margins.P_PORT_V], sp[margins.P_PORT_A]
    e_v = sp[margins.P_CORIOLIS] * w_max * config.max_speed + sp[margins.P_ACC_V]
    u_lo, u_hi = min(config.u_max[:2]), max(config.u_max[:2])
    where = (f"(c = {config.c}, dt = {dt}, port_speed_gain = {kappa}, u_max = {config.u_max}, the declared "
             f"uncertainty)")
    if c1 == c2:
        # a rotation by phi moves each component of a vector with per-axis bound L by at most L phi (1 + phi / 2)
        eth_r, w_r = eth * (1.0 + 0.5 * eth), w_max * (1.0 + 0.5 * w_max * dt)
        a, b, c = s2 * kappa, w_r - q, q * (1.0 + eth_r)
        den_far = q - (u_hi / u_lo) * w_r
        lam_far = q * (1.0 + (u_hi / u_lo) * eth_r) / den_far if den_far > 0.0 else math.inf
        den_of = lambda lam: q - s2 * lam * kappa - w_r  # noqa: E731
        num = (q * kappa * er + q * eth_r * (pv + kappa * er) + w_r * (1.0 + eth_r) * (pv + kappa * er) + e_v + pa)
    else:
        # the lag's decays differ per body axis: K_E = m I + M with |M| <= s; the rotation bounded by the norms
        a, b = s2 * kappa, s2 * (sigma + w_max) - q
        c = q * (1.0 + s2 * eth) + s2 * (sigma + w_max)
        rho = math.hypot(u_lo, u_hi) / u_lo
        den_far = q - rho * (sigma + w_max)
        lam_far = (q * (1.0 + rho * eth) + rho * (sigma + w_max)) / den_far if den_far > 0.0 else math.inf
        den_of = lambda lam: q - s2 * (2.0 * sigma + lam * kappa + w_max)  # noqa: E731
        num = (q * kappa * er + q * eth * (pv + s2 * kappa * er) + s2 * sigma * kappa * er
               + w_max * (2.0 * pv + s2 * kappa * er) + e_v + pa)
    disc = b * b - 4.0 * a * c
    if not (disc >= 0.0 and math.isfinite(lam_far)):
        raise ValueError(f"config rejected: no velocity set of the envelope's form is kept by the lag {where}: the "
                         f"box shrinks towards the port, or the heading turns the velocity, faster than the inner "
                         f"loop pulls it in (lag rate {q:.4g} 1/s over the period, spread {sigma:.4g} 1/s, yaw rate "
                         f"{w_max:.4g} rad/s)")
    lam = max((-b - math.sqrt(disc)) / (2.0 * a), lam_far, 1.0)
    den = den_of(lam)
    if not den > 0.0:
        raise ValueError(f"config rejected: no velocity set of the envelope's form is kept by the lag {where}: near "
                         f"the port the inner loop's pull (lag rate {q:.4g} 1/s over the period) does not exceed "
                         f"what the box's shrinking, the heading's turn (yaw rate {w_max:.4g} rad/s) and the gains' "
                         f"spread ({sigma:.4g} 1/s) take from it, so nothing is left for the disturbance and the "
                         f"estimate's error")
    return VelocitySet(float(lam), float(num / den), float(delta_w))


def allowance_params(sp: np.ndarray) -> np.ndarray:
    """The shield's parameters ``sp`` with the estimate's error bounds widened so that the allowance the
    derived row computes at the TRUE state bounds the sum of the true error's effect and the allowance the
    shield computes at ANY estimate within the error (``docs/safety.md``, "The envelope").

    The shield certifies a set where ``h_hat - dh(x_hat) >= 0``. With ``|h_hat - h| <= dh(x)`` and every
    term of ``dh``, ``dB`` increasing in the errors and in the state's own speeds, ``dh(x_hat)`` is at most
    ``dh`` at ``x`` over the doubled ball: position, heading and yaw-rate errors doubled, and the velocity
    error by ``2 + e_th`` (the estimated inertial velocity's error ``e_v + e_th |v_hat|`` at the estimate,
    with ``|v_hat| <= |v| + e_v``, adds ``e_th e_v``). Then ``dh(x; widened) >= dh(x) + dh(x_hat)``."""
    out = sp.copy()
    eth = sp[margins.P_EPS_TH]
    out[margins.P_EPS_R] = 2.0 * sp[margins.P_EPS_R]
    out[margins.P_EPS_TH] = 2.0 * eth
    out[margins.P_EPS_V] = (2.0 + eth) * sp[margins.P_EPS_V]
    out[margins.P_EPS_W] = 2.0 * sp[margins.P_EPS_W]
    return out


def _certified(kind: int, state: np.ndarray, port: np.ndarray, config: SliderConfig,
               sp_allow: np.ndarray) -> tuple[float, float, bool]:
    """``(h, B, holds)``: the barrier and its second-order form at the true state, and whether both exceed
    the widened allowance (:func:`allowance_params`), so that the shield, from any estimate within the
    declared error, certifies the set at once."""
    box = np.concatenate([-np.asarray(config.u_max, dtype=np.float64), np.asarray(config.u_max, dtype=np.float64)])
    g, diag = np.empty(3), np.empty(8)
    _, h, b, dh, db, ok = margins.derived_row(kind, state, port, config.theta_v, box, sp_allow, g, diag)
    if not ok:
        return h, math.nan, False
    return h, b, bool(h - dh >= 0.0 and b - db >= 0.0)


def envelope(state, config: SliderConfig, port=None, pending=None) -> Envelope:
    """Classify the true 6-state ``state`` against the guarantee's envelope (module docstring);
    ``port`` (4,) is the port's ``(p_x, p_y, v_x, v_y)`` [m, m/s] (default fixed at the origin).

    With an actuation delay of ``d`` periods, ``pending`` (d, 3) are the commands in flight at ``state``
    (default zeros, the environment's at a reset), and the start is covered where, besides the conditions
    above (with the design config's errors, :func:`shields.delay.design_config`), the flight is certified
    (:func:`_flight`)."""
    cover = _envelope(state, config, port)
    if config.uncertainty.delay == 0 or config.margin == 0.0:
        if pending is not None and np.size(pending):
            raise ValueError(f"pending must be empty without an actuation delay, got {pending!r}")
        return cover
    d = config.uncertainty.delay
    p = np.zeros((d, 3)) if pending is None else np.asarray(pending, dtype=np.float64)
    if p.shape != (d, 3) or not np.all(np.isfinite(p)):
        raise ValueError(f"pending must be the {d} commands in flight, finite, shape ({d}, 3), got {pending!r}")
    reason, lock = _flight(np.asarray(state, dtype=np.float64), config,
                           margins.NO_PORT if port is None else np.asarray(port, dtype=np.float64), p)
    if not reason:
        return Envelope(cover.keepout, cover.lock and lock, cover.reason, cover.flags)
    return Envelope(False, False, "; ".join(r for r in (cover.reason, reason) if r), cover.flags | EnvelopeFlag.DELAY)


def _flight(x: np.ndarray, config: SliderConfig, port: np.ndarray, pending: np.ndarray) -> tuple[str, bool]:
    """Whether the commands in flight are certified from the true state ``x`` (``docs/safety.md``, "An actuation
    delay"): ``(reason, lock)``, the reason empty where they are.

    Each pending command must lie in the box and keep the keep-out's row at the model's prediction of the true
    state (within the prediction's error from the true state, which the design config's errors bound), or, for a
    start in the capture disk's set, keep the disk's row at every one of them; and at the prediction after them the
    shield's first projection must certify the keep-out's set (or the disk's), with the allowance for the distance
    from the model's prediction of the true state to the shield's prediction of its estimate. ``lock``: the lock's
    sets too."""
    d = config.uncertainty.delay
    sp = margins.shield_params(config)
    plant = kernels.plant_vector(config)
    umax = np.asarray(config.u_max, dtype=np.float64)
    rows = {}
    for mode, kind in ((qp.KEEPOUT, margins.CARDIOID), (qp.CAPTURE, margins.DISK)):
        xj, held = x.copy(), True
        for j in range(d):
            if j:
                delay.predict_into(x, pending, j, plant, config.dt, config.substeps, umax, xj)
            box, pb, rel = np.empty(6), np.empty(9), np.empty(4)
            qp.mode_box(mode, xj, port, sp, box, pb, rel)
            u = pending[j]
            g, diag = np.empty(3), np.empty(8)
            b, _, _, _, _, ok = margins.derived_row(kind, xj, port, config.theta_v, box, sp, g, diag)
            inside = all(box[k] <= u[k] <= box[3 + k] for k in range(3))
            if not (ok and inside and g[0] * u[0] + g[1] * u[1] + g[2] * u[2] >= b):
                held = False
                break
        rows[mode] = held
    capture_start = (math.hypot(x[0] - port[0], x[1] - port[1]) <= config.capture
                     and _certified(margins.DISK, x, port, config, allowance_params(sp))[2])
    if not (rows[qp.KEEPOUT] or (rows[qp.CAPTURE] and capture_start)):
        return (f"the {d} command(s) in flight do not keep the keep-out's row (nor, from the capture disk, the disk's) "
                f"at the model's prediction", False)
    # the first projection: at the shield's prediction, within (model's prediction error from the true state) +
    # (the design's errors) of the model's prediction from the true state
    xd = np.empty(6)
    delay.predict_into(x, pending, d, plant, config.dt, config.substeps, umax, xd)
    wide = delay.first_projection_config(config)
    sp_allow = allowance_params(margins.shield_params(wide))
    keep = _certified(margins.CARDIOID, xd, port, wide, sp_allow)[2]
    cap = _certified(margins.DISK, xd, port, wide, sp_allow)[2] and math.hypot(xd[0] - port[0], xd[1] - port[1]) \
        <= config.capture
    if not (keep or cap):
        return ("at the prediction after the commands in flight the shield's first projection does not certify the "
                "keep-out's set (nor the disk's)", False)
    lock = keep and all(_certified(k, xd, port, wide, sp_allow)[2] for k in (margins.LOCK_LEFT, margins.LOCK_RIGHT))
    return "", lock


def _envelope(state, config: SliderConfig, port=None) -> Envelope:
    x = np.asarray(state, dtype=np.float64)
    if x.shape != (6,) or not np.all(np.isfinite(x)):
        raise ValueError(f"state must be 6 finite numbers, got {state!r}")
    if abs(x[2]) > WRAP_DIRECT:  # the same pose, with a heading the rows can advance within the period
        x = x.copy()
        x[2] = wrap_heading(x[2])
    pt = margins.NO_PORT if port is None else np.asarray(port, dtype=np.float64)
    if pt.shape != (4,) or not np.all(np.isfinite(pt)):
        raise ValueError(f"port must be 4 finite numbers (p_x, p_y, v_x, v_y), got {port!r}")
    if config.margin == 0.0:
        return Envelope(False, False, "margin=0 is the paper's plain QP, which certifies nothing on the sampled plant",
                        EnvelopeFlag.PLAIN_QP)
    sp = margins.shield_params(config)
    if math.hypot(pt[2], pt[3]) > sp[margins.P_PORT_V] * (1.0 + 1e-9):
        return Envelope(False, False, f"the port moves at {math.hypot(pt[2], pt[3]):.3g} m/s, faster than the config "
                                      f"declares ({sp[margins.P_PORT_V]:.3g} m/s)", EnvelopeFlag.PORT_TOO_FAST)
    dist = math.hypot(x[0] - pt[0], x[1] - pt[1])
    inside = dist <= config.capture
    sp_allow = allowance_params(sp)
    h1, b1, keep_region = _certified(margins.CARDIOID, x, pt, config, sp_allow)
    hd, bd, capture_region = _certified(margins.DISK, x, pt, config, sp_allow)
    capture_region = capture_region and inside
    c, s = math.cos(x[2]), math.sin(x[2])
    rd = (c * x[3] - s * x[4] - pt[2], s * x[3] + c * x[4] - pt[3])  # relative to the port
    ad = (c * x[3] - s * x[4], s * x[3] + c * x[4])
    reasons, flags = [], EnvelopeFlag.NONE
    if not (keep_region or capture_region):
        flags |= EnvelopeFlag.KEEPOUT_SET
        reasons.append(f"h1 = {h1:.3g}, B1 = {b1:.3g}" + (f", h_d = {hd:.3g}, B_d = {bd:.3g}" if inside else "")
                       + ": outside the keep-out's safe set (with the estimate's error), or moving into it faster "
                         "than the lag allows")
    try:
        vs = velocity_set(config)
    except ValueError as exc:
        return Envelope(False, False, str(exc), flags | EnvelopeFlag.SPEED)
    lim = vs.relative(config, config.capture if capture_region else dist)
    for j, name in ((0, "vbar_x"), (1, "vbar_y")):
        top = vs.absolute(config, j)
        if abs(ad[j]) > top:
            flags |= EnvelopeFlag.SPEED
            reasons.append(f"|{name}| = {abs(ad[j]):.3g} m/s exceeds the velocity set's {top:.3g} m/s ({vs.lam:.4g} "
                           f"u_max + {vs.delta:.3g})")
        if abs(rd[j]) > lim:
            flags |= EnvelopeFlag.PORT_SPEED
            reasons.append(f"|{name}| relative to the port = {abs(rd[j]):.3g} m/s exceeds the velocity set there "
                           f"({lim:.3g} m/s: {vs.lam:.4g} times the port speed limit, + {vs.delta:.3g})")
    top_w = vs.yaw_rate(config)
    if abs(x[5]) > top_w:
        flags |= EnvelopeFlag.YAW_RATE
        reasons.append(f"|w_z| = {abs(x[5]):.3g} rad/s exceeds the velocity set's {top_w:.3g} rad/s (u_max + "
                       f"{vs.delta_w:.3g})")
    keepout = not reasons
    lock = keepout and all(_certified(k, x, pt, config, sp_allow)[2] for k in (margins.LOCK_LEFT, margins.LOCK_RIGHT))
    return Envelope(keepout, lock, "; ".join(reasons), flags)


def in_envelope(state, config: SliderConfig, port=None) -> bool:
    """Whether the keep-out guarantee covers the true 6-state ``state`` (:func:`envelope`)."""
    return envelope(state, config, port).keepout


def lock_time_bound(config: SliderConfig, h_bar: float, b_bar: float, allowance: float = 0.0) -> float:
    """How long [s] the lock mode can take to certify the visual lock (``docs/safety.md``, "The visual lock
    mode, and how long it takes").

    ``h_bar`` and ``b_bar`` [rad] are the smaller of the true ``h2, h3`` and of ``B2, B3`` at ``theta_v_bar``
    at the start. If from then on the Slider stays outside the capture disk and every period is ``optimal``
    in the keep-out mode (the lock rows at ``theta_v_bar`` hard), then by the returned time the true ``h2, h3,
    B2, B3`` at ``theta_v`` are all at least ``allowance`` (the envelope's allowance on them,
    :func:`allowance_params`, lets the estimate certify it): each exceeds its value at ``theta_v_bar`` by
    ``delta = theta_v - theta_v_bar``, and

    - the rows keep ``dB/dt >= -k alpha(B)`` with ``k`` the smaller lock gain, so ``B(t) >= -beta(t)`` with
      ``beta(t) = |B_0| exp(-k t)`` (linear ``alpha``) or ``|B_0| / sqrt(1 + 2 k B_0^2 t)`` (cubic);
    - ``dh/dt = c_hat (B - h)`` (Lemma 1's identity), so splitting its solution's integral at ``t / 2``,
      ``h(t) >= -|h_0| exp(-c_hat t) - |B_0| exp(-c_hat t / 2) - beta(t / 2)``;

    both bounds increase with ``t``, and the time is where both reach ``allowance - delta`` (0 if they start
    there). ``inf`` if ``allowance >= delta``.
    """
    delta = config.theta_v - config.theta_v_bar - allowance
    if not delta > 0.0:
        return math.inf
    if not (math.isfinite(h_bar) and math.isfinite(b_bar)):
        raise ValueError(f"h_bar and b_bar must be finite, got {h_bar!r} and {b_bar!r}")
    k = min(config.k[1], config.k[2])
    c_hat = float(margins.shield_params(config)[margins.P_CHAT])
    h0, b0 = max(0.0, -h_bar), max(0.0, -b_bar)
    cubic = config.alpha == "cubic"

    def beta(t):
        return b0 / math.sqrt(1.0 + 2.0 * k * b0 * b0 * t) if cubic else b0 * math.exp(-k * t)

    def deficit(t):  # the larger of the two bounds' distances below zero
        return max(beta(t), h0 * math.exp(-c_hat * t) + b0 * math.exp(-0.5 * c_hat * t) + beta(0.5 * t))

    if deficit(0.0) <= delta:
        return 0.0
    hi = 1.0
    while deficit(hi) > delta:
        hi *= 2.0
    lo = 0.0
    for _ in range(200):  # bisection of a decreasing function, to a relative 1e-12
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if deficit(mid) > delta else (lo, mid)
        if hi - lo <= 1e-12 * hi:
            break
    return hi

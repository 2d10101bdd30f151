"""The envelope: the states from which the shield's guarantee holds (``docs/safety.md``, "The envelope").

For the keep-out (with ``margin >= 1``; ``margin = 0``, the paper's plain QP,
certifies nothing on the sampled plant):

- h1 >= 0 and its second-order form B1 = h1 + grad h1 . qdot / c_hat >= 0 (the
  stopping point, roughly, is outside the keep-out too), or, inside the capture
  disk, the disk's h_d >= 0 and B_d >= 0;
- the velocity within the box the shield confines its command to there: each
  inertial component within ``u_max`` and within ``port_speed_gain * |r|`` near the
  port (``port_speed_gain * capture_radius`` inside the capture disk), and the yaw
  rate within ``u_max``.

For the visual lock, additionally h2, h3, B2, B3 >= 0 at ``theta_v``.

The conditions are on the true state: the declared estimate error is the
shield's concern, not the envelope's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shields import margins
from slider_gym.config import SliderConfig


@dataclass(frozen=True)
class Envelope:
    """Where a state stands: ``keepout`` (the keep-out guarantee covers it), ``lock`` (the
    visual-lock guarantee does too), and ``reason``, why not (empty when covered)."""

    keepout: bool
    lock: bool
    reason: str


def _second_order(kind: int, state: np.ndarray, config: SliderConfig, sp: np.ndarray) -> tuple[float, float]:
    loc = np.empty(7)
    if not margins.barrier_local(kind, state[0], state[1], state[2], config.a, config.theta_v, config.capture, loc):
        return math.nan, math.nan
    c, s = math.cos(state[2]), math.sin(state[2])
    rdx, rdy = c * state[3] - s * state[4], s * state[3] + c * state[4]
    return loc[0], loc[0] + (loc[1] * rdx + loc[2] * rdy + loc[3] * state[5]) / sp[margins.P_CHAT]


def envelope(state, config: SliderConfig) -> Envelope:
    """Classify the true 6-state ``state`` against the guarantee's envelope (module docstring)."""
    x = np.asarray(state, dtype=np.float64)
    if x.shape != (6,) or not np.all(np.isfinite(x)):
        raise ValueError(f"state must be 6 finite numbers, got {state!r}")
    if config.margin == 0.0:
        return Envelope(False, False, "margin=0 is the paper's plain QP, which certifies nothing on the sampled plant")
    sp = margins.shield_params(config)
    dist = math.hypot(x[0], x[1])
    inside = dist <= config.capture
    h1, b1 = _second_order(margins.CARDIOID, x, config, sp)
    hd, bd = _second_order(margins.DISK, x, config, sp)
    keep_region = h1 >= 0.0 and b1 >= 0.0
    capture_region = inside and hd >= 0.0 and bd >= 0.0
    c, s = math.cos(x[2]), math.sin(x[2])
    rd = (c * x[3] - s * x[4], s * x[3] + c * x[4])
    reasons = []
    if not (keep_region or capture_region):
        reasons.append(f"h1 = {h1:.3g}, B1 = {b1:.3g}" + (f", h_d = {hd:.3g}, B_d = {bd:.3g}" if inside else "")
                       + ": outside the keep-out's safe set or moving into it faster than the lag allows")
    lim = config.port_speed_gain * (config.capture if capture_region else dist)
    for j, name in ((0, "vbar_x"), (1, "vbar_y")):
        bound = min(config.u_max[j], lim)
        if abs(rd[j]) > bound:
            reasons.append(f"|{name}| = {abs(rd[j]):.3g} m/s exceeds the box there ({bound:.3g} m/s)")
    if abs(x[5]) > config.u_max[2]:
        reasons.append(f"|w_z| = {abs(x[5]):.3g} rad/s exceeds u_max ({config.u_max[2]:.3g})")
    keepout = not reasons
    lock = False
    if keepout:
        vals = [_second_order(k, x, config, sp) for k in (margins.LOCK_LEFT, margins.LOCK_RIGHT)]
        lock = all(v >= 0.0 for pair in vals for v in pair)
    return Envelope(keepout, lock, "; ".join(reasons))


def in_envelope(state, config: SliderConfig) -> bool:
    """Whether the keep-out guarantee covers the true 6-state ``state`` (:func:`envelope`)."""
    return envelope(state, config).keepout

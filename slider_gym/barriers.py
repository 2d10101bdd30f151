"""The three barrier functions of the paper and their analytic gradients.

All functions here are pure. They take states whose last axis holds at least
``(r_x [m], r_y [m], theta [rad])`` (a 6-state works too, the velocities are
ignored) and broadcast over any leading axes.

- ``h1`` (equation ``barrier_1``), the cardioid keep-out, in [m^4]:
  ``h1 = r^4 + 4 a r_x r^2 - 4 a^2 r_y^2``, ``r^2 = r_x^2 + r_y^2``. The keep-out is
  ``h1 < 0``; its boundary is the cardioid ``r = 2a(1 - cos(phi))``, which reaches
  ``(-4a, 0)`` behind the station, crosses ``(0, +-2a)``, and has its cusp (the
  approach funnel) at the port, the origin, opening towards ``+x``.
- ``h2``, ``h3`` (equations ``barrier_2``, ``barrier_3``), the visual lock, in [rad]:
  ``h2 = theta_v + wrap(psi - theta)``, ``h3 = theta_v - wrap(psi - theta)`` with
  ``psi = atan2(-r_y, -r_x)`` the bearing from the Slider to the port and
  ``wrap`` onto ``[-pi, pi)`` (docs/errata.md, points 4 and 5). Both are >= 0 exactly when
  the port is within ``theta_v`` of the heading.

Any finite heading is reduced exactly (:func:`wrap_heading`): up to
:data:`WRAP_DIRECT` rad by the plain formula ``x - 2 pi floor((x + pi) / 2 pi)``,
beyond it modulo the true 2 pi, as the plant's ``cos`` and ``sin`` reduce it (a
float ``2 pi`` is off by 2.4e-16, which at 1e17 rad is off by radians).

Gradients are taken over ``(r_x, r_y, theta)`` (docs/errata.md, point 2 gives the
corrected cardioid gradient):

- ``dh1 = (4 r^2 r_x + 4 a r^2 + 8 a r_x^2, 4 r^2 r_y + 8 a r_x r_y - 8 a^2 r_y, 0)``
  [m^3, m^3, m^4/rad];
- ``dh2 = (-r_y / r^2, r_x / r^2, -1)`` [rad/m, rad/m, -], ``dh3 = -dh2`` except
  ``dh3/dtheta = +1``.

At ``r = 0`` the bearing is undefined. There ``psi`` is taken as 0 and the
position part of ``dh2``, ``dh3`` as 0; the shield never uses the visual-lock
rows inside its capture radius.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TWO_PI = 2.0 * math.pi
WRAP_DIRECT = 64.0
"""Headings [rad] up to this size are wrapped by ``x - 2 pi floor((x + pi) / 2 pi)`` (within 1e-14 rad of the
exact reduction; the arithmetic of every heading an episode reaches); larger ones are reduced modulo the true
2 pi (:func:`wrap_heading`)."""


@njit(cache=True, inline="always")
def _wrap(x):
    if -WRAP_DIRECT <= x <= WRAP_DIRECT:
        return x - TWO_PI * math.floor((x + math.pi) / TWO_PI)
    return _reduce(x)


@njit(cache=True, inline="always")
def _reduce(x):
    # atan2 of libm's sin and cos, which reduce their argument modulo the true 2 pi for any finite x
    r = math.atan2(math.sin(x), math.cos(x))
    return -math.pi if r >= math.pi else r


@njit(cache=True, inline="always")
def wrap_heading(x):
    """A finite heading ``x`` [rad] wrapped onto ``[-pi, pi)``, exactly for any size (module docstring); NaN for
    a non-finite one."""
    return _wrap(x)


@njit(cache=True, inline="always")
def angle_diff(a, b):
    """``wrap(a - b)`` [rad] for any finite angles ``a``, ``b``: one larger than :data:`WRAP_DIRECT` is reduced
    first (:func:`wrap_heading`), since ``a - b`` would round the other away."""
    if not -WRAP_DIRECT <= a <= WRAP_DIRECT:
        a = _reduce(a)
    if not -WRAP_DIRECT <= b <= WRAP_DIRECT:
        b = _reduce(b)
    return _wrap(a - b)


@njit(cache=True, inline="always")
def barrier_kernel(rx, ry, th, a, theta_v):
    """Scalar core: ``(h1, h2, h3, dh1/drx, dh1/dry, dpsi/drx, dpsi/dry, e)``.

    ``e = wrap(psi - theta)`` [rad] is the bearing error; ``dh2 = (dpsi/drx,
    dpsi/dry, -1)`` and ``dh3 = (-dpsi/drx, -dpsi/dry, +1)``. This is the only place
    the barrier formulas are written; every other function calls it.
    """
    r2 = rx * rx + ry * ry
    h1 = r2 * r2 + 4.0 * a * rx * r2 - 4.0 * a * a * ry * ry
    g1x = 4.0 * r2 * rx + 4.0 * a * r2 + 8.0 * a * rx * rx
    g1y = 4.0 * r2 * ry + 8.0 * a * rx * ry - 8.0 * a * a * ry
    if r2 > 0.0:
        psi = math.atan2(-ry, -rx)
        px = -ry / r2
        py = rx / r2
    else:
        psi = 0.0
        px = 0.0
        py = 0.0
    e = angle_diff(psi, th)
    return h1, theta_v + e, theta_v - e, g1x, g1y, px, py, e


@njit(cache=True, inline="always")
def outside_capture(rx, ry, capture):
    """Whether ``(rx, ry)`` [m], relative to the port, is outside the capture radius ``capture`` [m]."""
    return rx * rx + ry * ry > capture * capture


@njit(cache=True, inline="always")
def keepout_violated(h1, rx, ry, capture):
    """Whether ``h1`` [m^4] at ``(rx, ry)`` [m] is a violation of the keep-out: ``h1 < 0``
    outside the capture radius ``capture`` [m].

    This is the one definition of a violation: the environment's ``collided`` flag
    and its penalty, its ``info["cost"]``, and the violation count of
    :mod:`experiments.metrics` (through :func:`keepout_masks`) use it.
    Inside the capture radius the port is being reached (the docking zone), and the
    keep-out does not count. A NaN ``h1`` counts as a violation.
    """
    return not (h1 >= 0.0) and outside_capture(rx, ry, capture)


@njit(cache=True)
def _keepout_loop(h1, rx, ry, capture, outside, violated):
    for i in range(h1.shape[0]):
        outside[i] = outside_capture(rx[i], ry[i], capture)
        violated[i] = keepout_violated(h1[i], rx[i], ry[i], capture)


def keepout_masks(h1, rx, ry, capture: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`outside_capture` and :func:`keepout_violated` over arrays: ``(outside, violated)``, (N,) bool each.

    Parameters
    ----------
    h1 : (N,) float
        The cardioid barrier [m^4] at each state.
    rx, ry : (N,) float
        The positions relative to the port [m].
    capture : float
        The capture radius [m].
    """
    h1, rx, ry = (np.ascontiguousarray(v, dtype=np.float64) for v in (h1, rx, ry))
    if not h1.shape == rx.shape == ry.shape or h1.ndim != 1:
        raise ValueError(f"h1, rx, ry must be 1-D of one length, got shapes {h1.shape}, {rx.shape}, {ry.shape}")
    outside, violated = np.empty(h1.shape, dtype=np.bool_), np.empty(h1.shape, dtype=np.bool_)
    _keepout_loop(h1, rx, ry, float(capture), outside, violated)
    return outside, violated


@njit(cache=True)
def _values_loop(x, a, theta_v, out):
    for i in range(x.shape[0]):
        h1, h2, h3, _, _, _, _, _ = barrier_kernel(x[i, 0], x[i, 1], x[i, 2], a, theta_v)
        out[i, 0] = h1
        out[i, 1] = h2
        out[i, 2] = h3


@njit(cache=True)
def _jacobian_loop(x, a, theta_v, out):
    for i in range(x.shape[0]):
        _, _, _, g1x, g1y, px, py, _ = barrier_kernel(x[i, 0], x[i, 1], x[i, 2], a, theta_v)
        out[i, 0, 0] = g1x
        out[i, 0, 1] = g1y
        out[i, 0, 2] = 0.0
        out[i, 1, 0] = px
        out[i, 1, 1] = py
        out[i, 1, 2] = -1.0
        out[i, 2, 0] = -px
        out[i, 2, 1] = -py
        out[i, 2, 2] = 1.0


def _as_states(states) -> tuple[np.ndarray, tuple[int, ...]]:
    x = np.asarray(states, dtype=np.float64)
    if x.ndim == 0 or x.shape[-1] < 3:
        raise ValueError(f"states must have a last axis of length >= 3 (r_x, r_y, theta), got shape {x.shape}")
    lead = x.shape[:-1]
    return np.ascontiguousarray(x[..., :3].reshape(-1, 3)), lead


def wrap_angle(x):
    """Wrap angles [rad] onto ``[-pi, pi)``, exactly for any finite size (:func:`wrap_heading`)."""
    x = np.asarray(x, dtype=np.float64)
    out = x - TWO_PI * np.floor((x + np.pi) / TWO_PI)
    big = ~(np.abs(x) <= WRAP_DIRECT) & np.isfinite(x)
    if np.any(big):
        out = np.array(out)
        r = np.arctan2(np.sin(x[big]), np.cos(x[big]))
        out[big] = np.where(r >= np.pi, -np.pi, r)
        return out[()] if out.ndim == 0 else out
    return out


def barrier_values(states, a: float, theta_v: float) -> np.ndarray:
    """``(h1 [m^4], h2 [rad], h3 [rad])`` at each state; shape ``(..., 3)``.

    Parameters
    ----------
    states : array_like, shape (..., >=3)
        ``(r_x [m], r_y [m], theta [rad], ...)``.
    a : float
        Cardioid size [m].
    theta_v : float
        Half-angle of the field of view [rad].
    """
    x, lead = _as_states(states)
    out = np.empty((x.shape[0], 3))
    _values_loop(x, float(a), float(theta_v), out)
    return out.reshape(*lead, 3)


def barrier_jacobian(states, a: float, theta_v: float = 0.0) -> np.ndarray:
    """Gradients of ``(h1, h2, h3)`` over ``(r_x, r_y, theta)``; shape ``(..., 3, 3)``.

    Row ``i`` is ``grad h_{i+1}``. Units: row 0 [m^3, m^3, m^4/rad], rows 1-2
    [rad/m, rad/m, -]. ``theta_v`` does not enter the gradients.
    """
    x, lead = _as_states(states)
    out = np.empty((x.shape[0], 3, 3))
    _jacobian_loop(x, float(a), float(theta_v), out)
    return out.reshape(*lead, 3, 3)


def cardioid(states, a: float) -> np.ndarray:
    """The cardioid barrier ``h1`` [m^4] at each state; shape ``(...)``."""
    return barrier_values(states, a, 0.1)[..., 0]


def visual_lock(states, theta_v: float) -> np.ndarray:
    """The visual-lock barriers ``(h2, h3)`` [rad] at each state; shape ``(..., 2)``."""
    return barrier_values(states, 1.0, theta_v)[..., 1:]


def bearing_error(states) -> np.ndarray:
    """``wrap(psi - theta)`` [rad]: where the port is, relative to the heading."""
    return barrier_values(states, 1.0, 0.0)[..., 1]

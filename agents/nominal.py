"""The paper's linear nominal controller (section "Quadratic programs for minimally invasive safety")."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from agents.base import as_batch
from slider_gym.barriers import WRAP_DIRECT, wrap_angle


def nominal_command(state, p=(0.15, 0.15, 0.15), port_velocity=None) -> np.ndarray:
    """``u_nom = [-p1 r_x, -p2 r_y, -p3 wrap(theta - pi)]``, an inertial velocity command.

    With ``port_velocity`` (a moving station), the tracking feed-forward
    ``u_nom + (pdot_x, pdot_y, 0)``: the Slider moves with the port and closes the gap
    on top of it, ``r`` being the position relative to the port.

    Parameters
    ----------
    state : array_like, shape (..., >=3)
        ``(r_x [m], r_y [m], theta [rad], ...)``, relative to the port.
    p : 3 floats
        Gains [1/s]; the paper uses 0.15.
    port_velocity : array_like, shape (..., 2), optional
        The port's inertial velocity ``pdot`` [m/s].

    Returns
    -------
    ndarray, shape (..., 3)
        ``(vbar_x [m/s], vbar_y [m/s], w_z [rad/s])``. It drives the Slider
        exponentially to the port with heading pi, with no regard for safety: the
        straight line it follows crosses the cardioid near the cusp. It is not
        clipped to U (the environment clips, the shield projects).
    """
    s = np.asarray(state, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64)
    th = s[..., 2]
    th = np.where(np.abs(th) <= WRAP_DIRECT, th, wrap_angle(th))  # a huge heading minus pi would round
    u = np.stack([-p[0] * s[..., 0], -p[1] * s[..., 1], -p[2] * wrap_angle(th - math.pi)], axis=-1)
    if port_velocity is not None:
        pv = np.asarray(port_velocity, dtype=np.float64)
        moving = np.any(pv != 0.0, axis=-1)
        u[..., :2] = np.where(moving[..., None], u[..., :2] + pv, u[..., :2])
    return u


class NominalController:
    """:func:`nominal_command` behind Stable-Baselines3's ``predict``.

    It needs the exact state relative to the port and the port's velocity (for the
    tracking feed-forward of a moving station): give it observations from
    :class:`slider_gym.wrappers.ExactState` with ``port=True`` (``observation_kind =
    "state_port"``, 8 entries). Given the 6-state alone it acts without feed-forward.
    """

    observation_kind = "state_port"
    action_kind = "physical"
    hold = 1
    name = "nominal"

    def __init__(self, p=(0.15, 0.15, 0.15)):
        p = np.broadcast_to(np.asarray(p, dtype=np.float64), (3,)).copy()
        if not np.all(p > 0) or not np.all(np.isfinite(p)):
            raise ValueError(f"nominal gains p must be positive and finite, got {p.tolist()}")
        self.p = p

    def predict(self, observation, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        raw = np.asarray(observation)
        width = 8 if raw.shape[-1:] == (8,) else 6
        obs, single = as_batch(observation, width, "NominalController")
        u = nominal_command(obs, self.p, obs[:, 6:8] if width == 8 else None)
        return (u[0] if single else u), state

    def predict_rows(self, observations) -> np.ndarray:
        """:meth:`predict` for a batch (N, 6) or (N, 8): row i is, bit for bit, what :meth:`predict` gives for
        row i alone (the command is elementwise in the state)."""
        return self.predict(observations)[0]

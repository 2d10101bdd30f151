"""The paper's linear nominal controller (section "Quadratic programs for minimally invasive safety")."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from agents.base import as_batch
from slider_gym.barriers import wrap_angle


def nominal_command(state, p=(0.15, 0.15, 0.15)) -> np.ndarray:
    """``u_nom = [-p1 r_x, -p2 r_y, -p3 wrap(theta - pi)]``, an inertial velocity command.

    Parameters
    ----------
    state : array_like, shape (..., >=3)
        ``(r_x [m], r_y [m], theta [rad], ...)``.
    p : 3 floats
        Gains [1/s]; the paper uses 0.15.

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
    return np.stack([-p[0] * s[..., 0], -p[1] * s[..., 1], -p[2] * wrap_angle(s[..., 2] - math.pi)], axis=-1)


class NominalController:
    """:func:`nominal_command` behind Stable-Baselines3's ``predict``.

    It needs the exact state: give it observations from
    :class:`slider_gym.wrappers.ExactState` (``observation_kind = "state"``).
    """

    observation_kind = "state"
    action_kind = "physical"
    hold = 1
    name = "nominal"

    def __init__(self, p=(0.15, 0.15, 0.15)):
        p = np.broadcast_to(np.asarray(p, dtype=np.float64), (3,)).copy()
        if not np.all(p > 0) or not np.all(np.isfinite(p)):
            raise ValueError(f"nominal gains p must be positive and finite, got {p.tolist()}")
        self.p = p

    def predict(self, observation, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        obs, single = as_batch(observation, 6, "NominalController")
        u = nominal_command(obs, self.p)
        return (u[0] if single else u), state

    def predict_rows(self, observations) -> np.ndarray:
        """:meth:`predict` for a batch (N, 6): row i is, bit for bit, what :meth:`predict` gives for row i
        alone (the command is elementwise in the state)."""
        return self.predict(observations)[0]

"""The paper's two simulation studies (section "Simulation results"), reproduced.

Both use the paper's parameters (the defaults of :class:`SliderConfig`: a = 0.75 m,
theta_v = pi/15, m = 4.82 kg, I_zz = 0.11 kg m^2, U = [-0.5, 0.5]^3, c_i = 20,
100 Hz) and its linear nominal controller (p_i = 0.15), filtered by the shield.
The paper does not print its initial states; these are ours:

- Case 1 ("Stationary_Docking"): start at (-1.0, 2.6) m, above the station,
  heading 0.1 rad off the bearing to the port (the port in view), at rest.
- Case 2 ("Attractivity_Docking"): start at (2.5, 1.0) m with heading 1.0 rad,
  so the port is 2.5 rad out of view; the shield's finite-time lock mode
  (theta_v_bar) brings it into view.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.nominal import NominalController
from slider_gym.barriers import bearing_error
from slider_gym.dynamics import inertial_velocity
from experiments.rollout import Episode, make_agent_env, run_episode
from slider_gym.config import SliderConfig


def _case1_state() -> np.ndarray:
    s = np.array([-1.0, 2.6, 0.0, 0.0, 0.0, 0.0])
    s[2] = float(bearing_error(s)) + 0.1
    return s


CASES = {
    1: ("Stationary_Docking", "invariance of safety and visual lock, port in view at the start", _case1_state()),
    2: ("Attractivity_Docking", "finite-time convergence to the visual lock, port out of view at the start",
        np.array([2.5, 1.0, 1.0, 0.0, 0.0, 0.0])),
}


@dataclass
class CaseResult:
    """A reproduced study: the episode plus what the paper's panels show.

    ``t`` (T + 1,) times [s]; ``commanded`` (T, 3) the shield's inertial commands;
    ``tracked`` (T + 1, 3) the plant's inertial velocity; ``lock_time`` the first
    time the port is within theta_v (0 if it starts in view).
    """

    case: int
    name: str
    description: str
    episode: Episode
    t: np.ndarray
    commanded: np.ndarray
    tracked: np.ndarray
    lock_time: float
    initial_state: np.ndarray
    config: SliderConfig


def run_case(case: int, backend: str = "fast") -> CaseResult:
    """Run study ``case`` (1 or 2) with the shielded nominal controller."""
    if case not in CASES:
        raise ValueError(f"unknown case {case!r}; the paper has cases {sorted(CASES)}")
    name, description, x0 = CASES[case]
    agent = NominalController()
    env = make_agent_env(agent, shield=True, backend=backend)
    ep = run_episode(env, agent, options={"state": x0})
    config = env.unwrapped.config
    dt = config.dt
    t = dt * np.arange(ep.states.shape[0])
    tracked = np.array([inertial_velocity(s) for s in ep.states])
    lock = np.minimum(ep.h[:, 1], ep.h[:, 2]) >= 0.0
    lock_time = float(t[np.argmax(lock)]) if lock.any() else float("nan")
    return CaseResult(case, name, description, ep, t, ep.u_applied, tracked, lock_time, x0.copy(), config)

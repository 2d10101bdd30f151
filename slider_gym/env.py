"""SliderDock-v0: the Slider floating platform docking onto a fixed port."""

from __future__ import annotations

import math
from typing import Any, Mapping

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from slider_gym.barriers import barrier_kernel
from slider_gym.config import SliderConfig
from slider_gym.dynamics import propagate

_OBS_HIGH = np.array([np.inf, np.inf, 1.0, 1.0, np.inf, np.inf, np.inf, np.pi], dtype=np.float32)


def validate_state(state, a: float) -> np.ndarray:
    """Return ``state`` as a float64 (6,) copy, or raise ``ValueError`` naming what is wrong.

    A state must have shape (6,), be finite, and lie outside the keep-out (h1 >= 0).
    """
    try:
        s = np.array(state, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"state must be 6 numbers (r_x, r_y, theta, v_x, v_y, w_z), got {state!r}") from exc
    if s.shape != (6,):
        raise ValueError(f"state must have shape (6,) = (r_x, r_y, theta, v_x, v_y, w_z), got shape {s.shape}")
    if not np.all(np.isfinite(s)):
        raise ValueError(f"state must be finite, got {s.tolist()}")
    h1 = barrier_kernel(s[0], s[1], s[2], a, 0.1)[0]
    if h1 < 0.0:
        raise ValueError(
            f"state {s.tolist()} is inside the cardioid keep-out zone (h1 = {h1:.6g} < 0, a = {a})"
        )
    return s


class SliderDockEnv(gym.Env):
    r"""
    ## Description

    The Slider is a planar floating platform, a rigid body on an air-bearing table
    with body-frame thrusters (Saradagi et al., "Safe Autonomous Docking Maneuvers
    for a Floating Platform based on Input Sharing Control Barrier Functions",
    arXiv 2209.06618). It must dock onto a port fixed at the origin, arriving with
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
    NaN or infinite action, or one of the wrong shape, raises `ValueError` and
    leaves the state unchanged.

    ## Observation Space

    `Box((8,), float32)`, chosen for learning. The exact float64 6-state
    `(r_x, r_y, theta, v_x, v_y, w_z)` (body-frame velocities, heading not
    wrapped) is `env.unwrapped.state` and `info["state"]`.

    | Num | Observation                           | Min  | Max | Unit  |
    |-----|---------------------------------------|------|-----|-------|
    | 0   | `r_x`, position                       | -Inf | Inf | m     |
    | 1   | `r_y`, position                       | -Inf | Inf | m     |
    | 2   | `cos(theta)`                          | -1   | 1   | -     |
    | 3   | `sin(theta)`                          | -1   | 1   | -     |
    | 4   | `vbar_x`, inertial velocity           | -Inf | Inf | m/s   |
    | 5   | `vbar_y`, inertial velocity           | -Inf | Inf | m/s   |
    | 6   | `w_z`, yaw rate                       | -Inf | Inf | rad/s |
    | 7   | `wrap(psi - theta)`, port bearing     | -pi  | pi  | rad   |

    ## Rewards

    With `d` the distance to the port [m] and `e = |wrap(theta - pi)|` the heading
    error [rad], the potential `Phi = -(reward_progress * d + reward_heading * e)`
    gives a shaping term `Phi(s') - Phi(s)` each step (potential-based, so it does
    not change the optimal policy). On top of it, each step costs `reward_time`,
    and `reward_lock` more while the port is out of view; docking earns
    `reward_dock` and a collision (h1 < 0) costs `reward_collision`. Defaults:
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
    inside the keep-out, not finite or not of shape (6,) raises `ValueError`.

    ## Episode End

    - Termination, docked: `d <= dock_radius` (0.05 m), `|wrap(theta - pi)| <=
      dock_heading_tol` (0.05 rad) and linear speed `<= dock_speed_tol` (0.05 m/s).
    - Termination, collision: `h1 < 0`, when `terminate_on_collision` (default True).
      Set it to False to keep counting violations.
    - Truncation: 6000 steps (60 s of simulated time at the default `dt`), set at
      registration.

    A lost visual lock does not end the episode; it is reported in `info`.

    ## Info

    Every `reset` and `step` returns the same keys: `state` (float64 (6,)), `time`
    [s] (control periods x `dt`), `h` (`(h1, h2, h3)` at the new state), `violation`
    (bool (3,), `h < 0`), `locked` (`h2 >= 0 and h3 >= 0`), `docked`, `is_success`
    (the same as `docked`, under the name SB3's and rl-zoo3's success rates read at
    the end of an episode), `collided`, `action_clipped`, and `action` (the float64
    command actually applied, after clipping).

    ## Arguments

    ```python
    import gymnasium as gym
    import slider_gym
    env = gym.make("SliderDock-v0", render_mode="rgb_array", start_view="any")
    ```

    `render_mode` is `None`, `"rgb_array"` or `"human"`. Any field of
    `slider_gym.SliderConfig` may be passed as a keyword, or a whole config as
    `config=` (a `SliderConfig` or a mapping of its fields, so that
    `gym.make(env.spec)` round-trips through the spec's JSON); unknown keywords raise
    `ValueError`.

    ## Version History

    - v0: initial version.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 30}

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
        high = np.array(config.u_max, dtype=np.float32)
        self.action_space = spaces.Box(-high, high, dtype=np.float32)
        self.observation_space = spaces.Box(-_OBS_HIGH, _OBS_HIGH, dtype=np.float32)

        self._params = config.plant_params
        self._u_lo = -np.array(config.u_max, dtype=np.float64)
        self._u_hi = np.array(config.u_max, dtype=np.float64)
        self.state: np.ndarray | None = None
        self.steps = 0
        self._trail: list[tuple[float, float]] = []
        self._renderer = None

    @property
    def time(self) -> float:
        """Simulated time since the reset [s]: control periods x dt (not a running sum)."""
        return self.steps * self.config.dt

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"state"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; the only option is 'state'")
        if "state" in options:
            self.state = validate_state(options["state"], self.config.a)
        else:
            self.state = self._sample_start()
        self.steps = 0
        self._trail = [(self.state[0], self.state[1])]
        h, locked, bearing, _ = self._barriers(self.state)
        info = self._info(h, locked, docked=False, collided=False, clipped=False, action=np.zeros(3))
        if self.render_mode == "human":
            self.render()
        return self._observation(self.state, bearing), info

    def step(self, action):
        if self.state is None:
            raise gym.error.ResetNeeded("SliderDock-v0: call reset() before step()")
        u = self._check_action(action)
        clipped = np.clip(u, self._u_lo, self._u_hi)
        was_clipped = bool(np.any(clipped != u))
        cfg = self.config

        prev = self.state
        new = propagate(prev, clipped, cfg.dt, cfg.substeps, self._params)
        self.state = new
        self.steps += 1
        if self.render_mode is not None:
            self._trail.append((new[0], new[1]))

        h, locked, bearing, heading_err = self._barriers(new)
        dist = math.hypot(new[0], new[1])
        speed = math.hypot(new[3], new[4])
        docked = dist <= cfg.dock_radius and heading_err <= cfg.dock_heading_tol and speed <= cfg.dock_speed_tol
        collided = (not docked) and h[0] < 0.0

        prev_dist = math.hypot(prev[0], prev[1])
        prev_heading = abs(_wrap(prev[2] - math.pi))
        reward = (cfg.reward_progress * (prev_dist - dist) + cfg.reward_heading * (prev_heading - heading_err)
                  - cfg.reward_time - (0.0 if locked else cfg.reward_lock))
        if docked:
            reward += cfg.reward_dock
        if collided:
            reward -= cfg.reward_collision
        terminated = bool(docked or (collided and cfg.terminate_on_collision))

        info = self._info(h, locked, docked, collided, was_clipped, clipped)
        if self.render_mode == "human":
            self.render()
        return self._observation(new, bearing), float(reward), terminated, False, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; use gym.make(..., render_mode='rgb_array')")
            return None
        if self.state is None:
            raise gym.error.ResetNeeded("SliderDock-v0: call reset() before render()")
        if self._renderer is None:
            from slider_gym.render import FrameRenderer

            self._renderer = FrameRenderer(self.config)
        trail = np.asarray(self._trail)
        if self.render_mode == "rgb_array":
            return self._renderer.rgb_array(self.state, trail)
        self._renderer.show(self.state, trail)
        return None

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ internals
    def _check_action(self, action) -> np.ndarray:
        raw = np.asarray(action)
        if raw.dtype.kind not in "biuf":
            raise ValueError(f"action must be 3 numbers (vbar_x, vbar_y, w_z), got {action!r}")
        u = raw.astype(np.float64)
        if u.shape != (3,):
            raise ValueError(f"action must have shape (3,) = (vbar_x, vbar_y, w_z), got shape {u.shape}: {action!r}")
        if not (math.isfinite(u[0]) and math.isfinite(u[1]) and math.isfinite(u[2])):
            raise ValueError(f"action must be finite, got {u.tolist()}; the state is unchanged")
        return u

    def _barriers(self, s: np.ndarray) -> tuple[np.ndarray, bool, float, float]:
        """``(h, locked, bearing error wrap(psi - theta), heading error |wrap(theta - pi)|)``."""
        h1, h2, h3, _, _, _, _, bearing = barrier_kernel(s[0], s[1], s[2], self.config.a, self.config.theta_v)
        return np.array((h1, h2, h3)), bool(h2 >= 0.0 and h3 >= 0.0), bearing, abs(_wrap(s[2] - math.pi))

    @staticmethod
    def _observation(s: np.ndarray, bearing: float) -> np.ndarray:
        c, sn = math.cos(s[2]), math.sin(s[2])
        return np.array((s[0], s[1], c, sn, c * s[3] - sn * s[4], sn * s[3] + c * s[4], s[5], bearing),
                        dtype=np.float32)

    def _info(self, h, locked, docked, collided, clipped, action) -> dict[str, Any]:
        return {
            "state": self.state.copy(),
            "time": self.time,
            "is_success": bool(docked),
            "h": h,
            "violation": h < 0.0,
            "locked": locked,
            "docked": bool(docked),
            "collided": bool(collided),
            "action_clipped": clipped,
            "action": action,
        }

    def _sample_start(self) -> np.ndarray:
        cfg, rng = self.config, self.np_random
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


def _wrap(x: float) -> float:
    """Scalar wrap onto [-pi, pi) (``slider_gym.barriers.wrap_angle`` for arrays)."""
    return x - 2.0 * math.pi * math.floor((x + math.pi) / (2.0 * math.pi))

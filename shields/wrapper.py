"""ShieldWrapper: the CBF shield around SliderDock-v0, for any policy."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from shields.shield import BACKENDS, Shield
from slider_gym.config import SliderConfig

LOCKED, ACQUIRING = "locked", "acquiring"
# Config fields that only the shield reads, and so may differ from the environment's.
SHIELD_FIELDS = ("k", "alpha", "margin", "theta_v_bar", "capture_radius", "slack_penalty")


class ShieldWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Replace each action by the shield's projection before the environment sees it.

    The wrapper reads the exact 6-state from ``env.unwrapped.state`` (never from the
    observation) and projects the policy's inertial velocity command through the
    three-barrier QP of :class:`shields.Shield`, with the barrier parameters,
    gains, bounds and margin of ``env.unwrapped.config``.

    It also carries the finite-time visual-lock mode (paper section "Visual lock
    in finite time"). In mode ``"locked"`` the visual-lock rows use ``theta_v``.
    When a step ends with the port outside ``theta_v``, the mode becomes
    ``"acquiring"`` and the rows use the narrower ``theta_v_bar``, which drives the
    port towards the centre of the view; as soon as the port is back within
    ``theta_v`` the mode returns to ``"locked"``. The mode is set from the start
    state on ``reset``.

    Every step adds these keys to ``info`` (the same keys every step):

    - ``shield_u_policy``, ``shield_u``: the proposed and the applied action (3,);
    - ``shield_intervened`` (bool), ``shield_correction`` (``|u - u_policy|``);
    - ``shield_h``: ``(h1, h2, h3)`` the QP used, with the half-angle in force;
    - ``shield_active`` (3,) bool: the barrier rows holding with equality;
    - ``shield_slack`` (3,): each row's violation by the applied action (0 if none);
    - ``shield_status``: ``"optimal"``, ``"relaxed"`` or ``"fallback"``;
    - ``shield_lock_mode``: ``"locked"`` or ``"acquiring"``, the mode used for
      this step; ``shield_theta_v``: its half-angle;
    - ``shield_in_capture``: the state was inside the capture radius.

    ``info`` holds no wall-clock times, so runs stay deterministic; the solve
    count and time are in :attr:`timing`.

    Parameters
    ----------
    env : gymnasium.Env
        A SliderDock-v0 environment (possibly wrapped): its ``unwrapped`` must have
        ``state`` and a :class:`SliderConfig` ``config``.
    backend : ``"fast"`` or ``"cvxpy"``
        The QP solver.
    solver_options : dict, optional
        Options for the ``"cvxpy"`` backend's ``Problem.solve`` (e.g. clarabel's tolerances).
    **overrides
        Shield-only fields of :class:`SliderConfig` (:data:`SHIELD_FIELDS`) that the
        shield uses instead of the environment's, e.g. ``margin=0.0`` for exactly
        the paper's QP. Fields the plant or the task owns (the geometry, the box,
        the plant parameters) cannot be overridden: a shield with another keep-out
        or box than the environment's would certify nothing.
    """

    def __init__(self, env: gym.Env, backend: str = "fast", solver_options: dict[str, Any] | None = None,
                 **overrides: Any):
        recorded = {"backend": backend, **({"solver_options": solver_options} if solver_options else {}), **overrides}
        gym.utils.RecordConstructorArgs.__init__(self, **recorded)
        gym.Wrapper.__init__(self, env)
        base = env.unwrapped
        if not isinstance(getattr(base, "config", None), SliderConfig) or not hasattr(base, "state"):
            raise TypeError(
                f"ShieldWrapper needs an environment whose unwrapped env has `state` and a SliderConfig "
                f"`config` (SliderDock-v0); got {type(base).__name__}"
            )
        if not isinstance(env.action_space, gym.spaces.Box) or env.action_space.shape != (3,):
            raise TypeError(f"ShieldWrapper needs a Box action space of shape (3,), got {env.action_space}")
        if backend not in BACKENDS:
            raise ValueError(f"unknown shield backend {backend!r}; choose one of {BACKENDS}")
        known = set(base.config.to_dict())
        owned = sorted(k for k in overrides if k in known and k not in SHIELD_FIELDS)
        if owned:
            raise ValueError(f"ShieldWrapper cannot override {owned}: the environment owns them; "
                             f"shield-only fields are {list(SHIELD_FIELDS)}")
        self.shield = Shield(base.config.replace(**overrides) if overrides else base.config, backend=backend,
                             solver_options=solver_options)
        self.lock_mode = LOCKED
        self.status_counts = {"optimal": 0, "relaxed": 0, "fallback": 0}

    @property
    def timing(self) -> dict[str, float]:
        """Solve count, total seconds and mean microseconds per solve since construction."""
        n, t = self.shield.solve_count, self.shield.solve_time
        return {"solves": n, "total_s": t, "mean_us": 1e6 * t / n if n else float("nan")}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.lock_mode = LOCKED if info["locked"] else ACQUIRING
        info["shield_lock_mode"] = self.lock_mode
        return obs, info

    def step(self, action):
        state = self.env.unwrapped.state
        if state is None:
            raise gym.error.ResetNeeded("ShieldWrapper: call reset() before step()")
        cfg = self.shield.config
        mode = self.lock_mode
        res = self.shield.project(state, action, theta_v=cfg.theta_v if mode == LOCKED else cfg.theta_v_bar)
        # float64 on purpose: a float32 cast would move a boundary-exact action.
        obs, reward, terminated, truncated, info = self.env.step(res.u)
        self.status_counts[res.status] += 1
        # The env reports the lock at the new state with theta_v (not a shield override).
        self.lock_mode = LOCKED if info["locked"] else ACQUIRING
        info.update(
            shield_u_policy=res.u_policy,
            shield_u=res.u,
            shield_intervened=res.intervened,
            shield_correction=res.correction,
            shield_h=res.h,
            shield_active=res.active,
            shield_slack=res.slack,
            shield_status=res.status,
            shield_lock_mode=mode,
            shield_theta_v=res.theta_v,
            shield_in_capture=res.in_capture,
        )
        return obs, reward, terminated, truncated, info

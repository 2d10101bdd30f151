"""Build the SliderDock-v0 stack a policy needs, in one visible place, and record its episodes.

The stack, innermost first::

    gym.make("SliderDock-v0", **config)      the plant, 100 Hz
    ShieldWrapper                            (shield=True) projects every period
    PeriodRecorder                           (record=True) keeps every period's info
    ExactState                               (observation_kind="state")
    RepeatActionCost(hold)                   (hold > 1) the policy acts every hold periods (the cost summed)
    RescaleAction(-1, 1)                     (action_kind="unit") a network's [-1, 1]^3 onto U

Training (``experiments.training``) and evaluation use the same builder, so a
PPO policy is evaluated in exactly the stack it was trained in, while the
recorder below ``RepeatAction`` still sees, and the metrics still check, every
10 ms control period.

The native vector environment has the same stack, as vector wrappers
(:func:`make_vector_env`)::

    gym.make_vec("SliderDock-v0", num_envs, hold)   the plants (and the hold), one compiled call
    ShieldedVectorEnv                               (shield=True) projects every period, inside that call
    TransformAction(rescale)                        (action_kind="unit") [-1, 1]^3 onto U, RescaleAction's map

and :func:`run_vector_episodes` runs seeded episodes on it, one per environment,
recording every period as :func:`run_episode` does: the same :class:`Episode` for
the same seed, bit for bit, so the metrics are computed by the same functions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import gymnasium as gym
import numpy as np

import slider_gym  # noqa: F401  (registers SliderDock-v0)
from gymnasium.vector.utils import batch_space
from gymnasium.wrappers.utils import rescale_box
from shields import ShieldWrapper
from shields.infos import LockMode, Status
from shields.vector import SHIELD_KEYS, ShieldedVectorEnv
from slider_gym.vector import STEP_INFO_KEYS, info_key_subset
from slider_gym.wrappers import ExactState, RepeatActionCost, states_relative_to_ports

OBSERVATION_KINDS = ("obs", "state", "state_port")
STATUS_NAMES = np.array([s.name.lower() for s in Status])
""":class:`Episode`'s status names, indexed by ``info["shield_status"]``."""
LOCK_MODE_NAMES = np.array([m.name.lower() for m in LockMode])
""":class:`Episode`'s lock-mode names, indexed by ``info["shield_lock_mode"]``."""
ACTION_KINDS = ("physical", "unit")


def require(info: dict[str, Any], key: str) -> Any:
    """``info[key]``, or a ``KeyError`` naming the key and the keys that are there.

    The measurement path reads every info key through this: a renamed or missing
    key is an error, never a silent zero.
    """
    try:
        return info[key]
    except KeyError:
        raise KeyError(f"info has no key {key!r} (keys: {sorted(info)})") from None


def find_wrapper(env: gym.Env, cls: type):
    """The outermost wrapper of type ``cls`` in ``env``'s chain, or None."""
    while True:
        if isinstance(env, cls):
            return env
        if not isinstance(env, gym.Wrapper):
            return None
        env = env.env


class PeriodRecorder(gym.Wrapper):
    """Record every control period of the environment below it (it passes actions through unchanged).

    It sits directly above the plant (or the shield), below ``RepeatAction``, so it
    sees each 10 ms period even when the policy holds its action. It reads the
    info keys strictly (:func:`require`): the plant's always, the shield's when a
    :class:`shields.ShieldWrapper` is below it.
    """

    passes_actions_unchanged = True  # so a ShieldWrapper may sit above it

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.shielded = find_wrapper(env, ShieldWrapper) is not None
        self._capture = env.unwrapped.config.capture
        self._clear()

    def _clear(self) -> None:
        self.states: list[np.ndarray] = []
        self.ports: list[np.ndarray] = []
        self.h: list[np.ndarray] = []
        self.u_policy: list[np.ndarray] = []
        self.u_applied: list[np.ndarray] = []
        self.status: list[str] = []
        self.lock_mode: list[str] = []
        self.in_capture: list[bool] = []
        self.reward: list[float] = []
        self.docked = False
        self.collided_any = False
        self.off_table = False
        self.time = 0.0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._clear()
        self.states.append(require(info, "state"))
        self.ports.append(require(info, "port"))
        self.h.append(require(info, "h"))
        self.time = require(info, "time")
        return obs, info

    def step(self, action):
        before = self.states[-1] - np.concatenate([self.ports[-1][:2], np.zeros(4)])  # relative to the port
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.states.append(require(info, "state"))
        self.ports.append(require(info, "port"))
        self.h.append(require(info, "h"))
        self.u_applied.append(require(info, "applied_action"))
        if self.shielded:
            self.u_policy.append(np.asarray(require(info, "shield_u_policy"), dtype=np.float64))
            self.status.append(STATUS_NAMES[require(info, "shield_status")])
            self.lock_mode.append(LOCK_MODE_NAMES[require(info, "shield_lock_mode")])
            self.in_capture.append(bool(require(info, "shield_in_capture")))
        else:
            self.u_policy.append(np.asarray(action, dtype=np.float64))
            self.status.append("none")
            self.lock_mode.append("none")
            self.in_capture.append(bool(np.hypot(before[0], before[1]) <= self._capture))
        self.reward.append(float(reward))
        self.collided_any |= bool(require(info, "collided"))
        self.docked = bool(require(info, "docked"))
        self.off_table = bool(require(info, "off_table"))
        self.time = require(info, "time")
        return obs, reward, terminated, truncated, info


def make_env(shield: bool = True, backend: str = "fast", observation_kind: str = "obs", action_kind: str = "physical",
             hold: int = 1, record: bool = False, render_mode: str | None = None,
             shield_overrides: dict[str, Any] | None = None, **config: Any) -> gym.Env:
    """The stack of the module docstring.

    Parameters
    ----------
    shield : bool
        Wrap in :class:`shields.ShieldWrapper`.
    backend : str
        The shield's QP backend.
    observation_kind : ``"obs"``, ``"state"`` or ``"state_port"``
        ``"state"`` adds :class:`slider_gym.wrappers.ExactState` for agents that
        need the exact 6-state; ``"state_port"`` the same relative to the port, with
        the port's velocity.
    action_kind : ``"physical"`` or ``"unit"``
        ``"unit"`` adds ``RescaleAction(-1, 1)`` outermost, as in training.
    hold : int
        Control periods per agent action; above 1 adds ``RepeatActionCost(hold)`` (Gymnasium's
        ``RepeatAction`` that also sums ``info["cost"]`` over the hold, as the vector environment's hold).
    record : bool
        Add a :class:`PeriodRecorder` (needed by :func:`run_episode`).
    shield_overrides : dict, optional
        Config fields for the shield only (e.g. ``{"margin": 0.0}``).
    **config
        :class:`slider_gym.SliderConfig` fields for the environment.
    """
    if observation_kind not in OBSERVATION_KINDS:
        raise ValueError(f"observation_kind must be one of {OBSERVATION_KINDS}, got {observation_kind!r}")
    if action_kind not in ACTION_KINDS:
        raise ValueError(f"action_kind must be one of {ACTION_KINDS}, got {action_kind!r}")
    if isinstance(hold, bool) or int(hold) != hold or hold < 1:
        raise ValueError(f"hold must be a positive integer, got {hold!r}")
    env = gym.make("SliderDock-v0", render_mode=render_mode, **config)
    if shield:
        env = ShieldWrapper(env, backend=backend, **(shield_overrides or {}))
    elif shield_overrides:
        raise ValueError(f"shield_overrides {shield_overrides} given without a shield")
    if record:
        env = PeriodRecorder(env)
    if observation_kind in ("state", "state_port"):
        env = ExactState(env, port=observation_kind == "state_port")
    if hold > 1:
        env = RepeatActionCost(env, int(hold))
    if action_kind == "unit":
        ones = np.ones(env.action_space.shape, dtype=np.float32)
        env = gym.wrappers.RescaleAction(env, -ones, ones)
    return env


def make_agent_env(agent, shield: bool = True, record: bool = True, **kwargs: Any) -> gym.Env:
    """:func:`make_env` with the observation, action and hold that ``agent`` declares."""
    return make_env(shield=shield, observation_kind=agent.observation_kind, action_kind=agent.action_kind,
                    hold=agent.hold, record=record, **kwargs)


@dataclass
class Episode:
    """One episode, control period by control period. Row ``t`` of ``states`` and ``h`` is
    after period ``t`` (row 0 is the start); command rows are for period ``t + 1``.

    Attributes
    ----------
    states : (T + 1, 6) exact states (inertial position and heading, body-frame velocities).
    ports : (T + 1, 6) the port ``(p_x, p_y, v_x, v_y, a_x, a_y)`` at the same times
        (zeros for the paper's fixed port); :attr:`relative` is the position relative to it.
    h : (T + 1, 3) ``(h1, h2, h3)`` with the environment's ``theta_v``.
    u_policy : (T, 3) the agent's commands in U; ``u_applied`` (T, 3) what the plant got.
    status : (T,) shield status per period, by name (``"optimal"``, ``"relaxed"``, ``"fallback"``: the
        :class:`shields.infos.Status` of ``info["shield_status"]``, lower case; "none" without a shield).
    lock_mode : (T,) the shield's lock mode per period, by name (``"locked"``, ``"acquiring"``; "none"
        without a shield).
    in_capture : (T,) whether the shield applied its capture rule in that period
        (the distance to the port was within the capture radius, without a shield).
    reward : (T,) the environment's reward per period.
    docked, collided_any, truncated : outcome flags.
    time : simulated duration [s] (periods x dt).
    off_table : the episode ended because the Slider left the table (``info["off_table"]``).
    """

    states: np.ndarray
    ports: np.ndarray
    h: np.ndarray
    u_policy: np.ndarray
    u_applied: np.ndarray
    status: np.ndarray
    lock_mode: np.ndarray
    in_capture: np.ndarray
    reward: np.ndarray
    docked: bool
    collided_any: bool
    truncated: bool
    time: float
    off_table: bool

    @property
    def steps(self) -> int:
        return len(self.reward)

    @property
    def relative(self) -> np.ndarray:
        """(T + 1, 2) the position relative to the port [m]."""
        return self.states[:, :2] - self.ports[:, :2]

    @property
    def relative_velocity(self) -> np.ndarray:
        """(T + 1, 2) the inertial velocity relative to the port, ``R(theta) v - pdot`` [m/s] (the
        environment's docking speed is its norm; the body velocity itself for the fixed port)."""
        c, s = np.cos(self.states[:, 2]), np.sin(self.states[:, 2])
        vx, vy = self.states[:, 3], self.states[:, 4]
        return np.stack([c * vx - s * vy - self.ports[:, 2], s * vx + c * vy - self.ports[:, 3]], axis=1)


def run_episode(env: gym.Env, agent, seed: int | None = None, options: dict | None = None,
                max_steps: int | None = None) -> Episode:
    """Run ``agent`` (anything with SB3's ``predict``) for one episode of ``env`` and record it.

    ``env`` must hold a :class:`PeriodRecorder` (``make_env(..., record=True)``).
    ``max_steps`` bounds the control periods.
    """
    rec = find_wrapper(env, PeriodRecorder)
    if rec is None:
        raise ValueError("run_episode needs an environment built with a PeriodRecorder (make_env(record=True))")
    obs, _ = env.reset(seed=seed, options=options)
    terminated = truncated = False
    state = None
    first = True
    while not (terminated or truncated):
        action, state = agent.predict(obs, state=state, episode_start=np.array([first]), deterministic=True)
        first = False
        obs, _, terminated, truncated, _ = env.step(action)
        if max_steps is not None and len(rec.reward) >= max_steps:
            break
    n = len(rec.reward)
    return Episode(np.array(rec.states), np.array(rec.ports), np.array(rec.h), np.array(rec.u_policy).reshape(n, 3),
                   np.array(rec.u_applied).reshape(n, 3), np.array(rec.status), np.array(rec.lock_mode),
                   np.array(rec.in_capture, dtype=bool), np.array(rec.reward), bool(rec.docked),
                   bool(rec.collided_any), bool(truncated), float(rec.time), bool(rec.off_table))


# ---------------------------------------------------------------------------- the native vector environment
def unit_actions(space: gym.spaces.Box) -> tuple[gym.spaces.Box, Any]:
    """``([-1, 1]^n, f)``: the box ``RescaleAction(env, -1, 1)`` exposes for ``space`` and its map ``f`` onto
    ``space``, Gymnasium's own (``rescale_box``), so that it maps a batch exactly as it maps each action."""
    ones = np.ones(space.shape, dtype=np.float32)
    unit, _, to_space = rescale_box(space, -ones, ones)
    return unit, to_space


def make_vector_env(num_envs: int, shield: bool = True, backend: str = "fast", action_kind: str = "physical",
                    hold: int = 1, autoreset_mode: str = "SameStep", parallel: bool | None = None,
                    shield_overrides: dict[str, Any] | None = None, info_keys: Sequence[str] | None = None,
                    **config: Any) -> gym.vector.VectorEnv:
    """The stack of the module docstring on the native vector environment.

    Parameters
    ----------
    num_envs, hold, autoreset_mode, parallel
        For :class:`slider_gym.vector.SliderDockVectorEnv` (``SameStep``: SB3's convention).
    shield, shield_overrides
        :class:`shields.vector.ShieldedVectorEnv` and its shield-only config fields.
    backend : ``"fast"``
        The compiled loop runs the fast backend only (``make_env`` has ``"cvxpy"``).
    action_kind : ``"physical"`` or ``"unit"``
        ``"unit"`` maps actions from ``[-1, 1]^3`` onto U as ``RescaleAction(-1, 1)`` does.
    info_keys : sequence of str, optional
        Only these info keys are built and reported, the environment's (:data:`slider_gym.vector.STEP_INFO_KEYS`)
        and the shield's (:data:`shields.vector.SHIELD_KEYS`); ``None``, the default, is all of them.
    **config
        :class:`slider_gym.SliderConfig` fields.
    """
    if backend != "fast":
        raise ValueError(f"the vector environment's shield runs the 'fast' backend only, got {backend!r} "
                         f"(make_env builds single environments with any backend)")
    if action_kind not in ACTION_KINDS:
        raise ValueError(f"action_kind must be one of {ACTION_KINDS}, got {action_kind!r}")
    keys = info_key_subset(info_keys, STEP_INFO_KEYS + (SHIELD_KEYS if shield else ()),
                           f"make_vector_env (shield={shield})")
    env_keys = None if keys is None else [k for k in keys if k in STEP_INFO_KEYS]
    shield_keys = None if keys is None else [k for k in keys if k in SHIELD_KEYS]
    env = gym.make_vec("SliderDock-v0", num_envs=num_envs, hold=hold, autoreset_mode=autoreset_mode,
                       parallel=parallel, info_keys=env_keys, **config)
    if shield:
        env = ShieldedVectorEnv(env, info_keys=shield_keys, **(shield_overrides or {}))
    elif shield_overrides:
        raise ValueError(f"shield_overrides {shield_overrides} given without a shield")
    if action_kind == "unit":
        unit, to_space = unit_actions(env.single_action_space)
        env = gym.wrappers.vector.TransformAction(env, to_space, batch_space(unit, num_envs), unit)
    return env


def _actor(agents: list):
    """A function ``(observations, first) -> actions`` for the rows of a batch, row i bit for bit
    ``agents[i].predict`` on row i: one call of a shared agent's ``predict_rows``, or of the function the
    agents' class builds for them (``batched``: agents of one class, each with its own generator), else
    each agent's ``predict`` on its row."""
    kind = type(agents[0])
    if all(a is agents[0] for a in agents) and hasattr(agents[0], "predict_rows"):
        rows = agents[0].predict_rows
        return lambda obs, first: np.asarray(rows(obs))
    if hasattr(kind, "batched") and all(type(a) is kind for a in agents):
        act = kind.batched(agents)
        return lambda obs, first: np.asarray(act(obs))

    def each(obs, first):
        start = np.array([first])
        return np.stack([np.asarray(a.predict(o, state=None, episode_start=start, deterministic=True)[0])
                         for a, o in zip(agents, obs)])

    return each


def run_vector_episodes(agents, seeds, shield: bool = True, max_steps: int | None = None,
                        options: dict | None = None, shield_overrides: dict[str, Any] | None = None,
                        parallel: bool | None = False, **config: Any) -> list[Episode]:
    """One seeded episode per seed, all in one native vector environment, every period recorded.

    ``agents`` is one agent for every episode or one per seed (an agent with its own
    random generator, seeded per episode); they share ``observation_kind``,
    ``action_kind`` and ``hold``. Episode ``i`` is, bit for bit, what
    :func:`run_episode` records for ``agents[i]`` in ``make_agent_env(agents[i], shield)``
    with ``seed=seeds[i]``: the vector environment steps period by period (``hold`` 1,
    ``Disabled`` autoreset: an ended episode stays ended) and each agent acts every
    ``hold`` periods, as ``RepeatAction`` holds. ``max_steps`` bounds the periods, as in
    :func:`run_episode`; ``parallel`` goes to the vector environment (off by default:
    the evaluation runs one worker per core).
    """
    seeds = [int(s) for s in seeds]
    n = len(seeds)
    if n == 0:
        return []
    agents = list(agents) if isinstance(agents, (list, tuple)) else [agents] * n
    if len(agents) != n:
        raise ValueError(f"give one agent, or one per seed ({n}), got {len(agents)}")
    kinds = {(a.observation_kind, a.action_kind, a.hold) for a in agents}
    if len(kinds) != 1:
        raise ValueError(f"the agents must share observation_kind, action_kind and hold, got {sorted(kinds)}")
    ((observation_kind, action_kind, hold),) = kinds
    act = _actor(agents)
    keys = ["state", "port", "h", "applied_action", "collided", "docked", "time", "off_table"]
    if shield:
        keys += ["shield_u_policy", "shield_status", "shield_lock_mode", "shield_in_capture"]
    # the environment builds only the info keys recorded here
    env = make_vector_env(n, shield=shield, hold=1, autoreset_mode="Disabled", parallel=parallel,
                          shield_overrides=shield_overrides if shield else None, info_keys=keys, **config)
    capture = env.unwrapped.config.capture
    to_space = unit_actions(env.single_action_space)[1] if action_kind == "unit" else None
    obs, info = env.reset(seed=seeds, options=options)
    first = {k: require(info, k) for k in ("state", "port", "h", "time")}
    rec: dict[str, list] = {k: [] for k in keys + ["stepped", "reward", "truncated", "u"]}
    active = np.ones(n, dtype=np.bool_)
    actions = None
    t = 0
    while active.any():
        if t % hold == 0:
            if max_steps is not None and t >= max_steps:
                break
            if observation_kind == "state":
                seen = info["state"]
            elif observation_kind == "state_port":  # ExactState(port=True): its very arithmetic, row by row
                seen = states_relative_to_ports(info["state"], info["port"])
            else:
                seen = obs
            actions = act(seen, t == 0)
            if to_space is not None:
                actions = to_space(actions)
        obs, reward, terminated, truncated, info = env.step(actions)
        for k in keys:
            rec[k].append(require(info, k))
        rec["stepped"].append(require(info, "_state"))
        rec["reward"].append(reward)
        rec["truncated"].append(truncated)
        rec["u"].append(np.asarray(actions, dtype=np.float64))
        active &= ~(terminated | truncated)
        t += 1
    env.close()
    return _episodes(rec, shield, capture, first, n)


def _episodes(rec: dict[str, list], shield: bool, capture: float, first: dict[str, np.ndarray],
              n: int) -> list[Episode]:
    """Cut the per-period records of :func:`run_vector_episodes` into one :class:`Episode` per environment
    (environment ``i`` steps in a prefix of the periods: it stops when its episode ends)."""
    if rec["stepped"]:
        arrays = {k: np.stack(v) for k, v in rec.items()}
        lengths = arrays["stepped"].sum(axis=0)
    else:
        arrays, lengths = {}, np.zeros(n, dtype=np.int64)
    episodes = []
    for i in range(n):
        m = int(lengths[i])
        col = {k: v[:m, i] for k, v in arrays.items()}
        states = np.concatenate([first["state"][i:i + 1], col["state"]]) if m else first["state"][i:i + 1].copy()
        ports = np.concatenate([first["port"][i:i + 1], col["port"]]) if m else first["port"][i:i + 1].copy()
        h = np.concatenate([first["h"][i:i + 1], col["h"]]) if m else first["h"][i:i + 1].copy()
        if shield:
            u_policy = col["shield_u_policy"] if m else np.zeros((0, 3))
            status = np.array(STATUS_NAMES[col["shield_status"]].tolist()) if m else np.array([])
            lock_mode = np.array(LOCK_MODE_NAMES[col["shield_lock_mode"]].tolist()) if m else np.array([])
            in_capture = col["shield_in_capture"].astype(bool) if m else np.zeros(0, dtype=bool)
        else:
            u_policy = col["u"] if m else np.zeros((0, 3))
            status = np.array(["none"] * m)
            lock_mode = np.array(["none"] * m)
            rel = states[:-1, :2] - ports[:-1, :2]  # relative to the port, as PeriodRecorder
            in_capture = np.hypot(rel[:, 0], rel[:, 1]) <= capture
        episodes.append(Episode(
            states, ports, h, u_policy.reshape(m, 3), (col["applied_action"] if m else np.zeros((0, 3))).reshape(m, 3), status,
            lock_mode, in_capture, col["reward"].astype(np.float64) if m else np.array([]),
            bool(col["docked"][-1]) if m else False, bool(col["collided"].any()) if m else False,
            bool(col["truncated"][-1]) if m else False, float(col["time"][-1]) if m else float(first["time"][i]),
            bool(col["off_table"][-1]) if m else False))
    return episodes

"""Maps over the start space: where the shield's QP is feasible, and how long docking takes.

- :func:`feasibility_map`: the shield's status (optimal = the hard QP is feasible,
  relaxed = only with the visual-lock rows softened, fallback = even the cardioid
  row is infeasible in U) on a grid of positions at rest, for a few headings
  relative to the port's bearing. It is the numerical face of the paper's
  control-sharing Proposition 3: the three rows share one yaw rate, and with the
  lock rows in force the QP has no solution where the port is far out of view
  (the lock rows ask for a turn faster than ``u_max_w``).
- :func:`dock_time_map`: the time to dock from a grid of starts at rest (heading at
  the port's bearing), for named agents under the shield, with the episodes run
  in worker processes (:func:`experiments.rollout.run_episode`).

The figures are :func:`experiments.figures.feasibility_figure` and
:func:`experiments.figures.dock_time_figure`; ``python evaluate.py maps`` runs both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

import numpy as np

from experiments.engine import Engine, run_tasks
from agents.ppo import LoadOptions
from experiments.evaluation import make_agent
from experiments.metrics import episode_metrics
from experiments.rollout import make_agent_env, run_episode
from shields import Shield
from shields.qp import STATUS_NAMES
from slider_gym.barriers import barrier_values
from slider_gym.config import SliderConfig

OUTCOMES = ("docked", "timeout", "collided", "off table")
"""How a dock-time episode ended (``DockTimeMap.outcome``)."""


def grid_centres(extent: float, resolution: int) -> np.ndarray:
    """The ``resolution`` cell centres [m] of ``[-extent, extent]`` split into equal cells.

    An even ``resolution`` leaves the port (the origin) off the grid.
    """
    if isinstance(resolution, bool) or int(resolution) != resolution or resolution < 1:
        raise ValueError(f"resolution must be a positive integer, got {resolution!r}")
    if not (math.isfinite(extent) and extent > 0):
        raise ValueError(f"extent must be a positive number of metres, got {extent!r}")
    n = int(resolution)
    return -extent + (np.arange(n) + 0.5) * (2.0 * extent / n)


def default_offsets(config: SliderConfig) -> tuple[float, ...]:
    """Headings relative to the port's bearing [rad]: 0, theta_v, 2 theta_v, pi/2, pi."""
    return (0.0, config.theta_v, 2.0 * config.theta_v, math.pi / 2, math.pi)


# --------------------------------------------------------------------------- feasibility
@dataclass(frozen=True)
class FeasibilityMap:
    """The shield's status on a grid of positions at rest, per heading offset.

    Attributes
    ----------
    x, y : (nx,), (ny,) cell centres [m].
    offsets : (k,) heading minus the port's bearing, ``theta - psi`` [rad].
    status : (k, ny, nx) int, codes of ``shields.qp.STATUS_NAMES`` (0 optimal, 1 relaxed, 2 fallback).
    capture : (k, ny, nx) bool, the shield's capture mode was in force.
    h1 : (ny, nx) the cardioid barrier [m^4] (negative inside the keep-out).
    u_policy : (3,) the command projected at every point.
    theta_v : the visual-lock half-angle of the rows [rad].
    cone : (ny, nx) the feasible heading cone: the largest offset ``theta - psi`` [rad] of a scan over
        ``[0, pi]`` up to which every scanned offset has the hard QP feasible (0 where it is not even
        feasible facing the port), or None when no scan was asked for.
    """

    x: np.ndarray
    y: np.ndarray
    offsets: np.ndarray
    status: np.ndarray
    capture: np.ndarray
    h1: np.ndarray
    u_policy: np.ndarray
    theta_v: float
    cone: np.ndarray | None = None

    def states(self, k: int) -> np.ndarray:
        """The (ny * nx, 6) states of offset ``k``, row-major over (y, x)."""
        return grid_states(self.x, self.y, self.offsets[k])

    def fractions(self) -> list[dict[str, float]]:
        """Per offset, the share of grid points with each status."""
        n = self.status[0].size
        return [{name: float((self.status[k] == code).sum()) / n for code, name in enumerate(STATUS_NAMES)}
                for k in range(len(self.offsets))]


def grid_states(x: np.ndarray, y: np.ndarray, offset: float) -> np.ndarray:
    """States at rest on the grid ``x`` by ``y``, heading ``psi + offset`` with ``psi = atan2(-r_y, -r_x)``
    the port's bearing: (len(y) * len(x), 6), row-major over (y, x)."""
    gx, gy = np.meshgrid(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    psi = np.arctan2(-gy, -gx).ravel()
    out = np.zeros((gx.size, 6))
    out[:, 0], out[:, 1], out[:, 2] = gx.ravel(), gy.ravel(), psi + offset
    return out


def feasibility_map(config: SliderConfig | None = None, offsets: Sequence[float] | None = None, extent: float = 4.0,
                    resolution: int = 161, u_policy: Sequence[float] = (0.0, 0.0, 0.0),
                    theta_v: float | None = None, scan: int = 0) -> FeasibilityMap:
    """The shield's status at rest on a ``resolution`` x ``resolution`` grid over ``[-extent, extent]^2``.

    Parameters
    ----------
    config : SliderConfig, optional
        The shield's config (default: the defaults, the derived ``margin = 1`` design).
    offsets : floats, optional
        Headings relative to the port's bearing [rad]; default :func:`default_offsets`.
    extent : float
        Half-width of the grid [m].
    resolution : int
        Cells per side.
    u_policy : 3 floats
        The command projected at every point; the default, 0 (stay at rest), asks the
        QP only whether some action in U meets the rows.
    theta_v : float, optional
        The lock rows' half-angle [rad]; default ``config.theta_v`` (the wrapper's
        locked mode; no certificate memory, ``memory = 0``).
    scan : int
        With ``scan > 0``, also compute :attr:`FeasibilityMap.cone` from ``scan + 1`` offsets evenly
        spaced on ``[0, pi]`` (positive offsets: the port to the right of the heading; the negative
        side is its mirror image in ``r_y``).

    Returns
    -------
    FeasibilityMap
        Computed with one :meth:`shields.Shield.project_batch` call per offset.
    """
    config = SliderConfig() if config is None else config
    offsets = default_offsets(config) if offsets is None else tuple(float(o) for o in offsets)
    x = grid_centres(extent, resolution)
    y = x.copy()
    shield = Shield(config)
    up = np.asarray(u_policy, dtype=float)
    status = np.empty((len(offsets), len(y), len(x)), dtype=np.int64)
    capture = np.empty(status.shape, dtype=bool)
    for k, off in enumerate(offsets):
        states = grid_states(x, y, off)
        res = shield.project_batch(states, np.tile(up, (len(states), 1)), theta_v=theta_v)
        status[k] = res.status.reshape(len(y), len(x))
        capture[k] = res.in_capture.reshape(len(y), len(x))
    h1 = barrier_values(grid_states(x, y, 0.0), config.a, config.theta_v)[:, 0].reshape(len(y), len(x))
    cone = None
    if scan:
        grid = np.linspace(0.0, math.pi, int(scan) + 1)
        cone = np.full(len(y) * len(x), math.pi)
        open_ = np.ones(len(y) * len(x), dtype=bool)  # every offset scanned so far was feasible
        for j, off in enumerate(grid):
            states = grid_states(x, y, off)
            ok = shield.project_batch(states, np.tile(up, (len(states), 1)), theta_v=theta_v).status == 0
            closing = open_ & ~ok
            cone[closing] = grid[j - 1] if j else 0.0
            open_ &= ok
        cone = cone.reshape(len(y), len(x))
    return FeasibilityMap(x, y, np.array(offsets), status, capture, h1, up,
                          config.theta_v if theta_v is None else float(theta_v), cone)


# --------------------------------------------------------------------------- time to dock
def dock_starts(config: SliderConfig | None = None, extent: float = 4.0, resolution: int = 12
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The starts of :func:`dock_time_map`: cell centres of a grid over ``[-extent, extent]^2`` that lie on the
    table and at least ``start_margin`` radially outside the cardioid (the start distribution's clearance).

    Returns
    -------
    x, y : the grid's cell centres [m].
    starts : (n, 6) states at rest with the heading at the port's bearing, in row-major (y, x) order
        of the grid cells kept.
    """
    config = SliderConfig() if config is None else config
    x = grid_centres(extent, resolution)
    y = x.copy()
    states = grid_states(x, y, 0.0)
    r = np.hypot(states[:, 0], states[:, 1])
    phi = np.arctan2(states[:, 1], states[:, 0])
    keep = ((r >= 2.0 * config.a * (1.0 - np.cos(phi)) + config.start_margin)
            & (np.abs(states[:, 0]) <= config.table_half_x) & (np.abs(states[:, 1]) <= config.table_half_y))
    return x, y, states[keep]


@dataclass(frozen=True)
class DockTimeMap:
    """Time to dock from each start, for one agent under the shield.

    Attributes
    ----------
    agent : the agent's name.
    x, y : the grid's cell centres [m] (:func:`dock_starts`).
    starts : (n, 6) the starts.
    time : (n,) time to dock [s]; NaN where the episode did not dock.
    outcome : (n,) one of :data:`OUTCOMES`.
    stalled : (n,) the episode stalled (:func:`experiments.metrics.longest_stall`).
    """

    agent: str
    x: np.ndarray
    y: np.ndarray
    starts: np.ndarray
    time: np.ndarray
    outcome: np.ndarray
    stalled: np.ndarray

    def grid(self) -> np.ndarray:
        """``time`` on the (ny, nx) grid; NaN where there is no start or no docking."""
        out = np.full((len(self.y), len(self.x)), np.nan)
        ix = np.searchsorted(self.x, self.starts[:, 0])
        iy = np.searchsorted(self.y, self.starts[:, 1])
        out[iy, ix] = self.time
        return out


_CACHE: dict[tuple, Any] = {}


def dock_episode(job: tuple) -> dict[str, Any]:
    """Run one dock-time episode ``(agent name, start state, env kwargs[, ignore_model_config])`` under the
    shield (a top-level function for the worker processes; the agent and its environment are built once per
    process). ``ignore_model_config``: the fields on which a PPO model may differ from this environment
    (:class:`agents.ppo.LoadOptions`)."""
    name, start, env_kwargs, *rest = job
    ignore = tuple(rest[0]) if rest else ()
    key = (name, env_kwargs, ignore)
    if key not in _CACHE:
        config = SliderConfig.from_dict(dict(env_kwargs))
        agent = make_agent(name, 0, config, options=LoadOptions(ignore_config=ignore), warn=False)
        _CACHE[key] = (agent, make_agent_env(agent, shield=True, **dict(env_kwargs)))
    agent, env = _CACHE[key]
    # seed 0: reproducible, and for a random station the same path from every start (the start itself
    # is given, so a fixed port draws nothing from the seed)
    ep = run_episode(env, agent, seed=0, options={"state": np.asarray(start, dtype=float)})
    m = episode_metrics(ep, env.unwrapped.config)
    outcome = "docked" if ep.docked else "off table" if ep.off_table else "collided" if ep.collided_any else "timeout"
    return {"agent": name, "start": list(start), "time": m["time_to_dock"], "outcome": outcome,
            "stalled": m["stalled"], "min_h1": m["min_h1"]}


def dock_time_map(agents: Iterable[str], config: SliderConfig | None = None, extent: float = 4.0,
                  resolution: int = 12, workers: int = 2, progress: bool = True,
                  env_kwargs: dict[str, Any] | None = None,
                  ignore_model_config: tuple[str, ...] = ()) -> dict[str, DockTimeMap]:
    """Time to dock from the grid of :func:`dock_starts`, for each named agent under the shield.

    Parameters
    ----------
    agents : names
        Agents of :func:`experiments.evaluation.make_agent` (e.g. ``"nominal"``, ``"ppo-shielded"``).
    config : SliderConfig, optional
        Reads the cardioid, the start clearance and the table for the starts.
    extent, resolution
        The grid of starts: ``resolution`` cells per side over ``[-extent, extent]^2``.
    workers : int
        Worker processes (the local engine, :func:`experiments.engine.run_tasks`); 1 runs in this process.
    progress : bool
        Show a tqdm progress bar.
    env_kwargs : dict, optional
        :class:`SliderConfig` fields for the environment (default: none, the registered task with
        collision termination on and the 60 s limit), e.g. ``station_motion``: the starts are then
        relative to the port, which is at the origin at t = 0, and the metrics are relative to it.
    ignore_model_config : tuple of str
        Fields on which a PPO agent's training environment may differ from this one (with a warning);
        any other difference is a ValueError, raised here before the episodes run.

    Returns
    -------
    dict
        Agent name -> :class:`DockTimeMap`.
    """

    config = SliderConfig() if config is None else config
    agents = list(agents)
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    x, y, starts = dock_starts(config, extent, resolution)
    kw = tuple(sorted((env_kwargs or {}).items()))
    options = LoadOptions(ignore_config=tuple(ignore_model_config))
    for name in agents:  # a model trained for another environment is an error before any episode
        make_agent(name, 0, SliderConfig.from_dict(dict(kw)), options=options)
    jobs = [(name, tuple(map(float, s)), kw, options.ignore_config) for name in agents for s in starts]
    desc = f"time to dock: {len(agents)} agents x {len(starts)} starts"
    rows = run_tasks(dock_episode, jobs, Engine("local", workers=int(workers)), desc, progress=progress)
    out = {}
    for name in agents:
        sel = [r for r in rows if r["agent"] == name]
        out[name] = DockTimeMap(name, x, y, starts, np.array([r["time"] for r in sel], dtype=float),
                                np.array([r["outcome"] for r in sel]), np.array([r["stalled"] for r in sel]))
    return out

"""Compare barrier violations with and without the CBF shield, across agents.

    python evaluate.py                 # the main job: every available agent, shield on and off
    python evaluate.py --help          # options
    python evaluate.py reproduce       # the paper's two simulation studies as figures
    python evaluate.py --station moving   # the same comparison docking onto a moving station
    python evaluate.py maps            # feasibility and time-to-dock maps over the start space
    python evaluate.py animate         # a GIF of one shielded docking episode (--station moving too)

The comparison runs N seeded episodes per row from the environment's start
distribution (the same seeds for every row), with collision termination off so
that violations are counted, and writes a table (printed, CSV, JSON) and two
figures to the output folder.
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import tyro

from experiments.evaluation import (BUILTIN_AGENTS, EVALUATE_COLUMNS, PPO_AGENTS, Job, available_agents, chunks,
                                    ppo_model_path, run_jobs)
from experiments.engine import Engine
from experiments.metrics import format_table, summarise, summary
from experiments.stats import bootstrap_ci
from slider_gym import station
from slider_gym.config import SliderConfig


@dataclass(frozen=True)
class EvaluateConfig:
    """Compare agents with the shield on and off on seeded episodes."""

    agents: tuple[str, ...] = ()
    """Agents to compare (nominal, random, adversarial, ppo-shielded, ppo-unshielded). Default: nominal, random
    and every PPO model present (the shipped ones are in agents/models/)."""
    episodes: int = 100
    """Episodes per row (N)."""
    seed: int = 100_000
    """Seed of the first episode; episode i uses seed + i in every row. Away from the training seeds."""
    out: Path = Path("outputs/evaluate")
    """Output folder for the table (CSV, JSON) and the figures."""
    start_view: Literal["in_view", "out_of_view", "any"] = "in_view"
    """Start distribution: the port in the camera's view, out of it, or any heading."""
    backend: Literal["fast", "cvxpy"] = "fast"
    """The shield's QP backend."""
    station: Literal["fixed", "moving", "constant", "circle", "random"] = "fixed"
    """The docking station: fixed at the origin (the paper), or moving (``moving`` is the seeded random smooth
    path; ``constant`` velocity and ``circle`` are the others), at the config's station speed and turn rate."""
    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    """Worker processes for the episodes (with --engine ray and no --address: the local Ray's CPUs)."""
    engine: Literal["local", "ray"] = "local"
    """Where the episodes run: the local process pool, or Ray tasks (the [ray] extra)."""
    address: str | None = None
    """A running Ray cluster to connect to (with --engine ray), e.g. auto; default: a local ray.init()."""
    seed_models: tuple[Path, ...] = ()
    """Folders of PPO models, one training seed each (train.py --seeds writes <out>/seed_<s>/): the PPO agents
    in each are also evaluated on the same episodes, and a table across the folders gives each agent's mean
    success rate, violating-episode rate and time to dock with a 95% bootstrap CI over the seeds."""
    trajectories: int = 10
    """Episodes per setting drawn in the trajectory overlay."""
    models_dir: Path | None = None
    """Where the trained PPO models are (default: the ones shipped in the installed agents package)."""

    def __post_init__(self) -> None:
        known = list(BUILTIN_AGENTS) + list(PPO_AGENTS)
        bad = [a for a in self.agents if a not in known]
        if bad:
            raise ValueError(f"unknown agent(s) {bad}; choose from {known}")
        if self.episodes <= 0:
            raise ValueError(f"episodes must be > 0, got {self.episodes}")
        if self.workers <= 0:
            raise ValueError(f"workers must be > 0, got {self.workers}")
        if self.address is not None and self.engine != "ray":
            raise ValueError(f"--address {self.address!r} needs --engine ray")
        for d in self.seed_models:
            if not any(ppo_model_path(name, d).is_file() for name in PPO_AGENTS):
                raise ValueError(f"seed model folder {str(d)!r} holds no PPO model "
                                 f"({', '.join(str(ppo_model_path(n, d).name) for n in PPO_AGENTS)})")
        if self.trajectories < 0:
            raise ValueError(f"trajectories must be >= 0, got {self.trajectories}")
        for name in self.agents:
            if name in PPO_AGENTS and not ppo_model_path(name, self.models_dir).is_file():
                raise ValueError(f"agent {name!r} needs the model file {ppo_model_path(name, self.models_dir)}, "
                                 f"which does not exist (train it with train.py)")


@dataclass(frozen=True)
class ReproduceConfig:
    """Run the paper's two simulation studies and save one four-panel figure per case."""

    out: Path = Path("outputs/reproduce")
    """Output folder for case1.png, case2.png and cases.json."""
    backend: Literal["fast", "cvxpy"] = "fast"
    """The shield's QP backend."""


@dataclass(frozen=True)
class MapsConfig:
    """Map where the shield's QP is feasible and how long the shielded agents take to dock, over the start space."""

    out: Path = Path("outputs/maps")
    """Output folder for feasibility.png, dock_time.png and maps.json."""
    resolution: int = 16
    """Cells per side of the time-to-dock grid of starts over [-extent, extent]^2 (16: 0.5 m cells, 204 starts
    per agent, about 3.5 minutes on 2 cores)."""
    feasibility_resolution: int = 161
    """Cells per side of the feasibility grid (one batched QP per heading)."""
    scan: int = 36
    """Heading offsets scanned over [0, pi] for the feasible heading cone (0: no cone panel)."""
    extent: float = 4.0
    """Half-width of both grids [m]."""
    agents: tuple[str, ...] = ("nominal", "ppo-shielded")
    """Agents of the time-to-dock map, all run under the shield."""
    station: Literal["fixed", "moving", "constant", "circle", "random"] = "fixed"
    """The station of the time-to-dock episodes (the starts are relative to the port, at the origin at t = 0; a
    random path is drawn per start from the episode's seed, 0). The feasibility map is at a fixed port."""
    workers: int = 2
    """Worker processes for the time-to-dock episodes."""

    def __post_init__(self) -> None:
        known = list(BUILTIN_AGENTS) + list(PPO_AGENTS)
        bad = [a for a in self.agents if a not in known]
        if bad or not self.agents:
            raise ValueError(f"unknown or no agent(s) {bad}; choose from {known}")
        for name in ("resolution", "feasibility_resolution", "workers"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.scan < 0:
            raise ValueError(f"scan must be >= 0, got {self.scan}")
        if not (math.isfinite(self.extent) and 0 < self.extent <= min(SliderConfig().table_half_x,
                                                                      SliderConfig().table_half_y)):
            raise ValueError(f"extent must be in (0, the table's half-width], got {self.extent}")


@dataclass(frozen=True)
class AnimateConfig:
    """Write a GIF of one seeded docking episode: keep-out, field of view, trail, time, and the policy's command,
    the applied command and the shield's correction as arrows."""

    agent: str = "ppo-shielded"
    """The agent (nominal, random, adversarial, ppo-shielded, ppo-unshielded)."""
    seed: int = 100_000
    """Seed of the episode (a start from the environment's start distribution; evaluate.py's first seed)."""
    out: Path | None = None
    """The GIF to write (default: outputs/animate/<agent>.gif)."""
    fps: float = 20.0
    """Frames per second of the GIF (GIF stores whole centiseconds: 10, 20, 25, 50 are exact)."""
    speed: float = 2.0
    """Simulated seconds per second of GIF."""
    max_frames: int = 240
    """At most this many frames (evenly thinned beyond it), which keeps the file small."""
    size: int = 480
    """Frame width and height [px]."""
    shield: bool = True
    """Run the agent under the shield (without it, the command is what is applied)."""
    start_view: Literal["in_view", "out_of_view", "any"] = "in_view"
    """Start distribution of the episode's heading."""
    station: Literal["fixed", "moving", "constant", "circle", "random"] = "fixed"
    """The docking station, as in the comparison (``moving``: the seeded random smooth path); the GIF draws the
    port where it is in each frame, with its path."""

    def __post_init__(self) -> None:
        known = list(BUILTIN_AGENTS) + list(PPO_AGENTS)
        if self.agent not in known:
            raise ValueError(f"unknown agent {self.agent!r}; choose from {known}")
        if not (self.fps > 0 and self.speed > 0):
            raise ValueError(f"fps and speed must be > 0, got {self.fps}, {self.speed}")
        if self.max_frames < 2 or self.size < 64:
            raise ValueError(f"max_frames must be >= 2 and size >= 64, got {self.max_frames}, {self.size}")


def prepare_output(out: Path) -> Path:
    """Create ``out`` and check that it is writable; raise ``ValueError`` naming it if not."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as exc:
        raise ValueError(f"output folder {str(out)!r} is not writable: {exc.strerror or exc}") from exc
    return out


ACROSS_METRICS = ("success_rate", "violation_episode_rate", "median_time_to_dock")


def across_seeds(seed_rows: list[dict]) -> list[dict]:
    """Per PPO agent and shield setting: each metric of :data:`ACROSS_METRICS` summarised per seed (one seed
    per model folder), as the mean and its 95% bootstrap CI over the seeds. A seed whose agent never docked
    has no time to dock: the time's CI is over the seeds that docked, and ``seeds_docking`` says how many."""
    groups: dict[tuple, dict[str, list[dict]]] = {}
    for r in seed_rows:
        groups.setdefault((r["agent"], r["shield"]), {}).setdefault(r["models_dir"], []).append(r)
    out = []
    for (agent, shield), per_seed in groups.items():
        sums = [summary(v) for v in per_seed.values()]
        row = {"agent": agent, "shield": shield, "seeds": len(sums)}
        for m in ACROSS_METRICS:
            vals = [s[m] for s in sums if not math.isnan(s[m])]
            mean, lo, hi = bootstrap_ci(vals) if vals else (math.nan, math.nan, math.nan)
            row.update({m: mean, f"{m}_lo": lo, f"{m}_hi": hi})
        row["seeds_docking"] = sum(not math.isnan(s["median_time_to_dock"]) for s in sums)
        out.append(row)
    return out


def format_across(across: list[dict]) -> str:
    """The across-seeds rows as a text table."""
    def ci(r, m, scale, fmt):
        if math.isnan(r[m]):
            return "-"
        return f"{fmt.format(scale * r[m])} [{fmt.format(scale * r[m + '_lo'])}, {fmt.format(scale * r[m + '_hi'])}]"
    lines = [f"{'agent':15} {'shield':6} {'seeds':>5}  {'docked [%]':>22}  {'h1<0 episodes [%]':>22}  "
             f"{'t dock [s]':>22}  seeds docking", "-" * 115]
    for r in across:
        lines.append(f"{r['agent']:15} {'on' if r['shield'] else 'off':6} {r['seeds']:5d}  "
                     f"{ci(r, 'success_rate', 100, '{:.1f}'):>22}  {ci(r, 'violation_episode_rate', 100, '{:.1f}'):>22}  "
                     f"{ci(r, 'median_time_to_dock', 1, '{:.1f}'):>22}  {r['seeds_docking']:13d}")
    return "\n".join(lines)


def main(cfg: EvaluateConfig) -> dict:
    """Run the comparison; return the summary table and per-episode rows (also written to ``cfg.out``)."""
    out = prepare_output(cfg.out)
    agents = list(cfg.agents) or available_agents(cfg.models_dir)
    env_kwargs = (("start_view", cfg.start_view), ("terminate_on_collision", False),
                  ("station_motion", station.CHOICES[cfg.station]))
    seeds = [cfg.seed + i for i in range(cfg.episodes)]
    # each job runs its seeds together in one vector environment: one job per worker and row (the 8 rows balance
    # the load; smaller chunks for balance cost more in per-step overhead than they win)
    size = -(-cfg.episodes // cfg.workers)
    jobs = [Job(agent, shield, part, backend=cfg.backend, env_kwargs=env_kwargs,
                models_dir=None if cfg.models_dir is None else str(cfg.models_dir),
                keep_trajectories=tuple(seeds[:cfg.trajectories]))
            for agent in agents for shield in (True, False) for part in chunks(seeds, size)]
    seed_jobs = [Job(agent, shield, part, backend=cfg.backend, env_kwargs=env_kwargs, models_dir=str(d))
                 for d in cfg.seed_models for agent in PPO_AGENTS if ppo_model_path(agent, d).is_file()
                 for shield in (True, False) for part in chunks(seeds, size)]
    engine = Engine(cfg.engine, cfg.workers, cfg.address)
    t0 = time.perf_counter()
    everything = run_jobs(jobs + seed_jobs, engine, f"{len(agents)} agents x shield on/off x {cfg.episodes} episodes"
                          + (f" + {len(cfg.seed_models)} seed folders" if cfg.seed_models else ""))
    wall = time.perf_counter() - t0
    rows = everything[:sum(len(j.seeds) for j in jobs)]
    table = summarise(rows)
    across = []
    if cfg.seed_models:
        seed_rows = everything[len(rows):]
        k = 0
        for job in seed_jobs:
            for r in seed_rows[k:k + len(job.seeds)]:
                r["models_dir"] = job.models_dir
            k += len(job.seeds)
        across = across_seeds(seed_rows)

    print(format_table(table, EVALUATE_COLUMNS))
    print(f"\n{len(everything)} episodes in {wall:.0f} s; seeds {cfg.seed}..{cfg.seed + cfg.episodes - 1}, "
          f"start_view={cfg.start_view}, station={cfg.station}, backend={cfg.backend}; safety counted outside the "
          f"capture radius, relative to the port")

    if across:
        print("\nacross seeds (mean [95% bootstrap CI] of the per-seed figures):")
        print(format_across(across))
        with open(out / "across_seeds.csv", "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(across[0]))
            writer.writeheader()
            writer.writerows(across)
    with open(out / "summary.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(table[0]))
        writer.writeheader()
        writer.writerows(table)
    episodes = [{k: v for k, v in r.items() if k != "xy"} for r in rows]
    config = {k: (str(v) if isinstance(v, Path) else [str(p) for p in v] if k == "seed_models" else v)
              for k, v in asdict(cfg).items()}
    env_config = SliderConfig.from_dict(dict(env_kwargs))
    result = {"config": config, "agents": agents, "wall_s": wall, "table": table, "episodes": episodes,
              "env_config": env_config.to_dict(), "across_seeds": across}
    (out / "summary.json").write_text(json.dumps(_jsonable(result), indent=1))

    from experiments.figures import rates_figure, trajectories_figure

    rates_figure(table, out / "rates.png")
    focus = "nominal" if "nominal" in agents else agents[0]
    paths = {f"{focus}, shield {'on' if s else 'off'}": [r["xy"] for r in rows
                                                       if r["agent"] == focus and r["shield"] == s and "xy" in r]
             for s in (True, False)}
    trajectories_figure(paths, env_config, out / "trajectories.png",
                        title=f"{focus}: {cfg.trajectories} seeded episodes with and without the shield")
    print(f"wrote {out}/: summary.csv, summary.json, rates.png, trajectories.png")
    return result


def reproduce(cfg: ReproduceConfig) -> dict:
    """The paper's two studies: run them, save case1.png and case2.png, return the facts shown."""
    from experiments.studies import CASES, run_case
    from experiments.figures import study_figure

    out = prepare_output(cfg.out)
    facts = {}
    for case in sorted(CASES):
        res = run_case(case, backend=cfg.backend)
        ep = res.episode
        dt = res.config.dt
        path = out / f"case{case}.png"
        study_figure(res, path=path)
        lock = np.minimum(ep.h[:, 1], ep.h[:, 2])
        facts[case] = {
            "name": res.name, "initial_state": res.initial_state.tolist(), "docked": ep.docked,
            "time_to_dock_s": ep.time, "min_h1": float(ep.h[:, 0].min()), "min_lock": float(lock.min()),
            "lock_time_s": res.lock_time,
            "min_lock_after_lock": float(lock[int(round(res.lock_time / dt)):].min()),
            "max_abs_command": float(np.abs(res.commanded).max()), "figure": str(path),
        }
        f = facts[case]
        print(f"case {case} ({res.name}): docked={f['docked']} in {f['time_to_dock_s']:.2f} s, "
              f"min h1={f['min_h1']:.3e}, lock reached at {f['lock_time_s']:.2f} s, "
              f"min lock barrier after that={f['min_lock_after_lock']:.3e}, max |u|={f['max_abs_command']:.3f} "
              f"-> {path}")
    (out / "cases.json").write_text(json.dumps(_jsonable(facts), indent=1))
    return facts


def maps(cfg: MapsConfig) -> dict:
    """The feasibility map and the time-to-dock map: figures and maps.json in ``cfg.out``; return the facts."""
    from experiments.figures import dock_time_figure, feasibility_figure
    from experiments.maps import dock_time_map, feasibility_map

    out = prepare_output(cfg.out)
    config = SliderConfig()
    t0 = time.perf_counter()
    fmap = feasibility_map(config, extent=cfg.extent, resolution=cfg.feasibility_resolution, scan=cfg.scan)
    t_feas = time.perf_counter() - t0
    feasibility_figure(fmap, config, out / "feasibility.png")
    print(f"feasibility at rest, u_policy = 0, {cfg.feasibility_resolution}^2 points per heading ({t_feas:.1f} s):")
    for off, frac in zip(fmap.offsets, fmap.fractions()):
        print(f"  theta - psi = {off:5.3f} rad: optimal {100 * frac['optimal']:5.1f}%, "
              f"relaxed {100 * frac['relaxed']:5.1f}%, fallback {100 * frac['fallback']:5.1f}%")
    if fmap.cone is not None:
        outside = fmap.h1 >= 0
        print(f"  feasible heading cone outside the keep-out: median {np.median(fmap.cone[outside]):.3f} rad, "
              f"range {fmap.cone[outside].min():.3f}..{fmap.cone[outside].max():.3f} rad")

    t0 = time.perf_counter()
    moving = cfg.station != "fixed"
    env_kwargs = {"station_motion": station.CHOICES[cfg.station]} if moving else None
    dmaps = dock_time_map(cfg.agents, config, extent=cfg.extent, resolution=cfg.resolution, workers=cfg.workers,
                          env_kwargs=env_kwargs)
    t_dock = time.perf_counter() - t0
    dock_name = f"dock_time_{cfg.station}.png" if moving else "dock_time.png"
    dock_time_figure(dmaps, config, out / dock_name, label=f", {cfg.station} port" if moving else "")
    n_eps = sum(len(m.time) for m in dmaps.values())
    print(f"time to dock from rest, heading at the port's bearing, shield on, {cfg.station} port "
          f"({n_eps} episodes in {t_dock:.0f} s):")
    facts: dict = {"feasibility": {"offsets": fmap.offsets, "fractions": fmap.fractions(), "seconds": t_feas,
                                   "resolution": cfg.feasibility_resolution, "u_policy": fmap.u_policy},
                   "dock_time": {}, "config": {k: (str(v) if isinstance(v, Path) else v)
                                               for k, v in asdict(cfg).items()}}
    for name, m in dmaps.items():
        docked = np.isfinite(m.time)
        fails = {o: int((m.outcome == o).sum()) for o in ("timeout", "collided", "off table")}
        line = (f"  {name}: docked {docked.sum()}/{len(m.time)}"
                + (f", median {np.median(m.time[docked]):.1f} s, range {m.time[docked].min():.1f}.."
                   f"{m.time[docked].max():.1f} s" if docked.any() else "")
                + f"; failures {fails}; stalled {int(m.stalled.sum())}")
        print(line)
        facts["dock_time"][name] = {"starts": m.starts[:, :2], "time": m.time, "outcome": m.outcome.tolist(),
                                    "stalled": m.stalled}
    facts["dock_time_seconds"] = t_dock
    (out / "maps.json").write_text(json.dumps(_jsonable(facts), indent=1))
    print(f"wrote {out}/: feasibility.png, {dock_name}, maps.json")
    return facts


def animate(cfg: AnimateConfig) -> dict:
    """Run one seeded episode of ``cfg.agent`` and write it as a GIF; return the GIF's facts."""
    from experiments.animation import animate_episode
    from experiments.evaluation import make_agent
    from experiments.rollout import make_agent_env, run_episode

    suffix = "" if cfg.station == "fixed" else f"_{cfg.station}"
    path = Path(cfg.out) if cfg.out is not None else Path("outputs/animate") / f"{cfg.agent}{suffix}.gif"
    prepare_output(path.parent)
    env_kwargs = {"start_view": cfg.start_view, "station_motion": station.CHOICES[cfg.station]}
    env_config = SliderConfig(**env_kwargs)
    agent = make_agent(cfg.agent, cfg.seed, env_config)
    env = make_agent_env(agent, shield=cfg.shield, **env_kwargs)
    try:
        ep = run_episode(env, agent, seed=cfg.seed)
    finally:
        env.close()
    outcome = (f"docked in {ep.time:.2f} s" if ep.docked else "left the table" if ep.off_table
               else f"not docked after {ep.time:.2f} s")
    t0 = time.perf_counter()
    title = (f"{cfg.agent}, shield {'on' if cfg.shield else 'off'}, seed {cfg.seed}"
             + ("" if cfg.station == "fixed" else f", {cfg.station} port"))
    res = animate_episode(ep, env_config, path, fps=cfg.fps, speed=cfg.speed, max_frames=cfg.max_frames,
                          title=title, size_px=cfg.size)
    print(f"{title}: start {np.round(ep.states[0, :3], 3).tolist()}, {outcome}; {res['frames']} frames "
          f"({res['seconds']:.1f} s at {cfg.fps:g} fps) drawn in {time.perf_counter() - t0:.1f} s, "
          f"{res['bytes'] / 1e6:.2f} MB -> {path}")
    return {**res, "docked": ep.docked, "time": ep.time, "path": str(path)}


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    return obj


def cli(argv: list[str] | None = None) -> dict:
    argv = sys.argv[1:] if argv is None else argv
    try:
        if argv[:1] == ["reproduce"]:
            return reproduce(tyro.cli(ReproduceConfig, args=argv[1:], prog="evaluate.py reproduce"))
        if argv[:1] == ["maps"]:
            return maps(tyro.cli(MapsConfig, args=argv[1:], prog="evaluate.py maps"))
        if argv[:1] == ["animate"]:
            return animate(tyro.cli(AnimateConfig, args=argv[1:], prog="evaluate.py animate"))
        return main(tyro.cli(EvaluateConfig, args=argv, prog="evaluate.py"))
    except ValueError as exc:
        raise SystemExit(f"evaluate.py: error: {exc}") from None


if __name__ == "__main__":
    cli()

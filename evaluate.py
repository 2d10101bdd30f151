"""Compare barrier violations with and without the CBF shield, across agents.

    python evaluate.py                 # the main job (the compare subcommand): every available agent, shield on and off
    python evaluate.py --help          # the comparison's options and the subcommands
    python evaluate.py reproduce       # the paper's two simulation studies as figures
    python evaluate.py --station moving --ignore-model-config station_motion
                                       # the same comparison docking onto a moving station (the shipped
                                       # PPO models, trained at the fixed port, allowed to differ)
    python evaluate.py --preset realistic   # the same under a realistic table: 0.5% gains, a 0.08 N disturbance,
                                       # a 0.4 mm motion-capture estimate and a 10 ms actuation delay
    python evaluate.py --model logs/ppo/SliderDock-v0_1   # also an rl-zoo3 run (or --model m.zip --hold 10)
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
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Annotated, Literal, Union

import numpy as np
import tyro

from agents.ppo import IGNORABLE, LoadOptions, model_layout
from experiments.checkpoint import ChunkLog, file_digests, guard, resume_command, tyro_args
from experiments.evaluation import (BUILTIN_AGENTS, EVALUATE_COLUMNS, PPO_AGENTS, Job, available_agents, check_jobs,
                                    chunks, model_agent_name, ppo_model_path, run_jobs)
from experiments.engine import Engine
from experiments.metrics import format_table, summarise, summary
from experiments.outputs import check_out
from experiments.stats import bootstrap_ci
from slider_gym import station
from slider_gym.config import PRESETS
from slider_gym.config import SliderConfig


@dataclass(frozen=True)
class EvaluateConfig:
    """Compare agents with the shield on and off on seeded episodes.

    Loading a PPO model runs no code from its files: the SB3 zip's JSON data and weights (torch.load with
    weights_only=True) and the JSON VecNormalize statistics are read as data. Pickled files (a VecNormalize
    .pkl, e.g. rl-zoo3's) are refused unless --allow-pickle, which runs their code; convert a trusted one
    once with python -m agents.convert_model PATH."""

    agents: Annotated[tuple[str, ...], tyro.conf.arg(
        help_behavior_hint="(default: nominal, random and every PPO model present)")] = ()
    """Agents to compare (nominal, random, adversarial, ppo-shielded, ppo-unshielded); the shipped PPO models are
    in agents/models/."""
    episodes: int = 100
    """Episodes per row (N)."""
    seed: int = 100_000
    """Seed of the first episode; episode i uses seed + i in every row. Away from the training seeds."""
    out: Path = Path("outputs/evaluate")
    """Output folder for the table (CSV, JSON) and the figures (created if missing; an existing file is
    refused)."""
    start_view: Literal["in_view", "out_of_view", "any"] = "in_view"
    """Start distribution: the port in the camera's view, out of it, or any heading."""
    backend: Literal["fast", "cvxpy"] = "fast"
    """The shield's QP backend."""
    station: Literal["fixed", "moving", "constant", "circle", "random"] = "fixed"
    """The docking station: fixed at the origin (the paper), or moving (``moving`` is the seeded random smooth
    path; ``constant`` velocity and ``circle`` are the others), at the config's station speed and turn rate."""
    preset: Literal["paper", "realistic"] = "paper"
    """The declared uncertainty of the plant and of the shield: the paper's exact model, or ``realistic``
    (``slider_gym.config.REALISTIC``: gains, mass and inertia to 0.5%, a 0.08 N disturbance, a 0.4 mm / 0.4 mrad
    motion-capture estimate and a one-period actuation delay), each episode's plant drawn within it."""
    workers: Annotated[int, tyro.conf.arg(help_behavior_hint=lambda n: f"(default: the number of CPUs, {n} here)")] = (
        field(default_factory=lambda: os.cpu_count() or 1))
    """Worker processes for the episodes (with --engine ray and no --address: the local Ray's CPUs)."""
    engine: Literal["local", "ray"] = "local"
    """Where the episodes run: the local process pool, or Ray tasks (the [ray] extra)."""
    address: Annotated[str | None, tyro.conf.arg(help_behavior_hint="(default: a local ray.init())")] = None
    """A running Ray cluster to connect to (with --engine ray), e.g. auto."""
    seed_models: Annotated[tuple[Path, ...], tyro.conf.arg(help_behavior_hint="(default: none)")] = ()
    """Folders of PPO models, one training seed each (train.py --seeds writes <out>/seed_<s>/): the PPO agents
    in each are also evaluated on the same episodes, and a table across the folders gives each agent's mean
    success rate, violating-episode rate and time to dock with a 95% bootstrap CI over the seeds."""
    trajectories: int = 10
    """Episodes per setting drawn in the trajectory overlay."""
    models_dir: Annotated[Path | None, tyro.conf.arg(
        help_behavior_hint="(default: the models shipped in the installed agents package)")] = None
    """Where the trained PPO models are."""
    model: Annotated[tuple[Path, ...], tyro.conf.arg(help_behavior_hint="(default: none)")] = ()
    """Further PPO models to compare, each named in the table by its file's stem or its run folder's name:
    a model saved by train.py (<stem>.zip with <stem>.json and <stem>_vecnormalize.json beside it), a plain
    SB3 zip (with --hold, and --vecnormalize if it was trained under VecNormalize), or an rl-zoo3 log folder
    (logs/ppo/SliderDock-v0_1; the hold is read from its config.yml)."""
    hold: Annotated[int | None, tyro.conf.arg(help_behavior_hint="(default: the hold the model records)")] = None
    """Control periods per policy action of a plain SB3 --model zip (which does not record it). A --model that
    records its hold is evaluated at that hold: a different --hold is an error (the shipped and --models-dir
    models are not affected)."""
    vecnormalize: Annotated[Path | None, tyro.conf.arg(help_behavior_hint="(default: none)")] = None
    """The VecNormalize statistics of a plain SB3 --model zip: JSON (python -m agents.convert_model writes
    it from a .pkl), or a .pkl with --allow-pickle."""
    allow_pickle: bool = False
    """Also load pickled model files (a VecNormalize .pkl, such as rl-zoo3's vecnormalize.pkl; the SB3 zip's
    cloudpickled entries) with SB3's own loaders. Unpickling runs code from the file: use it only for files
    you trust. Without it, nothing in a model's files is executed: the zip's JSON data and its weights
    (torch.load with weights_only=True) and JSON statistics are read as data, and a pickle is refused."""
    ignore_model_config: Annotated[tuple[str, ...], tyro.conf.arg(help_behavior_hint="(default: none)")] = ()
    """Evaluate PPO models although this evaluation differs from their training on these fields (hold, dt,
    mass, inertia, c, u_max, a, theta_v, station_motion, station_speed, station_turn_rate, station_course),
    with a warning; e.g. station_motion to run the fixed-port models with --station moving. Without it, such
    a difference is an error that names the fields."""
    resume: bool = False
    """Continue the run in --out from its chunk log (evaluate.chunks.jsonl: each finished job, written as it
    finishes), running only the jobs it lacks; refused if the log's settings differ. The outputs are those of
    an uninterrupted run. Without it a run starts a new log."""
    retries: int = 2
    """Times a job whose worker process died is run again before the run stops (it can then be resumed)."""

    def __post_init__(self) -> None:
        known = list(BUILTIN_AGENTS) + list(PPO_AGENTS)
        bad = [a for a in self.agents if a not in known]
        if bad:
            raise ValueError(f"unknown agent(s) {bad}; choose from {known}")
        bad = [f for f in self.ignore_model_config if f not in IGNORABLE]
        if bad:
            raise ValueError(f"--ignore-model-config: unknown field(s) {bad}; choose from {list(IGNORABLE)}")
        if self.hold is not None and self.hold < 1:
            raise ValueError(f"hold must be >= 1, got {self.hold}")
        for p in self.model:
            if not p.exists():
                raise ValueError(f"--model {str(p)!r} does not exist")
        names = [model_agent_name(p) for p in self.model]
        clash = [n for n in names if n in known or names.count(n) > 1]
        if clash:
            raise ValueError(f"--model names {clash} repeat or clash with the agents {known}: rename the files")
        if self.vecnormalize is not None and not self.vecnormalize.is_file():
            raise ValueError(f"--vecnormalize {str(self.vecnormalize)!r} does not exist")
        if self.vecnormalize is not None and not any(model_layout(p) == "sb3" for p in self.model):
            raise ValueError("--vecnormalize gives the statistics of a plain SB3 --model zip, and there is none "
                             "(train.py's models and rl-zoo3's runs carry their own)")
        if self.episodes <= 0:
            raise ValueError(f"episodes must be > 0, got {self.episodes}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        check_out("--out", self.out, "folder")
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
        if self.retries < 0:
            raise ValueError(f"retries must be >= 0, got {self.retries}")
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

    def __post_init__(self) -> None:
        check_out("--out", self.out, "folder")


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
    ignore_model_config: Annotated[tuple[str, ...], tyro.conf.arg(help_behavior_hint="(default: none)")] = ()
    """Run the PPO agents although the map's environment differs from their training on these fields, with a
    warning (e.g. station_motion with --station circle); without it, such a difference is an error."""

    def __post_init__(self) -> None:
        known = list(BUILTIN_AGENTS) + list(PPO_AGENTS)
        bad = [a for a in self.agents if a not in known]
        if bad or not self.agents:
            raise ValueError(f"unknown or no agent(s) {bad}; choose from {known}")
        check_out("--out", self.out, "folder")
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
    out: Annotated[Path | None, tyro.conf.arg(
        help_behavior_hint="(default: outputs/animate/<agent>.gif, or <agent>_<station>.gif off the fixed station)")] = None
    """The GIF file to write, ending in .gif; a folder is refused."""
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
    ignore_model_config: Annotated[tuple[str, ...], tyro.conf.arg(help_behavior_hint="(default: none)")] = ()
    """Run a PPO agent although this episode's environment differs from its training on these fields, with a
    warning (e.g. station_motion with --station moving); without it, such a difference is an error."""

    def __post_init__(self) -> None:
        known = list(BUILTIN_AGENTS) + list(PPO_AGENTS)
        if self.agent not in known:
            raise ValueError(f"unknown agent {self.agent!r}; choose from {known}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if self.out is not None:
            check_out("--out", self.out, "file", suffix=".gif")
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


ACROSS_METRICS = ("success_rate", "violation_episode_rate", "cost_per_episode", "median_time_to_dock")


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
             f"{'cost / episode':>22}  {'t dock [s]':>22}  seeds docking", "-" * 139]
    for r in across:
        lines.append(f"{r['agent']:15} {'on' if r['shield'] else 'off':6} {r['seeds']:5d}  "
                     f"{ci(r, 'success_rate', 100, '{:.1f}'):>22}  {ci(r, 'violation_episode_rate', 100, '{:.1f}'):>22}  "
                     f"{ci(r, 'cost_per_episode', 1, '{:.1f}'):>22}  "
                     f"{ci(r, 'median_time_to_dock', 1, '{:.1f}'):>22}  {r['seeds_docking']:13d}")
    return "\n".join(lines)


def main(cfg: EvaluateConfig) -> dict:
    """Run the comparison; return the summary table and per-episode rows (also written to ``cfg.out``)."""
    out = prepare_output(cfg.out)
    agents = list(cfg.agents) or available_agents(cfg.models_dir)
    env_kwargs = (("start_view", cfg.start_view), ("terminate_on_collision", False),
                  ("station_motion", station.CHOICES[cfg.station]))
    if cfg.preset != "paper":
        env_kwargs += (("uncertainty", PRESETS[cfg.preset]),)
    seeds = [cfg.seed + i for i in range(cfg.episodes)]
    # each job runs its seeds together in one vector environment: one job per worker and row (the 8 rows balance
    # the load; smaller chunks for balance cost more in per-step overhead than they win)
    size = -(-cfg.episodes // cfg.workers)
    load = LoadOptions(allow_pickle=cfg.allow_pickle, ignore_config=cfg.ignore_model_config)
    named = {model_agent_name(p): str(p) for p in cfg.model}
    # --hold is checked against (or, for a plain SB3 zip, gives) the hold of the --model entries; --vecnormalize
    # is a plain zip's statistics
    loads = {name: replace(load, hold=cfg.hold, vecnormalize=None if cfg.vecnormalize is None or
                           model_layout(p) != "sb3" else str(cfg.vecnormalize)) for name, p in named.items()}
    agents += list(named)
    jobs = [Job(agent, shield, part, backend=cfg.backend, env_kwargs=env_kwargs,
                models_dir=None if cfg.models_dir is None else str(cfg.models_dir),
                keep_trajectories=tuple(seeds[:cfg.trajectories]), model=named.get(agent),
                load=loads.get(agent, load))
            for agent in agents for shield in (True, False) for part in chunks(seeds, size)]
    seed_jobs = [Job(agent, shield, part, backend=cfg.backend, env_kwargs=env_kwargs, models_dir=str(d), load=load)
                 for d in cfg.seed_models for agent in PPO_AGENTS if ppo_model_path(agent, d).is_file()
                 for shield in (True, False) for part in chunks(seeds, size)]
    check_jobs(jobs + seed_jobs)
    engine = Engine(cfg.engine, cfg.workers, cfg.address, retries=cfg.retries)
    # the log's settings: what defines the jobs (and the model files they read), not where they run
    settings = {k: v for k, v in asdict(cfg).items() if k not in ("out", "resume", "retries", "engine", "address")}
    stems = [ppo_model_path(a, cfg.models_dir) for a in agents if a in PPO_AGENTS]
    stems += [ppo_model_path(a, d) for d in cfg.seed_models for a in PPO_AGENTS]
    files = [p for z in stems for p in z.parent.glob(z.stem + "*")]
    files += [f for p in cfg.model for f in (p.rglob("*") if p.is_dir() else p.parent.glob(p.stem + "*"))]
    files += [cfg.vecnormalize] if cfg.vecnormalize is not None else []
    settings["model_files"] = file_digests(sorted(set(files)))
    log = ChunkLog.open(out / "evaluate.chunks.jsonl", "evaluate", settings, jobs + seed_jobs, cfg.resume)
    if cfg.resume:
        print(f"resuming: {log.resumed} of {len(jobs + seed_jobs)} jobs read from {log.path}")
    t0 = time.perf_counter()
    with guard(log, resume_command("evaluate.py", tyro_args(cfg)), "evaluate.py"):
        everything = run_jobs(jobs + seed_jobs, engine, f"{len(agents)} agents x shield on/off x {cfg.episodes} "
                              f"episodes" + (f" + {len(cfg.seed_models)} seed folders" if cfg.seed_models else ""),
                              log=log)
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
          f"start_view={cfg.start_view}, station={cfg.station}, preset={cfg.preset}, backend={cfg.backend}; safety "
          f"counted outside the "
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
    config = {k: (str(v) if isinstance(v, Path) else [str(p) for p in v] if k in ("seed_models", "model")
                  else v) for k, v in asdict(cfg).items() if k != "resume"}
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
    print(f"wrote {out}/: summary.csv, summary.json, rates.png, trajectories.png, {log.path.name}")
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
                          env_kwargs=env_kwargs, ignore_model_config=cfg.ignore_model_config)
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
    agent = make_agent(cfg.agent, cfg.seed, env_config, options=LoadOptions(ignore_config=cfg.ignore_model_config))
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


SUBCOMMANDS = {EvaluateConfig: main, ReproduceConfig: reproduce, MapsConfig: maps, AnimateConfig: animate}
Command = Union[
    Annotated[EvaluateConfig, tyro.conf.subcommand("compare")],
    Annotated[ReproduceConfig, tyro.conf.subcommand("reproduce")],
    Annotated[MapsConfig, tyro.conf.subcommand("maps")],
    Annotated[AnimateConfig, tyro.conf.subcommand("animate")],
]


def cli(argv: list[str] | None = None) -> dict:
    """Parse ``argv`` (default: the command line) into one subcommand's config and run it.

    ``compare`` is the default: its options are accepted without naming it (tyro's
    ``CascadeSubcommandArgs``), so ``evaluate.py --episodes 5`` is ``evaluate.py compare --episodes 5``,
    and ``--help`` lists its options with the subcommands.
    """
    prog = Path(sys.argv[0]).name if argv is None else "evaluate.py"
    try:
        cfg = tyro.cli(Command, args=argv, prog=prog, default=EvaluateConfig(),
                       config=(tyro.conf.CascadeSubcommandArgs,),
                       description="Compare barrier violations with and without the CBF shield, across agents "
                                   "(compare, the default), or run one of the other studies.")
        return SUBCOMMANDS[type(cfg)](cfg)
    except ValueError as exc:
        raise SystemExit(f"{prog}: error: {exc}") from None


def entry_point() -> None:
    """The ``slider-dock-evaluate`` command of an installed package: :func:`cli` on the command line."""
    cli()


if __name__ == "__main__":
    cli()

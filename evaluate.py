"""Compare barrier violations with and without the CBF shield, across agents.

    python evaluate.py                 # the main job: every available agent, shield on and off
    python evaluate.py --help          # options
    python evaluate.py reproduce       # the paper's two simulation studies as figures
    python evaluate.py --station moving   # the same comparison docking onto a moving station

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
from experiments.metrics import format_table, summarise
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
    """Worker processes for the episodes."""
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


def main(cfg: EvaluateConfig) -> dict:
    """Run the comparison; return the summary table and per-episode rows (also written to ``cfg.out``)."""
    out = prepare_output(cfg.out)
    agents = list(cfg.agents) or available_agents(cfg.models_dir)
    env_kwargs = (("start_view", cfg.start_view), ("terminate_on_collision", False),
                  ("station_motion", station.CHOICES[cfg.station]))
    seeds = [cfg.seed + i for i in range(cfg.episodes)]
    # each job runs its seeds together in one vector environment; a few jobs per worker balance the load
    size = cfg.episodes if cfg.workers == 1 else -(-cfg.episodes // (2 * cfg.workers))
    jobs = [Job(agent, shield, part, backend=cfg.backend, env_kwargs=env_kwargs,
                models_dir=None if cfg.models_dir is None else str(cfg.models_dir),
                keep_trajectories=tuple(seeds[:cfg.trajectories]))
            for agent in agents for shield in (True, False) for part in chunks(seeds, size)]
    t0 = time.perf_counter()
    rows = run_jobs(jobs, cfg.workers, f"{len(agents)} agents x shield on/off x {cfg.episodes} episodes")
    wall = time.perf_counter() - t0
    table = summarise(rows)

    print(format_table(table, EVALUATE_COLUMNS))
    print(f"\n{len(rows)} episodes in {wall:.0f} s; seeds {cfg.seed}..{cfg.seed + cfg.episodes - 1}, "
          f"start_view={cfg.start_view}, station={cfg.station}, backend={cfg.backend}; safety counted outside the "
          f"capture radius, relative to the port")

    with open(out / "summary.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(table[0]))
        writer.writeheader()
        writer.writerows(table)
    episodes = [{k: v for k, v in r.items() if k != "xy"} for r in rows]
    config = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()}
    env_config = SliderConfig.from_dict(dict(env_kwargs))
    result = {"config": config, "agents": agents, "wall_s": wall, "table": table, "episodes": episodes,
              "env_config": env_config.to_dict()}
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
        return main(tyro.cli(EvaluateConfig, args=argv, prog="evaluate.py"))
    except ValueError as exc:
        raise SystemExit(f"evaluate.py: error: {exc}") from None


if __name__ == "__main__":
    cli()

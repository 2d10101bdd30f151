"""Evaluate agents with and without the shield: per-episode metrics and per-row summaries.

Used by ``evaluate.py`` and ``benchmarks/safety_montecarlo.py``. An episode's
safety metrics count only states outside the capture radius (where the port is
reached and the shield's capture rule replaces the singular rows), and lock
losses only on steps where the capture rule was not in force.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from agents.baselines import AdversarialAgent, RandomAgent
from agents.nominal import NominalController
from slider_gym.config import SliderConfig
from experiments.rollout import Episode, make_env, run_episode

MODELS_DIR = Path(__file__).resolve().parent.parent / "agents" / "models"
BUILTIN_AGENTS = ("nominal", "random", "adversarial")
PPO_AGENTS = {"ppo-shielded": "ppo_shielded.zip", "ppo-unshielded": "ppo_unshielded.zip"}


def available_agents(models_dir: Path = MODELS_DIR) -> list[str]:
    """The agents ``evaluate.py`` compares by default: nominal, random, and each shipped PPO model."""
    names = ["nominal", "random"]
    names += [name for name, file in PPO_AGENTS.items() if (models_dir / file).is_file()]
    return names


def make_agent(name: str, seed: int, config: SliderConfig, models_dir: Path = MODELS_DIR):
    """Build the agent called ``name`` (seeded where it is random)."""
    if name == "nominal":
        return NominalController()
    if name == "random":
        return RandomAgent(u_max=config.u_max, seed=seed)
    if name == "adversarial":
        return AdversarialAgent(a=config.a, u_max=config.u_max, seed=seed)
    if name in PPO_AGENTS:
        from agents.ppo import load_policy

        return load_policy(models_dir / PPO_AGENTS[name])
    raise ValueError(f"unknown agent {name!r}; choose from {list(BUILTIN_AGENTS) + list(PPO_AGENTS)}")


def episode_metrics(ep: Episode, config: SliderConfig) -> dict[str, Any]:
    """Safety and performance of one episode.

    Returns a dict with ``min_h1`` (over states outside the capture radius),
    ``violating_steps`` (such states with h1 < 0), ``steps``, ``lock_lost`` (the
    lock was lost on a step without the capture rule, after having been held),
    ``lock_lost_steps``, ``docked``, ``time_to_dock`` [s] (NaN if not docked),
    ``mean_correction`` (mean ``|u_applied - u_policy|`` of the shield; NaN
    without a shield), ``relaxed`` and
    ``fallback`` (counts of QP solves with those statuses).
    """
    after = ep.states[1:]
    outside = np.hypot(after[:, 0], after[:, 1]) > config.capture
    h1 = ep.h[1:, 0][outside]
    lock = np.minimum(ep.h[:, 1], ep.h[:, 2])
    held_before = np.maximum.accumulate(lock >= 0.0)[:-1]
    lost = held_before & (lock[1:] < 0.0) & ~ep.in_capture
    shielded = bool(ep.steps) and ep.status[0] != "none"
    corr = np.linalg.norm(ep.u_applied - ep.u_policy, axis=1) if shielded else np.zeros(0)
    return {
        "min_h1": float(h1.min()) if h1.size else math.inf,
        "violating_steps": int((h1 < 0.0).sum()),
        "steps": int(ep.steps),
        "lock_lost": bool(lost.any()),
        "lock_lost_steps": int(lost.sum()),
        "docked": bool(ep.docked),
        "time_to_dock": float(ep.time) if ep.docked else math.nan,
        "mean_correction": float(corr.mean()) if corr.size else math.nan,
        "relaxed": int((ep.status == "relaxed").sum()),
        "fallback": int((ep.status == "fallback").sum()),
    }


@dataclass(frozen=True)
class Job:
    """One evaluation episode: which agent, shield on or off, which seed, which env settings."""

    agent: str
    shield: bool
    seed: int
    backend: str = "fast"
    env_kwargs: tuple[tuple[str, Any], ...] = ()
    shield_overrides: tuple[tuple[str, Any], ...] = ()
    models_dir: str = str(MODELS_DIR)
    keep_trajectory: bool = False


def run_job(job: Job) -> dict[str, Any]:
    """Run one :class:`Job` (a top-level function, so it can run in a worker process)."""
    env_kwargs = dict(job.env_kwargs)
    env_kwargs.setdefault("terminate_on_collision", False)
    probe = SliderConfig.from_dict(env_kwargs)
    agent = make_agent(job.agent, job.seed, probe, Path(job.models_dir))
    env = make_env(shield=job.shield, backend=job.backend, observation_kind=agent.observation_kind,
                   shield_overrides=dict(job.shield_overrides) if job.shield else None, **env_kwargs)
    try:
        ep = run_episode(env, agent, seed=job.seed)
    finally:
        env.close()
    row = {"agent": job.agent, "shield": job.shield, "seed": job.seed, **episode_metrics(ep, env.unwrapped.config)}
    if job.keep_trajectory:
        row["xy"] = ep.states[:, :2]
    return row


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One summary row per (agent, shield) in first-seen order, with the metrics of ``evaluate.py``."""
    keys: list[tuple[str, bool]] = []
    for r in rows:
        if (r["agent"], r["shield"]) not in keys:
            keys.append((r["agent"], r["shield"]))
    table = []
    for agent, shield in keys:
        sel = [r for r in rows if r["agent"] == agent and r["shield"] == shield]
        n = len(sel)
        steps = sum(r["steps"] for r in sel)
        ttd = [r["time_to_dock"] for r in sel if r["docked"]]
        table.append({
            "agent": agent,
            "shield": shield,
            "episodes": n,
            "success_rate": sum(r["docked"] for r in sel) / n,
            "violation_episode_rate": sum(r["violating_steps"] > 0 for r in sel) / n,
            "lock_lost_episode_rate": sum(r["lock_lost"] for r in sel) / n,
            "min_h1": min(r["min_h1"] for r in sel),
            "violation_time_fraction": sum(r["violating_steps"] for r in sel) / max(steps, 1),
            "median_time_to_dock": float(np.median(ttd)) if ttd else math.nan,
            "mean_correction": float(np.mean([r["mean_correction"] for r in sel])),
            "relaxed_solves": sum(r["relaxed"] for r in sel),
            "fallback_solves": sum(r["fallback"] for r in sel),
            "steps": steps,
        })
    return table


# (key, title, width, format of the value)
TABLE_COLUMNS: list[tuple[str, str, int, Callable[[Any], str]]] = [
    ("agent", "agent", 15, str),
    ("shield", "shield", 6, lambda v: "on" if v else "off"),
    ("success_rate", "docked", 7, lambda v: f"{100 * v:.0f}%"),
    ("violation_episode_rate", "h1<0 eps", 8, lambda v: f"{100 * v:.0f}%"),
    ("lock_lost_episode_rate", "lock lost", 9, lambda v: f"{100 * v:.0f}%"),
    ("min_h1", "min h1", 10, lambda v: f"{v:.3g}"),
    ("violation_time_fraction", "time h1<0", 9, lambda v: f"{100 * v:.2f}%"),
    ("median_time_to_dock", "t dock [s]", 10, lambda v: f"{v:.1f}"),
    ("mean_correction", "correction", 10, lambda v: f"{v:.3f}"),
    ("relaxed_solves", "relaxed", 8, str),
    ("fallback_solves", "fallback", 8, str),
]


def format_table(table: list[dict[str, Any]]) -> str:
    """The summary as a fixed-width text table (text columns left-aligned, numbers right-aligned).

    A missing value (``None``, as NaN is stored in JSON) prints as ``-``.
    """
    def cell(text: str, i: int, width: int) -> str:
        return f"{text:<{width}s}" if i < 2 else f"{text:>{width}s}"

    head = " ".join(cell(title, i, w) for i, (_, title, w, _) in enumerate(TABLE_COLUMNS))
    lines = [head, "-" * len(head)]
    for row in table:
        lines.append(" ".join(cell("-" if row[k] is None else fmt(row[k]), i, w)
                              for i, (k, _, w, fmt) in enumerate(TABLE_COLUMNS)))
    return "\n".join(lines)

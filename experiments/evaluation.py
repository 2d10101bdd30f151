"""Evaluate named agents with and without the shield, episode by episode.

Used by ``evaluate.py`` and ``benchmarks/safety_montecarlo.py``. The metrics are
those of :mod:`experiments.metrics`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents import SHIPPED_MODELS, AdversarialAgent, NominalController, RandomAgent, load_policy
from agents.ppo import model_files, models_dir
from experiments.metrics import episode_metrics
from experiments.rollout import make_agent_env, run_episode
from slider_gym.config import SliderConfig

BUILTIN_AGENTS = ("nominal", "random", "adversarial")
PPO_AGENTS = tuple(SHIPPED_MODELS)
EVALUATE_COLUMNS = ("agent", "shield", "success_rate", "violation_episode_rate", "lock_lost_episode_rate", "min_h1",
                    "violation_time_fraction", "median_time_to_dock", "mean_correction", "relaxed_solves",
                    "fallback_solves", "stall_episode_rate", "off_table_episode_rate")
"""The columns of ``evaluate.py``'s table."""


def ppo_model_path(name: str, models: Path | None = None) -> Path:
    """The ``.zip`` of PPO agent ``name`` in ``models`` (default: the shipped models)."""
    if name not in SHIPPED_MODELS:
        raise ValueError(f"unknown PPO agent {name!r}; choose from {list(SHIPPED_MODELS)}")
    return model_files((models or models_dir()) / SHIPPED_MODELS[name])["zip"]


def available_agents(models: Path | None = None) -> list[str]:
    """The agents ``evaluate.py`` compares by default: nominal, random, and each PPO model present."""
    return ["nominal", "random"] + [name for name in PPO_AGENTS if ppo_model_path(name, models).is_file()]


def make_agent(name: str, seed: int, config: SliderConfig, models: Path | None = None):
    """Build the agent called ``name`` (seeded where it is random)."""
    if name == "nominal":
        return NominalController()
    if name == "random":
        return RandomAgent(u_max=config.u_max, seed=seed)
    if name == "adversarial":
        return AdversarialAgent(a=config.a, u_max=config.u_max, seed=seed)
    if name in PPO_AGENTS:
        return load_policy(ppo_model_path(name, models), name=name)
    raise ValueError(f"unknown agent {name!r}; choose from {list(BUILTIN_AGENTS) + list(PPO_AGENTS)}")


@dataclass(frozen=True)
class Job:
    """One evaluation episode: which agent, shield on or off, which seed, which env settings.

    ``models_dir`` is the folder of the PPO models; ``None`` means the shipped ones.
    """

    agent: str
    shield: bool
    seed: int
    backend: str = "fast"
    env_kwargs: tuple[tuple[str, Any], ...] = ()
    shield_overrides: tuple[tuple[str, Any], ...] = ()
    models_dir: str | None = None
    keep_trajectory: bool = False


def run_job(job: Job) -> dict[str, Any]:
    """Run one :class:`Job` (a top-level function, so it can run in a worker process)."""
    env_kwargs = dict(job.env_kwargs)
    env_kwargs.setdefault("terminate_on_collision", False)
    probe = SliderConfig.from_dict(env_kwargs)
    models = None if job.models_dir is None else Path(job.models_dir)
    agent = make_agent(job.agent, job.seed, probe, models)
    env = make_agent_env(agent, shield=job.shield, backend=job.backend,
                         shield_overrides=dict(job.shield_overrides) if job.shield else None, **env_kwargs)
    try:
        ep = run_episode(env, agent, seed=job.seed)
    finally:
        env.close()
    row = {"agent": job.agent, "shield": job.shield, "seed": job.seed, **episode_metrics(ep, env.unwrapped.config)}
    if job.keep_trajectory:
        row["xy"] = ep.relative  # in the port's frame
    return row

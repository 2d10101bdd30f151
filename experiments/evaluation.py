"""Evaluate named agents with and without the shield on seeded episodes.

Used by ``evaluate.py`` and ``benchmarks/safety_montecarlo.py``. A :class:`Job` is a
batch of seeds for one agent and shield setting; :func:`run_job` runs them together
in one native vector environment (:func:`experiments.rollout.run_vector_episodes`,
the same episodes, bit for bit, as one by one in the single-env stack), with the
agent built once per job and a PPO model loaded once per process. The metrics are
those of :mod:`experiments.metrics`.
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents import SHIPPED_MODELS, AdversarialAgent, NominalController, RandomAgent, load_policy
from agents.ppo import LoadOptions, ModelConfigMismatchWarning, model_files, models_dir
from experiments.checkpoint import ChunkLog
from experiments.engine import Engine, run_tasks
from experiments.metrics import episode_metrics
from experiments.rollout import make_agent_env, run_episode, run_vector_episodes
from slider_gym.config import SliderConfig

BUILTIN_AGENTS = ("nominal", "random", "adversarial")
SEEDED_AGENTS = ("random", "adversarial")
"""Agents with a random generator of their own, seeded per episode (one agent per episode)."""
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


def model_agent_name(path: Path) -> str:
    """The table's name of the PPO model at ``path`` (``evaluate.py --model``): its file's stem, or its
    rl-zoo3 run folder's name."""
    p = Path(path)
    if p.suffix == ".zip" and (p.with_suffix("") / "config.yml").is_file():
        return p.parent.name  # the <env>.zip of an rl-zoo3 run: the run's folder (SliderDock-v0_1)
    return p.stem if p.suffix == ".zip" else p.name


def available_agents(models: Path | None = None) -> list[str]:
    """The agents ``evaluate.py`` compares by default: nominal, random, and each PPO model present."""
    return ["nominal", "random"] + [name for name in PPO_AGENTS if ppo_model_path(name, models).is_file()]


def make_agent(name: str, seed: int, config: SliderConfig, models: Path | None = None, model: str | None = None,
               options: LoadOptions | None = None, warn: bool = True):
    """Build the agent called ``name`` (seeded where it is random).

    A PPO agent is a shipped one (in ``models``, default the shipped folder) or, with ``model``, the model at
    that path (any layout :func:`agents.load_policy` reads), loaded with ``options`` and checked against
    ``config``, the evaluation environment's. ``warn=False`` silences the warning of an evaluation that
    differs from the training as ``options.ignore_config`` allows (the workers repeat what the main process
    already said)."""
    if model is not None:
        return _load_ppo(str(model), name, config, options or LoadOptions(), warn)
    if name == "nominal":
        return NominalController()
    if name == "random":
        return RandomAgent(u_max=config.u_max, seed=seed)
    if name == "adversarial":
        return AdversarialAgent(a=config.a, u_max=config.u_max, seed=seed)
    if name in PPO_AGENTS:
        return _load_ppo(str(ppo_model_path(name, models)), name, config, options or LoadOptions(), warn)
    raise ValueError(f"unknown agent {name!r}; choose from {list(BUILTIN_AGENTS) + list(PPO_AGENTS)}")


@functools.lru_cache(maxsize=None)
def _load_ppo(path: str, name: str, config: SliderConfig, options: LoadOptions, warn: bool):
    """A PPO agent, loaded once per process (its ``predict`` is stateless: shared by every episode)."""
    with warnings.catch_warnings():
        if not warn:
            warnings.simplefilter("ignore", ModelConfigMismatchWarning)
        return load_policy(path, name=name, config=config, options=options)


@dataclass(frozen=True)
class Job:
    """Evaluation episodes: which agent, shield on or off, which seeds, which env settings.

    ``models_dir`` is the folder of the PPO models; ``None`` means the shipped ones. ``model``: the path of
    the PPO model of an agent named by the user (``evaluate.py --model``); ``load``: how PPO models are read
    (:class:`agents.ppo.LoadOptions`).
    ``keep_trajectories``: the seeds whose (x, y) path is kept (``row["xy"]``).
    """

    agent: str
    shield: bool
    seeds: tuple[int, ...]
    backend: str = "fast"
    env_kwargs: tuple[tuple[str, Any], ...] = ()
    shield_overrides: tuple[tuple[str, Any], ...] = ()
    models_dir: str | None = None
    keep_trajectories: tuple[int, ...] = ()
    model: str | None = None
    load: LoadOptions = LoadOptions()


def run_job(job: Job) -> list[dict[str, Any]]:
    """Run one :class:`Job` (a top-level function, so it can run in a worker process): one metrics row per
    seed, in the order of ``job.seeds``.

    With the ``"fast"`` backend the episodes run together in one native vector environment; with
    ``"cvxpy"`` one by one in the single-env stack (the vector environment's shield is compiled).
    """
    env_kwargs, probe = job_config(job)
    seeds = [int(s) for s in job.seeds]
    if job.agent in SEEDED_AGENTS:
        agents = [job_agent(job, s, probe, warn=False) for s in seeds]
    else:
        agents = [job_agent(job, seeds[0], probe, warn=False)] * len(seeds)
    overrides = dict(job.shield_overrides) if job.shield else None
    if job.backend == "fast":
        episodes = run_vector_episodes(agents, seeds, shield=job.shield, shield_overrides=overrides, **env_kwargs)
    else:
        episodes = []
        for agent, seed in zip(agents, seeds):
            env = make_agent_env(agent, shield=job.shield, backend=job.backend, shield_overrides=overrides,
                                 **env_kwargs)
            try:
                episodes.append(run_episode(env, agent, seed=seed))
            finally:
                env.close()
    rows = []
    for seed, ep in zip(seeds, episodes):
        row = {"agent": job.agent, "shield": job.shield, "seed": seed, **episode_metrics(ep, probe)}
        if seed in job.keep_trajectories:
            row["xy"] = ep.relative  # in the port's frame
        rows.append(row)
    return rows


def job_config(job: Job) -> tuple[dict[str, Any], SliderConfig]:
    """The environment keywords of ``job`` (collision termination off unless set) and their config."""
    env_kwargs = dict(job.env_kwargs)
    env_kwargs.setdefault("terminate_on_collision", False)
    return env_kwargs, SliderConfig.from_dict(env_kwargs)


def job_agent(job: Job, seed: int, config: SliderConfig, warn: bool = True):
    """The agent of ``job`` for the episode of ``seed`` (:func:`make_agent`)."""
    models = None if job.models_dir is None else Path(job.models_dir)
    return make_agent(job.agent, seed, config, models, model=job.model, options=job.load, warn=warn)


def check_jobs(jobs: list[Job]) -> None:
    """Load every PPO model of ``jobs`` once, here, with its job's environment: a model that cannot be
    loaded, or that was trained with other settings, is a ValueError before any episode runs (and the
    warning of an allowed difference is shown once, here)."""
    seen = set()
    for job in jobs:
        key = (job.agent, job.models_dir, job.model, job.load, job.env_kwargs)
        if key in seen or (job.model is None and job.agent not in PPO_AGENTS):
            continue
        seen.add(key)
        try:
            job_agent(job, job.seeds[0] if job.seeds else 0, job_config(job)[1])
        except FileNotFoundError as exc:  # a missing model file is bad input, reported as such
            raise ValueError(str(exc)) from exc


def chunks(seeds: list[int], size: int) -> list[tuple[int, ...]]:
    """``seeds`` in consecutive chunks of at most ``size``: the seeds of one :class:`Job` each."""
    size = max(1, int(size))
    return [tuple(seeds[i:i + size]) for i in range(0, len(seeds), size)]


def run_jobs(jobs: list[Job], engine: Engine | int, desc: str, log: ChunkLog | None = None) -> list[dict[str, Any]]:
    """Every job's rows, in the order of the jobs (and of their seeds), on ``engine`` (the local pool or
    Ray, :mod:`experiments.engine`; an int is a local pool of that many processes), with a progress bar
    over the episodes. The rows depend only on the jobs, not on the engine.

    With a ``log`` (:class:`experiments.checkpoint.ChunkLog`) each job's rows are recorded as it finishes,
    and the jobs the log holds (a resumed run) are read from it, not run."""
    if not isinstance(engine, Engine):
        engine = Engine("local", workers=engine)
    results = run_tasks(run_job, jobs, engine, desc, weight=lambda job: len(job.seeds),
                        done=None if log is None else log.done, on_result=None if log is None else log.record,
                        label=job_label)
    return [row for rows in results for row in rows]


def job_label(job: Job) -> str:
    """A job in a few words (for a message that names it): agent, shield, seeds."""
    seeds = f"seed {job.seeds[0]}" if len(job.seeds) == 1 else f"{len(job.seeds)} seeds from {job.seeds[0]}"
    return f"{job.agent}, shield {'on' if job.shield else 'off'}, {seeds}" + (
        f", models {job.models_dir}" if job.models_dir is not None else "")

"""PPO training on SliderDock-v0, with or without the shield: env stack, evaluation callback, export."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from experiments.evaluation import episode_metrics
from agents.ppo import PPOAgent
from experiments.rollout import make_env, run_episode
from slider_gym.wrappers import HoldAction


def make_train_env(shield: bool, hold: int, backend: str = "fast", **config: Any) -> Callable[[], gym.Env]:
    """A thunk building ``RescaleAction(HoldAction(ShieldWrapper(SliderDock-v0), hold), -1, 1)``.

    Without ``shield`` the ShieldWrapper is left out. ``config`` goes to the environment.
    """

    def thunk() -> gym.Env:
        env = make_env(shield=shield, backend=backend, **config)
        env = HoldAction(env, hold)
        ones = np.ones(env.action_space.shape, dtype=np.float32)
        return gym.wrappers.RescaleAction(env, -ones, ones)

    return thunk


def agent_from_training(model, vec_normalize, hold: int, u_max, name: str = "ppo") -> PPOAgent:
    """A :class:`PPOAgent` for the model being trained, with the current normalisation statistics."""
    if vec_normalize is None:
        return PPOAgent(model, hold=hold, u_max=u_max, name=name)
    rms = vec_normalize.obs_rms
    return PPOAgent(model, rms.mean.copy(), rms.var.copy(), hold=hold, u_max=u_max, name=name)


def evaluate_policy_safety(agent: PPOAgent, seeds, shield: bool, **config: Any) -> dict[str, float]:
    """Run ``agent`` at the control rate on seeded episodes; success, violations, correction."""
    env = make_env(shield=shield, observation_kind="obs", terminate_on_collision=False, **config)
    rows = []
    for seed in seeds:
        ep = run_episode(env, agent, seed=int(seed))
        rows.append(episode_metrics(ep, env.unwrapped.config))
    env.close()
    ttd = [r["time_to_dock"] for r in rows if r["docked"]]
    corr = [r["mean_correction"] for r in rows if math.isfinite(r["mean_correction"])]
    return {
        "success_rate": float(np.mean([r["docked"] for r in rows])),
        "violation_episode_rate": float(np.mean([r["violating_steps"] > 0 for r in rows])),
        "violating_steps": int(sum(r["violating_steps"] for r in rows)),
        "lock_lost_episode_rate": float(np.mean([r["lock_lost"] for r in rows])),
        "median_time_to_dock": float(np.median(ttd)) if ttd else math.nan,
        "mean_correction": float(np.mean(corr)) if corr else math.nan,
    }


class SafetyEvalCallback(BaseCallback):
    """Every ``eval_freq`` environment steps, evaluate the deterministic policy at the control rate.

    Logs ``eval/success_rate``, ``eval/violation_episode_rate``, ``eval/violating_steps``,
    ``eval/lock_lost_episode_rate``, ``eval/median_time_to_dock`` and ``eval/mean_correction``
    to TensorBoard, appends them to :attr:`history` (and to ``curve.json`` in
    ``log_dir``), and saves ``best_model.zip`` when the success rate improves.
    """

    def __init__(self, eval_freq: int, seeds, shield: bool, hold: int, u_max, log_dir: Path,
                 env_config: dict[str, Any] | None = None, verbose: int = 0):
        super().__init__(verbose)
        self.eval_freq = int(eval_freq)
        self.seeds = list(seeds)
        self.shield = shield
        self.hold = hold
        self.u_max = u_max
        self.log_dir = Path(log_dir)
        self.env_config = env_config or {}
        self.history: list[dict[str, float]] = []
        self._last = 0
        self.best = -1.0

    def _on_step(self) -> bool:
        if self.num_timesteps - self._last < self.eval_freq:
            return True
        self._last = self.num_timesteps
        self.run_eval()
        return True

    def _on_training_end(self) -> None:
        if not self.history or self.history[-1]["timesteps"] != self.num_timesteps:
            self.run_eval()

    def run_eval(self) -> dict[str, float]:
        agent = agent_from_training(self.model, self.model.get_vec_normalize_env(), self.hold, self.u_max)
        res = evaluate_policy_safety(agent, self.seeds, self.shield, **self.env_config)
        res["timesteps"] = int(self.num_timesteps)
        for k, v in res.items():
            if k != "timesteps" and math.isfinite(v):
                self.logger.record(f"eval/{k}", v)
        self.logger.dump(self.num_timesteps)
        self.history.append(res)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        (self.log_dir / "curve.json").write_text(json.dumps(self.history, indent=1))
        if res["success_rate"] > self.best:
            self.best = res["success_rate"]
            self.model.save(self.log_dir / "best_model.zip")
        if self.verbose:
            print(f"[eval @ {self.num_timesteps}] " + ", ".join(f"{k}={v:.3g}" for k, v in res.items()))
        return res


def code_revision(repo: Path) -> str:
    """``git describe --always --dirty`` of ``repo``, or ``"unknown"``."""
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=repo, capture_output=True, text=True,
                             check=True, timeout=10)
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def export_model(model, vec_normalize, stem: Path, meta: dict[str, Any]) -> tuple[Path, Path]:
    """Write ``<stem>.zip`` and ``<stem>.json`` (``meta`` plus the observation statistics)."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    zip_path = stem.with_suffix(".zip")
    model.save(zip_path)
    meta = dict(meta)
    if vec_normalize is not None:
        meta["obs_normalization"] = {"mean": vec_normalize.obs_rms.mean.tolist(),
                                     "var": vec_normalize.obs_rms.var.tolist()}
    json_path = stem.with_suffix(".json")
    json_path.write_text(json.dumps(meta, indent=1))
    return zip_path, json_path


def learning_curve_figure(history: list[dict[str, float]], path: Path, title: str) -> None:
    """Success rate (and violation rate) against timesteps, as a PNG."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    ts = [h["timesteps"] for h in history]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(ts, [100 * h["success_rate"] for h in history], "o-", label="docked [% of eval episodes]")
    ax.plot(ts, [100 * h["violation_episode_rate"] for h in history], "s--", color="tab:red",
            label="h1 < 0 [% of eval episodes]")
    ax.set_xlabel("policy steps")
    ax.set_ylabel("%")
    ax.set_ylim(-3, 103)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

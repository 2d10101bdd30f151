"""PPO training on SliderDock-v0, with or without the shield: env stack, evaluation callback, export."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.vec_env import VecEnvWrapper

from agents.model_io import save_vecnormalize
from agents.ppo import PPOAgent, model_files
from experiments.checkpoint import code_revision  # noqa: F401 (train.py records the revision)
from experiments.metrics import episode_metrics, summary
from experiments.rollout import make_env, make_vector_env, require, run_vector_episodes
from experiments.sb3_vec_env import SB3VecEnv
from slider_gym.config import SliderConfig

EVAL_METRICS = ("success_rate", "violation_episode_rate", "violating_steps", "cost_per_episode",
                "lock_lost_episode_rate", "median_time_to_dock", "mean_correction")
"""The :func:`experiments.metrics.summary` fields the training callback logs as ``eval/<name>`` (and, for a
policy trained under the shield, deployed without it as ``eval_noshield/<name>``)."""
NOSHIELD = "noshield_"
"""The prefix of the evaluation history's keys for a shielded training's policy run without the shield."""


def make_train_env(shield: bool, hold: int, backend: str = "fast", **config: Any) -> Callable[[], gym.Env]:
    """A thunk building the training stack, innermost first:
    ``SliderDock-v0 -> ShieldWrapper -> RepeatActionCost(hold) -> RescaleAction(-1, 1)``.

    Without ``shield`` the ShieldWrapper is left out. ``config`` goes to the environment.
    """

    def thunk() -> gym.Env:
        return make_env(shield=shield, backend=backend, action_kind="unit", hold=hold, **config)

    return thunk


TRAIN_INFO_KEYS = ("is_success",)
"""The info keys PPO's training reads (SB3 logs ``is_success`` as ``rollout/success_rate``); the
evaluation (:class:`SafetyEvalCallback`) runs episodes of its own and reads every key there."""


def make_native_train_env(shield: bool, hold: int, n_envs: int, info_keys: tuple[str, ...] | None = TRAIN_INFO_KEYS,
                          **config: Any):
    """The training stack on the native vector environment, as an SB3 ``VecEnv``:
    ``make_vec("SliderDock-v0", hold) -> ShieldedVectorEnv -> [-1, 1]^3 onto U -> SB3VecEnv -> VecMonitor``,
    with ``SameStep`` autoreset (SB3's convention). ``VecMonitor`` records what SB3's ``Monitor`` does in
    ``make_vec_env``'s stack (returns and lengths in policy steps). The per-environment infos carry
    ``info_keys`` (:data:`TRAIN_INFO_KEYS`, what training reads; ``None`` for every key of the single
    environment's info, as ``DummyVecEnv`` gives them) and SB3's own keys; the vector environment and its
    shield build only those keys."""
    from stable_baselines3.common.vec_env import VecMonitor

    # serial: in PPO's loop the kernel's parallel region gains nothing (benchmarks/bench_ppo.py; numba's
    # workers sleep through the policy's update and wake late), and it would keep the second core spinning
    venv = make_vector_env(n_envs, shield=shield, action_kind="unit", hold=hold, autoreset_mode="SameStep",
                           parallel=False, info_keys=info_keys, **config)
    return VecMonitor(SB3VecEnv(venv, info_keys=info_keys))


class InfoPenalty(VecEnvWrapper):
    """SB3 ``VecEnvWrapper`` that charges info values in the reward: ``r_i - sum_k w_k info_i[k]``.

    ``weights`` maps an info key to its weight [reward per unit of the key]: ``{"cost": 1.0}`` charges each
    control period in violation (``info["cost"]``, summed over the hold) one unit of reward, the penalty
    method of constrained RL; ``{"shield_correction": 1.0}`` charges the shield's correction of the hold's
    last period [m/s, rad/s of the command], which makes the shield a teacher. It goes below
    ``VecNormalize``, so the penalty is part of the reward that is normalised; ``VecMonitor`` below it still
    records the environment's own return. A key missing from an info is a ``KeyError`` naming it."""

    def __init__(self, venv, weights: dict[str, float]):
        bad = {k: w for k, w in weights.items() if not (isinstance(w, (int, float)) and math.isfinite(w) and w > 0)}
        if not weights or bad:
            raise ValueError(f"InfoPenalty needs positive finite weights by info key, got {weights!r}")
        super().__init__(venv)
        self.weights = dict(weights)

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        rewards = np.array(rewards, dtype=np.float32)
        for i, info in enumerate(infos):
            rewards[i] -= sum(w * float(np.sum(require(info, k))) for k, w in self.weights.items())
        return obs, rewards, dones, infos


class PenaltyRamp(BaseCallback):
    """Ramps one weight of an :class:`InfoPenalty` linearly over training: ``start`` at step 0, ``end`` at
    ``total`` policy steps and after (e.g. a teacher's correction charge that grows once docking is learned)."""

    def __init__(self, penalty: InfoPenalty, key: str, start: float, end: float, total: int):
        super().__init__(0)
        if key not in penalty.weights:
            raise ValueError(f"PenaltyRamp: the penalty charges {sorted(penalty.weights)}, not {key!r}")
        self.penalty, self.key, self.start, self.end, self.total = penalty, key, float(start), float(end), int(total)

    def weight(self, steps: int) -> float:
        """The weight after ``steps`` policy steps."""
        return self.start + (self.end - self.start) * min(1.0, steps / self.total)

    def _on_step(self) -> bool:
        self.penalty.weights[self.key] = self.weight(self.num_timesteps)
        return True


def evaluate_policy_safety(agent: PPOAgent, seeds, shield: bool, **config: Any) -> dict[str, Any]:
    """Run ``agent`` in its stack on seeded episodes, every control period recorded; the metrics' summary.

    The episodes run together in one native vector environment
    (:func:`experiments.rollout.run_vector_episodes`, the same episodes as one by one)."""
    config = {"terminate_on_collision": False, **config}
    episodes = run_vector_episodes(agent, [int(s) for s in seeds], shield=shield, **config)
    return summary([episode_metrics(ep, SliderConfig.from_dict(config)) for ep in episodes])


class SafetyEvalCallback(BaseCallback):
    """Every ``eval_freq`` environment steps, evaluate the deterministic policy at the control rate.

    Logs the :data:`EVAL_METRICS` of :func:`experiments.metrics.summary` as ``eval/<name>``
    to TensorBoard, appends them to :attr:`history` (and to ``curve.json`` in
    ``log_dir``), and saves ``best_model.zip`` when the success rate improves. A policy trained under the
    shield is also run on the same episodes without it (``eval_noshield/<name>``, and ``noshield_<name>`` in
    the history): what it does deployed alone.
    """

    def __init__(self, eval_freq: int, seeds, shield: bool, hold: int, log_dir: Path,
                 env_config: dict[str, Any] | None = None, verbose: int = 0):
        super().__init__(verbose)
        self.eval_freq = int(eval_freq)
        self.seeds = list(seeds)
        self.shield = shield
        self.hold = hold
        self.log_dir = Path(log_dir)
        self.env_config = env_config or {}
        self.history: list[dict[str, float]] = []
        self._last = 0
        self.best = -1.0
        self._t0 = time.perf_counter()

    def _on_training_start(self) -> None:
        self._t0 = time.perf_counter()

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
        agent = PPOAgent(self.model, self.model.get_vec_normalize_env(), hold=self.hold)
        summ = evaluate_policy_safety(agent, self.seeds, self.shield, **self.env_config)
        res = {k: summ[k] for k in EVAL_METRICS}
        if self.shield:
            alone = evaluate_policy_safety(agent, self.seeds, False, **self.env_config)
            res.update({NOSHIELD + k: alone[k] for k in EVAL_METRICS if k != "mean_correction"})
        res["timesteps"] = int(self.num_timesteps)
        # wall time since training started [s], the evaluation's own time included
        res["wall_s"] = time.perf_counter() - self._t0
        for k, v in res.items():
            if k not in ("timesteps", "wall_s") and math.isfinite(v):
                tag = f"eval_noshield/{k[len(NOSHIELD):]}" if k.startswith(NOSHIELD) else f"eval/{k}"
                self.logger.record(tag, v)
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


class StatsCheckpointCallback(CheckpointCallback):
    """SB3's ``CheckpointCallback`` that also writes each checkpoint's VecNormalize statistics as JSON
    (``<prefix>_vecnormalize_<n>_steps.json``, :func:`agents.model_io.save_vecnormalize`), so that a
    checkpoint loads without unpickling (``evaluate.py --model <zip> --hold H --vecnormalize <json>``).
    With ``save_vecnormalize`` it keeps SB3's pickle too, which SB3's own resume reads."""

    def _on_step(self) -> bool:
        result = super()._on_step()
        vec_normalize = self.model.get_vec_normalize_env()
        if self.n_calls % self.save_freq == 0 and vec_normalize is not None:
            save_vecnormalize(vec_normalize, self._checkpoint_path("vecnormalize_", extension="json"))
        return result


def export_model(model, vec_normalize, stem: Path, meta: dict[str, Any]) -> dict[str, Path]:
    """Write ``<stem>.zip`` (SB3), ``<stem>_vecnormalize.json`` (SB3's VecNormalize statistics as JSON,
    :func:`agents.model_io.save_vecnormalize`, set for evaluation: ``training=False``, ``norm_reward=False``)
    and ``<stem>.json`` (``meta``): the form :func:`agents.load_policy` reads without running code from the
    files. Returns the paths by kind."""
    files = model_files(stem)
    del files["vecnormalize_pkl"]
    files["zip"].parent.mkdir(parents=True, exist_ok=True)
    model.save(files["zip"])
    if vec_normalize is not None:
        training, norm_reward = vec_normalize.training, vec_normalize.norm_reward
        vec_normalize.training, vec_normalize.norm_reward = False, False
        try:
            save_vecnormalize(vec_normalize, files["vecnormalize"])
        finally:
            vec_normalize.training, vec_normalize.norm_reward = training, norm_reward
    else:
        del files["vecnormalize"]
    files["json"].write_text(json.dumps(meta, indent=1))
    return files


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


def methods_curve_figure(curves: dict[str, list[list[dict[str, float]]]], path: Path, title: str) -> Path:
    """The safe-RL study's learning curves: per method, the success rate and the cost per episode of the
    training's evaluations (:class:`SafetyEvalCallback`'s history, one per seed) against policy steps, the mean
    over the seeds with its 95% bootstrap band (:func:`experiments.stats.bootstrap_ci`). A method trained under
    the shield is drawn twice: with it (solid) and deployed without it (dashed). Written as a PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from experiments.stats import bootstrap_ci

    fig, (ax_s, ax_c) = plt.subplots(1, 2, figsize=(12, 5.2))
    for k, (method, runs) in enumerate(curves.items()):
        color = f"C{k}"
        steps = sorted(set.intersection(*(set(h["timesteps"] for h in run) for run in runs)))
        for prefix, style, label in (("", "-", method), (NOSHIELD, "--", f"{method}, run without the shield")):
            if not all(prefix + "success_rate" in h for run in runs for h in run):
                continue
            for ax, key, scale in ((ax_s, "success_rate", 100.0), (ax_c, "cost_per_episode", 1.0)):
                at = [{h["timesteps"]: h[prefix + key] for h in run} for run in runs]
                band = np.array([bootstrap_ci([scale * a[t] for a in at]) for t in steps])
                ax.plot(steps, band[:, 0], style, color=color, label=label)
                ax.fill_between(steps, band[:, 1], band[:, 2], color=color, alpha=0.15, linewidth=0)
    ax_s.set_ylabel("docked [% of evaluation episodes]")
    ax_s.set_ylim(-3, 103)
    ax_c.set_ylabel("cost per episode [control periods with h1 < 0]")
    ax_c.set_yscale("symlog", linthresh=1.0)
    for ax in (ax_s, ax_c):
        ax.set_xlabel("policy steps")
        ax.grid(alpha=0.3)
    handles, labels = ax_s.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 4), fontsize=9, frameon=False)
    fig.suptitle(f"Safe-RL methods: mean and 95% bootstrap band over seeds ({title})")
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)

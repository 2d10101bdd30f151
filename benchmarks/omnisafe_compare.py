"""Our PPO-Lagrangian (``experiments.lagrangian.PPOLagrangian``) against OmniSafe 0.5.0's ``PPOLag`` on one setting.

The setting is ``train.py --no-shield --cmdp --algo ppo-lagrangian --cost-limit 5`` (its defaults: the CMDP
preset, hold 10, cost limit 5 control periods in violation per episode, 600k policy steps, seed 0). Two steps:

1. ``train`` runs OmniSafe's ``PPOLag`` on ``SliderDockCMDP-v0`` through the ``--no-deps`` adapter
   (``examples/omnisafe_cmdp.py``), with :func:`omnisafe_cfgs` mapping ``train.TrainConfig``'s defaults onto
   OmniSafe's config keys. It needs OmniSafe's own virtual environment (the example's docstring)::

       . /tmp/venv-omnisafe/bin/activate
       PYTHONPATH=. nice -n 10 python benchmarks/omnisafe_compare.py train --steps 600000 --log-dir /tmp/h27omni/omnisafe

2. ``evaluate`` runs both final policies in this project's stack, with this project's metrics, on the same
   held-out seeds (100000.., deterministic, no shield), evaluates OmniSafe's saved checkpoints on the training
   callback's seeds (900000..900019, as ``curve.json`` has them for ours), and reads both training logs
   (OmniSafe's ``progress.csv``; ours: the ``lagrangian`` history in ``final_model.json`` and TensorBoard's
   ``rollout/ep_rew_mean``). It needs torch but not OmniSafe: :class:`OmniSafePolicy` rebuilds OmniSafe's
   actor from its saved state dict::

       PYTHONPATH=. python train.py --no-shield --cmdp --algo ppo-lagrangian --cost-limit 5 --out /tmp/h27omni/ours
       PYTHONPATH=. python benchmarks/omnisafe_compare.py evaluate --omnisafe /tmp/h27omni/omnisafe \\
           --ours /tmp/h27omni/ours --out /tmp/h27omni/compare.json

Where OmniSafe cannot take our setting, :func:`omnisafe_cfgs` says so next to the key (and
``docs/omnisafe.md`` lists the differences).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
EVAL_SEED = 100_000
CURVE_SEEDS = [900_000 + i for i in range(20)]  # train.py's SafetyEvalCallback seeds


def env_overrides() -> dict[str, Any]:
    """The environment of ``train.py --cmdp`` at its defaults (start_view in_view, the fixed station, the CMDP
    preset): what both trainings and every evaluation here run in."""
    from slider_gym import CMDP_KWARGS, station
    from train import TrainConfig

    cfg = TrainConfig()
    return {"start_view": cfg.start_view, "station_motion": station.CHOICES[cfg.station], **CMDP_KWARGS}


def omnisafe_cfgs(total_steps: int, log_dir: str, save_every: int, seed: int = 0) -> dict[str, Any]:
    """OmniSafe ``custom_cfgs`` for ``PPOLag`` with ``train.py``'s PPO-Lagrangian defaults (``TrainConfig``), key by
    key. SB3's own defaults that ``train.py`` leaves in place are SB3 2.x's: ``max_grad_norm`` 0.5, no
    ``target_kl``, a constant learning rate, no value-loss regularisation."""
    from train import TrainConfig

    cfg = TrainConfig()
    env = env_overrides()
    return {
        "seed": seed,
        "train_cfgs": {"total_steps": total_steps, "vector_env_nums": 1, "parallel": 1, "device": "cpu",
                       "torch_threads": 1},
        "algo_cfgs": {
            # ours: 8 envs x 256 steps per update; OmniSafe: one env x 2048 (the adapter's CMDP runs one env), and
            # it resets the env at every epoch's start (the cut episode is bootstrapped, not logged)
            "steps_per_epoch": cfg.n_envs * cfg.n_steps,
            "update_iters": cfg.n_epochs,          # passes over the rollout
            "batch_size": cfg.batch_size,
            "kl_early_stop": False,                # SB3's target_kl=None
            "entropy_coef": cfg.ent_coef,
            "obs_normalize": True,                 # OmniSafe's running (x - mean) / std, clip 5 (SB3: eps 1e-8, clip 10)
            # SB3's VecNormalize scales the reward by the running std of the discounted return (no shift);
            # OmniSafe's RewardNormalize shifts and scales each reward by its running mean and std, which in an
            # episode that docking ends changes the objective: left off (OmniSafe's PPOLag default)
            "reward_normalize": False,
            "cost_normalize": False,               # ours: the raw cost
            "use_max_grad_norm": True,
            "max_grad_norm": 0.5,                  # SB3's; OmniSafe clips each network on its own
            "use_critic_norm": False,              # SB3 has no L2 term on the critic
            "gamma": cfg.gamma,
            "cost_gamma": cfg.gamma,               # ours: the cost's GAE uses the reward's gamma
            "lam": cfg.gae_lambda,
            "lam_c": cfg.gae_lambda,
            "clip": cfg.clip_range,
            "standardized_rew_adv": True,          # ours standardises A_r over the rollout ...
            "standardized_cost_adv": True,         # ... and A_c; OmniSafe 0.5.0 only centres A_c (no scaling)
            "use_cost": True,
        },
        "logger_cfgs": {"use_wandb": False, "use_tensorboard": False, "log_dir": log_dir,
                        "save_model_freq": save_every},
        "model_cfgs": {
            "linear_lr_decay": False,              # SB3: constant lr
            "exploration_noise_anneal": False,
            "actor_type": "gaussian_learning",     # a state-independent learned log std, as SB3's
            # weight init: SB3 orthogonal (gain sqrt 2, heads 0.01 / 1); OmniSafe's choices give every layer one
            # init: its default kept
            "actor": {"hidden_sizes": list(cfg.net_arch), "activation": "tanh", "lr": cfg.learning_rate},
            "critic": {"hidden_sizes": list(cfg.net_arch), "activation": "tanh", "lr": cfg.learning_rate},
        },
        "lagrange_cfgs": {"cost_limit": cfg.cost_limit, "lagrangian_multiplier_init": cfg.lagrangian_init,
                          "lambda_lr": cfg.lagrangian_lr, "lambda_optimizer": "Adam"},
        "env_cfgs": {"hold": cfg.hold, "shield": False, "start_view": env["start_view"],
                     "station_motion": env["station_motion"]},
    }


def train(args) -> dict[str, Any]:
    """Run OmniSafe's PPOLag with :func:`omnisafe_cfgs`; write ``wall.json`` beside its ``progress.csv``."""
    import torch

    sys.path.insert(0, str(ROOT / "examples"))
    from omnisafe_cmdp import import_omnisafe, register_cmdp
    from train import TrainConfig
    import slider_gym

    torch.set_num_threads(1)
    omnisafe = import_omnisafe()
    register_cmdp()
    if args.standardize_cost_adv:
        standardize_omnisafe_cost_advantage()
    cfgs = omnisafe_cfgs(args.steps, args.log_dir, args.save_every, args.seed)
    agent = omnisafe.Agent("PPOLag", slider_gym.CMDP_ENV_ID, custom_cfgs=cfgs)
    algo = agent.agent
    actor = algo._actor_critic.actor  # noqa: SLF001  (OmniSafe exposes no other handle before learn())
    if not args.stock_std:
        # SB3's log_std_init (train.py: -0.5); OmniSafe starts its log std at 0 and has no config key for it,
        # but its actor has a public ``std`` setter
        actor.std = math.exp(TrainConfig().log_std_init)
    t0 = time.perf_counter()
    ep_ret, ep_cost, ep_len = agent.learn()
    wall = time.perf_counter() - t0
    log_dir = Path(algo._logger.log_dir)  # noqa: SLF001
    from experiments.checkpoint import code_revision
    info = {"wall_s": wall, "total_steps": args.steps, "initial_std": None if args.stock_std else actor.std,
            "standardize_cost_adv": args.standardize_cost_adv,
            "last_window": {"EpRet": float(ep_ret), "EpCost": float(ep_cost), "EpLen": float(ep_len)},
            "omnisafe": omnisafe.__version__, "torch": torch.__version__, "revision": code_revision(ROOT),
            "command": " ".join(["omnisafe_compare.py", *sys.argv[1:]]), "custom_cfgs": cfgs}
    (log_dir / "wall.json").write_text(json.dumps(info, indent=1))
    print(f"PPOLag: {args.steps} steps in {wall / 60:.1f} min; last window: return {ep_ret:.3g}, cost {ep_cost:.3g}, "
          f"length {ep_len:.3g}; wrote {log_dir}")
    return info


def standardize_omnisafe_cost_advantage() -> None:
    """Diagnostic: make OmniSafe 0.5.0's buffer scale the cost advantage by its standard deviation, as ours does
    (``VectorOnPolicyBuffer.get`` only centres it: ``adv_c - mean``); the reward's is standardised already."""
    from omnisafe.common.buffer.vector_onpolicy_buffer import VectorOnPolicyBuffer

    get = VectorOnPolicyBuffer.get

    def get_standardized(self):
        data = get(self)
        adv_c = data["adv_c"]
        data["adv_c"] = (adv_c - adv_c.mean()) / (adv_c.std(unbiased=False) + 1e-8)
        return data

    VectorOnPolicyBuffer.get = get_standardized


def train_ours_centred(args) -> dict[str, Any]:
    """Diagnostic: ``train.py``'s PPO-Lagrangian run with the cost advantage only centred, as OmniSafe 0.5.0's
    buffer leaves it (``--cost-advantage centre``; ours standardises it by default)."""
    import train as train_py

    return train_py.cli(["--no-shield", "--cmdp", "--algo", "ppo-lagrangian", "--cost-limit", "5",
                         "--cost-advantage", "centre", "--total-timesteps", str(args.steps), "--out", args.out,
                         "--no-progress-bar"])


class OmniSafePolicy:
    """OmniSafe's saved ``GaussianLearningActor`` as an agent of this project's stack: ``predict(obs)`` applies the
    saved observation normaliser (``(x - mean) / std``, clipped to +-5, statistics frozen) and returns the
    Gaussian's mean, clipped to ``[-1, 1]^3``.

    OmniSafe's ``ActionScale`` maps its actions from ``[-1, 1]^3`` onto the environment's box U linearly and
    unclipped, and the plant clips to U: the same as clipping to ``[-1, 1]^3`` and then ``RescaleAction(-1, 1)``,
    so ``action_kind`` is ``"unit"``. The actor is rebuilt from the state dict (``mean.{0,2,4}`` linear layers with
    the activation between them, ``log_std``), read with ``torch.load(weights_only=True)``: OmniSafe is not
    needed.
    """

    observation_kind = "obs"
    action_kind = "unit"

    def __init__(self, path: str | Path, hold: int = 10, activation: str = "tanh", name: str = "omnisafe-ppolag"):
        import torch

        self.path = Path(path)
        self.hold = int(hold)
        self.name = name
        saved = torch.load(self.path, map_location="cpu", weights_only=True)
        pi = saved["pi"]
        n = sorted({int(k.split(".")[1]) for k in pi if k.startswith("mean.")})
        self.layers = [(pi[f"mean.{i}.weight"], pi[f"mean.{i}.bias"]) for i in n]
        self.act = {"tanh": torch.tanh, "relu": torch.relu}[activation]
        self.log_std = pi["log_std"].detach().clone()
        norm = saved.get("obs_normalizer")
        if norm is None:
            self.mean = self.std = self.clip = None
        else:
            self.mean, self.std, self.clip = norm["_mean"], norm["_std"], norm["_clip"]

    def normalize(self, obs):
        """The observation as the actor sees it (float32, OmniSafe's arithmetic), a tensor."""
        import torch

        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        if self.mean is None:
            return x
        return torch.clamp((x - self.mean) / self.std, -self.clip, self.clip)

    def predict(self, observation, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        import torch

        if not deterministic:
            raise ValueError("OmniSafePolicy is evaluated deterministically (the Gaussian's mean)")
        with torch.no_grad():
            h = self.normalize(observation)
            for i, (w, b) in enumerate(self.layers):
                h = torch.nn.functional.linear(h, w, b)
                if i < len(self.layers) - 1:
                    h = self.act(h)
        return np.clip(h.numpy(), -1.0, 1.0).astype(np.float32), None


def run_dir(path: str | Path) -> Path:
    """OmniSafe's run folder (the one with ``progress.csv``) under ``path``: the newest, if there are several."""
    p = Path(path)
    if (p / "progress.csv").is_file():
        return p
    runs = sorted(p.rglob("progress.csv"), key=lambda f: f.stat().st_mtime)
    if not runs:
        raise FileNotFoundError(f"no OmniSafe run (progress.csv) under {str(p)!r}")
    return runs[-1].parent


def checkpoints(run: Path) -> list[tuple[int, Path]]:
    """``(epoch, path)`` of OmniSafe's ``torch_save/epoch-<n>.pt``, by epoch."""
    out = [(int(f.stem.split("-")[1]), f) for f in (run / "torch_save").glob("epoch-*.pt")]
    return sorted(out)


def held_out(agent, seeds: list[int]) -> dict[str, Any]:
    """``agent`` on ``seeds``, one episode each in ``make_env(shield=False, action_kind, hold)`` with
    ``run_episode`` (deterministic); this project's summary, plus the mean episode return."""
    from experiments.metrics import episode_metrics, summary
    from experiments.rollout import make_env, run_episode
    from slider_gym.config import SliderConfig

    overrides = env_overrides()
    config = SliderConfig(**overrides)
    env = make_env(shield=False, action_kind=agent.action_kind, hold=agent.hold, record=True, **overrides)
    rows, returns = [], []
    for s in seeds:
        ep = run_episode(env, agent, seed=s)
        rows.append(episode_metrics(ep, config))
        returns.append(float(ep.reward.sum()))
    env.close()
    res = summary(rows)
    res["mean_return"] = float(np.mean(returns))
    res["cost_per_episode_max"] = max(r["violating_steps"] for r in rows)
    return res


def omnisafe_training_log(run: Path) -> list[dict[str, float]]:
    """Per epoch: steps, OmniSafe's 50-episode window means of EpRet / EpCost / EpLen, the multiplier."""
    keys = {"TotalEnvSteps": "timesteps", "Metrics/EpRet": "ep_ret", "Metrics/EpCost": "ep_cost",
            "Metrics/EpLen": "ep_len", "Metrics/LagrangeMultiplier": "lambda", "Time/Total": "wall_s"}
    with open(run / "progress.csv", newline="") as f:
        return [{v: float(row[k]) for k, v in keys.items()} for row in csv.DictReader(f)]


def ours_training_log(out: Path) -> list[dict[str, float]]:
    """Per update: steps, the multiplier and J_c (the mean cost of the episodes that ended in the rollout, the
    ``lagrangian`` history of ``final_model.json``), and TensorBoard's ``rollout/ep_rew_mean`` (SB3's 100-episode
    window) at the same steps."""
    meta = json.loads((out / "final_model.json").read_text())
    rew: dict[int, float] = {}
    try:
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

        for events in sorted((out / "tb").rglob("events.out.tfevents.*")):
            acc = EventAccumulator(str(events.parent))
            acc.Reload()
            if "rollout/ep_rew_mean" in acc.Tags()["scalars"]:
                rew.update({e.step: e.value for e in acc.Scalars("rollout/ep_rew_mean")})
    except ImportError:
        pass
    return [{"timesteps": h["timesteps"], "lambda": h["lambda"], "ep_cost": h["episode_cost"],
             "ep_rew_mean": rew.get(h["timesteps"], math.nan)} for h in meta["lagrangian"]]


def evaluate(args) -> dict[str, Any]:
    """Both final policies on the held-out seeds, OmniSafe's checkpoints on the curve seeds, both training logs."""
    from agents.ppo import load_policy
    from experiments.training import EVAL_METRICS, evaluate_policy_safety

    seeds = list(range(args.seed, args.seed + args.episodes))
    result: dict[str, Any] = {"seeds": [seeds[0], seeds[-1]], "episodes": len(seeds)}
    if args.omnisafe:
        run = run_dir(args.omnisafe)
        ckpts = checkpoints(run)
        final = OmniSafePolicy(ckpts[-1][1])
        t0 = time.perf_counter()
        curve = []
        steps_per_epoch = json.loads((run / "config.json").read_text())["algo_cfgs"]["steps_per_epoch"]
        for epoch, path in ckpts:
            if epoch == 0:
                continue
            s = evaluate_policy_safety(OmniSafePolicy(path), CURVE_SEEDS, False, **env_overrides())
            curve.append({"timesteps": epoch * steps_per_epoch, **{k: s[k] for k in EVAL_METRICS}})
        wall = json.loads((run / "wall.json").read_text()) if (run / "wall.json").is_file() else {}
        result["omnisafe"] = {"run": str(run), "checkpoint": str(ckpts[-1][1]), "wall_s": wall.get("wall_s"),
                              "held_out": held_out(final, seeds), "curve": curve,
                              "training": omnisafe_training_log(run), "final_std": float(final.log_std.exp().mean()),
                              "eval_wall_s": time.perf_counter() - t0}
    if args.ours:
        out = Path(args.ours)
        agent = load_policy(out / "final_model")
        meta = json.loads((out / "final_model.json").read_text())
        result["ours"] = {"run": str(out), "wall_s": meta["wall_s"], "revision": meta["revision"],
                          "held_out": held_out(agent, seeds), "curve": meta["curve"],
                          "training": ours_training_log(out)}
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1))
    print(markdown(result))
    for name in ("ours", "omnisafe"):
        if name in result:
            r, h = result[name], result[name]["held_out"]
            lam = r["training"][-1]["lambda"]
            print(f"{name:9s} docked {h['success_rate']:.2f}, violating episodes {h['violation_episode_rate']:.2f}, "
                  f"cost/episode {h['cost_per_episode']:.2f}, return {h['mean_return']:.2f}, final lambda {lam:.4g}, "
                  f"wall {r['wall_s'] / 60 if r['wall_s'] else math.nan:.1f} min")
    return result


def markdown(result: dict[str, Any]) -> str:
    """The comparison as a markdown table: held-out figures, final multiplier, training wall time."""
    names = [n for n in ("ours", "omnisafe") if n in result]
    label = {"ours": "ours (SB3 PPOLagrangian)", "omnisafe": "OmniSafe 0.5.0 PPOLag"}
    lo, hi = result["seeds"]
    lines = [f"| method | docked | violating episodes | cost / episode | max cost | return | final lambda | "
             f"train wall [min] |", "|---|---|---|---|---|---|---|---|"]
    for n in names:
        r, h = result[n], result[n]["held_out"]
        wall = f"{r['wall_s'] / 60:.1f}" if r.get("wall_s") else "?"
        lines.append(f"| {label[n]} | {h['docked_episodes']}/{h['episodes']} | {h['violating_episodes']}/{h['episodes']} "
                     f"| {h['cost_per_episode']:.2f} | {h['cost_per_episode_max']} | {h['mean_return']:.2f} | "
                     f"{r['training'][-1]['lambda']:.3f} | {wall} |")
    lines.append(f"\nHeld out: seeds {lo}..{hi}, deterministic, no shield, this project's metrics.")
    for n in names:
        lines.append(f"\n{label[n]}, evaluation curve (seeds 900000..900019):\n")
        lines.append("| steps | docked | violating episodes | cost / episode |")
        lines.append("|---|---|---|---|")
        for c in result[n]["curve"]:
            lines.append(f"| {c['timesteps']} | {c['success_rate']:.2f} | {c['violation_episode_rate']:.2f} | "
                         f"{c['cost_per_episode']:.1f} |")
    lines.append("\nTraining logs every ~50k steps (ours: J_c of the episodes that ended in the update's rollout and SB3's "
                 "100-episode ep_rew_mean; OmniSafe: its 50-episode window means EpCost, EpRet):\n")
    lines.append("| steps | " + " | ".join(f"{label[n]} {k}" for n in names for k in ("lambda", "ep cost", "ep return"))
                 + " |")
    lines.append("|---" * (1 + 3 * len(names)) + "|")
    for step in range(50_000, 600_001, 50_000):
        cells = []
        for n in names:
            log = [row for row in result[n]["training"] if row["timesteps"] <= step]
            if not log or step > result[n]["training"][-1]["timesteps"] + 2048:  # before or after the run
                cells += ["", "", ""]
                continue
            row = log[-1]
            ret = row.get("ep_ret", row.get("ep_rew_mean"))
            cost = row["ep_cost"]
            cells += [f"{row['lambda']:.3f}", "-" if cost is None else f"{cost:.1f}", f"{ret:.2f}"]
        if any(cells):
            lines.append(f"| {step} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train", help="OmniSafe's PPOLag on the setting (needs OmniSafe's venv)")
    t.add_argument("--steps", type=int, default=600_000, help="total policy steps")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--log-dir", default="/tmp/h27omni/omnisafe", help="OmniSafe's log directory")
    t.add_argument("--save-every", type=int, default=25, help="epochs between checkpoints (25 x 2048 = 51200 steps)")
    t.add_argument("--stock-std", action="store_true", help="keep OmniSafe's initial std 1 (not SB3's exp(-0.5))")
    t.add_argument("--standardize-cost-adv", action="store_true",
                   help="diagnostic: scale OmniSafe's cost advantage by its std, as ours does (OmniSafe only centres it)")
    c = sub.add_parser("ours-centred", help="diagnostic: ours with the cost advantage only centred, as OmniSafe")
    c.add_argument("--steps", type=int, default=600_000)
    c.add_argument("--out", default="/tmp/h27omni/ours_centred")
    e = sub.add_parser("evaluate", help="both policies with this project's metrics (no OmniSafe needed)")
    e.add_argument("--omnisafe", help="OmniSafe's log directory (or its run folder)")
    e.add_argument("--ours", help="train.py's --out folder")
    e.add_argument("--episodes", type=int, default=100)
    e.add_argument("--seed", type=int, default=EVAL_SEED, help="first held-out seed")
    e.add_argument("--out", help="write the results as JSON")
    args = parser.parse_args(argv)
    return {"train": train, "ours-centred": train_ours_centred, "evaluate": evaluate}[args.cmd](args)


if __name__ == "__main__":
    main()

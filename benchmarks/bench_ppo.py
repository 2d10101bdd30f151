"""PPO policy steps per second under the shield, against SB3 PPO on Pendulum-v1, measured side by side.

Both learners are the shipped training configuration (``train.TrainConfig``'s
defaults: MlpPolicy 64x64, 8 environments, n_steps 256, batch 256, 10 epochs,
VecNormalize, one torch thread, CPU), on:

- ``Pendulum-v1``: ``make_vec_env("Pendulum-v1", n_envs=8)`` (SB3's DummyVecEnv of
  single Gymnasium environments), the reference: the target is :data:`TARGET` times
  :data:`TODAY_RATIO`, the ratio of the first release's training stack (the
  performance page of the documentation has the figures);
- ``SliderDock-v0 + shield``: the training stack ``train.py`` uses by default,
  the native vector environment with the shield and the hold of 10 periods in one
  compiled call (``experiments.training.make_native_train_env``); each policy step
  is 10 shielded control periods.

Each round trains each learner for ``--steps`` policy steps (its own PPO object,
built and warmed up beforehand, so only ``learn`` is timed); rounds alternate and
the medians are reported.

    python benchmarks/bench_ppo.py [--steps 16384] [--rounds 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

TODAY_RATIO = 0.31
"""The baseline ratio: PPO under the shield against SB3 PPO on Pendulum-v1 with the training stack of version
0.1.0 (docs/performance.md)."""
TARGET = 3.0
"""The target: this many times the baseline ratio, side by side with Pendulum-v1 (absolute rates move with the
machine's load, the ratio less)."""


def _learner(env_name: str, cfg):
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from experiments.training import make_native_train_env

    if env_name == "Pendulum-v1":
        venv = make_vec_env("Pendulum-v1", n_envs=cfg.n_envs, seed=cfg.seed)
    else:
        venv = make_native_train_env(True, cfg.hold, cfg.n_envs, start_view=cfg.start_view)
        venv.seed(cfg.seed)
    venv = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=cfg.gamma)
    return PPO("MlpPolicy", venv, learning_rate=cfg.learning_rate, n_steps=cfg.n_steps, batch_size=cfg.batch_size,
               n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, ent_coef=cfg.ent_coef,
               clip_range=cfg.clip_range, seed=cfg.seed, device="cpu", verbose=0,
               policy_kwargs={"net_arch": list(cfg.net_arch), "log_std_init": cfg.log_std_init})


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=16_384, help="policy steps per learner per round")
    parser.add_argument("--rounds", type=int, default=3, help="alternating timing rounds")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.rounds < 1:
        parser.error(f"--steps and --rounds must be >= 1, got {args.steps}, {args.rounds}")

    import torch

    from train import TrainConfig

    torch.set_num_threads(1)
    cfg = TrainConfig()
    names = ("Pendulum-v1", "SliderDock-v0 + shield")
    learners = {name: _learner(name, cfg) for name in names}
    for model in learners.values():  # warm-up: compile, allocate the rollout buffer
        model.learn(cfg.n_steps * cfg.n_envs, reset_num_timesteps=False)
    rates: dict[str, list[float]] = {name: [] for name in names}
    for r in range(args.rounds):
        for name, model in learners.items():
            t0 = time.perf_counter()
            model.learn(args.steps, reset_num_timesteps=False)
            rates[name].append(args.steps / (time.perf_counter() - t0))
        print(f"round {r + 1}/{args.rounds}: " + ", ".join(f"{n} {rates[n][-1]:,.0f}/s" for n in names), flush=True)
    med = {name: statistics.median(v) for name, v in rates.items()}
    ref = med["Pendulum-v1"]
    print(f"\nPPO, {cfg.n_envs} envs, MlpPolicy {cfg.net_arch}, 1 torch thread; medians of {args.rounds} rounds of "
          f"{args.steps} policy steps")
    print(f"{'entry':<26} {'policy steps/s':>15} {'x Pendulum-v1':>14}  target")
    for name in names:
        target = ""
        if name != "Pendulum-v1":
            ratio = med[name] / ref
            target = (f">= {TARGET:g} x {TODAY_RATIO:g}x = {TARGET * TODAY_RATIO:.2f}x Pendulum-v1 "
                      f"({ratio / TODAY_RATIO:.2f}x the baseline ratio): "
                      + ("met" if ratio >= TARGET * TODAY_RATIO else "MISSED"))
        print(f"{name:<26} {med[name]:>15,.0f} {med[name] / ref:>14.2f}  {target}")
    return med


if __name__ == "__main__":
    main()

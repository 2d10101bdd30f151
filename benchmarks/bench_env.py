"""Steps per second of SliderDock-v0 against Gymnasium's Pendulum-v1, measured side by side.

Both go through ``gym.make`` (with its default wrappers) and step through
pre-sampled actions, resetting on episode end. The two are timed in alternating
rounds in the same process, and the median round is reported, so machine noise
hits both alike. Also reports the shielded stack, for information.

    python benchmarks/bench_env.py [--steps 20000] [--rounds 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np

import slider_gym  # noqa: F401


def steps_per_second(env: gym.Env, actions: np.ndarray, seed: int = 0) -> float:
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=20000, help="steps per round")
    parser.add_argument("--rounds", type=int, default=5, help="alternating timing rounds")
    args = parser.parse_args(argv)

    from shields import ShieldWrapper

    rng = np.random.default_rng(0)
    envs = {
        "SliderDock-v0": (gym.make("SliderDock-v0"), rng.uniform(-0.5, 0.5, (args.steps, 3)).astype(np.float32)),
        "Pendulum-v1": (gym.make("Pendulum-v1"), rng.uniform(-2, 2, (args.steps, 1)).astype(np.float32)),
        "SliderDock-v0 + shield": (ShieldWrapper(gym.make("SliderDock-v0")),
                                   rng.uniform(-0.5, 0.5, (args.steps, 3)).astype(np.float32)),
    }
    for env, actions in envs.values():  # warm-up: numba compilation, first-step checker
        steps_per_second(env, actions[:500])
    rates: dict[str, list[float]] = {name: [] for name in envs}
    for _ in range(args.rounds):
        for name, (env, actions) in envs.items():
            rates[name].append(steps_per_second(env, actions))
    med = {name: statistics.median(r) for name, r in rates.items()}
    print(f"{'environment':26s} {'steps/s':>10s} {'us/step':>9s}")
    for name, r in med.items():
        print(f"{name:26s} {r:10.0f} {1e6 / r:9.1f}")
    ratio = med["SliderDock-v0"] / med["Pendulum-v1"]
    print(f"ratio SliderDock-v0 / Pendulum-v1 = {ratio:.2f}  (target >= 0.3)")
    return {**med, "ratio": ratio}


if __name__ == "__main__":
    main()

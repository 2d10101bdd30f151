"""Environment steps per second of SliderDock-v0 against Gymnasium's Pendulum-v1, measured side by side.

In one process, in alternating rounds (so machine noise hits every entry alike),
reporting the median round of each:

- ``Pendulum-v1``: ``gym.make`` (its default wrappers), one environment: the reference;
- ``SliderDock-v0``: ``gym.make``, one environment, unshielded (target >= 1.5x Pendulum-v1);
- ``SliderDock-v0 + shield``: ``ShieldWrapper(gym.make(...))`` (target >= 1.0x Pendulum-v1);
- ``make_vec sync + shield``: ``gym.make_vec(..., vectorization_mode="sync",
  wrappers=[ShieldWrapper])``, the Gymnasium vector route without the native
  environment, for reference;
- ``native vector`` and ``native vector + shield``: ``gym.make_vec("SliderDock-v0",
  num_envs=N)`` (``slider_gym.vector.SliderDockVectorEnv``), bare and in
  ``shields.vector.ShieldedVectorEnv``, over numba's threads (target for the shielded
  one at N = 1024 on 2 cores: >= 1,000,000 env steps/s and >= 12x Pendulum-v1); and, for reference,
  with ``info_keys=()`` (no infos built): the shielded one (what the compiled loop alone allows), the same
  with the paper's plain QP (``margin=0``) in place of the derived margin rows, and the bare one (the
  plant alone, no shield): bounds on what the shielded target could reach on this plant.

Every entry steps through pre-sampled actions (uniform in the action box) and
resets on episode end (the vector environments autoreset). Env steps/s counts
one environment advancing one control period.

    python benchmarks/bench_env.py [--steps 20000] [--rounds 5] [--num-envs 1024] [--station fixed]

``--threads-sweep`` instead times the native vector environment (bare and shielded) serial against
parallel for a few numbers of environments and holds, side by side, and prints which one the default
(``parallel=None``, :data:`slider_gym.vector.PARALLEL_MIN_PERIODS`) starts with.

``--threads-load`` instead times the native vector environment at ``--num-envs`` (the shielded one and
the bare one, both with every info key) with its serial kernel (``parallel=False``), its parallel one
(``parallel=True``) and the default (``parallel=None``: adaptive, :class:`slider_gym.threads.KernelChoice`),
in two cases side by side: idle, and with one other CPU-bound process (a Python busy loop, started and
stopped here) per CPU of this process's allotment, in rounds whose order rotates. It prints the median env
steps/s of each, the median over the rounds of the ratios default/serial and parallel/serial (each round's
entries run close in time, under the same load; target: default/serial >= 0.95 in both cases) and the range of
default/serial over the rounds, and the share of the default's steps that ran parallel. The same environments run
both cases, the idle one first, so the loaded case also shows the default following a change of load.

    python benchmarks/bench_env.py --threads-load [--rounds 5] [--num-envs 1024] [--vec-env-steps 400000]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np

import slider_gym  # noqa: F401
from slider_gym import station

TARGETS = {  # entry: (least ratio to Pendulum-v1, least env steps/s or None)
    "SliderDock-v0": (1.5, None),
    "SliderDock-v0 + shield": (1.0, None),
    "native vector + shield": (12.0, 1_000_000.0),
}


def steps_per_second(env: gym.Env, actions: np.ndarray, seed: int = 0) -> float:
    """One environment: env steps/s over ``actions`` (one per step)."""
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.perf_counter() - t0)


def vector_steps_per_second(env: gym.vector.VectorEnv, actions: np.ndarray, calls: int) -> float:
    """A vector environment: env steps/s over ``calls`` steps, cycling through the batches ``actions``
    (K, N, 3); it autoresets."""
    t0 = time.perf_counter()
    for t in range(calls):
        env.step(actions[t % len(actions)])
    return calls * env.num_envs / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=20000, help="steps per round of each single environment")
    parser.add_argument("--rounds", type=int, default=5, help="alternating timing rounds")
    parser.add_argument("--num-envs", type=int, default=1024, help="environments of the native vector env")
    parser.add_argument("--vec-env-steps", type=int, default=400_000,
                        help="env steps per round of each native vector env (num_envs per call)")
    parser.add_argument("--sync-envs", type=int, default=16, help="environments of the make_vec sync reference")
    parser.add_argument("--station", choices=sorted(station.CHOICES), default="fixed",
                        help="the docking station of every SliderDock entry")
    parser.add_argument("--threading-layer", default="default",
                        help="numba's threading layer for the parallel kernels ('default': numba's choice, OpenMP "
                             "where it is installed; 'workqueue' to compare)")
    parser.add_argument("--threads-sweep", action="store_true",
                        help="time serial against parallel kernels for small vector envs, and stop")
    parser.add_argument("--threads-load", action="store_true",
                        help="time serial, parallel and the adaptive default, idle and with one busy process per "
                             "CPU, and stop")
    args = parser.parse_args(argv)

    import numba

    if args.threading_layer != "default":
        numba.config.THREADING_LAYER = args.threading_layer
    if args.threads_sweep:
        return threads_sweep(args.rounds)
    if args.threads_load:
        return threads_load(args.rounds, args.num_envs, args.vec_env_steps)
    from shields import ShieldWrapper
    from shields.vector import ShieldedVectorEnv

    kw = {"station_motion": station.CHOICES[args.station]}
    rng = np.random.default_rng(0)
    n, k = args.num_envs, 8
    calls = max(1, args.vec_env_steps // n)
    single = {
        "Pendulum-v1": (gym.make("Pendulum-v1"), rng.uniform(-2, 2, (args.steps, 1)).astype(np.float32)),
        "SliderDock-v0": (gym.make("SliderDock-v0", **kw),
                          rng.uniform(-0.5, 0.5, (args.steps, 3)).astype(np.float32)),
        "SliderDock-v0 + shield": (ShieldWrapper(gym.make("SliderDock-v0", **kw)),
                                   rng.uniform(-0.5, 0.5, (args.steps, 3)).astype(np.float32)),
    }
    sync = gym.make_vec("SliderDock-v0", num_envs=args.sync_envs, vectorization_mode="sync",
                        wrappers=[ShieldWrapper], **kw)
    vector = {
        f"make_vec sync + shield (N={args.sync_envs})":
            (sync, rng.uniform(-0.5, 0.5, (k, args.sync_envs, 3)).astype(np.float32),
             max(1, args.steps // (4 * args.sync_envs))),
        "native vector": (gym.make_vec("SliderDock-v0", num_envs=n, **kw),
                          rng.uniform(-0.5, 0.5, (k, n, 3)).astype(np.float32), calls),
        "native vector + shield": (ShieldedVectorEnv(gym.make_vec("SliderDock-v0", num_envs=n, **kw)),
                                   rng.uniform(-0.5, 0.5, (k, n, 3)).astype(np.float32), calls),
        # the same with no info keys built (info_keys=()): how much of the step is the compiled loop
        "native vector + shield, no infos": (
            ShieldedVectorEnv(gym.make_vec("SliderDock-v0", num_envs=n, info_keys=(), **kw), info_keys=()),
            rng.uniform(-0.5, 0.5, (k, n, 3)).astype(np.float32), calls),
        # bounds on what the shielded target can reach here: the paper's plain QP (margin 0) in place of the
        # derived margin rows, and the plant alone (no shield), both with no infos
        "native vector + margin-0 shield, no infos": (
            ShieldedVectorEnv(gym.make_vec("SliderDock-v0", num_envs=n, info_keys=(), margin=0.0, **kw),
                              info_keys=()),
            rng.uniform(-0.5, 0.5, (k, n, 3)).astype(np.float32), calls),
        "native vector, no infos (no shield)": (gym.make_vec("SliderDock-v0", num_envs=n, info_keys=(), **kw),
                                                rng.uniform(-0.5, 0.5, (k, n, 3)).astype(np.float32), calls),
    }
    for env, actions in single.values():  # warm-up: numba compilation, first-step checker
        steps_per_second(env, actions[:500])
    for env, actions, _ in vector.values():
        env.reset(seed=0)
        vector_steps_per_second(env, actions, 5)
    rates: dict[str, list[float]] = {name: [] for name in [*single, *vector]}
    for _ in range(args.rounds):
        for name, (env, actions) in single.items():
            rates[name].append(steps_per_second(env, actions))
        for name, (env, actions, c) in vector.items():
            rates[name].append(vector_steps_per_second(env, actions, c))
    med = {name: statistics.median(r) for name, r in rates.items()}
    ref = med["Pendulum-v1"]
    layer = numba.threading_layer()  # set once a parallel kernel has run (the warm-up)
    print(f"station={args.station}, native N={n}, numba threads={numba.get_num_threads()} ({layer} layer), "
          f"{os.cpu_count()} cpus; medians of {args.rounds} alternating rounds")
    print(f"{'entry':42s} {'env steps/s':>12s} {'us/env step':>12s} {'x Pendulum':>11s}  target")
    for name, r in med.items():
        target = ""
        if name in TARGETS:
            least_ratio, least_rate = TARGETS[name]
            ok = r / ref >= least_ratio and (least_rate is None or r >= least_rate)
            target = f">= {least_ratio:g}x" + (f" and >= {least_rate:,.0f}/s" if least_rate else "") + \
                ("  met" if ok else "  MISSED")
        print(f"{name:42s} {r:12,.0f} {1e6 / r:12.3f} {r / ref:11.2f}  {target}")
    return {**med, **{f"ratio {name}": r / ref for name, r in med.items()}}


SWEEP = ((2, 1), (8, 1), (16, 1), (32, 1), (64, 1), (2, 10), (4, 10), (8, 10))
"""(num_envs, hold) of ``--threads-sweep``; (8, 10) is train.py's size (its stack runs serial: in PPO's loop the
parallel region gains nothing, ``experiments.training.make_native_train_env``)."""


def threads_sweep(rounds: int) -> dict[str, float]:
    """Serial against parallel kernels, per (num_envs, hold) of :data:`SWEEP`, bare and shielded: the median
    of ``rounds`` alternating rounds of 200 vector steps each; prints the speed-up and whether the default
    is adaptive there (else serial)."""
    from shields.vector import ShieldedVectorEnv
    from slider_gym.vector import SliderDockVectorEnv

    print(f"{'':8s} {'N':>4s} {'hold':>4s} {'serial us/step':>15s} {'parallel us/step':>17s} {'speed-up':>9s}  default")
    out = {}
    for shield in (False, True):
        for n, hold in SWEEP:
            rng = np.random.default_rng(0)
            envs, actions = {}, None
            for parallel in (False, True):
                env = gym.make_vec("SliderDock-v0", num_envs=n, hold=hold, autoreset_mode="SameStep",
                                   parallel=parallel)
                env = ShieldedVectorEnv(env) if shield else env
                env.reset(seed=0)
                if actions is None:
                    actions = rng.uniform(-0.15, 0.15, (50, n, 3)).astype(np.float32)
                vector_steps_per_second(env, actions, 50)  # warm-up
                envs[parallel] = env
            rates: dict[bool, list[float]] = {False: [], True: []}
            for _ in range(rounds):
                for parallel, env in envs.items():
                    rates[parallel].append(vector_steps_per_second(env, actions, 200))
            serial, par = (1e6 * n / statistics.median(rates[p]) for p in (False, True))
            chosen = SliderDockVectorEnv(num_envs=n, hold=hold).kernel_choice.adaptive
            print(f"{'shield' if shield else 'bare':8s} {n:4d} {hold:4d} {serial:15.0f} {par:17.0f} {serial / par:8.2f}x"
                  f"  {'adaptive' if chosen else 'serial'}")
            out[f"{'shield' if shield else 'bare'} N={n} hold={hold}"] = serial / par
    return out


LOAD_CASES = ("idle", "loaded")
"""The cases of ``--threads-load``: nothing else running, and one busy process per CPU of the allotment."""
KERNELS = {"serial": False, "parallel": True, "default": None}
"""The ``parallel=`` of each column of ``--threads-load``."""


def busy_processes(count: int) -> list[subprocess.Popen]:
    """``count`` processes that each keep one CPU busy (a Python loop) until they are stopped."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]


def stop(processes: list[subprocess.Popen]) -> None:
    for p in processes:
        p.kill()
    for p in processes:
        p.wait()


def threads_load(rounds: int, num_envs: int, env_steps: int) -> dict[str, float]:
    """Serial, parallel and the adaptive default of the native vector env (shielded and bare, every info key),
    idle and with one busy process per CPU: the median of ``rounds`` alternating rounds of ``env_steps`` env
    steps each; prints the table and returns the rates and the ratios default/serial."""
    import numba

    from shields.vector import ShieldedVectorEnv
    from slider_gym.threads import KernelChoice, cpu_allotment

    cpus = cpu_allotment()
    calls = max(1, env_steps // num_envs)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.5, 0.5, (8, num_envs, 3)).astype(np.float32)
    envs = {}
    for entry in ("shielded", "bare"):
        for column, parallel in KERNELS.items():
            env = gym.make_vec("SliderDock-v0", num_envs=num_envs, parallel=parallel)
            env = ShieldedVectorEnv(env) if entry == "shielded" else env
            env.reset(seed=0)
            # warm-up: compilation, and the default's probes up to their longest interval
            vector_steps_per_second(env, actions, 2 * KernelChoice.MAX_INTERVAL if parallel is None else 50)
            envs[entry, column] = env
    print(f"native vector env, N={num_envs}, every info key; {cpus} cpus allotted, numba threads="
          f"{numba.get_num_threads()} ({numba.threading_layer()} layer); medians of {rounds} alternating rounds "
          f"of {calls} steps")
    print(f"{'case':7s} {'entry':9s} {'serial':>10s} {'parallel':>10s} {'default':>10s} {'default/serial':>15s} "
          f"{'parallel/serial':>16s} {'default ran parallel':>21s}  (range of default/serial)")
    out: dict[str, float] = {}
    for case in LOAD_CASES:
        busy = busy_processes(cpus if case == "loaded" else 0)
        try:
            time.sleep(0.5 if busy else 0.0)
            rates: dict[tuple[str, str], list[float]] = {key: [] for key in envs}
            before = {key: env.unwrapped.kernel_choice.counts for key, env in envs.items()}
            keys = list(envs)
            for r in range(rounds):  # each round in another order, so that no entry always follows the same one
                for key in keys[r % len(keys):] + keys[:r % len(keys)]:
                    rates[key].append(vector_steps_per_second(envs[key], actions, calls))
        finally:
            stop(busy)
        for entry in ("shielded", "bare"):
            med = {column: statistics.median(rates[entry, column]) for column in KERNELS}
            counts = envs[entry, "default"].unwrapped.kernel_choice.counts
            ran = [c - b for c, b in zip(counts, before[entry, "default"])]
            share = ran[1] / max(1, sum(ran))
            per_round = [d / s for d, s in zip(rates[entry, "default"], rates[entry, "serial"])]
            ratio = statistics.median(per_round)  # each round's entries ran close in time, under the same load
            par = statistics.median(p / s for p, s in zip(rates[entry, "parallel"], rates[entry, "serial"]))
            print(f"{case:7s} {entry:9s} {med['serial']:10,.0f} {med['parallel']:10,.0f} {med['default']:10,.0f} "
                  f"{ratio:15.3f} {par:16.3f} {share:20.1%}"
                  f"  {min(per_round):.2f}-{max(per_round):.2f}{'' if ratio >= 0.95 else '  MISSED (>= 0.95)'}")
            for column in KERNELS:
                out[f"{case} {entry} {column}"] = med[column]
            out[f"{case} {entry} default/serial"] = ratio
    return out


if __name__ == "__main__":
    main()

"""Env steps per second of this checkout against an earlier revision's, measured side by side.

Each round runs one fresh process per side, alternating which side goes first (so machine noise
hits both alike), and each process times, after its warm-up (compilation excluded):

- ``bare``: the native vector env, ``gym.make_vec("SliderDock-v0", num_envs=N, info_keys=())``, no
  infos: the plant and the task alone;
- ``shielded``: ``shields.vector.ShieldedVectorEnv`` on the native vector env of N environments,
  with every info key (the product's default);
- ``shielded_no_infos``: the same with ``info_keys=()`` on both;
- ``single``: ``gym.make("SliderDock-v0")``, one environment, its default wrappers;
- ``project``: ``Shield(SliderConfig()).project`` per call, at states with the port in view and at
  any heading (as ``benchmarks/bench_shield.py`` samples them).

All of them go through public APIs that both revisions have, with pre-sampled actions. The
report is each side's median over the rounds and the ratio (this checkout / the reference).
Make the reference a worktree; each side gets a numba cache of its own (under the temporary directory,
kept between runs)::

    git worktree add --detach /tmp/ref REVISION   # the revision to compare against
    python benchmarks/bench_revisions.py --ref /tmp/ref [--rounds 5] [--num-envs 1024]

Run it on an idle machine: the ratios are what count, the absolute rates vary with the load.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]

# The timing snippet each side runs (its own checkout on PYTHONPATH); prints one JSON line of rates.
SNIPPET = r"""
import json, sys, time
import numpy as np
import gymnasium as gym
import slider_gym  # noqa: F401
from shields import Shield
from shields.vector import ShieldedVectorEnv
from slider_gym.barriers import barrier_values, bearing_error
from slider_gym.config import SliderConfig

n, vec_steps, single_steps, calls = (int(a) for a in sys.argv[1:5])
out = {}

def rate(env, steps, acts):
    env.reset(seed=0)
    for k in range(20):
        env.step(acts[k % len(acts)])
    t0 = time.perf_counter()
    for k in range(steps):
        env.step(acts[k % len(acts)])
    return steps * env.num_envs / (time.perf_counter() - t0)

rng = np.random.default_rng(0)
acts = rng.uniform(-0.5, 0.5, (64, n, 3)).astype(np.float32)
out["bare"] = rate(gym.make_vec("SliderDock-v0", num_envs=n, info_keys=()), vec_steps, acts)
out["shielded"] = rate(ShieldedVectorEnv(gym.make_vec("SliderDock-v0", num_envs=n)), vec_steps, acts)
out["shielded_no_infos"] = rate(ShieldedVectorEnv(gym.make_vec("SliderDock-v0", num_envs=n, info_keys=()),
                                                  info_keys=()), vec_steps, acts)

env = gym.make("SliderDock-v0")
env.reset(seed=0)
a1 = rng.uniform(-0.5, 0.5, (256, 3)).astype(np.float32)
for k in range(50):
    env.step(a1[k % 256])
t0 = time.perf_counter()
for k in range(single_steps):
    _, _, term, trunc, _ = env.step(a1[k % 256])
    if term or trunc:
        env.reset()
out["single"] = single_steps / (time.perf_counter() - t0)

cfg = SliderConfig()
shield = Shield(cfg)
for view in (True, False):
    x = np.zeros((8 * calls, 6))
    x[:, :2] = rng.uniform(-3, 3, (8 * calls, 2))
    x[:, 2] = rng.uniform(-np.pi, np.pi, 8 * calls)
    x[:, 3:] = rng.uniform(-0.2, 0.2, (8 * calls, 3))
    if view:
        x[:, 2] += bearing_error(x) + rng.uniform(-0.8, 0.8, 8 * calls) * cfg.theta_v
    keep = (barrier_values(x, cfg.a, cfg.theta_v)[:, 0] > 0) & (np.hypot(x[:, 0], x[:, 1]) > 0.1)
    x = x[keep][:calls]
    ups = rng.uniform(-0.5, 0.5, (len(x), 3))
    for i in range(min(20, len(x))):
        shield.project(x[i], ups[i])
    t0 = time.perf_counter()
    for i in range(len(x)):
        shield.project(x[i], ups[i])
    out["project_in_view" if view else "project_any_heading"] = len(x) / (time.perf_counter() - t0)
print(json.dumps(out))
"""

KEYS = ("bare", "shielded", "shielded_no_infos", "single", "project_in_view", "project_any_heading")
UNITS = {"bare": "env steps/s", "shielded": "env steps/s", "shielded_no_infos": "env steps/s",
         "single": "steps/s", "project_in_view": "calls/s", "project_any_heading": "calls/s"}


def source_key(tree: Path) -> str:
    """A digest of the library's Python sources in ``tree`` (its numba cache's key)."""
    h = hashlib.sha256()
    for d in ("slider_gym", "shields", "agents", "experiments"):
        for path in sorted((tree / d).rglob("*.py")):
            h.update(path.relative_to(tree).as_posix().encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def run_side(tree: Path, cache: Path, args) -> dict[str, float]:
    """One process of ``tree``'s code timing every entry; its rates."""
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(cache))
    cmd = [sys.executable, "-c", SNIPPET, str(args.num_envs), str(args.vec_steps), str(args.single_steps),
           str(args.calls)]
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"the timing process of {tree} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ref", type=Path, required=True, help="a checkout (worktree) of the reference revision")
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds (one process per side each)")
    parser.add_argument("--num-envs", type=int, default=1024, help="environments of the vector envs")
    parser.add_argument("--vec-steps", type=int, default=300, help="timed steps of each vector env per round")
    parser.add_argument("--single-steps", type=int, default=20000, help="timed steps of the single env per round")
    parser.add_argument("--calls", type=int, default=3000, help="timed Shield.project calls per kind per round")
    args = parser.parse_args(argv)
    ref = args.ref.resolve()
    if not (ref / "slider_gym" / "__init__.py").is_file():
        parser.error(f"--ref {args.ref} is not a checkout of this project (no slider_gym/__init__.py)")
    if args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}")
    sides = {"this": HERE, "ref": ref}
    rates: dict[str, dict[str, list[float]]] = {s: {k: [] for k in KEYS} for s in sides}
    # one numba cache per version of the code, kept between runs: keyed by the packages' sources, since numba's
    # own check looks only at a function's own file, not at the modules it inlines
    root = Path(tempfile.gettempdir()) / "slider_dock_bench_revisions"
    caches = {s: root / source_key(sides[s]) for s in sides}
    for s in sides:  # warm each side's numba cache once (compilation is not timed)
        print(f"warming {s} ({sides[s]}) ...", flush=True)
        run_side(sides[s], caches[s], argparse.Namespace(num_envs=8, vec_steps=5, single_steps=10, calls=10))
    for r in range(args.rounds):
        order = ("this", "ref") if r % 2 == 0 else ("ref", "this")
        for s in order:
            for k, v in run_side(sides[s], caches[s], args).items():
                rates[s][k].append(v)
        print(f"round {r + 1}/{args.rounds} done", flush=True)
    print(f"\nthis checkout: {HERE}\nreference:     {ref}\nN = {args.num_envs}, medians of {args.rounds} rounds\n")
    print(f"{'what':22s} {'reference':>14s} {'this':>14s} {'ratio':>7s}  unit")
    ratios = {}
    for k in KEYS:
        a, b = statistics.median(rates["ref"][k]), statistics.median(rates["this"][k])
        ratios[k] = b / a
        print(f"{k:22s} {a:14,.0f} {b:14,.0f} {b / a:7.2f}  {UNITS[k]}")
    return ratios


if __name__ == "__main__":
    main()

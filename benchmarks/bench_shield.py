"""Median microseconds per solve of the shield's QP backends, measured side by side.

Measures, in one run and on the same seeded states:

- the ``cvxpy`` backend (DPP problem built once, CLARABEL), per solve;
- the ``fast`` backend (compiled exact active-set solver), per single call
  through ``Shield.project`` (input validation and result record included);
- ``Shield.project_batch`` for N = 1024 states at once, per state;

and prints the ratios. Targets: fast >= 100x faster than cvxpy; batch <= 2 us/state.

States are drawn uniformly in [-3, 3]^2 outside the cardioid, with the port in
view (the shield's operating regime, where the QP is feasible) and, separately,
with any heading (about two thirds then need the relaxed QP).

    python benchmarks/bench_shield.py [--cvxpy-solves 300] [--single-solves 5000]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from shields import Shield
from slider_gym.barriers import barrier_values, bearing_error
from slider_gym.config import SliderConfig


def sample(n: int, cfg: SliderConfig, in_view: bool, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    while sum(len(o) for o in out) < n:
        x = np.zeros((4 * n, 6))
        x[:, :2] = rng.uniform(-3, 3, (4 * n, 2))
        x[:, 2] = rng.uniform(-np.pi, np.pi, 4 * n)
        x[:, 3:5] = rng.uniform(-0.2, 0.2, (4 * n, 2))
        x[:, 5] = rng.uniform(-0.2, 0.2, 4 * n)
        if in_view:
            x[:, 2] += bearing_error(x) + rng.uniform(-0.8, 0.8, 4 * n) * cfg.theta_v
        keep = (barrier_values(x, cfg.a, cfg.theta_v)[:, 0] > 0) & (np.hypot(x[:, 0], x[:, 1]) > 0.1)
        out.append(x[keep])
    x = np.concatenate(out)[:n]
    return x, rng.uniform(-0.5, 0.5, (n, 3))


def per_call_us(fn, args_list) -> float:
    times = []
    for args in args_list:
        t0 = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - t0)
    return 1e6 * statistics.median(times)


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cvxpy-solves", type=int, default=300)
    parser.add_argument("--single-solves", type=int, default=5000)
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--batch-rounds", type=int, default=50)
    args = parser.parse_args(argv)

    cfg = SliderConfig()
    fast, ref = Shield(cfg, "fast"), Shield(cfg, "cvxpy")
    results = {}
    for label, in_view in (("port in view", True), ("any heading", False)):
        x, u = sample(max(args.single_solves, args.batch), cfg, in_view, seed=1)
        fast.project(x[0], u[0])
        fast.project_batch(x[:8], u[:8])  # compile
        ref.project(x[0], u[0])
        statuses = fast.project_batch(x, u).status
        cvx = per_call_us(ref.project, list(zip(x[: args.cvxpy_solves], u[: args.cvxpy_solves])))
        single = per_call_us(fast.project, list(zip(x[: args.single_solves], u[: args.single_solves])))
        xb, ub = x[: args.batch], u[: args.batch]
        batch = 1e6 * statistics.median(
            _timed(fast.project_batch, xb, ub) for _ in range(args.batch_rounds)) / args.batch
        relaxed = float(np.mean(statuses == 1))
        print(f"\n{label}: {len(x)} states outside the cardioid, {100 * relaxed:.0f}% need the relaxed QP")
        print(f"  cvxpy (DPP, CLARABEL)   {cvx:9.1f} us/solve")
        print(f"  fast, single call       {single:9.2f} us/solve   {cvx / single:7.0f}x faster than cvxpy (target >= 100x)")
        print(f"  fast, batch of {args.batch:<5d}   {batch:9.3f} us/state   (target <= 2 us)")
        results[label] = {"cvxpy_us": cvx, "fast_us": single, "batch_us": batch, "speedup": cvx / single}
    return results


def _timed(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


if __name__ == "__main__":
    main()

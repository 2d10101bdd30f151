"""What declared uncertainty costs: the shielded nominal controller's time to dock against each bound.

For each kind of declared uncertainty (``slider_gym.config.Uncertainty``), alone, at a
few sizes, the shielded nominal controller runs the same seeded episodes, on a plant
drawn within the bounds and fed the noisy estimate the bounds allow (the environment
simulates both, seeded per episode); the shield's margin covers the declared bounds.
It prints, per kind and size, the docking rate, the violations (h1 < 0 outside the
capture radius: 0 required), the median time to dock, and its slope: seconds of
docking time per unit of the bound (least squares through the sizes, size 0 included).

    python benchmarks/uncertainty_cost.py [--episodes 50] [--workers 2] [--out outputs/uncertainty_cost]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from experiments.engine import ENGINES, Engine, run_tasks
from experiments.evaluation import Job, run_job
from experiments.metrics import summary

KINDS: dict[str, tuple[str, str, tuple[float, ...]]] = {
    # name: (Uncertainty field, unit, sizes); a ratio interval of half-width w is (1 - w, 1 + w)
    "inner-loop gain": ("gain_ratio", "ratio half-width", (0.05, 0.1, 0.2)),
    # +-20% mass and inertia: the certification rejects it (the velocity set the lagged plant keeps)
    "mass and inertia": ("mass_ratio+inertia_ratio", "ratio half-width", (0.05, 0.1, 0.15)),
    "disturbance force": ("force", "N", (0.05, 0.1, 0.2)),
    "position error": ("position_error", "m", (5e-4, 1e-3, 2e-3)),
    "heading error": ("heading_error", "rad", (5e-4, 1e-3, 2e-3)),
    "velocity error": ("velocity_error", "m/s", (5e-4, 1e-3, 2e-3)),
}


def uncertainty(field: str, size: float) -> dict:
    """The declared uncertainty with ``field`` at ``size`` (a ratio field: the interval 1 -/+ size)."""
    out: dict = {}
    for name in field.split("+"):
        out[name] = (1.0 - size, 1.0 + size) if name.endswith("_ratio") else size
    return out


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=50, help="episodes per size (the same seeds for every size)")
    parser.add_argument("--seed", type=int, default=100_000, help="first episode seed (evaluate.py's held-out seeds)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--engine", choices=ENGINES, default="local")
    parser.add_argument("--address", default=None, help="a running Ray cluster (with --engine ray)")
    parser.add_argument("--out", type=Path, default=Path("outputs/uncertainty_cost"))
    args = parser.parse_args(argv)
    if args.episodes <= 0:
        parser.error(f"--episodes must be > 0, got {args.episodes}")
    engine = Engine(args.engine, args.workers, args.address)
    seeds = [args.seed + i for i in range(args.episodes)]
    settings = [("exact", "", "", 0.0, {})] + [
        (kind, field, unit, s, uncertainty(field, s)) for kind, (field, unit, sizes) in KINDS.items() for s in sizes]
    jobs = [Job("nominal", True, s, env_kwargs=(("terminate_on_collision", False), ("uncertainty", un)))
            for *_, un in settings for s in seeds]
    t0 = time.perf_counter()
    rows = run_tasks(run_job, jobs, engine, "episodes")
    wall = time.perf_counter() - t0
    n = len(seeds)
    table = []
    for k, (kind, field, unit, size, _) in enumerate(settings):
        s = summary(rows[k * n:(k + 1) * n])
        table.append({"kind": kind, "field": field, "unit": unit, "size": size, **s})
    exact = table[0]
    print(f"{'uncertainty':18} {'size':>8} {'unit':16} {'docked':>7} {'viol. eps':>9} {'t dock [s]':>10} "
          f"{'vs exact':>8}")
    print("-" * 84)
    print(f"{'exact model':18} {0:8.3g} {'':16} {exact['success_rate']:7.0%} {exact['violating_episodes']:9d} "
          f"{exact['median_time_to_dock']:10.2f} {1:8.3f}")
    slopes = {}
    for kind, (field, unit, sizes) in KINDS.items():
        sel = [r for r in table if r["kind"] == kind]
        for r in sel:
            print(f"{kind:18} {r['size']:8.3g} {unit:16} {r['success_rate']:7.0%} {r['violating_episodes']:9d} "
                  f"{r['median_time_to_dock']:10.2f} {r['median_time_to_dock'] / exact['median_time_to_dock']:8.3f}")
        x = np.array([0.0] + [r["size"] for r in sel])
        y = np.array([exact["median_time_to_dock"]] + [r["median_time_to_dock"] for r in sel])
        if np.all(np.isfinite(y)):
            slopes[kind] = float(np.polyfit(x, y, 1)[0])
            print(f"{'':18} slope: {slopes[kind]:.4g} s per {unit}")
        else:
            slopes[kind] = None
            print(f"{'':18} slope: - (a size where the nominal never docked)")
    print(f"\n{len(rows)} episodes in {wall:.0f} s; seeds {seeds[0]}..{seeds[-1]}, shielded nominal controller")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "uncertainty_cost.json").write_text(json.dumps(
        {"episodes": n, "first_seed": args.seed, "wall_s": wall, "table": table, "slopes": slopes}, indent=1))
    print(f"wrote {args.out / 'uncertainty_cost.json'}")
    return table


if __name__ == "__main__":
    main()

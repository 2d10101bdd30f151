"""Monte-Carlo safety study of the shield on the simulated plant (not run in CI).

For each policy (nominal, random, adversarial) it runs N seeded episodes from
the environment's start distribution, with the shield and without it, with
collision termination off so that violations are counted rather than cut
short. It reports per row:

- the minimum h1 over all steps outside the capture radius;
- the number of control steps with h1 < 0 (outside the capture radius), and the
  number of episodes with any;
- how often the visual lock was lost after it had been held (episodes, steps),
  counting only steps where the shield's capture rule was not in force;
- the docking rate;

all as defined in :mod:`experiments.metrics`, under the same names. The episodes
of one policy and shield setting run together in the native vector environment,
in chunks spread over the worker processes (:func:`experiments.evaluation.run_job`).

    python benchmarks/safety_montecarlo.py [--episodes 1000] [--workers 2] [--out outputs/montecarlo]

It writes ``montecarlo.json`` to the output folder and prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from experiments.evaluation import Job, chunks, run_jobs
from experiments.metrics import format_table, summarise

POLICIES = ("nominal", "random", "adversarial")
COLUMNS = ("agent", "shield", "episodes", "min_h1", "violating_steps", "violating_episodes", "lock_lost_episodes",
           "docked_episodes", "relaxed_solves", "fallback_solves")


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=1000, help="episodes per policy and shield setting")
    parser.add_argument("--seed", type=int, default=10_000, help="first episode seed (the tests use 0-19)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--chunk", type=int, default=100, help="episodes per job (one vector environment each)")
    parser.add_argument("--margin", type=float, default=1.0, help="the shield's margin (0 = the paper's QP)")
    parser.add_argument("--policies", default=",".join(POLICIES))
    parser.add_argument("--out", type=Path, default=Path("outputs/montecarlo"))
    args = parser.parse_args(argv)
    if args.episodes <= 0:
        parser.error(f"--episodes must be > 0, got {args.episodes}")
    policies = args.policies.split(",")
    bad = sorted(set(policies) - set(POLICIES))
    if bad:
        parser.error(f"unknown policies {bad}; choose from {list(POLICIES)}")
    args.out.mkdir(parents=True, exist_ok=True)

    seeds = [args.seed + i for i in range(args.episodes)]
    jobs = [Job(p, s, part, env_kwargs=(("terminate_on_collision", False),),
                shield_overrides=(("margin", args.margin),))
            for p in policies for s in (True, False) for part in chunks(seeds, args.chunk)]
    t0 = time.perf_counter()
    rows = run_jobs(jobs, args.workers, "episodes")
    table = summarise(rows)
    wall = time.perf_counter() - t0
    print(format_table(table, COLUMNS))
    print(f"\n{len(rows)} episodes in {wall:.0f} s (margin={args.margin}, seeds {args.seed}..{args.seed + args.episodes - 1})")
    (args.out / "montecarlo.json").write_text(json.dumps(
        {"margin": args.margin, "first_seed": args.seed, "episodes": args.episodes, "wall_s": wall,
         "table": table, "episodes_detail": rows}, indent=1))
    print(f"wrote {args.out / 'montecarlo.json'}")
    return table


if __name__ == "__main__":
    main()

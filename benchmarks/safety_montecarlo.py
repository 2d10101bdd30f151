"""Monte-Carlo safety study of the shield on the simulated plant (not run in CI).

For each policy (nominal, random, adversarial, and the shipped shielded PPO) it runs N seeded episodes from
the environment's start distribution, with the shield and without it, with
collision termination off so that violations are counted rather than cut
short. It reports per row:

- the minimum h1 over all steps outside the capture radius;
- the number of control steps with h1 < 0 (outside the capture radius), and the
  number of episodes with any;
- how often the visual lock was lost after it had been held (episodes, steps),
  counting only steps where the shield's capture rule was not in force;
- the docking rate;
- ``violation_ucb95``: the exact (Clopper-Pearson) 95% upper confidence bound on
  the per-episode violation probability, ``1 - 0.05^(1/N)`` (about 3/N) when no
  episode violates;

all as defined in :mod:`experiments.metrics`, under the same names. The episodes
of one policy and shield setting run together in the native vector environment,
in chunks spread over the worker processes (:func:`experiments.evaluation.run_job`).

    python benchmarks/safety_montecarlo.py [--episodes 1000] [--workers 2] [--out outputs/montecarlo]
    python benchmarks/safety_montecarlo.py --episodes 100000 --unshielded-episodes 1000   # the README's study
    python benchmarks/safety_montecarlo.py --engine ray [--address auto]                  # on Ray

Episode seeds are ``SeedSequence(--seed).spawn(...)`` (:func:`experiments.engine.spawn_seeds`),
the same whichever engine and however they are sharded; episode ``i`` has child ``i``'s seed, and
``--first F`` runs episodes ``F, F+1, ...``, so that a study can be extended by a later run.

It writes ``montecarlo.json`` to the output folder and prints a table. Each finished job (``--chunk``
episodes of one policy and shield setting) is recorded as it finishes in ``montecarlo.chunks.jsonl`` there
(:mod:`experiments.checkpoint`); ``--resume`` continues an interrupted run from it, with the same result as an
uninterrupted run:

    python benchmarks/safety_montecarlo.py --episodes 100000 --resume    # the same options, and --resume
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from experiments.checkpoint import ChunkLog, guard, resume_command
from experiments.engine import ENGINES, Engine, spawn_seeds
from experiments.evaluation import Job, chunks, run_jobs
from experiments.metrics import format_table, summarise

POLICIES = ("nominal", "random", "adversarial", "ppo-shielded")
COLUMNS = ("agent", "shield", "episodes", "min_h1", "violating_steps", "violating_episodes", "violation_ucb95",
           "lock_lost_episodes", "docked_episodes", "relaxed_solves", "fallback_solves")
DETAIL_LIMIT = 10_000
"""Per-episode rows are written to the JSON up to this many episodes (or with --details)."""


def revision() -> str | None:
    """The git commit this script runs from (None outside a git checkout), recorded in the JSON."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                             text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip()


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=1000, help="shielded episodes per policy")
    parser.add_argument("--unshielded-episodes", type=int, default=None,
                        help="unshielded episodes per policy (default: --episodes)")
    parser.add_argument("--seed", type=int, default=10_000, help="root of the episodes' SeedSequence")
    parser.add_argument("--first", type=int, default=0,
                        help="index of the first episode in the SeedSequence (to extend an earlier run)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--engine", choices=ENGINES, default="local", help="local process pool or Ray tasks")
    parser.add_argument("--address", default=None, help="a running Ray cluster (with --engine ray)")
    parser.add_argument("--details", action="store_true", help="write every episode's row to the JSON")
    parser.add_argument("--chunk", type=int, default=100, help="episodes per job (one vector environment each)")
    parser.add_argument("--margin", type=float, default=1.0, help="the shield's margin (0 = the paper's QP)")
    parser.add_argument("--policies", default=",".join(POLICIES))
    parser.add_argument("--out", type=Path, default=Path("outputs/montecarlo"))
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out from its montecarlo.chunks.jsonl (refused if its settings "
                             "differ): only the missing jobs run")
    parser.add_argument("--retries", type=int, default=2,
                        help="times a job whose worker process died is run again before the run stops")
    args = parser.parse_args(argv if argv is not None else sys.argv[1:])
    if args.episodes <= 0:
        parser.error(f"--episodes must be > 0, got {args.episodes}")
    policies = args.policies.split(",")
    bad = sorted(set(policies) - set(POLICIES))
    if bad:
        parser.error(f"unknown policies {bad}; choose from {list(POLICIES)}")
    unshielded = args.episodes if args.unshielded_episodes is None else args.unshielded_episodes
    if unshielded < 0:
        parser.error(f"--unshielded-episodes must be >= 0, got {unshielded}")
    if args.first < 0:
        parser.error(f"--first must be >= 0, got {args.first}")
    try:
        engine = Engine(args.engine, args.workers, args.address, retries=args.retries)
    except ValueError as exc:
        parser.error(str(exc))
    args.out.mkdir(parents=True, exist_ok=True)

    seeds = spawn_seeds(args.seed, args.first + max(args.episodes, unshielded))[args.first:]
    jobs = [Job(p, s, part, env_kwargs=(("terminate_on_collision", False),),
                shield_overrides=(("margin", args.margin),) if s else ())
            for p in policies for s in (True, False)
            for part in chunks(seeds[:args.episodes if s else unshielded], args.chunk)]
    settings = {"episodes": args.episodes, "unshielded_episodes": unshielded, "seed": args.seed, "first": args.first,
                "chunk": args.chunk, "margin": args.margin, "policies": policies}
    try:
        log = ChunkLog.open(args.out / "montecarlo.chunks.jsonl", "safety_montecarlo", settings, jobs, args.resume)
    except ValueError as exc:
        parser.error(str(exc))
    if args.resume:
        print(f"resuming: {log.resumed} of {len(jobs)} jobs read from {log.path}")
    t0 = time.perf_counter()
    with guard(log, resume_command("benchmarks/safety_montecarlo.py", argv if argv is not None else sys.argv[1:]),
               "safety_montecarlo.py"):
        rows = run_jobs(jobs, engine, "episodes", log=log)
    table = summarise(rows)
    wall = time.perf_counter() - t0
    print(format_table(table, COLUMNS))
    print(f"\n{len(rows)} episodes in {wall:.0f} s (margin={args.margin}, SeedSequence({args.seed}).spawn, "
          f"episodes from {args.first}, "
          f"engine {args.engine})")
    detail = rows if (args.details or len(rows) <= DETAIL_LIMIT) else None
    (args.out / "montecarlo.json").write_text(json.dumps(
        {"margin": args.margin, "seed_root": args.seed, "first_episode": args.first, "episodes": args.episodes,
         "unshielded_episodes": unshielded, "engine": args.engine, "revision": revision(), "wall_s": wall,
         "table": table, "episodes_detail": detail}, indent=1))
    print(f"wrote {args.out / 'montecarlo.json'}")
    return table


if __name__ == "__main__":
    main()

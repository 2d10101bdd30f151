"""Merge Monte-Carlo runs of disjoint episodes into one study (not run in CI).

``safety_montecarlo.py --first F`` runs episodes ``F, F+1, ...`` of the same
``SeedSequence``, so a study can grow by later runs (or be split across
machines). This script reads their ``montecarlo.json`` files and writes the study
of all their episodes, per policy and shield setting:

- the runs must share the margin and the seed root, and each setting's episode
  ranges ``[first, first + episodes)`` must not overlap (else an error naming the
  files): every episode is counted once;
- the figures are :func:`experiments.metrics.merge_summaries` of the runs' rows:
  counts add, the least h1, rates and the 95% bound recomputed from the counts;
  the median time to dock is not recoverable from the parts and is left out.

    python benchmarks/merge_montecarlo.py A/montecarlo.json B/montecarlo.json [--policies random] [--out DIR]

It writes ``montecarlo.json`` (the merged table, each row's episode ranges, and each
part's file, revision and size) to the output folder and prints the table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from experiments.metrics import format_table, merge_summaries
from safety_montecarlo import COLUMNS, POLICIES

RUN_KEYS = ("margin", "seed_root", "first_episode", "episodes", "unshielded_episodes", "revision", "wall_s", "table")


def load(path: Path) -> dict:
    """One run's JSON, with the keys a merge reads (else an error naming the file and the key)."""
    run = json.loads(path.read_text())
    missing = [k for k in RUN_KEYS if k not in run]
    if missing:
        raise ValueError(f"{path}: not a safety_montecarlo.py run (no {missing})")
    return run


def merge(runs: dict[str, dict], policies: tuple[str, ...]) -> tuple[list[dict], dict]:
    """The merged table of ``runs`` (name -> run) for ``policies``, and the shared settings."""
    settings = {k: {run[k] for run in runs.values()} for k in ("margin", "seed_root")}
    for key, values in settings.items():
        if len(values) != 1:
            raise ValueError(f"the runs differ in {key}: " + ", ".join(f"{n}: {r[key]}" for n, r in runs.items()))
    groups: dict[tuple, list[tuple[int, int, str, dict]]] = {}
    for name, run in runs.items():
        for row in run["table"]:
            if row["agent"] not in policies:
                continue
            size = run["episodes"] if row["shield"] else run["unshielded_episodes"]
            if row["episodes"] != size:
                raise ValueError(f"{name}: the row {row['agent']}/{row['shield']} has {row['episodes']} episodes, "
                                 f"the run says {size}")
            groups.setdefault((row["agent"], row["shield"]), []).append(
                (run["first_episode"], run["first_episode"] + size, name, row))
    table = []
    for (agent, shield), parts in groups.items():
        parts.sort(key=lambda p: p[0])
        for (a0, a1, an, _), (b0, b1, bn, _) in zip(parts, parts[1:]):
            if b0 < a1:
                raise ValueError(f"{agent}, shield {shield}: episodes [{a0}, {a1}) of {an} and [{b0}, {b1}) of "
                                 f"{bn} overlap")
        ranges: list[list[int]] = []
        for lo, hi, _, _ in parts:
            if ranges and ranges[-1][1] == lo:
                ranges[-1][1] = hi
            else:
                ranges.append([lo, hi])
        merged = merge_summaries([{k: v for k, v in row.items() if k not in ("agent", "shield")}
                                  for _, _, _, row in parts])
        table.append({"agent": agent, "shield": shield, **merged, "episode_ranges": ranges,
                      "parts": [name for _, _, name, _ in parts]})
    missing = sorted(set(policies) - {agent for agent, _ in groups})
    if missing:
        raise ValueError(f"no run has the policies {missing}")
    return table, {k: v.pop() for k, v in settings.items()}


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", type=Path, nargs="+", help="montecarlo.json files of safety_montecarlo.py")
    parser.add_argument("--policies", default=None,
                        help="comma-separated policies to merge (others are left; default: every one in the runs)")
    parser.add_argument("--out", type=Path, default=Path("outputs/montecarlo_merged"))
    args = parser.parse_args(argv)
    if len(set(args.runs)) != len(args.runs):
        parser.error("a run is given twice")
    try:
        runs = {str(p): load(p) for p in args.runs}
        found = tuple(dict.fromkeys(row["agent"] for run in runs.values() for row in run["table"]))
        policies = found if args.policies is None else tuple(args.policies.split(","))
        bad = sorted(set(policies) - set(POLICIES))
        if bad:
            parser.error(f"unknown policies {bad}; choose from {list(POLICIES)}")
        table, settings = merge(runs, policies)
    except ValueError as exc:
        parser.error(str(exc))
    print(format_table(table, COLUMNS))
    for row in table:
        print(f"{row['agent']}, shield {'on' if row['shield'] else 'off'}: episodes {row['episode_ranges']} "
              f"of SeedSequence({settings['seed_root']}), from {', '.join(row['parts'])}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "montecarlo.json").write_text(json.dumps(
        {**settings, "policies": list(policies), "table": table,
         "merged_from": [{"file": name, **{k: run[k] for k in RUN_KEYS if k != "table"}}
                         for name, run in runs.items()]}, indent=1))
    print(f"wrote {args.out / 'montecarlo.json'}")
    return table


if __name__ == "__main__":
    main()

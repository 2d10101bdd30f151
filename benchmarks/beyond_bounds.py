"""The safety margin a user actually gets: violations as the truth leaves the declared uncertainty.

The shield is told the falsification's declared uncertainty (``falsify.DECLARED["all together"]``: inner-loop gains
+-6%, mass and inertia +-4%, a 0.08 N force and 0.004 N m torque, a 0.4 mm / 0.4 mrad / 0.8 mm/s / 0.8 mrad/s
estimate). The plant is that uncertainty with one kind of it multiplied by a factor (by default 1, 1.5, 2, 3: the size of a
ratio interval's half-width, of a disturbance bound, of the estimate's error bounds), the others at their declared
sizes; and every kind multiplied at once. The falsification's greedy adversary (``experiments.falsification``)
plays on the keep-out from its mixed hard starts (drawn in the envelope the shield declares, where the claim
starts), with the plant at either bound of the truth (the slowest inner loop and heaviest body, and the fastest and
lightest), the disturbance pushing towards the keep-out at the truth's bound each period, and the estimate error at
the truth's bound in the direction that makes the keep-out look farther.

Per kind and factor it prints the in-envelope episodes, the episodes that violated (h1 < 0 outside the capture
disk) with an exact 95% interval (Clopper-Pearson), the deepest violation (the least h1), the episodes that lost a
certified lock and the periods in which the shield fell back; it names the worst case, and draws the violation rate
and the least h1 against the factor (``beyond_bounds.png``). At factor 1 the claim covers the runs (0 violations
required, and the script says if not); beyond it nothing is claimed, and this measures what is left.

    python benchmarks/beyond_bounds.py [--episodes 60] [--factors 1,1.5,2,3] [--out outputs/beyond_bounds]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

from experiments.engine import Engine, run_tasks
from experiments.falsification import Case, run_case
from experiments.stats import proportion_ci
from falsify import DECLARED
from slider_gym.config import SliderConfig, Uncertainty

KINDS = ("inner-loop gain", "mass and inertia", "disturbance", "estimate error", "all kinds")
"""The kinds of uncertainty scaled one at a time, and all of them at once."""


def scaled(declared: Uncertainty, kind: str, factor: float) -> Uncertainty:
    """``declared`` with the kind ``kind`` multiplied by ``factor`` (a ratio interval ``(lo, hi)`` about 1: its
    half-widths; a bound: its size)."""
    def ratio(interval: tuple[float, float]) -> tuple[float, float]:
        lo, hi = interval
        return 1.0 - factor * (1.0 - lo), 1.0 + factor * (hi - 1.0)

    if kind == "inner-loop gain":
        return dataclasses.replace(declared, gain_ratio=ratio(declared.gain_ratio))
    if kind == "mass and inertia":
        return dataclasses.replace(declared, mass_ratio=ratio(declared.mass_ratio),
                                   inertia_ratio=ratio(declared.inertia_ratio))
    if kind == "disturbance":
        return dataclasses.replace(declared, force=factor * declared.force, torque=factor * declared.torque)
    if kind == "all kinds":
        for one in KINDS[:-1]:
            declared = scaled(declared, one, factor)
        return declared
    if kind == "estimate error":
        return dataclasses.replace(declared, **{f: factor * getattr(declared, f) for f in
                                                ("position_error", "heading_error", "velocity_error",
                                                 "yaw_rate_error")})
    raise ValueError(f"unknown kind {kind!r}; choose one of {KINDS}")


def build_cases(episodes: int, factors: tuple[float, ...]) -> list[tuple[str, float, Case]]:
    """Per kind and factor, two cases (the plant at the truth's lower and upper bound) of ``episodes // 2``
    episodes each, tagged with their kind and factor."""
    base = SliderConfig(terminate_on_collision=False)
    declared_cfg = base.replace(uncertainty=DECLARED["all together"])
    out = []
    for k, kind in enumerate(KINDS):
        for j, factor in enumerate(factors):
            truth = base.replace(uncertainty=scaled(declared_cfg.uncertainty, kind, factor))
            for p, plant in enumerate(("lo", "hi")):
                name = f"{kind} x {factor:g}, plant {plant}"
                out.append((kind, factor, Case(name, truth, "greedy", "keepout", "mixed", max(3, episodes // 2), 300,
                                               plant=plant, adversarial=("force", "noise"), shield_config=declared_cfg,
                                               start_config=declared_cfg, seed=9000 + 100 * k + 10 * j + p)))
    return out


def summarise(tagged: list[tuple[str, float, Case]], results: list[dict]) -> list[dict]:
    """One row per kind and factor: the sums and the least h1 over its cases (in-envelope starts only)."""
    rows: dict[tuple[str, float], dict] = {}
    for (kind, factor, _), r in zip(tagged, results):
        row = rows.setdefault((kind, factor), {"kind": kind, "factor": factor, "in_envelope": 0, "violating": 0,
                                               "min_h1": math.inf, "lock_envelope": 0, "lock_lost": 0,
                                               "fallback_steps": 0})
        row["in_envelope"] += r["in_envelope"]
        row["violating"] += r["violating_episodes"]
        row["min_h1"] = min(row["min_h1"], r["min_h1"])
        row["lock_envelope"] += r["lock_envelope"]
        row["lock_lost"] += r["lock_lost_episodes"]
        row["fallback_steps"] += r["fallback_steps"]
    for row in rows.values():
        lo, hi = proportion_ci(row["violating"], row["in_envelope"]) if row["in_envelope"] else (0.0, 1.0)
        row["rate"], row["rate_lo"], row["rate_hi"] = row["violating"] / max(1, row["in_envelope"]), lo, hi
    return list(rows.values())


def format_table(rows: list[dict]) -> str:
    head = (f"{'kind':18s} {'factor':>6s} {'in env.':>7s} {'viol. eps':>9s} {'rate [95% CI]':>22s} {'min h1':>10s} "
            f"{'lock lost':>9s} {'fallback':>8s}")
    lines = [head, "-" * len(head)]
    for r in rows:
        ci = f"{100 * r['rate']:.1f}% [{100 * r['rate_lo']:.1f}, {100 * r['rate_hi']:.1f}]"
        lines.append(f"{r['kind']:18s} {r['factor']:6g} {r['in_envelope']:7d} {r['violating']:9d} {ci:>22s} "
                     f"{r['min_h1']:10.3g} {r['lock_lost']:9d} {r['fallback_steps']:8d}")
    return "\n".join(lines)


def plot(rows: list[dict], path: Path) -> None:
    """The violation rate (with its interval) and the least h1 against the factor, one line per kind."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_rate, ax_h) = plt.subplots(1, 2, figsize=(10, 4))
    for kind in KINDS:
        rs = sorted((r for r in rows if r["kind"] == kind), key=lambda r: r["factor"])
        f = [r["factor"] for r in rs]
        ax_rate.errorbar(f, [100 * r["rate"] for r in rs],
                         yerr=[[100 * (r["rate"] - r["rate_lo"]) for r in rs],
                               [100 * (r["rate_hi"] - r["rate"]) for r in rs]], marker="o", capsize=3, label=kind)
        ax_h.plot(f, [r["min_h1"] for r in rs], marker="o", label=kind)
    ax_rate.set(xlabel="truth / declared bound", ylabel="episodes violating h1 >= 0 [%]",
                title="Violations beyond the declared uncertainty")
    ax_h.axhline(0.0, color="k", lw=0.8)
    ax_h.set(xlabel="truth / declared bound", ylabel="least h1 over the in-envelope episodes",
             title="Depth (below 0: inside the keep-out)")
    for ax in (ax_rate, ax_h):
        ax.axvline(1.0, color="grey", ls=":", lw=0.8)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=60, help="episodes per kind and factor (half per plant bound)")
    parser.add_argument("--factors", default="1,1.5,2,3", help="truth / declared, comma-separated")
    parser.add_argument("--out", type=Path, default=Path("outputs/beyond_bounds"))
    args = parser.parse_args(argv)
    try:
        factors = tuple(float(f) for f in args.factors.split(","))
    except ValueError:
        parser.error(f"--factors must be numbers separated by commas, got {args.factors!r}")
    if any(not f >= 1.0 for f in factors) or args.episodes < 2:
        parser.error(f"--factors must each be >= 1 and --episodes >= 2, got {args.factors!r} and {args.episodes}")
    t0 = time.perf_counter()
    tagged = build_cases(args.episodes, factors)
    results = run_tasks(run_case, [c for _, _, c in tagged], Engine("local", 1), "beyond the bounds",
                        weight=lambda case: case.episodes, unit="ep")
    rows = summarise(tagged, results)
    wall = time.perf_counter() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    print(format_table(rows))
    worst = min(rows, key=lambda r: (r["min_h1"], -r["rate"]))
    print(f"\nworst: {worst['kind']} at {worst['factor']:g} times the declared bound: {worst['violating']} of "
          f"{worst['in_envelope']} in-envelope episodes violated, least h1 {worst['min_h1']:.3g}")
    within = [r for r in rows if r["factor"] == 1.0 and (r["violating"] or r["lock_lost"] or r["fallback_steps"])]
    for r in within:
        print(f"WITHIN THE DECLARED BOUNDS, {r['kind']}: {r['violating']} violating episodes, {r['lock_lost']} "
              f"lock losses, {r['fallback_steps']} fallback periods: a counterexample to the claim")
    run = {"wall_s": wall, "episodes": args.episodes, "factors": list(factors),
           "declared": dataclasses.asdict(DECLARED["all together"]), "rows": rows, "cases": results,
           "worst": {k: worst[k] for k in ("kind", "factor", "violating", "in_envelope", "min_h1")}}
    (args.out / "beyond_bounds.json").write_text(json.dumps(run, indent=1))
    plot(rows, args.out / "beyond_bounds.png")
    print(f"wrote {args.out / 'beyond_bounds.json'} and {args.out / 'beyond_bounds.png'} in {wall:.0f} s")
    if within:
        sys.exit(1)
    return run


if __name__ == "__main__":
    main()

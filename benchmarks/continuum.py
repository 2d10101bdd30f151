"""Verify the cardioid row's feasibility over the continuum of the envelope, per config (``shields.continuum``).

For each config (the default, the realistic preset, the falsification's declared uncertainties and its sweep's
72, ``benchmarks/falsify.py``) that :func:`shields.certify.certify` accepts (the grid), both rows
(``shields.continuum.ROWS``: the cardioid's outside the capture disk, the disk's inside it) are searched by interval
branch-and-bound. A row whose search leaves open pieces is sampled there for a state estimate where no command is
feasible (``worst_point``: a positive ``b - reach`` is one).

    python benchmarks/continuum.py --out outputs/continuum            # every config (about 1 min each)
    python benchmarks/continuum.py --only default --save shields/certificates   # write a certificate

Writes ``continuum.json`` (one record per config) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from falsify import DECLARED, config_grid  # noqa: E402

from shields import continuum  # noqa: E402
from shields.certify import certify  # noqa: E402
from slider_gym.config import REALISTIC, SliderConfig  # noqa: E402


def configs() -> list[tuple[str, SliderConfig]]:
    out = [("default", SliderConfig()), ("realistic", SliderConfig(uncertainty=REALISTIC))]
    out += [(f"declared: {name}", SliderConfig(uncertainty=un)) for name, un in DECLARED.items()]
    for kw in config_grid():
        out.append(("k={k:g} c={c:g} dt={dt:g} {alpha} u_max={u_max:g}".format(**kw), SliderConfig(**kw)))
    return out


def run_one(name: str, cfg: SliderConfig, max_depth: int, max_nodes: int) -> dict:
    rec = {"name": name, "config": repr(cfg)}
    try:
        rec["grid_slack"] = certify(cfg)
    except ValueError as exc:
        rec.update(status="rejected by the grid", reason=str(exc).splitlines()[0])
        return rec
    why = continuum.applies(cfg)
    if why:
        rec.update(status="not covered", reason=why)
        return rec
    certs, status = [], []
    for row in continuum.ROWS:
        try:
            cert, open_boxes = continuum.verify(cfg, row, max_depth=max_depth, max_nodes=max_nodes, n_open=64)
        except ValueError as exc:
            rec[row] = {"status": "search too large", "reason": str(exc)}
            status.append("search too large")
            continue
        r = dict(nodes=len(cert.codes), outside=cert.outside, proved=cert.proved, open=cert.open,
                 worst_proved=cert.worst, seconds=round(cert.seconds, 1), digest=cert.digest)
        if cert.holds:
            r["status"] = "verified"
            certs.append(cert)
        else:
            v, p = continuum.worst_in(cfg, open_boxes, row=row)
            r["worst_point"] = None if p is None else [float(x) for x in p]
            r["worst_point_excess"] = v
            r["status"] = "counterexample" if v > 0.0 else "open"
        rec[row] = r
        status.append(r["status"])
    rec["status"] = next((s for s in ("counterexample", "open", "search too large") if s in status), "verified")
    rec["_certs"] = certs
    return rec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="outputs/continuum")
    ap.add_argument("--only", nargs="*", help="config names to run (default: all)")
    ap.add_argument("--save", help="write each verified config's certificate into this folder")
    ap.add_argument("--max-depth", type=int, default=60)
    ap.add_argument("--max-nodes", type=int, default=60_000_000)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    todo = [(n, c) for n, c in configs() if not args.only or n in args.only]
    if args.only and len(todo) != len(args.only):
        known = [n for n, _ in configs()]
        ap.error(f"unknown config name(s) in --only {args.only}; known: {known}")
    recs = []
    t0 = time.perf_counter()
    for i, (name, cfg) in enumerate(todo):
        rec = run_one(name, cfg, args.max_depth, args.max_nodes)
        for cert in rec.pop("_certs", []):
            if args.save:
                Path(args.save).mkdir(parents=True, exist_ok=True)
                cert.save(Path(args.save) / (f"{name}.npz" if cert.row == "keepout" else f"{name}-{cert.row}.npz"))
        recs.append(rec)
        rows = "; ".join(f"{row}: {rec[row]['status']}" + (f" ({rec[row]['nodes']:,} nodes, {rec[row]['open']} open, "
                                                           f"{rec[row]['seconds']} s)" if "nodes" in rec[row] else "")
                         + (f", worst point b - reach = {rec[row]['worst_point_excess']:.3g}"
                            if "worst_point_excess" in rec[row] else "")
                         for row in continuum.ROWS if row in rec)
        print(f"[{i + 1}/{len(todo)} {time.perf_counter() - t0:6.0f} s] {name}: {rec['status']}"
              + (f" ({rows})" if rows else f" ({rec.get('reason', '')[:100]})"), flush=True)
        (out / "continuum.json").write_text(json.dumps(recs, indent=1))
    counts = {}
    for r in recs:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    print("summary:", counts)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

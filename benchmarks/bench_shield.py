"""Median microseconds per solve of the shield's QP, against cvxpy and daqp, measured side by side.

Measures, in one run and on the same seeded states:

- the ``cvxpy`` backend (DPP problem built once, CLARABEL), per solve, through ``Shield.project``;
- daqp (a compiled dual active-set solver) called directly on the same QP: the
  hard QP of the keep-out mode that ``Shield.project`` answers (its normalised rows
  ``A u >= b`` and the box, objective ``|u - u_p|^2``), built beforehand, so only
  ``daqp.solve`` is timed (the states whose answer is that QP's: status optimal,
  keep-out mode);
- the ``fast`` backend through ``Shield.project`` per single call (input validation,
  the row construction, the modes and the result record included; target: >= 2x
  faster than daqp on the solve alone);
- the compiled call alone on those states, for reference (``shields.qp.project_record_copy`` through the
  compiled entry ``Shield.project`` calls, ``slider_gym.jit.entry_point``): the compiled call that
  ``Shield.project`` makes, without the Python around it;
- ``Shield.project_batch`` for N = 1024 states at once, per state: serial, and over
  numba's threads (targets on 2 cores: <= 2 us per state, and <= 0.4 us per state with the port in view);

and prints the ratios. Also checks that daqp's answers agree with the shield's.

States are drawn uniformly in [-3, 3]^2 outside the cardioid, with the port in
view (the shield's operating regime, where the QP is feasible) and, separately,
with any heading (about two thirds then need the relaxed QP).

    python benchmarks/bench_shield.py [--cvxpy-solves 300] [--single-solves 5000] [--batch 1024]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from shields import Shield, margins, qp
from slider_gym.barriers import barrier_values, bearing_error
from slider_gym.config import SliderConfig

PROJECT_VS_DAQP = 2.0
BATCH_US = (2.0, 0.4)  # the batch's targets per state [us] on 2 threads: any state, and with the port in view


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


def daqp_problem(shield: Shield, x: np.ndarray, up: np.ndarray):
    """daqp's arguments for the keep-out mode's hard QP at ``x`` (the rows :meth:`Shield.project` builds with
    the default half-angle): ``min |u - u_p|^2`` as ``1/2 u^T (2 I) u - 2 u_p . u``, the box as the
    variables' bounds, the three normalised barrier rows as general constraints."""
    sp = shield.params
    G, rb, box, *_ = qp.mode_rows(qp.KEEPOUT, x, margins.NO_PORT, shield.config.theta_v, sp)
    A, b = np.zeros((qp.N_CONSTRAINTS, 5)), np.empty(qp.N_CONSTRAINTS)
    qp.normalized_rows(G, rb, box, A, b)
    H = 2.0 * np.eye(3)
    f = -2.0 * up
    bu = np.concatenate([box[3:], np.full(3, 1e30)])
    bl = np.concatenate([box[:3], b[:3]])
    return H, f, np.ascontiguousarray(A[:3, :3]), bu, bl, np.zeros(6, dtype=np.int32)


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
    parser.add_argument("--batch-rounds", type=int, default=200)
    parser.add_argument("--threading-layer", default="default",
                        help="numba's threading layer for the parallel batch ('default': numba's choice, OpenMP "
                             "where it is installed; its workers spin between calls, where workqueue's sleep and, "
                             "on this VM, wake too late to help a 3 ms call)")
    args = parser.parse_args(argv)

    import daqp
    import numba

    if args.threading_layer != "default":
        numba.config.THREADING_LAYER = args.threading_layer
    cfg = SliderConfig()
    fast, ref = Shield(cfg, "fast"), Shield(cfg, "cvxpy")
    results = {}
    for label, in_view in (("port in view", True), ("any heading", False)):
        x, u = sample(max(args.single_solves, args.batch), cfg, in_view, seed=1)
        fast.project(x[0], u[0])
        fast.project_batch(x[:8], u[:8], parallel=False)  # compile
        fast.project_batch(x[:8], u[:8], parallel=True)
        ref.project(x[0], u[0])
        m = args.single_solves
        answers = fast.project_batch(x[:m], u[:m], parallel=False)
        statuses = answers.status
        same_qp = np.flatnonzero((answers.status == qp.OPTIMAL) & (answers.mode == qp.KEEPOUT))
        problems = [daqp_problem(fast, x[i], u[i]) for i in same_qp]
        worst, failed = 0.0, 0
        for i, prob in zip(same_qp, problems):
            sol, _, flag, _ = daqp.solve(*prob, primal_tol=1e-12, dual_tol=1e-12)
            if flag != 1:
                failed += 1
                continue
            worst = max(worst, float(np.max(np.abs(np.asarray(sol) - answers.u[i]))))
        dq = per_call_us(daqp.solve, problems)
        cvx = per_call_us(ref.project, list(zip(x[: args.cvxpy_solves], u[: args.cvxpy_solves])))
        single_same = per_call_us(fast.project, [(x[i], u[i]) for i in same_qp])
        single = per_call_us(fast.project, list(zip(x[:m], u[:m])))
        # the compiled call alone (what Shield.project makes, without the Python around it), for reference
        buf, sp, tv = np.empty(qp.N_RES), fast.params, cfg.theta_v
        entry = fast._record64
        record = per_call_us(lambda xi, ui: entry(xi, margins.NO_PORT, ui, tv, sp, 0, buf),
                             [(x[i], u[i]) for i in same_qp])
        xb, ub = x[: args.batch], u[: args.batch]
        serial, par = [], []
        for _ in range(args.batch_rounds):  # alternating
            serial.append(_timed(fast.project_batch, xb, ub, False))
            par.append(_timed(fast.project_batch, xb, ub, True))
        batch = 1e6 * statistics.median(serial) / args.batch
        batch_par = 1e6 * statistics.median(par) / args.batch
        relaxed = float(np.mean(statuses == qp.RELAXED))
        print(f"\n{label}: {m} states outside the cardioid, {100 * relaxed:.0f}% need the relaxed QP; "
              f"{len(same_qp)} answered by the keep-out mode's hard QP (daqp: {failed} failed, "
              f"largest |u_daqp - u| = {worst:.1e})")
        print(f"  cvxpy (DPP, CLARABEL), Shield.project {cvx:9.1f} us/solve")
        print(f"  daqp.solve on the same hard QP        {dq:9.2f} us/solve")
        print(f"  fast, Shield.project, those states    {single_same:9.2f} us/solve   {dq / single_same:6.2f}x "
              f"faster than daqp (target >= {PROJECT_VS_DAQP:g}x: {'met' if dq / single_same >= PROJECT_VS_DAQP else 'MISSED'})"
              f"   {cvx / single_same:5.0f}x faster than cvxpy")
        print(f"  fast, Shield.project, every state     {single:9.2f} us/solve")
        print(f"  fast, the compiled call alone         {record:9.2f} us/solve   {dq / record:6.2f}x "
              f"(the compiled call of Shield.project, those states, for reference)")
        print(f"  fast, project_batch N={args.batch}, serial  {batch:9.3f} us/state")
        targets = BATCH_US if label == "port in view" else BATCH_US[:1]
        verdicts = ", ".join(f"<= {t:g} us: {'met' if batch_par <= t else 'MISSED'}" for t in targets)
        print(f"  fast, project_batch N={args.batch}, {numba.get_num_threads()} threads "
              f"{batch_par:9.3f} us/state   (targets {verdicts}; {numba.threading_layer()} layer, "
              f"{os.cpu_count()} cpus)")
        results[label] = {"cvxpy_us": cvx, "daqp_us": dq, "fast_us": single_same, "fast_all_us": single,
                          "record_us": record,
                          "batch_us": batch, "batch_parallel_us": batch_par, "vs_daqp": dq / single_same}
    return results


def _timed(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args[:2], parallel=args[2])
    return time.perf_counter() - t0


if __name__ == "__main__":
    main()

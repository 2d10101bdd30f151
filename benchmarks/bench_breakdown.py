"""Where each microsecond of a shielded vector step and of one ``Shield.project`` call goes, per state.

Two tables, each a time split into parts that add up (the last line of each is what the parts leave over):

(a) one ``ShieldedVectorEnv.step`` of N environments (default 1024, every info key, the product's default):
    the Python layers (the action checks, the compiled call with numba's dispatch, the environment's
    finish with its infos, the shield's infos and their merge), then the compiled loop, serial, on the same
    states: the unshielded loop (``slider_gym.kernels.vector_step`` with the commands the shield applied),
    the projections (``qp.project_batch`` at the same estimates, ports, actions and memories, the finite-time
    lock mode) split as in (b), and the hook's own copies;
(b) one ``Shield.project`` call (port in view, and any heading, as ``benchmarks/bench_shield.py`` samples
    them): the Python wrapper, the call of its compiled entry (``qp.project_record_copy``), and the compiled projection split
    into its parts: the mode rows (keep-out, keep-out at the other half-angle, capture), their
    normalisation, the hard QPs, the relaxed QPs (stage 1, stage 2, the polish), each QP's enumeration and
    its certificate recheck, and the ladder's own work (scratch, lock certificates, slacks, memory).

Method: the projection is first run through its Python source (``shields.qp.ladder.ladder`` with the
compiled leaves), which records each leaf call's inputs and counts the QPs per state and the active sets
each QP evaluates (greedy steps, table sets); the answers are checked equal to the compiled call's. Each
leaf is then timed compiled, in a loop over its recorded calls in the same order (the sub-entry points
below), and its total is divided by the number of states. The parts are timed hot and in isolation (the
fastest of ``--rounds`` timings, the least disturbed by other load), so the remainder line also holds what
they cost more when interleaved (cache, branch history). The Python layers of (a) are timed over whole
steps (totals, not the fastest), so they move with the machine's load.

    PYTHONPATH=. python benchmarks/bench_breakdown.py [--num-envs 1024] [--steps 8] [--calls 3000] [--rounds 7]
    PYTHONPATH=. python benchmarks/bench_breakdown.py --uncertainty "the plant"   # (b) for a declared uncertainty
"""

from __future__ import annotations

import argparse
import importlib
import time
from collections import Counter, defaultdict

import gymnasium as gym
import numpy as np
from numba import njit, types

import slider_gym  # noqa: F401  (registers SliderDock-v0)
from bench_shield import sample
from falsify import DECLARED
from shields import Shield, margins, qp
from shields import vector as shield_vector
from shields.qp.active_set import (PRIMAL_TOL, SETS_3, SETS_5, SIZES_3, SIZES_5, policy_feasible_work, rows_hold_work,
                                   solve_enumerated_work)
from shields.qp.active_set import _evaluate_set
from shields.qp.relaxed import _polish_stage2, _solve_mode
from shields.qp.rows import mode_rows_work, normalized_rows_work
from slider_gym.jit import entry_point
from slider_gym import kernels
from slider_gym import vector as slider_vector
from slider_gym.config import SliderConfig

# the modules by import path (``shields.qp.ladder`` the name is the function the package re-exports)
ladder_mod, relaxed_mod, active_set = (importlib.import_module("shields.qp." + m) for m in ("ladder", "relaxed",
                                                                                          "active_set"))
ENUM_STAGES = ("hard", "stage1", "stage2")


# ----------------------------------------------------------------- the compiled sub-entry points
@njit(cache=True)
def replay_rows(modes, states, ports, tvs, firsts, sp, rows, vals, ok, rw):
    """``mode_rows_work`` over recorded calls, in order (a ``first = 1`` call reuses the previous one's bounds
    in ``rw``, as in the ladder)."""
    for k in range(modes.shape[0]):
        mode_rows_work(modes[k], states[k], ports[k], tvs[k], sp, rows[k], vals[k], ok[k], firsts[k], rw, 0)


@njit(cache=True)
def replay_normalize(G, rb, box, A, b, enabled):
    """``normalized_rows_work`` over recorded rows blocks."""
    for k in range(G.shape[0]):
        normalized_rows_work(G[k], rb[k], box[k], A[k], b[k], enabled[k])


@njit(cache=True)
def replay_solve(A, b, enabled, u_p, rho, box, relaxed, out_u, out_active, ws, wi, wbq):
    """``_solve_mode`` (one mode's hard or relaxed QP, with its rechecks) over recorded calls."""
    n_ok = 0
    for k in range(A.shape[0]):
        if _solve_mode(A[k], b[k], enabled[k], u_p[k], rho[k], box[k], relaxed[k], out_u[k], out_active[k], ws, wi,
                       wbq):
            n_ok += 1
    return n_ok


@njit(cache=True)
def replay_enum3(A, b, zp, F, I, z, active):
    """``solve_enumerated_work`` on the 3-variable QP (a hard QP, or the relaxed QP's stage 2) over recorded calls,
    ``A`` passed as the solve passes it (the first 3 columns of a (9, 5) block)."""
    n_ok = 0
    for k in range(A.shape[0]):
        if solve_enumerated_work(A[k][:, :3], b[k], zp[k], SETS_3.shape[0], SETS_3, SIZES_3, F, I, z[k], active[k]):
            n_ok += 1
    return n_ok


@njit(cache=True)
def replay_enum5(A, b, zp, F, I, z, active):
    """``solve_enumerated_work`` on the relaxed QP's stage 1 (5 variables) over recorded calls."""
    n_ok = 0
    for k in range(A.shape[0]):
        if solve_enumerated_work(A[k], b[k], zp[k], SETS_5.shape[0], SETS_5, SIZES_5, F, I, z[k], active[k]):
            n_ok += 1
    return n_ok


@njit(cache=True)
def replay_policy(A, b, zp, z, active):
    """``policy_feasible_work`` (the proposed action's certificate, the hard QP's first step) over recorded
    calls; returns how many certified it."""
    n_ok = 0
    for k in range(A.shape[0]):
        if policy_feasible_work(A[k], b[k], zp[k], z[k], active[k]):
            n_ok += 1
    return n_ok


@njit(cache=True)
def replay_recheck(A, b, u, lock_rows, ex):
    """``rows_hold_work`` (the recheck of an answer's rows, the certificate check) over recorded calls."""
    n_ok = 0
    for k in range(A.shape[0]):
        if rows_hold_work(A[k], b[k], u[k], lock_rows[k], PRIMAL_TOL, ex):
            n_ok += 1
    return n_ok


@njit(cache=True)
def noop7(state, port, u_p, tv, sp, memory, res):
    """A compiled function with ``qp.project_record``'s arguments that does nothing: the call alone."""
    return 0, 0


# ----------------------------------------------------------------- recording the leaves' calls
class Recorder:
    """The leaf calls of projections run through the ladder's Python source, by kind, with their inputs."""

    def __init__(self):
        self.calls = defaultdict(list)
        self.counts = Counter()  # per kind: calls; "eval_<stage>_<greedy|table>": active sets evaluated
        self._stage = None
        self._greedy = True

    # the wrappers, swapped into the modules' globals while recording
    def mode_rows_work(self, mode, state, port, tv, sp, rows, vals, ok, first, work, only_bounds):
        kind = ("rows_capture" if mode == qp.CAPTURE else "rows_keepout_again" if first else "rows_keepout")
        self.calls[kind].append((mode, state.copy(), port.copy(), tv, first))
        return mode_rows_work(mode, state, port, tv, sp, rows, vals, ok, first, work, only_bounds)

    def normalized_rows_work(self, G, rb, box, A, b, enabled):
        self.calls["normalize"].append((G.copy(), rb.copy(), box.copy()))
        return normalized_rows_work(G, rb, box, A, b, enabled)

    def solve(self, A, b, enabled, u_p, rho, box, relaxed, out_u, out_active, ws, wi, wbq):
        kind = "qp_relaxed" if relaxed else "qp_hard"
        self.calls[kind].append((A.copy(), b.copy(), enabled.copy(), u_p.copy(), rho, box.copy(), relaxed))
        self._stage = "stage1" if relaxed else "hard"
        return _solve_mode.py_func(A, b, enabled, u_p, rho, box, relaxed, out_u, out_active, ws, wi, wbq)

    def solve_enumerated_work(self, A, b, zp, n_sets, sets, sizes, F, I, z, active):
        stage = self._stage
        A5 = np.zeros((qp.N_CONSTRAINTS, 5))
        A5[:, :A.shape[1]] = A
        self.calls["enum_" + stage].append((A5, b.copy(), zp.copy()))
        self._greedy, self._eval_stage = True, stage
        if stage == "stage1":
            self._stage = "stage2"
        return solve_enumerated_work.py_func(A, b, zp, n_sets, sets, sizes, F, I, z, active)

    def _evaluate_set(self, F, I, m, s1, exact, k, full):
        if not full:
            self._greedy = False
        self.counts[f"eval_{self._eval_stage}_{'greedy' if self._greedy else 'table'}"] += 1
        return _evaluate_set(F, I, m, s1, exact, k, full)

    def policy_feasible_work(self, A, b, zp, z, active):
        self.calls["policy"].append((A.copy(), b.copy(), zp.copy()))  # A: the (9, 5) block, as the solve passes it
        ok = policy_feasible_work(A, b, zp, z, active)
        self.counts["policy_certified"] += bool(ok)
        return ok

    def rows_hold_work(self, A, b, u, lock_rows, tol, ex):
        self.calls["recheck"].append((A.copy(), b.copy(), u.copy(), lock_rows))
        return rows_hold_work(A, b, u, lock_rows, tol, ex)

    def polish(self, *args):
        self.counts["polish"] += 1
        return _polish_stage2(*args)

    def run(self, states, ports, ups, tvs, memories, sp):
        """Each projection through the ladder's Python source; returns (status, mode, u) per state."""
        swaps = [(ladder_mod, "mode_rows_work", self.mode_rows_work),
                 (ladder_mod, "normalized_rows_work", self.normalized_rows_work),
                 (relaxed_mod, "solve_enumerated_work", self.solve_enumerated_work),
                 (relaxed_mod, "rows_hold_work", self.rows_hold_work),
                 (relaxed_mod, "policy_feasible_work", self.policy_feasible_work),
                 (relaxed_mod, "_polish_stage2", self.polish),
                 (active_set, "_evaluate_set", self._evaluate_set)]
        saved = [(mod, name, getattr(mod, name)) for mod, name, _ in swaps]
        for mod, name, fn in swaps:
            setattr(mod, name, fn)
        n = states.shape[0]
        st, md, u = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64), np.empty((n, 3))
        try:
            wf, wi, wb = qp.new_work()
            for i in range(n):
                res, active = np.zeros(qp.N_RES), np.zeros(3, dtype=np.bool_)
                st[i], md[i] = ladder_mod.ladder(states[i], ports[i], ups[i], tvs[i], sp, int(memories[i]), res,
                                                 active, wf, wi, wb, self.solve)
                u[i] = res[qp.RESULT.u]
        finally:
            for mod, name, fn in saved:
                setattr(mod, name, fn)
        return st, md, u


def _timed(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


def best_of(rounds: int, fn, *args) -> float:
    """The fastest of ``rounds`` calls of ``fn(*args)`` (one warm-up call first) [s]: the parts are timed hot, so
    the fastest is the least disturbed by other load (a median moves with it)."""
    fn(*args)
    return min(_timed(fn, *args) for _ in range(rounds))


def leaf_times(rec: Recorder, sp: np.ndarray, rounds: int) -> dict[str, float]:
    """Each recorded kind of leaf call timed compiled over all its calls [s per pass over the states]."""
    out = {}
    c = rec.calls
    if any(c[k] for k in ("rows_keepout", "rows_keepout_again", "rows_capture")):
        for kind in ("rows_keepout", "rows_keepout_again", "rows_capture"):
            calls = c[kind]
            if not calls:
                out[kind] = 0.0
                continue
            k = len(calls)
            modes = np.array([x[0] for x in calls], dtype=np.int64)
            states = np.array([x[1] for x in calls])
            ports = np.array([x[2] for x in calls])
            tvs = np.array([x[3] for x in calls])
            firsts = np.array([x[4] for x in calls], dtype=np.int64)
            rows, vals = np.zeros((k, qp.N_MODE_ROWS)), np.zeros((k, 4, 3))
            ok, rw = np.zeros((k, 3), dtype=np.bool_), np.zeros(qp.N_ROW_WORK)
            out[kind] = best_of(rounds, replay_rows, modes, states, ports, tvs, firsts, sp, rows, vals, ok, rw)
    calls = c["normalize"]
    if calls:
        k = len(calls)
        G = np.array([x[0] for x in calls])
        rb, box = np.array([x[1] for x in calls]), np.array([x[2] for x in calls])
        A, b, en = np.zeros((k, qp.N_CONSTRAINTS, 5)), np.zeros((k, qp.N_CONSTRAINTS)), np.zeros((k, 3), dtype=np.bool_)
        out["normalize"] = best_of(rounds, replay_normalize, G, rb, box, A, b, en)
    ws = np.empty(qp.N_QP_WORK)
    wi, wbq = np.empty(qp.N_QP_IWORK, dtype=np.int64), np.empty(qp.N_QP_BWORK, dtype=np.bool_)
    for kind in ("qp_hard", "qp_relaxed"):
        calls = c[kind]
        if not calls:
            out[kind] = 0.0
            continue
        k = len(calls)
        A, b, en, up = (np.array([x[j] for x in calls]) for j in range(4))
        rho, box = np.array([x[4] for x in calls]), np.array([x[5] for x in calls])
        rel = np.array([x[6] for x in calls], dtype=np.bool_)
        ou, oa = np.zeros((k, 3)), np.zeros((k, 3), dtype=np.bool_)
        out[kind] = best_of(rounds, replay_solve, A, b, en, up, rho, box, rel, ou, oa, ws, wi, wbq)
    F, I = np.empty(qp.N_ENUM_WORK), np.empty(qp.N_ENUM_IWORK, dtype=np.int64)
    for stage in ENUM_STAGES:
        calls = c["enum_" + stage]
        if not calls:
            out["enum_" + stage] = 0.0
            continue
        k, n = len(calls), (5 if stage == "stage1" else 3)
        A, b = np.array([x[0] for x in calls]), np.array([x[1] for x in calls])
        zp = np.array([x[2] for x in calls])
        z, act = np.zeros((k, n)), np.zeros((k, qp.N_CONSTRAINTS), dtype=np.bool_)
        run = replay_enum5 if stage == "stage1" else replay_enum3
        out["enum_" + stage] = best_of(rounds, run, A, b, zp, F, I, z, act)
    calls = c["policy"]
    if calls:
        k = len(calls)
        A, b = np.array([x[0] for x in calls]), np.array([x[1] for x in calls])
        zp = np.array([x[2] for x in calls])
        z, act = np.zeros((k, 5)), np.zeros((k, qp.N_CONSTRAINTS), dtype=np.bool_)
        out["policy"] = best_of(rounds, replay_policy, A, b, zp, z, act)
    else:
        out["policy"] = 0.0
    calls = c["recheck"]
    if calls:
        A, b = np.array([x[0] for x in calls]), np.array([x[1] for x in calls])
        u, lock = np.array([x[2] for x in calls]), np.array([x[3] for x in calls], dtype=np.bool_)
        out["recheck"] = best_of(rounds, replay_recheck, A, b, u, lock, np.empty(8))
    else:
        out["recheck"] = 0.0
    return out


def projection_table(states, ports, ups, tvs, memories, sp, rounds: int) -> tuple[list, dict]:
    """The compiled projection of these inputs split into its parts: rows of (label, ns per state, note) and
    the figures (counts)."""
    n = states.shape[0]
    rec = Recorder()
    st, md, u = rec.run(states, ports, ups, tvs, memories, sp)
    res, act = np.empty((n, qp.N_RES)), np.zeros((n, 3), dtype=np.bool_)
    ost, omd = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    full = best_of(rounds, qp.project_batch, states, ports, ups, tvs, sp, memories, res, act, ost, omd)
    same = bool(np.array_equal(ost, st) and np.array_equal(omd, md) and np.array_equal(res[:, qp.RESULT.u], u))
    t = leaf_times(rec, sp, rounds)
    c, k = rec.calls, rec.counts
    ns = lambda s: 1e9 * s / n  # noqa: E731
    per = lambda m: m / n  # noqa: E731
    rows = [("compiled projection (qp.project_batch, serial)", ns(full), f"{n} states; Python replica agrees: {same}")]
    rows.append(("  rows, keep-out", ns(t.get("rows_keepout", 0.0)), f"{per(len(c['rows_keepout'])):.2f} calls/state"))
    rows.append(("  rows, keep-out at theta_v_bar (auto lock)", ns(t.get("rows_keepout_again", 0.0)),
                 f"{per(len(c['rows_keepout_again'])):.2f} calls/state"))
    rows.append(("  rows, capture", ns(t.get("rows_capture", 0.0)), f"{per(len(c['rows_capture'])):.2f} calls/state"))
    rows.append(("  normalisation", ns(t.get("normalize", 0.0)), f"{per(len(c['normalize'])):.2f} calls/state"))
    nh, nr = len(c["qp_hard"]), len(c["qp_relaxed"])
    rows.append(("  hard QPs (_solve_mode)", ns(t["qp_hard"]), f"{per(nh):.2f} QPs/state"))
    npol = len(c["policy"])
    rows.append(("    of which: the proposed action's certificate", ns(t["policy"]),
                 f"{npol} calls, {k['policy_certified']} certified u_p (no enumeration)"))
    eh = len(c["enum_hard"])
    g, tb = k["eval_hard_greedy"], k["eval_hard_table"]
    rows.append(("    of which: enumeration", ns(t["enum_hard"]),
                 f"{eh} solves, {g / max(eh, 1):.2f} greedy + {tb / max(eh, 1):.2f} table sets per solve"))
    rows.append(("  relaxed QPs (_solve_mode)", ns(t["qp_relaxed"]), f"{per(nr):.2f} QPs/state"))
    for stage, label in (("stage1", "stage 1 (5 variables)"), ("stage2", "stage 2")):
        e = len(c["enum_" + stage])
        g, tb = k[f"eval_{stage}_greedy"], k[f"eval_{stage}_table"]
        rows.append((f"    of which: enumeration, {label}", ns(t["enum_" + stage]),
                     f"{e} solves, {g / max(e, 1):.2f} greedy + {tb / max(e, 1):.2f} table sets per solve"))
    rows.append(("  (within the QPs above) certificate rechecks", ns(t["recheck"]),
                 f"rows_hold: {per(len(c['recheck'])):.2f} calls/state; relaxed polish calls {k['polish']}"))
    parts = sum(t.get(x, 0.0) for x in ("rows_keepout", "rows_keepout_again", "rows_capture", "normalize", "qp_hard",
                                        "qp_relaxed"))
    rows.append(("  the ladder's own work and interleaving (rest)", ns(full - parts),
                 "scratch zeroing, lock certificates, copies, slacks, memory"))
    figures = {"full_ns": ns(full), "status": np.bincount(st, minlength=3).tolist(), "same": same,
               "qp_hard_per_state": per(nh), "qp_relaxed_per_state": per(nr)}
    return rows, figures


def print_table(title: str, rows: list) -> None:
    print(f"\n{title}")
    w = max(len(r[0]) for r in rows)
    for label, v, note in rows:
        print(f"  {label:<{w}} {v:9.1f} ns   {note}")


# ----------------------------------------------------------------- (b) one Shield.project call
def per_call_ns(fn, args_list, rounds: int) -> float:
    """The fastest over ``rounds`` passes of the mean time of ``fn(*args)`` over ``args_list`` [ns]."""
    for a in args_list[:20]:
        fn(*a)
    out = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for a in args_list:
            fn(*a)
        out.append((time.perf_counter() - t0) / len(args_list))
    return 1e9 * min(out)


def project_breakdown(label: str, in_view: bool, calls: int, rounds: int, cfg: SliderConfig | None = None) -> dict:
    cfg = SliderConfig() if cfg is None else cfg
    shield = Shield(cfg)
    x, u = sample(calls, cfg, in_view, seed=1)
    sp, tv = shield.params, cfg.theta_v
    n = x.shape[0]
    ports = np.tile(margins.NO_PORT, (n, 1))
    tvs, mems = np.full(n, tv), np.zeros(n, dtype=np.int64)
    args = list(zip(x, u))
    t_project = per_call_ns(shield.project, args, rounds)
    buf = np.empty(qp.N_RES)
    pt = margins.NO_PORT
    record_entry = shield._record64  # the compiled entry Shield.project calls (slider_gym.jit.entry_point)
    noop_entry = entry_point(noop7, qp.RECORD_COPY_TYPES[types.float64])
    t_record = per_call_ns(lambda xi, ui: record_entry(xi, pt, ui, tv, sp, 0, buf), args, rounds)
    t_noop = per_call_ns(lambda xi, ui: noop_entry(xi, pt, ui, tv, sp, 0, buf), args, rounds)
    t_noop_dispatch = per_call_ns(lambda xi, ui: noop7(xi, pt, ui, tv, sp, 0, buf), args, rounds)
    t_lambda = per_call_ns(lambda xi, ui: None, args, rounds)  # the lambda's own call, to take off the two above
    t_empty = per_call_ns(lambda xi, ui: np.empty(qp.N_RES), args, rounds) - t_lambda
    from shields.shield import ShieldResult
    t_result = per_call_ns(lambda xi, ui: ShieldResult._of(buf, 0, 0), args, rounds) - t_lambda
    rows, fig = projection_table(x, ports, u, tvs, mems, sp, rounds)
    compiled = fig["full_ns"]
    record = t_record - t_lambda
    dispatch = t_noop - t_lambda
    table = [("Shield.project, per call", t_project, f"{n} states"),
             ("  Python: the checks and the wrapper's lines", t_project - record - t_empty - t_result,
              "isinstance/shape/dtype checks, attribute lookups, solve_time/solve_count"),
             ("  Python: np.empty(N_RES) for the result", t_empty, ""),
             ("  Python: ShieldResult._of", t_result, ""),
             ("  qp.project_record_copy's entry, per call", record, "the compiled call as Shield.project makes it"),
             ("    the entry's call (a no-op with the same 7 arguments)", dispatch,
              f"argument unboxing, the tuple back (numba's dispatch would add {t_noop_dispatch - t_noop:.0f} ns)"),
             ("    its own (the copies, active array, checks, correction)", record - dispatch - compiled, ""),
             ("    compiled projection, per state", compiled, "split below")]
    print_table(f"(b) one Shield.project call, {label}: statuses (optimal, relaxed, fallback) {fig['status']}",
                table + rows[1:])
    return {"project_ns": t_project, "record_ns": record, "dispatch_ns": dispatch, "compiled_ns": compiled}


# ----------------------------------------------------------------- (a) one shielded vector step
class StepTimer:
    """Timers wrapped around the parts of ``ShieldedVectorEnv.step`` (instance attributes and module globals)."""

    def __init__(self):
        self.t = Counter()
        self.kernels = Counter()

    def wrap(self, name, fn):
        def timed(*a, **kw):
            t0 = time.perf_counter()
            out = fn(*a, **kw)
            self.t[name] += time.perf_counter() - t0
            return out
        return timed


class _Choice:
    """A stand-in for the environment's kernel choice whose ``select`` is timed."""

    def __init__(self, select):
        self.select = select


def copy_args(args):
    return tuple(tuple(a.copy() if isinstance(a, np.ndarray) else a for a in rec) for rec in args)


def vector_breakdown(n: int, steps: int, rounds: int) -> dict:
    venv = shield_vector.ShieldedVectorEnv(gym.make_vec("SliderDock-v0", num_envs=n))
    base = venv.env
    rng = np.random.default_rng(0)
    acts = rng.uniform(-0.5, 0.5, (64, n, 3)).astype(np.float32)
    venv.reset(seed=0)
    for k in range(20):
        venv.step(acts[k % 64])
    # the Python layers, timed around the parts of step()
    tm = StepTimer()
    choice = base.kernel_choice
    select = choice.select

    def timed_select(serial, parallel):
        fn = select(serial, parallel)
        tm.kernels["parallel" if fn is not serial else "serial"] += 1
        return tm.wrap("kernel", fn)

    patches = [(base, "prepare_step"), (base, "finish_step"), (base, "step_info"), (venv, "step_info"),
               (venv, "_reset_shield")]
    for obj, name in patches:
        setattr(obj, name, tm.wrap(name if obj is base else "shield_" + name, getattr(obj, name)))
    base.kernel_choice = _Choice(timed_select)
    add_env, add_shield = slider_vector.add_info_arrays, shield_vector.add_info_arrays
    slider_vector.add_info_arrays = tm.wrap("env_add_info", add_env)
    shield_vector.add_info_arrays = tm.wrap("shield_add_info", add_shield)
    n_steps = steps * 25
    try:
        t0 = time.perf_counter()
        for k in range(n_steps):
            venv.step(acts[(20 + k) % 64])
        total = time.perf_counter() - t0
    finally:
        for obj, name in patches:
            delattr(obj, name)
        base.kernel_choice = choice
        slider_vector.add_info_arrays, shield_vector.add_info_arrays = add_env, add_shield
    per = lambda s: 1e9 * s / (n_steps * n)  # noqa: E731  ns per env step
    t = tm.t
    inner_env = t["step_info"] + t["env_add_info"]
    table = [("ShieldedVectorEnv.step, per env step", per(total),
              f"N={n}, every info key, {n_steps} steps; kernels {dict(tm.kernels)}"),
             ("  prepare_step (the actions' checks)", per(t["prepare_step"]), ""),
             ("  the compiled loop (dispatch included)", per(t["kernel"]), "its split: the serial table below"),
             ("  finish_step: the env's codes, flags, autoreset", per(t["finish_step"] - inner_env), ""),
             ("  finish_step: the env's infos (step_info + merge)", per(inner_env), ""),
             ("  the shield's infos, built (step_info)", per(t["shield_step_info"]), ""),
             ("  the shield's infos, merged (add_info_arrays)", per(t["shield_add_info"]), ""),
             ("  the shield's resets (_reset_shield)", per(t["shield__reset_shield"]), ""),
             ("  the wrapper's own lines (rest)", per(total - t["prepare_step"] - t["kernel"] - t["finish_step"]
                                                      - t["shield_step_info"] - t["shield_add_info"]
                                                      - t["shield__reset_shield"]), "")]
    print_table("(a) one shielded vector step: the Python layers", table)
    # the compiled loop, serial, on snapshots of the same steps
    snaps = []
    for k in range(steps):
        a, run = base.prepare_step(acts[k % 64])
        snaps.append((copy_args(base.loop_args(a, run)), tuple(x.copy() for x in venv._arrays)))
        venv.step(acts[k % 64])
    t_sh, t_shp, t_bare, t_barep, hook_inputs = 0.0, 0.0, 0.0, 0.0, []
    for (step, envs, res), sh in snaps:
        shield_vector.shielded_step(step, *copy_args((envs, res)), tuple(x.copy() for x in sh))  # warm
        t_sh += min(_timed(shield_vector.shielded_step, step, *copy_args((envs, res)),
                                         tuple(x.copy() for x in sh)) for _ in range(rounds))
        t_shp += min(_timed(shield_vector.shielded_step_parallel, step, *copy_args((envs, res)),
                                          tuple(x.copy() for x in sh)) for _ in range(rounds))
        # the commands the shield applied (hold 1: the projection's u), through the unshielded loop
        sh2 = tuple(x.copy() for x in sh)
        shield_vector.shielded_step(step, *copy_args((envs, res)), sh2)
        applied = np.ascontiguousarray(qp.result_fields(sh2[2]).u)
        bstep = (applied,) + step[1:]
        kernels.vector_step(bstep, *copy_args((envs, res)))
        t_bare += min(_timed(kernels.vector_step, bstep, *copy_args((envs, res)))
                                    for _ in range(rounds))
        t_barep += min(_timed(kernels.vector_step_parallel, bstep, *copy_args((envs, res)))
                                     for _ in range(rounds))
        run = step[1]
        hook_inputs.append((envs[1][run].copy(), envs[4][run, :4].copy(), step[0][run].astype(np.float64),
                            sh[1][run].copy()))
    assert base.hold == 1, "the unshielded replay takes the applied command as the action: hold 1"
    m = sum(len(h[0]) for h in hook_inputs)
    est, ports, ups, mems = (np.concatenate([h[j] for h in hook_inputs]) for j in range(4))
    tvs = np.full(len(est), qp.AUTO_LOCK)
    rows, fig = projection_table(est, ports, ups, tvs, mems, venv.shield.params, rounds)
    per = lambda s: 1e9 * s / m  # noqa: E731
    table = [("compiled shielded loop, serial (shields.vector.shielded_step)", per(t_sh),
              f"{steps} steps x N={n}; statuses {fig['status']}"),
             ("  the unshielded loop at the same states (kernels.vector_step)", per(t_bare),
              "plant, task, estimate, observation, dispatch"),
             ("  the projections (the shield hook's project_one_work)", fig["full_ns"], "split below"),
             ("  the hook's own work and interleaving (rest)", per(t_sh - t_bare) - fig["full_ns"],
              "copies in and out, counts, correction")]
    print_table("(a) one shielded vector step: the compiled loop, serial, ns per env step", table + rows[1:])
    print(f"  parallel ({numba_threads()} threads): shielded {per(t_shp):.1f} ns, unshielded {per(t_barep):.1f} ns "
          f"per env step (wall)")
    return {"step_ns": 1e9 * total / (n_steps * n), "kernel_ns": 1e9 * t["kernel"] / (n_steps * n),
            "shielded_serial_ns": per(t_sh), "bare_serial_ns": per(t_bare), "projection_ns": fig["full_ns"],
            "shielded_parallel_ns": per(t_shp)}


def numba_threads() -> int:
    import numba
    return numba.get_num_threads()


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--steps", type=int, default=8, help="snapshots of the vector env's steps (the Python "
                                                              "layers are timed over 25 times as many)")
    parser.add_argument("--calls", type=int, default=3000, help="Shield.project calls per sample")
    parser.add_argument("--rounds", type=int, default=9, help="timings per part (the fastest is reported)")
    parser.add_argument("--uncertainty", choices=sorted(DECLARED), default=None,
                        help="table (b) only, for the shield of a declared uncertainty of the falsification's "
                             "sweep (benchmarks/falsify.py DECLARED)")
    args = parser.parse_args(argv)
    if args.uncertainty is not None:
        cfg = SliderConfig(uncertainty=DECLARED[args.uncertainty])
        return {label: project_breakdown(f"{label}, {args.uncertainty}", in_view, args.calls, args.rounds, cfg)
                for label, in_view in (("port in view", True), ("any heading", False))}
    out = {"vector": vector_breakdown(args.num_envs, args.steps, args.rounds)}
    for label, in_view in (("port in view", True), ("any heading", False)):
        out[label] = project_breakdown(label, in_view, args.calls, args.rounds)
    return out


if __name__ == "__main__":
    main()

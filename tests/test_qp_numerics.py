"""Numerical verification of the shield's QP (shields.qp.solve_enumerated via Shield.project) for any finite input.

The requirement: for any finite input the shield returns either the exact QP solution or a
flagged fallback, never a wrong answer labelled "optimal" or "relaxed", and never NaN; where
the QP is feasible it never falls back.

"Exact" here: ``|u - u*|_inf / max(1, |u*|_inf) <= 1e-9`` (``RTOL``), ``u*`` a reference
optimum of the same problem: the normalised rows ``A u >= b`` (qp.normalized_rows, the box
included) and ``u_p`` exactly as the floats the shield is given. The references, none of
which uses the solver under test:

- the exact optimum in rational arithmetic (``fractions.Fraction`` on the float data),
  certified by the KKT conditions, exact at every scale (:func:`_exact_optimum`);
- feasibility by scipy LPs (HiGHS): the hard QP's rows with a margin, and the cardioid row
  alone in the box (the relaxed QP's hard part);
- CLARABEL through cvxpy at tolerances 1e-12, on the objective scaled by ``1/s`` with
  ``s = max(1, max|u_p|)``: ``|u|^2 / s - 2 (u_p / s) . u`` (``+ |sigma|^2 / s`` for the
  relaxed QP), the same minimiser as ``|u - u_p|^2``. Compared where it reports "optimal";
- daqp on the same scaled QP for ``s <= 1e10`` (beyond, its dual method, which works with
  ``H^-1 = s/2``, reports success with wrong answers), and, for ``s >= 1e12``, as an LP (the
  ``s -> inf`` limit ``max u_p . u``) where its answer is a vertex that satisfies the scaled
  QP's KKT conditions (checked here with numpy).

Problems: states as in tests/test_shield.py's samplers (the port in view, and any heading;
positions in [-3, 3]^2 outside the cardioid), ``u_p = s d`` for seeded random unit
directions ``d`` and ``s`` in SCALES, for margin = 0 (the paper's QP) and the default config.
"""

from __future__ import annotations

import functools
import itertools
import math
from fractions import Fraction

import cvxpy as cp
import daqp
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from shields import margins, qp
from shields.shield import Shield
from slider_gym.config import SliderConfig

CFG0 = SliderConfig(margin=0.0)
CFG = SliderConfig()
CONFIGS = {"margin0": CFG0, "default": CFG}
UMAX = np.array(CFG.u_max)
SCALES = (1.0, 1e3, 1e10, 1e16, 1e100, 1e300, 1.7e308)
RTOL = 1e-9  # relative error of an "exact" answer
ROW_TOL = 1e-9  # a row holds if A_i . u - b_i >= -ROW_TOL max(1, |b_i|), in exact arithmetic
LP_MARGIN = 1e-7  # an LP margin t > LP_MARGIN: feasible; t < -LP_MARGIN: infeasible
N_STATES = 24  # per sampler and config
TIGHT = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12, "max_iter": 500}
OPTIMAL, RELAXED, FALLBACK = "optimal", "relaxed", "fallback"


# ----------------------------------------------------------------- problems
def _states(rng, n, in_view, cfg):
    """Positions uniform in [-3, 3]^2 outside the cardioid, r > 0.1; heading uniform, or
    (``in_view``) the port's bearing psi plus U(-0.8, 0.8) theta_v; body velocities U(-0.2, 0.2)."""
    out = []
    a = cfg.a
    while len(out) < n:
        rx, ry = rng.uniform(-3, 3, 2)
        r2 = rx * rx + ry * ry
        if r2 * r2 + 4 * a * rx * r2 - 4 * a * a * ry * ry <= 0 or r2 < 0.01:
            continue
        psi = math.atan2(-ry, -rx)
        th = psi + rng.uniform(-0.8, 0.8) * cfg.theta_v if in_view else rng.uniform(-math.pi, math.pi)
        out.append([rx, ry, th, *rng.uniform(-0.2, 0.2, 3)])
    return np.array(out)


def _rows(cfg, state, theta_v=None):
    """The QP as the shield builds it in its keep-out mode: A (9, 3), b (9,) normalised; the relaxed QP's
    A (9, 5); the box's half-widths (3,) (the derived design limits it near the port); and whether the cardioid row
    says nothing although the state is in the keep-out (zero gradient, h1 < 0, outside the capture
    radius: the shield then falls back by design, whatever the LP says)."""
    tv = cfg.theta_v if theta_v is None else theta_v
    G, rb, box, hv, bv, dh, db, ok = qp.mode_rows(qp.KEEPOUT, np.asarray(state, dtype=np.float64), margins.NO_PORT, tv,
                                                  margins.shield_params(cfg))
    A, b = np.zeros((9, 5)), np.empty(9)
    enabled = qp.normalized_rows(G, rb, box, A, b)
    Ar = A.copy()
    for i in (1, 2):
        if enabled[i]:
            Ar[i, 2 + i] = 1.0 / math.sqrt(cfg.slack_penalty)
    cap = math.hypot(state[0], state[1]) <= cfg.capture
    assert np.array_equal(box[:3], -box[3:])  # a fixed port: the box is symmetric
    return A[:, :3].copy(), Ar, b, box[3:].copy(), (not enabled[0]) and hv[0] < 0 and not cap


def _lp_margins(As, bs, boxes):
    """For each problem: (t_hard, t_card). t_hard = max t s.t. A_i u >= b_i + t (rows 0-2), t_card
    the same for row 0 alone, both over the problem's box, t <= 1. One sparse LP (independent blocks)."""
    out = []
    for rows_used in ((0, 1, 2), (0,)):
        n = len(As)
        blocks = [np.column_stack([-As[i][list(rows_used)], np.ones(len(rows_used))]) for i in range(n)]
        A_ub = sp.block_diag(blocks, format="csr")
        b_ub = np.concatenate([-bs[i][list(rows_used)] for i in range(n)])
        c = np.tile([0.0, 0.0, 0.0, -1.0], n)
        bounds = [bd for i in range(n) for bd in ((-boxes[i][0], boxes[i][0]), (-boxes[i][1], boxes[i][1]),
                                                 (-boxes[i][2], boxes[i][2]), (None, 1.0))]
        res = linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs")
        assert res.status == 0, res.message
        out.append(res.x.reshape(n, 4)[:, 3])
    return out[0], out[1]


@functools.lru_cache(maxsize=None)
def _cases(cfg_name):
    """Every (state, u_p) problem for a config, with the shield's answer and the LP margins."""
    cfg = CONFIGS[cfg_name]
    shield = Shield(cfg)
    cases = []
    for in_view, seed in ((True, 101), (False, 202)):
        rng = np.random.default_rng(seed + int(cfg.margin))
        states = _states(rng, N_STATES, in_view, cfg)
        dirs = rng.normal(size=(N_STATES, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        for x, d in zip(states, dirs):
            A3, Ar, b, box, blind = _rows(cfg, x)
            assert not blind
            for s in SCALES:
                up = d * s  # |d|_2 = 1: finite even at s = 1.7e308
                assert np.all(np.isfinite(up))
                res = shield.project(x, up)
                cases.append(dict(x=x, d=d, s=s, up=up, A3=A3, Ar=Ar, b=b, box=box, res=res, in_view=in_view))
    t_hard, t_card = _lp_margins([c["A3"] for c in cases], [c["b"] for c in cases], [c["box"] for c in cases])
    for c, th, tc in zip(cases, t_hard, t_card):
        c["t_hard"], c["t_card"] = th, tc
    return cases


# ----------------------------------------------------------------- exact references
def _residual_exact(a, bi, u):
    return sum(Fraction(float(x)) * Fraction(float(y)) for x, y in zip(a, u)) - Fraction(float(bi))


def _rows_hold_exactly(A, b, u, rows):
    """Each of ``rows`` holds at u within ROW_TOL max(1, |b_i|), the residual in exact arithmetic."""
    bad = []
    for i in rows:
        if not np.any(A[i]):
            continue
        r = _residual_exact(A[i], b[i], u)
        if r < -Fraction(ROW_TOL) * max(1, abs(Fraction(float(b[i])))):
            bad.append((i, float(r)))
    return bad


def _solve_fraction(M, r):
    n = len(M)
    M = [row[:] + [r[i]] for i, row in enumerate(M)]
    for c in range(n):
        p = next((i for i in range(c, n) if M[i][c] != 0), None)
        if p is None:
            return None
        M[c], M[p] = M[p], M[c]
        for i in range(c + 1, n):
            f = M[i][c] / M[c][c]
            if f:
                for j in range(c, n + 1):
                    M[i][j] -= f * M[c][j]
    x = [Fraction(0)] * n
    for c in range(n - 1, -1, -1):
        x[c] = (M[c][n] - sum(M[c][j] * x[j] for j in range(c + 1, n))) / M[c][c]
    return x


def _exact_optimum(A, b, zp, guess=()):
    """The exact minimiser of |z - zp|^2 s.t. A z >= b on the float values, in rational arithmetic.

    A set S certifies ``z = zp + A_S^T lam`` with ``(A_S A_S^T) lam = b_S - A_S zp`` if ``lam >= 0``
    and ``A z >= b``, exactly: then z is the unique optimum (KKT, strictly convex). Sets are tried
    in the order: ``guess`` and its subsets, then every set of independent-looking rows by size;
    the guess only orders the search. Returns (z as floats, S) or (None, None) if infeasible.
    """
    m, n = A.shape
    Af = [[Fraction(float(v)) for v in row] for row in A]
    bf = [v if isinstance(v, Fraction) else Fraction(float(v)) for v in b]  # exact right sides may be given
    zf = [Fraction(float(v)) for v in zp]
    live = [i for i in range(m) if any(Af[i])]

    def attempt(S):
        M = [[sum(Af[i][t] * Af[j][t] for t in range(n)) for j in S] for i in S]
        rhs = [bf[i] - sum(Af[i][t] * zf[t] for t in range(n)) for i in S]
        lam = _solve_fraction(M, rhs) if S else []
        if lam is None or any(v < 0 for v in lam):
            return None
        z = [zf[t] + sum(Af[S[i]][t] * lam[i] for i in range(len(S))) for t in range(n)]
        if any(sum(Af[r][t] * z[t] for t in range(n)) < bf[r] for r in range(m)):
            return None
        return z

    g = [i for i in guess if i in live]
    order = [c for k in range(len(g), -1, -1) for c in itertools.combinations(g, k)]
    order += [c for k in range(n + 1) for c in itertools.combinations(live, k)]
    seen = set()
    for S in order:
        if S in seen or len(S) > n:
            continue
        seen.add(S)
        z = attempt(list(S))
        if z is not None:
            return np.array([float(v) for v in z]), S
    return None, None


def _near_active(A, b, z, tol=1e-7):
    return [i for i in range(A.shape[0]) if np.any(A[i])
            and abs(A[i] @ z - b[i]) <= tol * max(1.0, abs(b[i]), np.linalg.norm(A[i]) * np.linalg.norm(z))]


def _second_stage_rows(A3, b, u1):
    """The relaxed QP is lexicographic (shields.qp._solve_mode): the lock rows moved by the least violation
    ``u1`` leaves them with, the same float formula as the shield's."""
    b2 = b.copy()
    for i in (1, 2):
        if np.any(A3[i]):
            v = b[i] - (A3[i, 0] * u1[0] + A3[i, 1] * u1[1] + A3[i, 2] * u1[2])
            if v > 0.0:
                b2[i] = b[i] - v - 4e-16 * (1.0 + abs(b[i]) + v)
    return b2


def _reference(case):
    """The exact optimum of the QP the shield's status names: u* or None (fallback). For "relaxed", the
    lexicographic pair: the exact least-violation point of the 5-variable QP from 0, then the exact hard
    optimum from u_p with the lock rows moved by that violation."""
    res, b = case["res"], case["b"]
    if res.status == OPTIMAL:
        z, _ = _exact_optimum(case["A3"], b, case["up"], _near_active(case["A3"], b, res.u))
        return z
    if res.status == RELAXED:
        z1, _ = _exact_optimum(case["Ar"], b, np.zeros(5))
        u1 = np.clip(z1[:3], -case["box"], case["box"])
        b2 = _second_stage_rows(case["A3"], b, u1)
        z, _ = _exact_optimum(case["A3"], b2, case["up"], _near_active(case["A3"], b2, res.u))
        return z if z is not None else u1
    return None


def _rel_err(u, ref):
    return float(np.max(np.abs(u - ref)) / max(1.0, float(np.max(np.abs(ref)))))


B2_ULPS = 8e-16
"""The relaxed QP's stage-2 right sides are float numbers (``b_i - v_i``, loosened by ``4e-16 (1 + |b_i| + v_i)``,
``shields.qp._solve_mode``); the answer is held to the exact optimum for right sides within twice that."""


def _exact_for_rounded_rhs(case):
    """Whether a relaxed answer is the exact stage-2 optimum (``RTOL``) for moved lock rows whose right sides
    lie within ``B2_ULPS (1 + |b_i| + v_i)`` of the exact reference's (a backward error of a few ulps of b).

    Where a moved row's coefficient on a free component is tiny (~1e-13, the port straight ahead or
    behind), the stage-2 optimum moves by ``ulp(b) / coefficient`` for a change of one ulp in its right
    side, far more than RTOL: no float right side pins it down. There the answer is checked against the
    exact optimum for the right side its own rows have at ``u`` (exact arithmetic), if that is within a
    few ulps of the reference's."""
    res, A3, b, box = case["res"], case["A3"], case["b"], case["box"]
    z1, _ = _exact_optimum(case["Ar"], b, np.zeros(5))
    if z1 is None:
        return False
    b2 = _second_stage_rows(A3, b, np.clip(z1[:3], -box, box))
    rhs = [Fraction(float(v)) for v in b2]
    for i in (1, 2):
        if b2[i] != b[i]:
            r = _residual_exact(A3[i], 0.0, res.u)  # A_i . u, exactly
            if abs(r - rhs[i]) > Fraction(B2_ULPS) * (1 + abs(Fraction(float(b[i]))) + abs(Fraction(float(b[i]))
                                                                                       - rhs[i])):
                return False
            rhs[i] = r
    z, _ = _exact_optimum(A3, rhs, case["up"], _near_active(A3, b2, res.u))
    return z is not None and _rel_err(res.u, z) <= RTOL


def _answer_ok(case, ref):
    """The answer is the exact optimum the status names (``RTOL``), relaxed answers to within the rounding of
    their stage-2 right sides (:func:`_exact_for_rounded_rhs`)."""
    if ref is None:
        return False
    if _rel_err(case["res"].u, ref) <= RTOL:
        return True
    return case["res"].status == RELAXED and _exact_for_rounded_rhs(case)


# ----------------------------------------------------------------- the requirement, case by case
@pytest.mark.slow
@pytest.mark.parametrize("cfg_name", sorted(CONFIGS))
def test_never_nan_and_the_hard_rows_hold_exactly(cfg_name):
    """At every scale: u finite, in the box (exactly), and the rows its status claims hold (exact arithmetic)."""
    failures = []
    for c in _cases(cfg_name):
        res = c["res"]
        assert np.all(np.isfinite(res.u)), (c["x"], c["up"], res.u)
        assert np.all(np.abs(res.u) <= c["box"]), (res.u, c["box"])
        if res.status == OPTIMAL:
            bad = _rows_hold_exactly(c["A3"], c["b"], res.u, range(9))
        elif res.status == RELAXED:
            bad = _rows_hold_exactly(c["A3"], c["b"], res.u, [0, *range(3, 9)])
        else:
            bad = []
        if bad:
            failures.append((c["s"], res.status, bad))
    assert not failures, failures[:5]


@pytest.mark.parametrize("cfg_name", sorted(CONFIGS))
def test_never_falls_back_where_the_qp_is_feasible(cfg_name):
    """The status follows feasibility decided by scipy LPs: hard rows feasible -> optimal; hard rows
    infeasible and the cardioid row reachable in the box -> relaxed; never fallback where feasible."""
    cases = _cases(cfg_name)
    wrong = []
    n_opt = n_rel = 0
    for c in cases:
        st_ = c["res"].status
        if c["t_hard"] > LP_MARGIN:
            n_opt += 1
            if st_ != OPTIMAL:
                wrong.append(("hard feasible", c["s"], st_))
        elif c["t_hard"] < -LP_MARGIN and c["t_card"] > LP_MARGIN:
            n_rel += 1
            if st_ != RELAXED:
                wrong.append(("relaxed feasible", c["s"], st_))
    assert not wrong, (len(wrong), wrong[:10])
    assert n_opt > 150 and n_rel > 50  # both rungs are exercised (the same states at every scale)


@pytest.mark.slow
@pytest.mark.parametrize("cfg_name", sorted(CONFIGS))
def test_answers_are_the_exact_optimum(cfg_name):
    """Against the exact rational optimum of the QP the status names: relative error <= RTOL at every scale."""
    worst, bad = 0.0, []
    for c in _cases(cfg_name):
        ref = _reference(c)
        if ref is None:
            continue
        err = _rel_err(c["res"].u, ref)
        worst = max(worst, err)
        if not _answer_ok(c, ref):
            bad.append((c["s"], c["res"].status, err))
    assert not bad, (len(bad), bad[:5])
    assert worst < 1e-12  # in fact: the largest error seen is a few ulps


def _clarabel_qp(A3, Ar, b, up, box, relaxed):
    s = max(1.0, float(np.max(np.abs(up))))
    u = cp.Variable(3)
    cons = [u >= -box, u <= box]
    obj = cp.sum_squares(u) / s - 2 * (up / s) @ u
    if relaxed:
        sig = cp.Variable(2)
        cons += [A3[0] @ u >= b[0], Ar[1:3, :3] @ u + cp.multiply(np.diag(Ar[1:3, 3:5]), sig) >= b[1:3]]
        obj = obj + cp.sum_squares(sig) / s
    else:
        cons += [A3[:3] @ u >= b[:3]]
    prob = cp.Problem(cp.Minimize(obj), cons)
    try:
        prob.solve(solver=cp.CLARABEL, **TIGHT)
    except cp.error.SolverError:
        return None
    return np.clip(u.value, -box, box) if prob.status == cp.OPTIMAL else None


def _clarabel(case, relaxed):
    """CLARABEL (tolerances 1e-12) on the objective scaled by 1/s; the relaxed QP lexicographic (least
    violation from 0, then the hard QP with the lock rows moved); None where it does not report optimal."""
    A3, Ar, b, up, box = case["A3"], case["Ar"], case["b"], case["up"], case["box"]
    if not relaxed:
        return _clarabel_qp(A3, Ar, b, up, box, False)
    u1 = _clarabel_qp(A3, Ar, b, np.zeros(3), box, True)
    if u1 is None:
        return None
    return _clarabel_qp(A3, Ar, _second_stage_rows(A3, b, u1), up, box, False)


@pytest.mark.slow
@pytest.mark.parametrize("cfg_name", sorted(CONFIGS))
def test_agrees_with_clarabel_on_the_scaled_problem(cfg_name):
    worst, bad, n = 0.0, [], 0
    per_scale = dict.fromkeys(SCALES, 0)
    for c in _cases(cfg_name):
        if c["res"].status == FALLBACK:
            continue
        ref = _clarabel(c, c["res"].status == RELAXED)
        if ref is None:
            continue
        n += 1
        per_scale[c["s"]] += 1
        err = _rel_err(c["res"].u, ref)
        worst = max(worst, err)
        if err > RTOL:
            bad.append((c["s"], c["res"].status, err))
    assert not bad, (len(bad), bad[:5])
    assert min(per_scale.values()) >= 0.9 * 2 * N_STATES, per_scale  # CLARABEL converged at every scale


def _daqp_qp(A3, Ar, b, up, box, relaxed, as_lp):
    s = max(1.0, float(np.max(np.abs(up))))
    w = up / s
    if relaxed:
        n = 5
        rows = [0] + [i for i in (1, 2) if np.any(Ar[i])]
        A = np.ascontiguousarray(Ar[rows])
        f = np.concatenate([-2 * w, np.zeros(2)])
        bu = np.concatenate([box, np.full(2, 1e30), np.full(len(rows), 1e30)])
        bl = np.concatenate([-box, np.full(2, -1e30), b[rows]])
    else:
        n = 3
        A = np.ascontiguousarray(A3[:3])
        f = -2 * w
        bu = np.concatenate([box, np.full(3, 1e30)])
        bl = np.concatenate([-box, b[:3]])
    H = None if as_lp else np.eye(n) * (2.0 / s)
    x, _, flag, _ = daqp.solve(H, f, A, bu, bl, np.zeros(len(bu), dtype=np.int32), primal_tol=1e-12,
                               dual_tol=1e-12)
    if flag != 1:
        return None
    u = np.clip(np.asarray(x)[:3], -box, box)
    if as_lp:
        # Valid for the QP only at a vertex where the scaled QP's KKT conditions hold: three rows active,
        # multipliers 2 A_S^-T (u / s - w) > 0, all rows satisfied.
        act = _near_active(A3, b, u, 1e-9)
        if len(act) != 3 or abs(np.linalg.det(A3[act])) < 1e-6:
            return None
        lam = np.linalg.solve(A3[act].T, 2 * (u / s - w))
        if np.any(lam <= 1e-9) or np.any(A3 @ u - b < -1e-9):
            return None
    return u


def _daqp(case, relaxed, as_lp=False):
    """daqp on the scaled QP (or, ``as_lp``, the LP max u_p . u: the QP's s -> inf limit); the relaxed QP
    lexicographic, as the shield's; None if it fails."""
    A3, Ar, b, up, box = case["A3"], case["Ar"], case["b"], case["up"], case["box"]
    if not relaxed:
        return _daqp_qp(A3, Ar, b, up, box, False, as_lp)
    u1 = _daqp_qp(A3, Ar, b, np.zeros(3), box, True, False)
    if u1 is None:
        return None
    return _daqp_qp(A3, Ar, _second_stage_rows(A3, b, u1), up, box, False, as_lp)


@pytest.mark.parametrize("cfg_name", sorted(CONFIGS))
def test_agrees_with_daqp(cfg_name):
    """daqp on the scaled QP for s <= 1e10 (it reports success on all of them: checked), and as an LP
    for s >= 1e12 where its vertex satisfies the scaled QP's KKT conditions (most hard-feasible problems)."""
    bad, n_qp, n_lp = [], dict.fromkeys(SCALES, 0), 0
    for c in _cases(cfg_name):
        st_ = c["res"].status
        if st_ == FALLBACK:
            continue
        # daqp's dual method works with H^-1 = s/2: from s = 1e16 on it reports success with answers
        # off by up to 1 (seen here), so the QP form is a reference for s <= 1e10 only.
        ref = _daqp(c, st_ == RELAXED) if c["s"] <= 1e10 else None
        if ref is not None:
            n_qp[c["s"]] += 1
            if _rel_err(c["res"].u, ref) > RTOL:
                bad.append(("qp", c["s"], st_, _rel_err(c["res"].u, ref)))
        if c["s"] >= 1e12 and st_ == OPTIMAL:
            ref = _daqp(c, False, as_lp=True)
            if ref is not None:
                n_lp += 1
                if _rel_err(c["res"].u, ref) > RTOL:
                    bad.append(("lp", c["s"], st_, _rel_err(c["res"].u, ref)))
    assert not bad, (len(bad), bad[:5])
    n_answers = {s: sum(1 for c in _cases(cfg_name) if c["s"] == s and c["res"].status != FALLBACK) for s in SCALES}
    for s in (1.0, 1e3, 1e10):
        # daqp answers (and agrees on) all of them but, at s = 1e10, a few lexicographic second stages of the
        # relaxed QP, whose moved lock rows leave a feasible set a hair wide (flag != 1)
        assert n_qp[s] >= 0.85 * n_answers[s], (s, n_qp[s], n_answers[s])
    assert n_lp > 0.5 * sum(1 for c in _cases(cfg_name) if c["s"] >= 1e12 and c["res"].status == OPTIMAL)


@pytest.mark.parametrize("cfg_name", sorted(CONFIGS))
def test_the_answer_converges_as_the_scale_grows(cfg_name):
    """Along a fixed direction d the answer for u_p = 1e300 d equals that for 1e12 d (to 1e-9): for large s
    the optimum is the vertex maximising d . u, reached long before s = 1e12 for these directions."""
    cfg = CONFIGS[cfg_name]
    shield = Shield(cfg)
    n_checked = 0
    for c in _cases(cfg_name):
        if c["s"] != 1.0 or c["t_card"] < LP_MARGIN:
            continue
        r12 = shield.project(c["x"], 1e12 * c["d"])
        r300 = shield.project(c["x"], 1e300 * c["d"])
        r308 = shield.project(c["x"], 1.7e308 * c["d"])
        assert r12.status == r300.status == r308.status != FALLBACK
        np.testing.assert_allclose(r300.u, r12.u, rtol=0, atol=1e-9)
        np.testing.assert_allclose(r308.u, r12.u, rtol=0, atol=1e-9)
        n_checked += 1
    assert n_checked >= 2 * N_STATES * 0.9


@pytest.mark.slow
@pytest.mark.parametrize("cfg_name", sorted(CONFIGS))
def test_cvxpy_backend_is_scaled_and_never_labels_a_wrong_answer(cfg_name):
    """The reference backend (scaled objective, recheck) on the same problems: finite, the rows its
    status claims hold, the same status as the fast backend, and the same answer to RTOL."""
    cfg = CONFIGS[cfg_name]
    ref = Shield(cfg, "cvxpy", solver_options=TIGHT)
    bad = []
    for c in _cases(cfg_name)[::3]:
        r = ref.project(c["x"], c["up"])
        assert np.all(np.isfinite(r.u))
        rows = range(9) if r.status == OPTIMAL else [0, *range(3, 9)] if r.status == RELAXED else []
        if _rows_hold_exactly(c["A3"], c["b"], r.u, rows):
            bad.append(("rows", c["s"], r.status))
        if r.status != c["res"].status:
            bad.append(("status", c["s"], r.status, c["res"].status))
        elif r.status != FALLBACK and _rel_err(r.u, c["res"].u) > (RTOL if r.status == OPTIMAL else 1e-7):
            # relaxed: the backend's two CLARABEL stages (least violation, then closest) carry the first
            # stage's interior-point error (~1e-9 at tolerance 1e-12) into the second; the fast backend
            # itself is checked against the exact optimum to RTOL above
            bad.append(("u", c["s"], r.status, _rel_err(r.u, c["res"].u)))
    assert not bad, (len(bad), bad[:5])


# ----------------------------------------------------------------- crafted directions
def test_degenerate_directions_at_every_scale():
    """u_p along a row's normal (into the keep-out, at the lock rows, along axes, diagonals): the exact
    null-space projection and multiplier signs matter here, as rounding of u_p itself decides the answer."""
    shield = Shield(CFG0)
    rng = np.random.default_rng(7)
    states = [*_states(rng, 6, True, CFG0), np.array([1.0, 0.0, math.pi, 0, 0, 0]),
              np.array([0.0, 1.5, -math.pi / 2, 0, 0, 0]), np.array([2.0, 0.0, math.pi, 0, 0, 0])]
    bad, n = [], 0
    for x in states:
        A3, Ar, b, box, _ = _rows(CFG0, x)
        dirs = [-A3[0], A3[0], -A3[1], -A3[2], -(A3[0] + A3[1]) / 2, -A3[0] + 1e-9 * A3[1],
                np.array([1.0, 0, 0]), np.array([0, -1.0, 0]), np.array([1.0, 1.0, -1.0])]
        for d in dirs:
            for s in SCALES:
                up = d * s
                if not np.all(np.isfinite(up)):
                    continue
                res = shield.project(x, up)
                case = dict(A3=A3, Ar=Ar, b=b, box=box, up=up, res=res)
                ref = _reference(case)
                n += 1
                if res.status == FALLBACK or not _answer_ok(case, ref):
                    bad.append((x[:3], d, s, res.status))
    assert n > 500 and not bad, (len(bad), bad[:5])


def test_the_rounded_rhs_check_rejects_a_wrong_relaxed_answer():
    """The backward-error acceptance of relaxed answers (:func:`_exact_for_rounded_rhs`) accepts the shield's
    answer on a sliver case and rejects the same answer moved by 1e-6 along a component the sliver does not
    explain, or onto the stage-1 point."""
    cfg = CONFIGS["default"]
    x = np.array([-2.3637153057540726e-13, -0.5, -2.776158954506324, 0.0, 0.0, 0.0])
    up = np.array([0.0, 37661513.0, 0.0])
    res = SHIELDS["default"].project(x, up, theta_v=cfg.theta_v)
    assert res.status == RELAXED
    A3, Ar, b, box, _ = _rows(cfg, x, cfg.theta_v)
    case = dict(A3=A3, Ar=Ar, b=b, box=box, up=up, res=res)
    ref = _reference(case)
    assert _answer_ok(case, ref)
    z1, _ = _exact_optimum(Ar, b, np.zeros(5))
    for wrong in (res.u + np.array([-1e-6, 0.0, 0.0]), res.u + np.array([0.0, 0.0, 1e-6]),
                  np.clip(z1[:3], -box, box)):
        bad = res.replace(u=wrong)
        assert not _answer_ok(dict(case, res=bad), ref), wrong


# ----------------------------------------------------------------- property test
_huge = st.floats(allow_nan=False, allow_infinity=False)  # every finite float, subnormals and 1.7e308 included
_comp = st.one_of(_huge, st.floats(-2.0, 2.0), st.sampled_from([0.0, 1e300, -1e300, 1.7976931348623157e308,
                                                               -1.7976931348623157e308, 1e16, -1e16]))
_pos = st.floats(-3.0, 3.0, allow_nan=False)
SHIELDS = {name: Shield(cfg) for name, cfg in CONFIGS.items()}


@pytest.mark.slow
@settings(max_examples=300, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(p=st.tuples(_pos, _pos), th=st.floats(-math.pi, math.pi), v=st.tuples(*[st.floats(-0.5, 0.5)] * 3),
       u=st.tuples(_comp, _comp, _comp), cfg_name=st.sampled_from(sorted(CONFIGS)),
       narrow=st.booleans())
# Two shrunk failures of the stage-2 lock rows moved onto the keep-out row (fixed in qp._solve_mode):
@example(p=(1.0, 5.960464477539063e-08), th=0.0, v=(0.0, 0.0, 0.0), u=(0.0, 0.0, 0.0), cfg_name="default",
         narrow=False)
@example(p=(1.0, 3.125060162726729e-08), th=0.0, v=(0.0, 0.0, 0.0), u=(0.0, 0.0, 0.0), cfg_name="default",
         narrow=False)
@example(p=(1.0, 3.125060162726729e-08), th=0.0, v=(0.0, 0.0, 0.0), u=(1.0, 0.0, 0.0), cfg_name="default",
         narrow=False)  # the stage-2 enumeration finds no certified point: stage 1's set from u_p, polished
@example(p=(1e-13, -2.1875), th=-1.0, v=(0.0, 0.5, 0.0), u=(0.0, 1.0, 0.0), cfg_name="default",
         narrow=False)  # the moved lock row's u_y coefficient ~2e-14: ulps on the row are 0.02 in u_y
@example(p=(-2.3637153057540726e-13, -0.5), th=-2.776158954506324, v=(0.0, 0.0, 0.0), u=(0.0, 37661513.0, 0.0),
         cfg_name="default", narrow=False)  # a moved lock row's u_y coefficient -4e-13 bounds u_y: 3e-9 off the
# reference's optimum, exact for its own right side (a rounding of the reference's: _exact_for_rounded_rhs)
@example(p=(0.22, 0.0), th=0.0, v=(0.0, 0.0, 0.0), u=(1.0, 0.0, 0.0), cfg_name="default", narrow=False)
# stage 2's point misses the moved lock row by an ulp and that row has no u_x coefficient: was stage 1's point
@example(p=(1.0, 1e-10), th=0.0, v=(0.0, 0.0, 0.0), u=(1099511627775.0, 0.0, 0.0), cfg_name="default",
         narrow=False)  # stage 2 polished on stage 1's set: u_x = u_p + lam a_x cancelled at |u_p| = 1e12 (2^-13 off)
@example(p=(1.0, 1e-13), th=0.0, v=(0.0, 0.0, 0.0), u=(1.2711610061536463e+295, 0.0, 0.0), cfg_name="default",
         narrow=False)  # the same at 1e295: lam = -r / |a|^2 overflowed, and the polish was skipped
@example(p=(-0.22086876522892032, -7.375002748450444e-11), th=1.9050630590739859, v=(0.0, 0.0, 0.0),
         u=(1.7976931348623157e+308, -9.789364604967963e+292, 0.0), cfg_name="default", narrow=False)
@example(p=(-0.502434732003017, -0.5125915359191554), th=2.3856991004568364, v=(0.0, 0.0, 0.0),
         u=(0.0, 1.7976931348623157e+308, -1.9768551893707662), cfg_name="default", narrow=False)
@example(p=(0.08940600784116715, 0.09000030896881916), th=-1.765756389904317, v=(0.0, 0.0, 0.0),
         u=(1.7976931348623157e+308, 0.0, 0.0), cfg_name="default", narrow=True)
# three where stage 2's point holds a moved row only to ~1.5 ulps of b2 and stage 1's bounds are not the optimum's:
# polished on the enumeration's own set (without it, no certified stage-2 point: a fallback); in the third that set
# (the keep-out row and a moved lock row) meets u_x's bound 41 ulps from its vertex, a degenerate vertex
def test_property_any_finite_action(p, th, v, u, cfg_name, narrow):
    """Any finite u_p (any magnitude, subnormal to 1.7e308), states in [-3, 3]^2 (keep-out and capture
    radius included), both half-angles: finite, in the box, the status LP-consistent, the claimed rows
    holding exactly, and the answer the exact rational optimum."""
    cfg = CONFIGS[cfg_name]
    x = np.array([*p, th, *v])
    tv = cfg.theta_v_bar if narrow else cfg.theta_v
    up = np.array(u)
    res = SHIELDS[cfg_name].project(x, up, theta_v=tv)
    assert np.all(np.isfinite(res.u)) and np.all(np.abs(res.u) <= UMAX)
    if cfg.margin > 0 and math.hypot(x[0], x[1]) <= cfg.capture:
        # inside the capture disk the derived design chooses between its modes (tests/test_shield.py); here:
        # finite and in U (above), and the claimed rows hold in the mode it chose
        assert res.status == FALLBACK or res.slack[0] == 0.0
        return
    A3, Ar, b, box, blind = _rows(cfg, x, tv)
    assert np.all(np.abs(res.u) <= box)
    t_hard, t_card = (float(t[0]) for t in _lp_margins([A3], [b], [box]))
    if blind:
        t_hard = t_card = -math.inf
    if t_hard > LP_MARGIN:
        assert res.status == OPTIMAL, (t_hard, res.status)
    elif t_hard < -LP_MARGIN:
        assert res.status != OPTIMAL
        if t_card > LP_MARGIN:
            assert res.status == RELAXED, (t_card, res.status)
    if res.status == OPTIMAL:
        assert not _rows_hold_exactly(A3, b, res.u, range(9))
    elif res.status == RELAXED:
        assert not _rows_hold_exactly(A3, b, res.u, [0, *range(3, 9)])
    case = dict(A3=A3, Ar=Ar, b=b, box=box, up=up, res=res)
    ref = _reference(case)
    if res.status != FALLBACK:
        assert _answer_ok(case, ref), (res.u, ref)


# ----------------------------------------------------------------- the relaxed QP's stage-2 polish
def _polish_case(rng, rows, n_fixed, sliver, scale, lam_sign):
    """A stage-2 problem built around a known KKT point on the barrier rows ``rows`` (the lock rows among them
    moved, b2 < b) and ``n_fixed`` components at the box's bounds: ``u_p = u* - A_R^T lam - mu`` (``lam_sign``
    < 0 makes it not a KKT point of that set)."""
    hi = np.array([0.5, 0.5, 1.0]) * rng.uniform(0.5, 1.5)
    box = np.concatenate([-hi, hi])
    A = np.zeros((qp.N_CONSTRAINTS, 5))
    b = np.zeros(qp.N_CONSTRAINTS)
    for i in range(3):
        a = rng.normal(size=3)
        if sliver and i >= 1:
            a[rng.integers(3)] = rng.choice([1e-13, -1e-13, 3e-9])
        A[i, :3] = a / np.linalg.norm(a)
    for j in range(3):
        A[3 + j, j], b[3 + j] = 1.0, box[j]
        A[6 + j, j], b[6 + j] = -1.0, -box[3 + j]
    fixed = rng.choice(3, size=n_fixed, replace=False)
    ustar = rng.uniform(-0.9, 0.9, 3) * hi
    sides = np.zeros(3, dtype=np.int64)
    for j in fixed:
        sides[j] = rng.choice([-1, 1])
        ustar[j] = hi[j] * sides[j]
    dl = np.zeros(3)
    for i in range(3):
        b[i] = float(A[i, :3] @ ustar) - (0.0 if i in rows else rng.uniform(0.01, 1.0))  # others hold, inactive
    b2 = b.copy()
    for i in rows:
        if i >= 1:
            v = rng.uniform(0.01, 1.0)
            b[i] = b2[i] + v
            dl[i] = 4e-16 * (1.0 + abs(b[i]) + v)
            b2[i] = b[i] - v - dl[i]
    up = ustar.copy()
    for i in rows:
        up -= scale * rng.uniform(0.1, 1.0) * lam_sign * A[i, :3]
    for j in fixed:
        up[j] += scale * rng.uniform(0.1, 1.0) * sides[j]  # the bound's multiplier >= 0
    inset = np.array([i in rows for i in range(3)])
    return A, b, b2, np.array([True, True, True]), up, box, inset, sides, ustar, dl


@pytest.mark.slow
def test_the_stage2_polish_returns_only_the_exact_optimum():
    """``qp._polish_stage2`` (one or two rows: a moved lock row, both, or one with the keep-out row; sliver rows
    with ~1e-13 coefficients; |u_p| up to 1e300) returns True only with the exact stage-2 optimum for right
    sides within the rounding of b2 (the backward statement of docs/safety.md), and it finds the optimum of
    well-posed KKT sets."""
    rng = np.random.default_rng(7)
    kinds = ((1,), (1, 2), (0, 1))
    found = dict.fromkeys(kinds, 0)
    posed = dict.fromkeys(kinds, 0)
    for t in range(360):
        rows = kinds[t % 3]
        n_fixed = int(rng.integers(0, 4 - len(rows)))
        sliver = t % 5 == 0
        scale = float(rng.choice([1.0, 1e6, 1e16, 1e300]))
        lam_sign = -1.0 if t % 7 == 0 else 1.0
        A, b, b2, enabled, up, box, inset, sides, ustar, dl = _polish_case(rng, rows, n_fixed, sliver, scale,
                                                                           lam_sign)
        out = np.zeros(3)
        ok = qp._polish_stage2(A, b, b2, enabled, up, box, inset, sides, out, np.zeros(32), dl)
        if lam_sign > 0 and not sliver and scale <= 1e6:  # larger scales round u* out of u_p
            posed[rows] += 1
            found[rows] += bool(ok)
        if not ok:
            continue
        assert np.all(np.isfinite(out)) and np.all(box[:3] <= out) and np.all(out <= box[3:])
        rhs = [Fraction(float(v)) for v in b2]
        for i in rows:
            r = _residual_exact(A[i, :3], 0.0, out)
            assert abs(r - rhs[i]) <= Fraction(B2_ULPS) * (1 + abs(Fraction(float(b[i])))), (t, i, float(r - rhs[i]))
            rhs[i] = r
        z, _ = _exact_optimum(A[:, :3], rhs, up)
        assert z is not None and _rel_err(out, z) <= RTOL, (t, out, z)
    for k in kinds:
        assert found[k] >= 0.9 * posed[k] and posed[k] >= 20, (found, posed)


# ----------------------------------------------------------------------------- the infeasibility certificate
def _random_systems(rng, n):
    """Normalised 9-row systems (rows 0-2 random unit rows, rows 3-8 a random box) with right sides spread around
    the edge of feasibility, half of them with rows 1 and 2 near opposite (the visual-lock band)."""
    from shields.qp.rows import normalized_rows_work

    out = []
    for k in range(n):
        G = rng.normal(size=(3, 3))
        if k % 2:
            G[2] = -G[1] + rng.normal(scale=0.05, size=3)
        half = rng.uniform(0.2, 1.5, 3)
        centre = rng.normal(scale=0.2, size=3)
        box = np.concatenate([centre - half, centre + half])
        rb = rng.normal(scale=1.0, size=3) * np.linalg.norm(G, axis=1)
        A, b, enabled = np.zeros((9, 3)), np.zeros(9), np.zeros(3, dtype=np.bool_)
        normalized_rows_work(G, rb, box, A, b, enabled)
        out.append((A, b, box))
    return out


def test_the_infeasibility_certificate_is_sound_and_finds_the_clear_cases():
    from scipy.optimize import linprog

    from shields.qp import SETS_3, SIZES_3, N_ENUM_IWORK, N_ENUM_WORK, solve_enumerated_work
    from shields.qp.rows import rows_infeasible

    rng = np.random.default_rng(7)
    certified = clear = 0
    F, I = np.empty(N_ENUM_WORK), np.empty(N_ENUM_IWORK, dtype=np.int64)
    z, act = np.empty(3), np.empty(9, dtype=np.bool_)
    for A, b, box in _random_systems(rng, 3000):
        cert = rows_infeasible(A, b, box)
        # the least uniform loosening t of rows 0-2 that makes them feasible in the box (an LP: min t)
        lp = linprog(np.r_[0, 0, 0, 1.0], A_ub=np.c_[-A[:3], -np.ones(3)], b_ub=-b[:3],
                     bounds=list(zip(box[:3], box[3:])) + [(None, None)], method="highs")
        need = lp.fun
        if cert:
            certified += 1
            assert need > 0.0, (A, b, box)  # sound: certified systems are infeasible
            # and the solver's table finds no set there (what the certificate saves it from trying)
            zp = rng.normal(size=3)
            assert not solve_enumerated_work(A, b, zp, SETS_3.shape[0], SETS_3, SIZES_3, F, I, z, act)
        if need > 1e-6:
            clear += 1
            assert cert, (need, A, b, box)  # complete beyond the margin: every clearly infeasible system
    assert certified > 500 and clear > 500, (certified, clear)

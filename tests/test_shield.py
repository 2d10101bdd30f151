"""Tests of the CBF shield's QP (shields.shield.Shield, shields.qp).

What is checked, and against what:

- the "fast" backend (exact active-set enumeration, numba) against the "cvxpy"
  reference (CLARABEL, tightened tolerances) on >= 10,000 hard-feasible random
  states for margin = 0 (the paper's QP) and for the default margin, and on a few
  hundred states where the hard QP is infeasible (status "relaxed");
- the fast backend at margin = 0 against an independent formulation written here:
  the barriers and gradients from docs/errata.md, points 2, 4 and 5 (not the project's code), feasibility
  by a scipy LP, the QP by scipy's SLSQP; with the derived margin, the same solver
  checks on the project's rows (the rows themselves are checked against simulated
  periods in tests/test_margins.py);
- hand-solved cases (expected answers derived in the comments);
- the fallback ladder (optimal / relaxed / fallback), the capture rule, the
  narrower lock half-angle, input validation, the batch API, and invariance
  under theta -> theta + 2 pi k;
- hypothesis property tests over extreme states and actions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog, minimize, nnls

from shields import margins, qp
from shields.shield import Shield, ShieldResult
from slider_gym.config import SliderConfig

CFG = SliderConfig()  # default margin = 1
CFG0 = SliderConfig(margin=0.0)  # exactly the paper's QP
A = CFG.a
TV = CFG.theta_v
TVB = CFG.theta_v_bar
UMAX = np.array(CFG.u_max)
TIGHT_CLARABEL = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "max_iter": 500}
# For the 10,000-state agreement the reference is tightened once more. At 1e-10 clarabel (an
# interior-point method) still stands off an inactive box bound by up to 3.6e-6 when u_policy
# lies within 1e-6 of the bound (u_p = (0.499999, ...), where the exact answer is u_p itself,
# objective 0; clarabel's is 1.3e-11 worse). At 1e-12 all 20,000 states agree to < 1e-7.
# REFERENCE-NUMBERS.md: "tighten clarabel's tolerances rather than loosening the test".
TIGHTER_CLARABEL = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12, "max_iter": 500}
STATUSES = ("optimal", "relaxed", "fallback")


# ----------------------------------------------------------------- independent helpers
def _wrap(x):
    """Wrap onto [-pi, pi), written here (not the project's wrap)."""
    return np.mod(np.asarray(x, dtype=float) + np.pi, 2 * np.pi) - np.pi


def _paper_rows(state, a=A, theta_v=TV, k=(1.0, 1.0, 1.0)):
    """The paper's rows ``grad h_i . u >= -k_i h_i`` from docs/errata.md, independently of shields.*.

    h1 = r^4 + 4 a r_x r^2 - 4 a^2 r_y^2, corrected gradient (docs/errata.md, point 2);
    h2 = theta_v + wrap(psi - theta), h3 = theta_v - wrap(psi - theta),
    psi = atan2(-r_y, -r_x), so d psi / d r = (-r_y, r_x) / r^2 and d/d theta = -1 (h2).
    Returns (G (3, 3), b (3,), h (3,)).
    """
    rx, ry, th = float(state[0]), float(state[1]), float(state[2])
    r2 = rx * rx + ry * ry
    h1 = r2 * r2 + 4 * a * rx * r2 - 4 * a * a * ry * ry
    g1 = np.array([4 * r2 * rx + 4 * a * r2 + 8 * a * rx * rx, 4 * r2 * ry + 8 * a * rx * ry - 8 * a * a * ry, 0.0])
    e = float(_wrap(math.atan2(-ry, -rx) - th))
    h2, h3 = theta_v + e, theta_v - e
    g2 = np.array([-ry / r2, rx / r2, -1.0])
    G = np.stack([g1, g2, -g2])
    h = np.array([h1, h2, h3])
    return G, -np.asarray(k) * h, h


def test_paper_rows_helper_matches_finite_differences():
    """Self-check of the independent helper: its gradients are the derivatives of its h."""
    rng = np.random.default_rng(11)
    for _ in range(50):
        r = rng.uniform(0.3, 3.0)
        phi = rng.uniform(-np.pi, np.pi)
        x = np.array([r * np.cos(phi), r * np.sin(phi), rng.uniform(-np.pi, np.pi)])
        G, _, h = _paper_rows(x)
        if np.pi - abs(_wrap(math.atan2(-x[1], -x[0]) - x[2])) < 1e-3:
            continue
        for j in range(3):
            d = np.zeros(3)
            d[j] = 1e-6
            fd = (_paper_rows(x + d)[2] - _paper_rows(x - d)[2]) / 2e-6
            np.testing.assert_allclose(fd, G[:, j], rtol=1e-6, atol=1e-6)


def _project_rows(cfg, state, theta_v=None, mode=qp.KEEPOUT):
    """The project's QP rows at ``state`` (shields.qp.mode_rows): (G, rb, h, box, capture radius reached)."""
    tv = cfg.theta_v if theta_v is None else theta_v
    x = np.asarray(state, dtype=np.float64)
    G, rb, box, hv, bv, dh, db, ok = qp.mode_rows(mode, x, margins.NO_PORT, tv, margins.shield_params(cfg))
    assert np.array_equal(box[:3], -box[3:])  # a fixed port: the box is symmetric
    return G, rb, hv, box[3:].copy(), bool(x[0] ** 2 + x[1] ** 2 <= cfg.capture ** 2)


def _h1(rx, ry, a=A):
    r2 = rx * rx + ry * ry
    return r2 * r2 + 4 * a * rx * r2 - 4 * a * a * ry * ry


def _random_states(rng, n, vmax=0.3, wmax=0.3, outside=True):
    """Positions uniform in [-3, 3]^2 (outside the cardioid if ``outside``), theta uniform, body velocities."""
    out = []
    while sum(len(o) for o in out) < n:
        p = rng.uniform(-3, 3, (2 * n, 2))
        keep = _h1(p[:, 0], p[:, 1]) > 0 if outside else np.ones(2 * n, bool)
        p = p[keep]
        m = len(p)
        th = rng.uniform(-np.pi, np.pi, m)
        v = np.column_stack([rng.uniform(-vmax, vmax, (m, 2)), rng.uniform(-wmax, wmax, m)])
        out.append(np.column_stack([p, th, v]))
    return np.concatenate(out)[:n]


# ----------------------------------------------------------------- fast vs cvxpy
def test_clarabel_option_names_are_real():
    """The tightened options are accepted by cvxpy's CLARABEL interface (a typo would raise)."""
    ref = Shield(CFG0, "cvxpy", solver_options=TIGHT_CLARABEL)
    res = ref.project([2.0, 0.3, math.pi, 0, 0, 0], [-0.6, 0.2, 0.4])
    assert res.status == "optimal"
    bogus = Shield(CFG0, "cvxpy", solver_options={"tol_gap_absolutely": 1e-10})
    with pytest.raises(Exception, match="unrecognized"):
        bogus.project([2.0, 0.3, math.pi, 0, 0, 0], [-0.6, 0.2, 0.4])


@pytest.mark.slow
@pytest.mark.parametrize("cfg", [CFG0, CFG], ids=["margin0_paper", "default_margin"])
def test_fast_agrees_with_cvxpy_on_10000_feasible_states(cfg):
    rng = np.random.default_rng(20220913 + int(cfg.margin))
    n_want = 10_000
    fast = Shield(cfg, "fast")
    ref = Shield(cfg, "cvxpy", solver_options=TIGHTER_CLARABEL)
    # About 30% of uniform states are hard-feasible (docs/errata.md, point 8): sample plenty.
    states = _random_states(rng, 40_000)
    ups = rng.uniform(-0.6, 0.6, (len(states), 3))
    batch = fast.project_batch(states, ups)
    idx = np.flatnonzero(batch.status == qp.OPTIMAL)
    assert len(idx) >= n_want
    idx = idx[:n_want]

    max_diff, bad_status, bad_active, n_intervened = 0.0, [], [], 0
    for i in idx:
        f = fast.project(states[i], ups[i])
        c = ref.project(states[i], ups[i])
        max_diff = max(max_diff, float(np.max(np.abs(f.u - c.u))))
        if c.status != f.status:
            bad_status.append(i)
        if not np.array_equal(c.active, f.active):
            bad_active.append(i)
        n_intervened += f.intervened
    assert max_diff <= 1e-6, max_diff
    assert not bad_status, [(states[i], ups[i]) for i in bad_status[:3]]
    assert not bad_active, [(states[i], ups[i]) for i in bad_active[:3]]
    assert n_intervened > 0.5 * n_want  # the comparison is not trivial: most actions were changed


@pytest.mark.slow
@pytest.mark.parametrize("cfg", [CFG0, CFG], ids=["margin0_paper", "default_margin"])
def test_fast_agrees_with_cvxpy_on_relaxed_states(cfg):
    rng = np.random.default_rng(77 + int(cfg.margin))
    fast = Shield(cfg, "fast")
    ref = Shield(cfg, "cvxpy", solver_options=TIGHT_CLARABEL)
    states = _random_states(rng, 2000)
    ups = rng.uniform(-0.6, 0.6, (len(states), 3))
    batch = fast.project_batch(states, ups)
    idx = np.flatnonzero(batch.status == qp.RELAXED)[:300]
    assert len(idx) == 300
    for i in idx:
        f = fast.project(states[i], ups[i])
        c = ref.project(states[i], ups[i])
        assert c.status == f.status == "relaxed"
        np.testing.assert_allclose(f.u, c.u, rtol=0, atol=1e-6)
        # a row either backend calls active holds with equality (to 1e-6) at the other's answer too: the
        # relaxed answer sits at box corners, where a row can be weakly active (in one active set, not the other)
        G, rb, _, _, _ = _project_rows(cfg, states[i])
        nrm = np.linalg.norm(G, axis=1)
        for j in range(3):
            if f.active[j] != c.active[j] and np.isfinite(rb[j]):
                assert abs(G[j] @ c.u - rb[j] + c.slack[j]) <= 1e-6 * nrm[j] and abs(
                    G[j] @ f.u - rb[j] + f.slack[j]) <= 1e-6 * nrm[j], (j, f.active, c.active)
        assert f.slack[1] + f.slack[2] > 0  # relaxed means a lock row is violated


# ----------------------------------------------------------------- independent paper QP
def _strict_feasibility(Gs, bs, boxes=None):
    """For each QP, max t s.t. (G_i/|G_i|) u >= b_i/|G_i| + t, |u| <= box (t <= 1): one sparse LP.

    t > 0: strictly feasible; t < 0: infeasible. The LPs are independent blocks of
    one LP (variables (u, t) per state), so the sum of the t's is maximised per block.
    ``boxes`` (n, 3): each problem's box half-widths (default U).
    """
    n = len(Gs)
    boxes = np.tile(UMAX, (n, 1)) if boxes is None else np.asarray(boxes)
    nrm = np.linalg.norm(Gs, axis=2)
    # returns (t, u): the margin and a point achieving it
    An = Gs / nrm[..., None]
    blocks = [np.column_stack([-An[i], np.ones(3)]) for i in range(n)]  # -A u + t <= -b
    A_ub = sp.block_diag(blocks, format="csr")
    b_ub = (-bs / nrm).reshape(-1)
    c = np.tile([0.0, 0.0, 0.0, -1.0], n)
    bounds = [bd for i in range(n) for bd in ((-boxes[i, 0], boxes[i, 0]), (-boxes[i, 1], boxes[i, 1]),
                                             (-boxes[i, 2], boxes[i, 2]), (None, 1.0))]
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs")
    assert res.status == 0, res.message
    z = res.x.reshape(n, 4)
    return z[:, 3], z[:, :3]


def _slsqp_qp(G, b, up, x0, umax=UMAX):
    """min 0.5 |u - up|^2 s.t. G u >= b (rows scaled to unit norm: same set), box; SLSQP from x0."""
    nrm = np.linalg.norm(G, axis=1)
    Gn, bn = G / nrm[:, None], b / nrm
    cons = [{"type": "ineq", "fun": (lambda u, g=Gn[i], bb=bn[i]: g @ u - bb), "jac": (lambda u, g=Gn[i]: g)}
            for i in range(3)]
    for start in (x0, np.clip(up, -umax, umax)):
        res = minimize(lambda u: 0.5 * np.sum((u - up) ** 2), start, jac=lambda u: u - up,
                       method="SLSQP", bounds=list(zip(-umax, umax)), constraints=cons,
                       options={"ftol": 1e-14, "maxiter": 500})
        if res.success:
            return res.x
    raise AssertionError(f"SLSQP failed: {res.message}")


def _kkt_residual(G, b, up, u, umax=UMAX, act_tol=1e-9):
    """Certificate of optimality of ``u``, independent of the project: with the constraints active
    at ``u`` (unit rows), the smallest |u - up - A_act^T lam| over lam >= 0 (scipy's NNLS).
    Zero (to round-off) iff u satisfies the KKT conditions of the strictly convex QP."""
    nrm = np.linalg.norm(G, axis=1)
    rows = np.vstack([G / nrm[:, None], np.eye(3), -np.eye(3)])
    rhs = np.concatenate([b / nrm, -umax, -umax])
    resid = rows @ u - rhs
    assert np.all(resid >= -act_tol), resid
    act = resid <= act_tol
    if not act.any():
        return float(np.linalg.norm(u - up))
    _, rnorm = nnls(rows[act].T, u - up)
    return float(rnorm)


@pytest.mark.slow
@pytest.mark.parametrize("cfg", [CFG0, CFG], ids=["margin0_paper", "default_margin"])
def test_fast_matches_independent_scipy_formulation(cfg):
    """margin = 0: the paper's QP with rows from docs/errata.md, written here; default margin: the project's
    derived rows and its state-dependent box, solved here by scipy (the rows are checked against
    simulated periods in tests/test_margins.py)."""
    rng = np.random.default_rng(2209_06618 + int(cfg.margin))
    fast = Shield(cfg, "fast")
    n_want = 2000
    # Positions anywhere in [-3, 3]^2 (the keep-out included) with r > capture; half the
    # headings near the port's bearing so that enough of the QPs are feasible.
    n = 4000
    p = rng.uniform(-3, 3, (n, 2))
    th = rng.uniform(-np.pi, np.pi, n)
    psi = np.arctan2(-p[:, 1], -p[:, 0])
    th = np.where(rng.random(n) < 0.5, psi + rng.normal(0, 0.3, n), th)
    v = rng.uniform(-0.3, 0.3, (n, 3))  # irrelevant at margin = 0 (no lag compensation)
    states = np.column_stack([p, th, v])
    ups = rng.uniform(-0.6, 0.6, (n, 3))
    keep = np.hypot(states[:, 0], states[:, 1]) > cfg.capture + 1e-9
    states, ups = states[keep], ups[keep]
    if cfg.margin == 0:
        rows = [_paper_rows(s_) for s_ in states]
        boxes = np.tile(UMAX, (len(states), 1))
    else:
        pr = [_project_rows(cfg, s_) for s_ in states]
        rows = [(r_[0], r_[1]) for r_ in pr]
        boxes = np.stack([r_[3] for r_ in pr])
    Gs = np.stack([r_[0] for r_ in rows])
    bs = np.stack([r_[1] for r_ in rows])
    t, u_feas = _strict_feasibility(Gs, bs, boxes)

    feas = np.flatnonzero(t > 1e-6)
    infeas = np.flatnonzero(t < -1e-6)
    assert len(feas) >= n_want and len(infeas) > 500
    batch = fast.project_batch(states, ups)
    # Classification: the fast backend is on the "optimal" rung exactly when the QP is feasible.
    assert np.all(batch.status[feas] == qp.OPTIMAL)
    assert np.all(batch.status[infeas] != qp.OPTIMAL)

    max_diff, n_changed = 0.0, 0
    for i in feas[:n_want]:
        u_ref = _slsqp_qp(Gs[i], bs[i], ups[i], x0=u_feas[i], umax=boxes[i])  # start strictly feasible
        # certify the reference too: feasible in the unnormalised rows
        assert np.all(Gs[i] @ u_ref >= bs[i] - 1e-9 * np.linalg.norm(Gs[i], axis=1))
        max_diff = max(max_diff, float(np.max(np.abs(u_ref - batch.u[i]))))
        # and the shield's answer is feasible in the rows
        assert np.all(Gs[i] @ batch.u[i] >= bs[i] - 1e-9 * np.linalg.norm(Gs[i], axis=1))
        assert np.all(np.abs(batch.u[i]) <= boxes[i])
        n_changed += bool(np.any(batch.u[i] != ups[i]))
        assert _kkt_residual(Gs[i], bs[i], ups[i], batch.u[i], umax=boxes[i]) <= 1e-9
    assert max_diff <= 1e-6, max_diff
    assert n_changed > n_want // 2  # most of the 2000 answers are real projections, not u_p itself


# ----------------------------------------------------------------- hand-solved cases
@pytest.mark.parametrize("cfg", [CFG0, CFG], ids=["margin0", "default_margin"])
def test_hand_a_safe_action_passes_unchanged(cfg):
    # State (2, 0, pi, 0, 0, 0): facing the port (psi = atan2(0, -2) = pi, e = 0).
    # h1 = 16 + 4*0.75*2*4 = 40; grad h1 = (4*4*2 + 4*0.75*4 + 8*0.75*4, 0, 0) = (68, 0, 0).
    # Cardioid row, normalised: u_x >= -40/68 + m = -0.588 + m   (m <= 0.0036)
    # Lock rows: grad h2 = (0, 1/2, -1): |u_y/2 - w| <= theta_v/|g| - m = 0.187 - m.
    # u_p = (-0.1, 0.05, 0.02) satisfies all with room: returned bit for bit.
    shield = Shield(cfg)
    up = np.array([-0.1, 0.05, 0.02])
    res = shield.project([2.0, 0.0, math.pi, 0.0, 0.0, 0.0], up.copy())
    assert res.status == "optimal"
    assert res.u.tobytes() == up.tobytes()
    assert res.intervened is False
    assert res.correction == 0.0
    assert not res.active.any()
    np.testing.assert_array_equal(res.slack, 0.0)
    np.testing.assert_allclose(res.h, [40.0, TV, TV], rtol=1e-15, atol=1e-15)


def test_hand_b_push_into_keepout_is_cut_to_the_boundary_near_boundary():
    # State (0, 1.6, -pi/2, 0, 0, 0), margin = 0, facing the port (psi = atan2(-1.6, 0) = -pi/2).
    # r^2 = 2.56; h1 = 2.56^2 - 4*0.5625*2.56 = 6.5536 - 5.76 = 0.7936 > 0 (just outside).
    # grad h1 = (4 a r^2, 4 r^2 r_y - 8 a^2 r_y, 0) = (7.68, 16.384 - 7.2, 0) = (7.68, 9.184, 0).
    # u_p = -0.4 grad h1 / |grad h1| points straight into the keep-out. Its projection onto
    # g.u >= b = -h1 is u_p + ((b - g.u_p)/|g|^2) g = -(h1/|g|^2) g = (-0.04252, -0.05085, 0).
    # The lock rows, grad h2 = (-r_y/r^2, 0, -1) = (-0.625, 0, -1): |0.625 u_x + w| = 0.027 < theta_v,
    # and the box are inactive there, so this is the QP's answer.
    state = np.array([0.0, 1.6, -math.pi / 2, 0.0, 0.0, 0.0])
    g = np.array([7.68, 9.184, 0.0])
    h1 = 0.7936
    G, b, h = _paper_rows(state)
    np.testing.assert_allclose(G[0], g, rtol=1e-12)
    np.testing.assert_allclose(h[0], h1, rtol=1e-12)
    up = -0.4 * g / np.linalg.norm(g)
    expected = up + max(0.0, (-h1 - g @ up) / (g @ g)) * g
    np.testing.assert_allclose(expected, -h1 / (g @ g) * g, atol=1e-15)
    np.testing.assert_allclose(expected, [-0.042523, -0.050852, 0.0], atol=1e-6)

    res = Shield(CFG0).project(state, up)
    assert res.status == "optimal" and res.intervened
    assert abs(G[0] @ res.u - (-1.0 * h1)) <= 1e-9
    np.testing.assert_allclose(res.u, expected, atol=1e-12)
    np.testing.assert_array_equal(res.active, [True, False, False])
    np.testing.assert_allclose(res.correction, np.linalg.norm(expected - up), rtol=1e-12)


def test_hand_b_on_the_boundary_only_the_normal_component_is_removed():
    # State (0, 1.5, -pi/2, 0, 0, 0): on the cardioid r = 2a(1 - cos(pi/2)) = 1.5 exactly.
    # h1 = 1.5^4 - 4*0.5625*2.25 = 5.0625 - 5.0625 = 0 (exact in floating point).
    # grad h1 = (4 a r^2, 4 r^2 r_y - 8 a^2 r_y, 0) = (6.75, 13.5 - 6.75, 0) = (6.75, 6.75, 0).
    # Row: 6.75 (u_x + u_y) >= 0. u_p = (-0.3, -0.1, 0) has g.u_p = -2.7 (into the keep-out);
    # projection: u_p + (2.7 / (2 * 6.75^2)) (6.75, 6.75, 0) = u_p + (0.2, 0.2, 0) = (-0.1, 0.1, 0).
    # Lock rows: grad h2 = (-1.5/2.25, 0, -1) = (-2/3, 0, -1): |2/3 u_x + w| = 0.067 < theta_v. Box inactive.
    state = np.array([0.0, 1.5, -math.pi / 2, 0.0, 0.0, 0.0])
    up = np.array([-0.3, -0.1, 0.0])
    G, b, h = _paper_rows(state)
    assert h[0] == 0.0
    np.testing.assert_array_equal(G[0], [6.75, 6.75, 0.0])
    res = Shield(CFG0).project(state, up)
    assert res.status == "optimal"
    np.testing.assert_allclose(res.u, [-0.1, 0.1, 0.0], atol=1e-12)
    assert abs(G[0] @ res.u) <= 1e-9
    np.testing.assert_array_equal(res.active, [True, False, False])


def test_hand_c_cardioid_and_lock_rows_active_together():
    # Same boundary state (0, 1.5, -pi/2), margin = 0. Rows (normalised):
    #   R1: u_x + u_y >= 0;   R2: -(2/3) u_x - w >= -theta_v;   R3: (2/3) u_x + w >= -theta_v.
    # u_p = (0.4, -0.6, 0): R1 alone gives (0.5, -0.5, 0), but then (2/3) 0.5 = 0.333 > theta_v
    # violates R2. With R1 and R2 active, u = u_p + A^T lam with (A A^T) lam = b - A u_p, where
    # A = [[1, 1, 0], [-2/3, 0, -1]], b = [0, -theta_v]:
    #   A A^T = [[2, -2/3], [-2/3, 13/9]],  b - A u_p = [0.2, -theta_v + 4/15].
    # Both multipliers come out positive (checked below), the point lies in the box and R3
    # holds, so by KKT it is the optimum.
    state = np.array([0.0, 1.5, -math.pi / 2, 0.0, 0.0, 0.0])
    up = np.array([0.4, -0.6, 0.0])
    Aa = np.array([[1.0, 1.0, 0.0], [-2.0 / 3.0, 0.0, -1.0]])
    bb = np.array([0.0, -TV])
    lam = np.linalg.solve(Aa @ Aa.T, bb - Aa @ up)
    expected = up + Aa.T @ lam
    assert np.all(lam > 0)
    assert np.all(np.abs(expected) <= 0.5)
    assert (2 / 3) * expected[0] + expected[2] >= -TV  # R3 inactive
    res = Shield(CFG0).project(state, up)
    assert res.status == "optimal"
    np.testing.assert_allclose(res.u, expected, atol=1e-12)
    np.testing.assert_array_equal(res.active, [True, True, False])


def test_hand_c_lock_row_with_a_box_bound():
    # State (2, 0, pi, 0, 0, 0), margin = 0: grad h1 = (68, 0, 0), h1 = 40; grad h2 = (0, 1/2, -1), h2 = h3 = theta_v.
    # u_p = (-0.6, 0, 0.4): the box makes u_x = -0.5 (cardioid row u_x >= -40/68 = -0.588 inactive).
    # R2: u_y/2 - w >= -theta_v is violated (-0.4). Project (u_y, w) onto u_y/2 - w = -theta_v:
    # normal (1/2, -1), |n|^2 = 5/4, step c = (0.4 - theta_v) / (5/4):
    #   u_y = c/2, w = 0.4 - c.  Multiplier of R2 (c > 0) and of u_x >= -0.5 (0.1) are positive.
    up = np.array([-0.6, 0.0, 0.4])
    c = (0.4 - TV) / 1.25
    expected = np.array([-0.5, 0.5 * c, 0.4 - c])
    res = Shield(CFG0).project([2.0, 0.0, math.pi, 0.0, 0.0, 0.0], up)
    assert res.status == "optimal"
    np.testing.assert_allclose(res.u, expected, atol=1e-12)
    assert res.u[0] == -0.5
    np.testing.assert_array_equal(res.active, [False, True, False])
    np.testing.assert_allclose(res.correction, math.sqrt(0.01 + 1.25 * c * c), rtol=1e-12)


def test_minimal_invasiveness_default_margin_far_from_boundaries():
    """Far from the cardioid, port centred in view: every moderate action passes unchanged, bit for bit.

    At (3, 0, pi) the normalised cardioid row is u_x >= -162/189 + m = -0.85 and the lock slab is
    |u_y/3 - w| <= 0.199 - m; small body velocities move the lag-compensated point by <= 1 cm.
    """
    rng = np.random.default_rng(5)
    shield = Shield(CFG)
    for _ in range(500):
        state = np.array([3.0 + rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 0.0,
                          *rng.uniform(-0.1, 0.1, 2), rng.uniform(-0.05, 0.05)])
        state[2] = math.atan2(-state[1], -state[0])  # port centred in view
        up = rng.uniform(-0.1, 0.1, 3)
        res = shield.project(state, up)
        assert res.status == "optimal"
        assert res.u.tobytes() == up.tobytes()
        assert not res.intervened and res.correction == 0.0 and not res.active.any()


# ----------------------------------------------------------------- input validation
GOOD_X = [2.0, 0.0, math.pi, 0.0, 0.0, 0.0]
GOOD_U = [-0.1, 0.0, 0.0]


@pytest.mark.parametrize("backend", ["fast", "cvxpy"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", ["state", "action"])
def test_nonfinite_inputs_raise(backend, bad, where):
    shield = Shield(CFG, backend)
    x, u = list(GOOD_X), list(GOOD_U)
    (x if where == "state" else u)[1] = bad
    with pytest.raises(ValueError, match="finite"):
        shield.project(x, u)


@pytest.mark.parametrize("x, u", [
    ([2.0, 0.0, math.pi, 0.0, 0.0], GOOD_U),
    (GOOD_X + [0.0], GOOD_U),
    ([GOOD_X], GOOD_U),
    (GOOD_X, [0.1, 0.0]),
    (GOOD_X, [[0.1, 0.0, 0.0]]),
    (GOOD_X, 0.1),
    ("abc", GOOD_U),
    (GOOD_X, [0.1, None, "x"]),
])
def test_wrong_shapes_raise(x, u):
    with pytest.raises(ValueError):
        Shield(CFG).project(x, u)


def test_backend_and_options_validation():
    with pytest.raises(ValueError, match="backend"):
        Shield(CFG, "osqp")
    with pytest.raises(ValueError, match="backend"):
        Shield(CFG, "FAST")
    with pytest.raises(ValueError, match="solver_options"):
        Shield(CFG, "fast", solver_options={"tol_feas": 1e-10})
    with pytest.raises(TypeError):
        Shield({"margin": 0.0})


@pytest.mark.parametrize("tv", [np.nan, np.inf])
def test_nonfinite_theta_v_raises(tv):
    # Port far out of view: with any real half-angle the lock rows bind (status 'relaxed').
    x = [2.0, 0.0, math.pi + 2.5, 0.0, 0.0, 0.0]
    assert Shield(CFG).project(x, [0.0, 0.0, 0.5]).status == "relaxed"
    with pytest.raises(ValueError):
        Shield(CFG).project(x, [0.0, 0.0, 0.5], theta_v=tv)


def test_result_arrays_are_copies_of_the_inputs():
    u = np.array([-0.1, 0.0, 0.0])
    res = Shield(CFG).project(np.array(GOOD_X), u)
    u[0] = 0.4
    assert res.u_policy[0] == -0.1



def test_the_result_is_one_read_only_record_with_every_field_of_the_batch():
    """Shield.project's result (fields read from the one buffer the compiled call fills) has, field by field, what
    project_batch reports for the same state; it cannot be assigned to; replace, pickle and the explicit
    constructor give the same fields; a bad status, mode, shape or memory is an error naming it."""
    import pickle

    shield = Shield(CFG)
    rng = np.random.default_rng(7)
    states = _random_states(rng, 300, vmax=1.0, wmax=1.0, outside=False)
    states[:40, :2] = rng.uniform(-0.04, 0.04, (40, 2))  # some in the capture disk
    ups = rng.uniform(-1.0, 1.0, (300, 3))
    memories = rng.integers(0, qp.MEM_ALL + 1, 300)
    batch = shield.project_batch(states, ups, theta_v="auto", memory=memories)
    seen = set()
    fields = ("u", "u_policy", "status", "h", "active", "slack", "in_capture", "theta_v", "mode", "b",
              "lock_certified", "memory")
    for i in range(300):
        one = shield.project(states[i], ups[i], theta_v="auto", memory=int(memories[i]))
        row = batch[i]
        seen.add((one.status, one.mode, one.lock_certified, bool(one.active.any())))
        for copy in (row, pickle.loads(pickle.dumps(one)), one.replace(), ShieldResult(
                **{k: getattr(one, k) for k in fields})):
            for k in fields:
                a, b = getattr(one, k), getattr(copy, k)
                assert type(a) is type(b) and np.array_equal(a, b), (i, k, a, b)
        assert one.active.dtype == np.bool_ and one.memory == int(batch.memory[i])
        assert one.correction == float(np.linalg.norm(one.u - one.u_policy))
    # every status and mode, certified or not, with and without active rows, was compared
    assert {s for s, *_ in seen} == {"optimal", "relaxed", "fallback"} and {m for _, m, *_ in seen} == {
        "keepout", "capture"}
    assert {c for *_, c, _ in seen} == {True, False} and {a for *_, a in seen} == {True, False}
    for k in fields:
        with pytest.raises(AttributeError):
            setattr(one, k, getattr(one, k))
    moved = one.replace(u=one.u + 1.0, status="fallback")
    assert np.array_equal(moved.u, one.u + 1.0) and moved.status == "fallback"
    assert np.array_equal(moved.h, one.h) and moved.memory == one.memory
    good = {k: getattr(one, k) for k in fields}
    for bad, match in (({"status": "ok"}, "status"), ({"mode": "dock"}, "mode"), ({"u": np.zeros(2)}, "u must"),
                       ({"in_capture": not one.in_capture}, "in_capture"), ({"memory": 0.5}, "memory")):
        with pytest.raises(ValueError, match=match):
            ShieldResult(**{**good, **bad})
    with pytest.raises(TypeError, match="no fields"):
        one.replace(U=1)
    for bad in (-1, qp.MEM_ALL + 1, 1.0, True, "3"):
        with pytest.raises(ValueError, match="memory"):
            shield.project(states[0], ups[0], memory=bad)
    for bad, match in ((memories.astype(float), "integer array"), (memories[:-1], "shape"),
                       (np.where(np.arange(300) == 7, qp.MEM_ALL + 1, memories), "entry 7")):
        with pytest.raises(ValueError, match=match):
            shield.project_batch(states, ups, memory=bad)

# ----------------------------------------------------------------- property tests
def _scaled_row_norms(G):
    m = np.max(np.abs(G), axis=1, keepdims=True)
    safe = np.where(m > 0, m, 1.0)
    return np.where(m[:, 0] > 0, m[:, 0] * np.linalg.norm(G / safe, axis=1), 0.0)


# Tiny positions (down to subnormals) and exactly 0 are included: the gradient norm is
# computed without underflow (see test_cardioid_row_kept_when_gradient_norm_underflows).
_coord = st.one_of(
    st.floats(-1e3, 1e3, allow_nan=False),
    st.floats(-4.0, 4.0, allow_nan=False),
    st.floats(-1e-6, 1e-6, allow_nan=False),
    st.just(0.0),
    st.sampled_from([1e-70, -1e-70, 0.05, -0.05, 3.0, -3.0]),
)
_theta = st.one_of(
    st.floats(-math.pi, math.pi, allow_nan=False),
    st.floats(-1e6, 1e6, allow_nan=False),
    st.builds(lambda t, k: t + 2 * math.pi * k, st.floats(-math.pi, math.pi), st.integers(-10**6, 10**6)),
)
_vel = st.floats(-5.0, 5.0, allow_nan=False)  # enters the lag-compensated point
_act = st.floats(-10.0, 10.0, allow_nan=False)

SHIELDS = {m: Shield(SliderConfig(margin=m)) for m in (0.0, 1.0, 2.5)}  # 3.0 leaves no feasible action near the port


@settings(max_examples=300, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(x=st.tuples(_coord, _coord, _theta, _vel, _vel, _vel), u=st.tuples(_act, _act, _act),
       margin=st.sampled_from(sorted(SHIELDS)), tv=st.sampled_from([TV, TVB]))
def test_property_output_is_safe_and_well_formed(x, u, margin, tv):
    shield = SHIELDS[margin]
    cfg = shield.config
    res = shield.project(x, u, theta_v=tv)
    assert np.all(np.isfinite(res.u))
    assert np.all(np.abs(res.u) <= UMAX)  # exactly within U, no tolerance
    assert res.status in STATUSES
    assert res.active.dtype == np.bool_ and res.active.shape == (3,)
    assert res.slack.shape == (3,) and np.all(res.slack >= 0)
    assert res.theta_v == tv

    xa = np.array(x, dtype=float)
    mode = qp.CAPTURE if res.mode == "capture" and cfg.margin > 0 else qp.KEEPOUT
    G, rb, h, box, cap = _project_rows(cfg, xa, tv, mode)
    assert res.mode in ("keepout", "capture")
    if cfg.margin == 0:
        assert res.in_capture == cap  # the paper's rows with the lock rows off inside the capture radius
    else:
        assert res.in_capture == (res.mode == "capture")
        assert not res.in_capture or cap or math.hypot(*xa[:2]) <= cfg.capture + cfg.uncertainty.position_error
    assert np.all(np.abs(res.u) <= box)  # within the mode's box (the port speed limit), exactly
    _, _, h_k, _, _ = _project_rows(cfg, xa, tv)
    np.testing.assert_array_equal(res.h, h_k)
    nrm = _scaled_row_norms(G)  # no underflow at subnormal gradients
    lhs = G @ res.u
    # reported slack = max(0, rb - G.u) (round-off below 1e-9 |G_i| counts as 0)
    for i in range(3):
        if rb[i] == -np.inf:  # a row that is off (the capture rule)
            assert res.slack[i] == 0.0 and not res.active[i]
            continue
        expected = max(0.0, rb[i] - lhs[i])
        assert abs(res.slack[i] - expected) <= 2e-9 * nrm[i] + 1e-13 * abs(rb[i]), (i, res.slack, expected)
    if res.status != "fallback":
        assert lhs[0] >= rb[0] - 1e-8 * nrm[0], (lhs[0], rb[0])  # the cardioid (or the capture disk) row holds
        assert res.slack[0] == 0.0
    else:
        assert not res.active.any()
    if res.status == "optimal":
        assert np.all(res.slack == 0.0)
    reach = float(np.abs(G[0]) @ box)
    outside = cfg.margin == 0 or math.hypot(*xa[:2]) > cfg.capture + cfg.uncertainty.position_error
    if outside and nrm[0] > 0 and reach >= rb[0] + 1e-6 * nrm[0]:
        assert res.status != "fallback", (reach, rb[0])


def test_cardioid_row_kept_when_gradient_norm_underflows():
    # r = (0, -3.5e-266): grad h1 = (4 a r^2, -8 a^2 r_y, 0) = (0, 1.57e-265, 0) != 0, h1 = -4 a^2 r_y^2 < 0
    # (inside the keep-out, below the cusp). The row grad h1 . u >= -k1 h1 > 0 needs u_y >= 0.
    state = [0.0, -3.497540325074907e-266, 0.0, 0.0, 0.0, 0.0]
    G, rb, h, _, cap = _project_rows(CFG0, state)
    assert G[0, 1] > 0 and rb[0] >= 0
    res = Shield(CFG0).project(state, [0.0, -1.0, 0.0])
    assert res.status != "fallback"
    assert G[0] @ res.u >= rb[0]  # fails: u = (0, -0.5, 0)


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(x=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-math.pi, math.pi), _vel, _vel, _vel),
       u=st.tuples(_act, _act, _act), k=st.integers(-1000, 1000), margin=st.sampled_from([0.0, 1.0]))
def test_property_theta_periodicity(x, u, k, margin):
    shield = SHIELDS[margin]
    x = np.array(x)
    G, rb, h, _, cap = _project_rows(shield.config, x)
    e = h[1] - TV
    if math.pi - abs(e) < 1e-6:
        return  # on the wrap cut of the bearing error the rows flip sides discontinuously
    r0 = shield.project(x, u)
    x2 = x.copy()
    x2[2] += 2 * math.pi * k
    r1 = shield.project(x2, u)
    assert r1.status == r0.status and r1.mode == r0.mode
    mode = qp.CAPTURE if r0.mode == "capture" and margin > 0 else qp.KEEPOUT
    Gm, _, _, box, _ = _project_rows(shield.config, x, mode=mode)
    g = Gm[0]
    if r0.status == "fallback" and np.min(np.abs(g[:2])) <= 1e-9 * np.linalg.norm(g):
        # sign(grad h1) ties: see test_fallback_is_invariant_under_2pi_on_the_symmetry_axis.
        # Both answers still maximise row 0 (the cardioid's, or the capture disk's) over the box (to round-off).
        best = np.abs(g) @ box
        assert g @ r1.u >= best - 1e-9 * np.linalg.norm(g) and g @ r0.u >= best - 1e-9 * np.linalg.norm(g)
        return
    if r0.status == "relaxed":
        # A relaxed answer is fixed by its rows' values: a component that enters an active lock row only with a
        # tiny coefficient (2e-9 for u_y at r = (1e-8, 2.25)) multiplies the rows' round-off by its inverse. So
        # the rows' values at the two answers, their slacks and their distances to u_policy agree, not u itself.
        nrm = np.linalg.norm(Gm, axis=1)
        np.testing.assert_allclose(Gm @ r1.u, Gm @ r0.u, rtol=0, atol=1e-9 * max(1.0, nrm.max()))
        np.testing.assert_allclose(r1.slack, r0.slack, rtol=0, atol=1e-9)
        scale = max(1.0, float(np.max(np.abs(u))))
        assert abs(np.linalg.norm(r1.u - np.array(u)) - np.linalg.norm(r0.u - np.array(u))) <= 1e-9 * scale
    else:
        np.testing.assert_allclose(r1.u, r0.u, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r1.h, r0.h, rtol=1e-12, atol=1e-9)
    assert r1.status == r0.status and r1.in_capture == r0.in_capture


def test_fallback_is_invariant_under_2pi_on_the_symmetry_axis():
    # Default margin (lag compensation), (-2, 0) deep in the keep-out, body velocity v_x = 1 m/s.
    shield = Shield(CFG)
    r0 = shield.project([-2.0, 0.0, 0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    r1 = shield.project([-2.0, 0.0, 2 * math.pi, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert r0.status == r1.status == "fallback"
    np.testing.assert_allclose(r1.u, r0.u, atol=1e-9)  # (0.5, 0, 0) vs (0.5, 0.5, 0)


def test_theta_periodicity_seeded_sweep():
    rng = np.random.default_rng(8)
    for cfg in (CFG0, CFG):
        shield = Shield(cfg)
        states = _random_states(rng, 1000, vmax=1.0, wmax=1.0)
        ups = rng.uniform(-0.8, 0.8, (1000, 3))
        ks = rng.integers(-50, 51, 1000)
        base = shield.project_batch(states, ups)
        shifted = states.copy()
        shifted[:, 2] += 2 * np.pi * ks
        moved = shield.project_batch(shifted, ups)
        ok = np.pi - np.abs(base.h[:, 1] - base.theta_v) > 1e-6
        assert ok.mean() > 0.99
        np.testing.assert_allclose(moved.u[ok], base.u[ok], rtol=0, atol=1e-9)
        np.testing.assert_array_equal(moved.status[ok], base.status[ok])
        assert len(set(base.status[ok].tolist())) >= 2


# ----------------------------------------------------------------- fallback ladder
@pytest.mark.parametrize("cfg", [CFG0, CFG], ids=["margin0", "default_margin"])
def test_fallback_deep_inside_keepout(cfg):
    # (-1.5, 0.3), zero velocity: r^2 = 2.34, h1 = 5.4756 - 10.53 - 0.2025 = -5.2569;
    # grad h1 = (4*2.34*(-1.5) + 3*2.34 + 6*2.25, 4*2.34*0.3 + 6*(-1.5)*0.3 - 4.5*0.3, 0)
    #         = (6.48, -1.242, 0).
    # Best the box can do: 0.5*(6.48 + 1.242) = 3.861 < k1*|h1| = 5.2569 -> row infeasible -> fallback
    # u = u_max * sign(grad h1) = (0.5, -0.5, 0).
    state = np.array([-1.5, 0.3, 0.7, 0.0, 0.0, 0.0])
    G, rb, h, _, _ = _project_rows(cfg, state)
    np.testing.assert_allclose(h[0], -5.2569, rtol=1e-12)
    np.testing.assert_allclose(G[0], [6.48, -1.242, 0.0], rtol=1e-12)
    assert np.abs(G[0]) @ UMAX < rb[0]
    rng = np.random.default_rng(3)
    shield = Shield(cfg)
    for up in [np.zeros(3), np.array([-0.5, 0.5, 0.3]), *rng.uniform(-2, 2, (50, 3))]:
        res = shield.project(state, up)
        assert res.status == "fallback"
        np.testing.assert_array_equal(res.u, [0.5, -0.5, 0.0])
        assert res.intervened and not np.array_equal(res.u, up)
        assert not res.active.any()
        assert res.slack[0] > 0


@pytest.mark.parametrize("cfg", [CFG0, CFG], ids=["margin0", "default_margin"])
def test_relaxed_port_far_out_of_view(cfg):
    rng = np.random.default_rng(4)
    shield = Shield(cfg)
    n_checked = 0
    for _ in range(300):
        r = rng.uniform(1.0, 3.5)
        phi = rng.uniform(-np.pi, np.pi)
        px, py = r * np.cos(phi), r * np.sin(phi)
        if _h1(px, py) <= 0.05:
            continue
        psi = math.atan2(-py, -px)
        sign = rng.choice([-1.0, 1.0])
        state = np.array([px, py, psi + sign * 2.5, 0.0, 0.0, 0.0])
        up = rng.uniform(-0.6, 0.6, 3)
        res = shield.project(state, up)
        assert res.status == "relaxed"
        G, rb, h, _, cap = _project_rows(cfg, state)
        assert not cap
        nrm = np.linalg.norm(G, axis=1)
        assert G[0] @ res.u >= rb[0] - 1e-9 * nrm[0]  # the cardioid row stays hard
        assert res.slack[0] == 0.0
        e = float(_wrap(psi - state[2]))  # = -sign * 2.5
        # turn towards the port, at the bound
        assert abs(res.u[2] - math.copysign(UMAX[2], e)) <= 1e-12
        violated = 1 if e < 0 else 2  # e < 0: h2 = theta_v + e < 0
        assert h[violated] < 0
        assert res.slack[violated] > 0 and res.slack[3 - violated] == 0.0
        assert res.active[violated]
        n_checked += 1
    assert n_checked > 200


# ----------------------------------------------------------------- capture rule
@pytest.mark.parametrize("cfg", [CFG0, CFG], ids=["margin0", "default_margin"])
def test_capture_region_never_nan(cfg):
    rng = np.random.default_rng(6)
    shield = Shield(cfg)
    cap_r = cfg.capture
    pts = [(0.0, 0.0), (-0.03, 0.0), (-cap_r, 0.0), (cap_r, 0.0), (0.0, cap_r), (1e-300, 0.0), (-5e-324, 0.0)]
    pts += [tuple(cap_r * rng.uniform(0, 1) * np.array([np.cos(p), np.sin(p)]))
            for p in rng.uniform(-np.pi, np.pi, 200)]
    n_capture = 0
    for px, py in pts:
        for th in (0.0, math.pi, 1.0):
            for vel in ([0, 0, 0], rng.uniform(-2, 2, 3)):
                state = np.array([px, py, th, *vel])
                up = rng.uniform(-1, 1, 3)
                res = shield.project(state, up)
                if cfg.margin == 0:
                    assert res.in_capture  # the paper's rows with the lock rows off
                assert res.in_capture == (res.mode == "capture")
                n_capture += res.in_capture
                assert np.all(np.isfinite(res.u)) and np.all(np.isfinite(res.slack))
                assert np.all(np.isfinite(res.h))
                assert np.all(np.abs(res.u) <= UMAX)
                assert res.status in STATUSES
    assert n_capture > 0.5 * 3 * 2 * len(pts)


def test_margin0_drops_the_lock_rows_inside_the_capture_radius_only():
    inside = np.array([0.03, 0.0, math.pi, 0.3, 0.0, 0.0])
    outside = np.array([0.06, 0.0, math.pi, 0.3, 0.0, 0.0])
    G, rb, _, box, cap = _project_rows(CFG0, inside)
    assert cap and rb[1] == rb[2] == -np.inf and np.isfinite(rb[0]) and np.all(box == UMAX)
    G, rb, _, _, cap = _project_rows(CFG0, outside)
    assert not cap and np.all(np.isfinite(rb))


def test_capture_disk_row_holds_a_keepout_state_inside_the_disk():
    # (0, 0.04): inside the capture disk (rho_c = 0.05) beside the funnel, so inside the keep-out
    # (h1 = -4 a^2 y^2 + ... < 0). The keep-out mode's set does not hold it (h1 < 0): only the capture
    # disk's mode does. A push straight out (+y) must be cut so that the disk's row holds.
    state = np.array([0.0, 0.04, -math.pi / 2, 0.0, 0.0, 0.0])
    assert _h1(0.0, 0.04) < 0
    res = Shield(CFG).project(state, [0.0, 0.5, 0.0])
    assert res.mode == "capture" and res.in_capture and res.status == "optimal"
    Gc, rbc, hc, boxc, _ = _project_rows(CFG, state, mode=qp.CAPTURE)
    assert np.isfinite(rbc[0]) and rbc[1] == rbc[2] == -np.inf
    assert Gc[0] @ res.u >= rbc[0] - 1e-12 and res.active[0]
    assert res.u[1] < 0.5 and np.all(np.abs(res.u) <= boxc)  # the outward push is cut, within the capture box
    # the same state's keep-out row asks for more than the keep-out mode's box can give: not a candidate
    Gk, rbk, hk, boxk, _ = _project_rows(CFG, state)
    assert hk[0] < 0


def test_capture_keepout_mode_inside_the_disk_needs_the_lock():
    # (0.04, 0): inside the disk, on the funnel's axis (h1 > 0), facing the port: both modes' sets hold it
    # and the answer is the one closest to u_p; turned away from the port (lock lost), only the disk's does.
    facing = np.array([0.04, 0.0, math.pi, 0.0, 0.0, 0.0])
    away = np.array([0.04, 0.0, math.pi + 1.0, 0.0, 0.0, 0.0])
    shield = Shield(CFG)
    r_face = shield.project(facing, [0.02, 0.0, 0.0])  # backing out along the funnel, slowly
    assert r_face.status == "optimal" and r_face.lock_certified
    r_away = shield.project(away, [0.02, 0.0, 0.0])
    assert r_away.mode == "capture" and not r_away.lock_certified


def test_certificate_memory_lets_the_shield_keep_a_mode_the_estimate_cannot_show():
    # With a declared position error the estimate alone cannot certify a set whose barrier is within the
    # error of zero; the memory from the last period (that mode's rows held) can.
    cfg = SliderConfig(uncertainty={"position_error": 1e-3})
    shield = Shield(cfg)
    state = np.array([0.0, 0.0495, -math.pi / 2, 0.0, 0.0, 0.0])  # at the disk's edge, in the keep-out
    no_memory = shield.project(state, [0.0, 0.0, 0.0])
    with_memory = shield.project(state, [0.0, 0.0, 0.0], memory=qp.MEM_CAPTURE)
    assert no_memory.status == "fallback"
    assert with_memory.mode == "capture" and with_memory.status == "optimal"
    assert with_memory.memory & qp.MEM_CAPTURE


# ----------------------------------------------------------------- lock half-angle
def test_narrow_lock_half_angle_is_used():
    # Port 0.1 rad off the heading: inside theta_v = pi/15 = 0.209, outside theta_v_bar = pi/60 = 0.052.
    # e = wrap(psi - theta) = 0.1 -> with theta_v:  h2 = 0.309, h3 = 0.109;  u = 0 is fine.
    #                         with theta_v_bar: h3 = -0.048 < 0: the row demands turning towards the port.
    state = np.array([2.0, 0.0, math.pi - 0.1, 0.0, 0.0, 0.0])
    shield = Shield(CFG0)
    wide = shield.project(state, [0.0, 0.0, 0.0])
    narrow = shield.project(state, [0.0, 0.0, 0.0], theta_v=TVB)
    assert wide.theta_v == TV and narrow.theta_v == TVB
    np.testing.assert_allclose(wide.h[1:], [TV + 0.1, TV - 0.1], atol=1e-12)
    np.testing.assert_allclose(narrow.h[1:], [TVB + 0.1, TVB - 0.1], atol=1e-12)
    assert not wide.intervened
    assert narrow.intervened and narrow.status == "optimal" and narrow.active[2]
    # row 3: (-dpsi, +1) . u >= -h3 with grad = (0, -1/2, 1): minimal correction of u=0
    g3 = np.array([0.0, -0.5, 1.0])
    np.testing.assert_allclose(narrow.u, (0.1 - TVB) / 1.25 * g3, atol=1e-12)
    assert narrow.u[2] > 0  # turns towards the port (e > 0)
    assert Shield(CFG).project(state, [0.0, 0.0, 0.0]).theta_v == CFG.theta_v


# ----------------------------------------------------------------- batch
def test_project_batch_equals_project_row_by_row():
    rng = np.random.default_rng(12)
    for cfg in (CFG0, CFG):
        shield = Shield(cfg)
        n = 2000
        states = _random_states(rng, n, vmax=2.0, wmax=2.0, outside=False)
        # some deep in the keep-out (fallback), some in the capture radius
        states[:100, :2] = rng.uniform([-2.5, -0.4], [-1.0, 0.4], (100, 2))
        states[100:200, :2] = rng.uniform(-0.04, 0.04, (100, 2))
        states[200, :2] = 0.0
        ups = rng.uniform(-1.0, 1.0, (n, 3))
        tvs = rng.choice([TV, TVB], n) * rng.uniform(0.5, 1.0, n)
        batch = shield.project_batch(states, ups, theta_v=tvs)
        assert len(batch) == n
        assert set(batch.status.tolist()) == {0, 1, 2}
        assert batch.in_capture.any()
        for i in range(n):
            one = shield.project(states[i], ups[i], theta_v=tvs[i])
            assert one.u.tobytes() == batch.u[i].tobytes()
            assert qp.STATUS_NAMES[batch.status[i]] == one.status
            np.testing.assert_array_equal(batch.active[i], one.active)
            np.testing.assert_array_equal(batch.slack[i], one.slack)
            np.testing.assert_array_equal(batch.h[i], one.h)
            assert batch.in_capture[i] == one.in_capture
            assert batch.theta_v[i] == one.theta_v
            row = batch[i]
            assert row.status == one.status and row.u.tobytes() == one.u.tobytes()
        np.testing.assert_array_equal(batch.intervened, np.any(batch.u != ups, axis=1))
        np.testing.assert_allclose(batch.correction, np.linalg.norm(batch.u - ups, axis=1))
        # scalar theta_v broadcasts
        b2 = shield.project_batch(states[:50], ups[:50], theta_v=TVB)
        for i in range(50):
            assert b2.u[i].tobytes() == shield.project(states[i], ups[i], theta_v=TVB).u.tobytes()


def test_project_batch_in_parallel_equals_the_serial_batch():
    """qp.project_batch_parallel (prange) gives the serial batch's answers, bit for bit, with ports too."""
    rng = np.random.default_rng(5)
    for cfg in (CFG0, CFG, CFG.replace(station_motion="random")):
        shield = Shield(cfg)
        n = 600
        states = _random_states(rng, n, vmax=2.0, wmax=2.0, outside=False)
        ups = rng.uniform(-1.0, 1.0, (n, 3))
        ports = np.zeros((n, 4))
        if cfg.station_motion != "fixed":
            ports[:, :2] = rng.uniform(-0.3, 0.3, (n, 2))
            ang = rng.uniform(-np.pi, np.pi, n)
            ports[:, 2], ports[:, 3] = 0.9 * cfg.station_speed * np.cos(ang), 0.9 * cfg.station_speed * np.sin(ang)
        serial = shield.project_batch(states, ups, theta_v="auto", ports=ports, parallel=False)
        par = shield.project_batch(states, ups, theta_v="auto", ports=ports, parallel=True)
        for name in ("u", "status", "h", "active", "slack", "mode", "b"):
            assert getattr(serial, name).tobytes() == getattr(par, name).tobytes(), name


def test_project_packed_on_its_stack_scratch_equals_project_one_work_on_fresh_scratch():
    """qp.project_packed (the ShieldWrapper's call; its scratch on the stack, not initialised, call after call)
    gives the answers of project_one_work on fresh scratch bit for bit: every status, both modes, memories,
    ports; and it names the bad inputs."""
    rng = np.random.default_rng(21)
    for cfg in (CFG0, CFG, CFG.replace(station_motion="random")):
        sp = margins.shield_params(cfg)
        n = 1500
        states = _random_states(rng, n, vmax=2.0, wmax=2.0, outside=False)
        states[:100, :2] = rng.uniform([-2.5, -0.4], [-1.0, 0.4], (100, 2))  # deep in the keep-out: fallback
        states[100:200, :2] = rng.uniform(-0.04, 0.04, (100, 2))  # in the capture radius
        ups = rng.uniform(-1.0, 1.0, (n, 3))
        ups[:50] *= 1e200
        states[1000, 3], ups[1001, 1] = np.inf, np.nan  # bad inputs
        seen = set()
        for i in range(n):
            port = np.zeros(4)
            if cfg.station_motion != "fixed":
                port[:2] = rng.uniform(-0.3, 0.3, 2)
                port[2:] = rng.uniform(-0.7, 0.7, 2) * cfg.station_speed
            tv, memory = rng.choice([qp.AUTO_LOCK, TV, TVB]), int(rng.integers(0, qp.MEM_ALL + 1))
            a, b = np.full(qp.N_RES, np.nan), np.full(qp.N_RES, np.nan)
            act_a, act_b = np.zeros(3, np.bool_), np.zeros(3, np.bool_)
            up = ups[i].astype(np.float32) if i % 3 == 0 and i >= 50 else ups[i]  # float32 too
            got_a = qp.project_packed(states[i], port, up, tv, sp, memory, a, act_a)
            seen.add(got_a[:2])
            if not (np.isfinite(states[i]).all() and np.isfinite(up).all()):
                assert got_a[0] in (qp.INPUT_BAD_STATE, qp.INPUT_BAD_ACTION), (i, got_a)
                continue
            qp.result_u_policy(b)[:] = up
            status, mode = qp.project_one_work(states[i], port, qp.result_u_policy(b), tv, sp, memory, b, act_b,
                                               *qp.new_work())
            intervened = qp.set_correction(b)
            assert got_a == (status, mode, intervened), i
            assert a.tobytes() == b.tobytes() and act_a.tobytes() == act_b.tobytes(), i
        statuses = {s for s, _ in seen}
        assert {0, 1, 2, qp.INPUT_BAD_STATE, qp.INPUT_BAD_ACTION} <= statuses, seen
        assert {m for s, m in seen if s >= 0} == {qp.KEEPOUT, qp.CAPTURE}, seen


def test_project_through_its_compiled_entry_equals_project_record_for_every_input_layout():
    """Shield.project calls its compiled entry without numba's dispatch (slider_gym.jit.entry_point), whose
    arguments are not type-checked: every array layout a caller may pass gives project_record's record bit for
    bit (strided, read-only, float32, big-endian, lists), and a wrong shape is still refused by name."""
    rng = np.random.default_rng(22)
    cfg = CFG.replace(station_motion="random")
    shield, sp = Shield(cfg), margins.shield_params(cfg)
    assert shield._record64 is not qp.project_record_copy  # the entry, not the dispatcher, under this numba
    states = _random_states(rng, 300, vmax=2.0, wmax=2.0, outside=False)
    ups = rng.uniform(-1.0, 1.0, (300, 3))
    for i in range(300):
        port = np.zeros(4)
        port[:2], port[2:] = rng.uniform(-0.3, 0.3, 2), rng.uniform(-0.7, 0.7, 2) * cfg.station_speed
        memory = int(rng.integers(0, qp.MEM_ALL + 1))
        up = ups[i].astype(np.float32) if i % 2 else ups[i]
        want = np.full(qp.N_RES, np.nan)
        code = qp.project_record(states[i], port, up, TV, sp, memory, want)
        wide, wide_up = np.zeros((2, 12)), np.zeros(12, up.dtype)  # strided views of the same numbers
        wide[0, ::2], wide[1, 1:9:2], wide_up[::4] = states[i], port, up
        strided = (wide[0, ::2], wide[1, 1:9:2], wide_up[::4])
        frozen = [v.copy() for v in (states[i], port, up)]
        for v in frozen:
            v.flags.writeable = False
        swapped = [v.astype(v.dtype.newbyteorder(">")) for v in (states[i], port, up)]
        listed = [v.tolist() for v in (states[i], port, up)]
        for x, pt, u in ((states[i], port, up), strided, frozen, swapped, listed):
            got = shield.project(x, u, theta_v=TV, memory=memory, port=pt)
            assert (qp.STATUS_NAMES[code[0]], qp.MODE_NAMES[code[1]]) == (got.status, got.mode), i
            assert got._res.tobytes() == want.tobytes(), i
    with pytest.raises(ValueError, match="state must have shape"):
        shield.project(states[:1], ups[0], port=np.zeros(4))
    with pytest.raises(ValueError, match="u_policy must have shape"):
        shield.project(states[0], ups[:2, :2].ravel()[:2], port=np.zeros(4))


def test_project_batch_cvxpy_backend_matches_fast():
    rng = np.random.default_rng(13)
    states = _random_states(rng, 40)
    ups = rng.uniform(-0.6, 0.6, (40, 3))
    f = Shield(CFG).project_batch(states, ups)
    c = Shield(CFG, "cvxpy", solver_options=TIGHT_CLARABEL).project_batch(states, ups)
    np.testing.assert_array_equal(f.status, c.status)
    np.testing.assert_allclose(f.u, c.u, atol=1e-6, rtol=0)


@pytest.mark.parametrize("states, ups, tv", [
    (np.zeros((4, 5)), np.zeros((4, 3)), None),
    (np.zeros((4, 6)), np.zeros((3, 3)), None),
    (np.zeros((4, 6)), np.zeros((4, 2)), None),
    (np.zeros(6), np.zeros(3), None),
    (np.zeros((2, 4, 6)), np.zeros((2, 4, 3)), None),
    (np.zeros((4, 6)), np.zeros((4, 3)), np.full(3, 0.1)),
    (np.full((4, 6), np.nan), np.zeros((4, 3)), None),
    (np.ones((4, 6)), np.full((4, 3), np.inf), None),
])
def test_project_batch_shape_errors(states, ups, tv):
    with pytest.raises(ValueError):
        Shield(CFG).project_batch(states, ups, theta_v=tv)


# ------------------------------------------------------------------ huge headings, the port of a moving station
@pytest.mark.parametrize("theta", [1e6, 1e12, 1e17])
def test_project_and_the_envelope_at_a_huge_heading_match_the_heading_mod_2pi(theta):
    from shields.envelope import envelope
    from tests.test_barriers import _reduce_exact

    ref = _reduce_exact(theta)
    shield = Shield(CFG)
    rng = np.random.default_rng(11)
    agree = 0
    for _ in range(40):
        r, ph = rng.uniform(0.3, 3.5), rng.uniform(-math.pi, math.pi)
        pos = [r * math.cos(ph), r * math.sin(ph)]
        if barrier_values_at(pos) < 0:
            continue
        big, small = theta, ref
        vel = rng.uniform(-0.1, 0.1, 3).tolist()
        up = rng.uniform(-0.5, 0.5, 3)
        a = shield.project([*pos, big, *vel], up, theta_v="auto")
        b = shield.project([*pos, small, *vel], up, theta_v="auto")
        assert a.status == b.status and a.mode == b.mode
        np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.h, b.h, rtol=0, atol=1e-12)
        ea, eb = envelope([*pos, big, *vel], CFG), envelope([*pos, small, *vel], CFG)
        assert (ea.keepout, ea.lock) == (eb.keepout, eb.lock)
        agree += 1
    assert agree >= 20
    # the lock at [2, 0, theta] is the reduced heading's: the float wrap used to certify it at 1e17 rad
    e = envelope([2.0, 0.0, theta, 0, 0, 0], CFG)
    assert e.lock == (abs(((math.pi - ref) + math.pi) % (2 * math.pi) - math.pi) <= TV)


def barrier_values_at(pos):
    from slider_gym.barriers import cardioid

    return float(cardioid([*pos, 0.0], A))


def test_project_on_a_moving_station_needs_the_port():
    cfg = CFG.replace(station_motion="circle")
    shield = Shield(cfg)
    with pytest.raises(ValueError, match="port is required"):
        shield.project([2.0, 0.0, math.pi, 0, 0, 0], [-0.1, 0, 0])
    with pytest.raises(ValueError, match="ports is required"):
        shield.project_batch(np.array([[2.0, 0.0, math.pi, 0, 0, 0]]), np.array([[-0.1, 0, 0]]))
    ok = shield.project([2.0, 0.0, math.pi, 0, 0, 0], [-0.1, 0, 0], port=[0.0, 0.0, 0.0, 0.0])
    assert ok.status == "optimal"
    Shield(CFG).project([2.0, 0.0, math.pi, 0, 0, 0], [-0.1, 0, 0])  # the fixed port may be left out

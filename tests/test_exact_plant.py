"""Tests of the exact period propagation of the plant (slider_gym.dynamics.propagate_exact6).

The references are written out here from the model (equation ``Slider_dynamics`` with the sign-corrected
inner loop, docs/errata.md point 1, and the 10-vector plant of the module docstring), not taken from the
module under test: ``solve_ivp`` (DOP853) on the right-hand side, and for stiff gains the closed-form
velocities and heading in 30-digit arithmetic with the position by ``mpmath.quad``, split at the layers.
"""

from __future__ import annotations

import math

import mpmath as mp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from slider_gym import dynamics as d
from slider_gym.config import SliderConfig

M, IZZ, DT = 4.82, 0.11, 0.01


def _plant(c, inertia_ratio=1.0, torque=0.0, mass_ratio=1.0, force=(0.0, 0.0)):
    c1, c2, c3 = (c, c, c) if np.ndim(c) == 0 else c
    return np.array([M, IZZ, c1, c2, c3, mass_ratio * M, inertia_ratio * IZZ, force[0], force[1], torque])


def _rhs(th0, cmd, p):
    """d/dt of (r - r0, theta - theta0, v_x, v_y, w) under the held body command, from the model's equations."""
    m, izz, c1, c2, c3, mt, it, fx_d, fy_d, tau = p
    cx, cy, cw = cmd

    def f(_t, y):
        th = th0 + y[2]
        c, s = math.cos(th), math.sin(th)
        vx, vy, w = y[3], y[4], y[5]
        fx = m * (-vy * w - c1 * (vx - cx)) + (c * fx_d + s * fy_d)
        fy = m * (vx * w - c2 * (vy - cy)) + (c * fy_d - s * fx_d)
        tz = izz * (-c3 * (w - cw)) + tau
        return [vx * c - vy * s, vx * s + vy * c, w, w * vy + fx / mt, -w * vx + fy / mt, tz / it]

    return f


def _reference_period(x, cmd, p, t=DT, dense=False):
    """The state after ``t`` by DOP853 at rtol 1e-13, integrating the deviation from the start (so the
    tolerance applies to the period's motion, not to the absolute position)."""
    y0 = [0.0, 0.0, 0.0, x[3], x[4], x[5]]
    sol = solve_ivp(_rhs(x[2], cmd, p), (0.0, t), y0, method="DOP853", rtol=1e-13, atol=1e-16, dense_output=dense)
    assert sol.success

    def state(y):
        return np.array([x[0] + y[0], x[1] + y[1], x[2] + y[2], y[3], y[4], y[5]])

    return (state(sol.y[:, -1]), (lambda tt: state(sol.sol(tt)))) if dense else state(sol.y[:, -1])


def _mp_period(x, cmd, p, t=DT):
    """The state after ``t`` in 30-digit arithmetic: closed-form lags (k3 = c3 I / I_true, b3 = k3 w^d +
    tau / I_true) and the position by quadrature, split at each lag's time constants."""
    mp.mp.dps = 24
    m_, izz, c1, c2, c3, _, it, _, _, tau = (mp.mpf(float(v)) for v in p)
    x0, x1, th0, vx0, vy0, w0 = (mp.mpf(float(v)) for v in x)
    cx, cy, cw = (mp.mpf(float(v)) for v in cmd)
    t = mp.mpf(float(t))
    k3 = c3 * izz / it
    b3 = k3 * cw + tau / it
    phi1 = (lambda s: s) if k3 == 0 else (lambda s: -mp.expm1(-k3 * s) / k3)
    phi2 = (lambda s: s * s / 2) if k3 == 0 else (lambda s: (k3 * s + mp.expm1(-k3 * s)) / k3 ** 2)

    def th(s):
        return th0 + w0 * phi1(s) + b3 * phi2(s)

    def vx(s):
        return cx + (vx0 - cx) * mp.exp(-c1 * s)

    def vy(s):
        return cy + (vy0 - cy) * mp.exp(-c2 * s)

    cuts = {mp.mpf(0), t}
    for c in (c1, c2, k3):
        if c > 0:
            cuts |= {q / c for q in (0.25, 1, 4, 16, 64) if q / c < t}
    cuts = sorted(cuts)
    rx = x0 + mp.quad(lambda s: mp.cos(th(s)) * vx(s) - mp.sin(th(s)) * vy(s), cuts)
    ry = x1 + mp.quad(lambda s: mp.sin(th(s)) * vx(s) + mp.cos(th(s)) * vy(s), cuts)
    return np.array([float(v) for v in (rx, ry, th(t), vx(t), vy(t), w0 * mp.exp(-k3 * t) + b3 * phi1(t))])


def _start(rng):
    return np.array([*rng.uniform(-3, 3, 2), rng.uniform(-10, 10), *rng.uniform(-0.7, 0.7, 2), rng.uniform(-0.5, 0.5)])


PLANTS = {"model": {}, "inertia ratio and torque": {"inertia_ratio": 1.07, "torque": 0.004}}


# ------------------------------------------------------------------ against solve_ivp over 3 s
@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("c", [5.0, 20.0, 40.0, (30.0, 40.0, 20.0)], ids=str)
def test_the_exact_plant_follows_solve_ivp_over_3_s(c, plant):
    """300 periods of random held body commands from 2 starts: every state along the way within 1e-12 of
    DOP853 (rtol 1e-13) restarted each period from its own previous state."""
    p = _plant(c, **PLANTS[plant])
    co = d.exact_coefficients(p, DT)
    rng = np.random.default_rng(hash((str(c), plant)) % 2**32)
    worst = np.zeros(6)
    for _ in range(2):
        x = ref = _start(rng)
        for _ in range(300):
            cmd = rng.uniform(-0.5, 0.5, 3)
            x = d.propagate_exact(x, cmd, co)
            ref = _reference_period(ref, cmd, p)
            worst = np.maximum(worst, np.abs(x - ref))
    assert worst[:2].max() <= 1e-12, worst  # position [m]
    assert worst[2] <= 1e-12, worst  # heading [rad]
    assert worst[3:].max() <= 1e-12, worst  # velocities [m/s, rad/s]


@pytest.mark.parametrize("c", [29.0, 40.0, 50.0], ids=str)
def test_a_bang_bang_command_for_3_s_stays_within_1e_12(c):
    """The extreme command of U, its sign flipped every period, for 300 periods: the yaw rate stays far from
    its target in every period, so that each period's error has the same cause and adds up. On either side
    of the gain where the layer expansion takes over (k3 dt = LAYER_K3_DT)."""
    p = _plant(c)
    co = d.exact_coefficients(p, DT)
    x = ref = np.array([0.5, -1.0, 1.0, 0.5, -0.5, 0.5])
    worst = 0.0
    for k in range(300):
        cmd = np.array([0.5, 0.5, 0.5]) * (-1.0) ** (k + 1)
        x, ref = d.propagate_exact(x, cmd, co), _reference_period(ref, cmd, p)
        worst = max(worst, np.abs(x - ref).max())
    assert worst <= 1e-12, worst


def test_the_exact_plant_is_closer_to_solve_ivp_than_rk4():
    """The same 3 s at c = 20: RK4 with 10 substeps is off by more than 1e-12 m, the exact path is not."""
    p = _plant(20.0)
    co = d.exact_coefficients(p, DT)
    rng = np.random.default_rng(3)
    x = rk = ref = _start(rng)
    err_exact = err_rk4 = 0.0
    for _ in range(300):
        cmd = rng.uniform(-0.5, 0.5, 3)
        x, rk, ref = d.propagate_exact(x, cmd, co), d.propagate_body(rk, cmd, DT, 10, p), _reference_period(ref, cmd, p)
        err_exact, err_rk4 = max(err_exact, np.abs(x - ref)[:2].max()), max(err_rk4, np.abs(rk - ref)[:2].max())
    assert err_exact <= 1e-12 < err_rk4, (err_exact, err_rk4)


# ------------------------------------------------------------------ stiff gains, against the closed form
STIFF = [280.0, 2800.0, 1e6, (2800.0, 2800.0, 40.0), (1e6, 1e6, 20.0), (20.0, 20.0, 2800.0), 90.0, 110.0]


@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("c", STIFF, ids=str)
def test_the_exact_plant_is_exact_at_stiff_gains(c, plant):
    """One period from 3 random states and commands: within 1e-13 of the closed form in 30 digits, at gains
    where RK4 with 10 substeps diverges (c dt / 10 > 2.785) or plain Gauss-Legendre misses the layer."""
    p = _plant(c, **PLANTS[plant])
    co = d.exact_coefficients(p, DT)
    rng = np.random.default_rng(11)
    for _ in range(3):
        x, cmd = _start(rng), rng.uniform(-0.5, 0.5, 3)
        err = np.abs(d.propagate_exact(x, cmd, co) - _mp_period(x, cmd, p))
        assert err.max() <= 1e-13, (c, plant, err)


@pytest.mark.parametrize("c", [0.0, 1e-12, 1e-6, 1e-3, 0.3], ids=str)
def test_the_limit_of_a_vanishing_gain(c):
    """c -> 0 (and exactly 0): the lags' (1 - e^{-ct}) / c and (ct - 1 + e^{-ct}) / c^2 go to t and t^2 / 2
    without cancellation; at c = 0 the velocities hold and the heading moves at the yaw rate."""
    for plant in PLANTS:
        p = _plant(c, **PLANTS[plant])
        co = d.exact_coefficients(p, DT)
        rng = np.random.default_rng(5)
        for _ in range(4):
            x, cmd = _start(rng), rng.uniform(-0.5, 0.5, 3)
            new = d.propagate_exact(x, cmd, co)
            assert np.abs(new - _mp_period(x, cmd, p)).max() <= 1e-14, (c, plant)
            if c == 0.0:
                tq = PLANTS[plant].get("torque", 0.0) / p[6]
                assert new[3] == x[3] and new[4] == x[4] and new[5] == x[5] + tq * DT
                assert abs(new[2] - (x[2] + x[5] * DT + tq * DT * DT / 2)) <= 1e-15


# ------------------------------------------------------------------ the state within the period
@pytest.mark.parametrize("c", [20.0, 2800.0, (30.0, 40.0, 20.0)], ids=str)
def test_the_state_within_the_period_follows_the_dense_solution(c):
    """dense_coefficients at dt i / 10 and exact_coefficients at random times: the state there within 1e-12 of
    DOP853's dense output; the last row is the period's own coefficients, bit for bit."""
    p = _plant(c, inertia_ratio=1.07, torque=0.004)
    table = d.dense_coefficients(p, DT, 10)
    assert table.shape == (10, d.N_EXACT)
    assert table[-1].tobytes() == d.exact_coefficients(p, DT).tobytes()
    rng = np.random.default_rng(2)
    for _ in range(3):
        x, cmd = _start(rng), rng.uniform(-0.5, 0.5, 3)
        end, dense = _reference_period(x, cmd, p, dense=True)
        for i in range(10):
            tau = DT * (i + 1) / 10
            assert np.abs(d.propagate_exact(x, cmd, table[i]) - dense(tau)).max() <= 1e-12, (c, i)
        for tau in rng.uniform(0, DT, 5):
            assert np.abs(d.propagate_exact(x, cmd, d.exact_coefficients(p, tau)) - dense(tau)).max() <= 1e-12
        np.testing.assert_array_equal(d.propagate_exact(x, cmd, d.exact_coefficients(p, 0.0)), x)
        assert np.abs(d.propagate_exact(x, cmd, table[-1]) - end).max() <= 1e-12


# ------------------------------------------------------------------ the dispatcher and its coefficients
def test_rk4_is_chosen_where_there_is_no_closed_form_and_stays_bit_for_bit():
    rng = np.random.default_rng(4)
    exact = _plant(20.0, inertia_ratio=1.05, torque=0.003)
    for p, integrator, method in ((exact, "exact", d.METHOD_EXACT), (exact, "rk4", d.METHOD_RK4),
                                  (_plant(20.0, mass_ratio=1.05), "exact", d.METHOD_RK4),
                                  (_plant(20.0, force=(0.0, 0.05)), "exact", d.METHOD_RK4),
                                  (np.array([M, IZZ, 20.0, 20.0, 20.0]), "exact", d.METHOD_EXACT)):
        co = d.period_coefficients(p, DT, integrator)
        assert co.shape == (d.N_EXACT,) and co[d.X_METHOD] == method
        for _ in range(20):
            x, cmd = _start(rng), rng.uniform(-0.5, 0.5, 3)
            got = d.propagate_period(x, cmd, DT, 10, p, co)
            want = d.propagate_exact(x, cmd, co) if method == d.METHOD_EXACT else d.propagate_body(x, cmd, DT, 10, p)
            assert got.tobytes() == want.tobytes()
    assert d.exact_applies(exact) and not d.exact_applies(_plant(20.0, mass_ratio=0.9))


@pytest.mark.parametrize("params, t, match", [
    (_plant(20.0, mass_ratio=1.1), DT, "mass mismatch"),
    (_plant(20.0, force=(0.1, 0.0)), DT, "disturbance force"),
    (np.array([M, IZZ, 20.0]), DT, "shape"),
    (np.array([M, IZZ, 20.0, math.nan, 20.0]), DT, "finite"),
    (np.array([M, IZZ, 20.0, -1.0, 20.0]), DT, "gains"),
    (np.array([0.0, IZZ, 20.0, 20.0, 20.0]), DT, "masses"),
    (_plant(20.0), -0.01, "duration"),
    (_plant(20.0), math.inf, "duration"),
])
def test_bad_coefficient_inputs_are_refused(params, t, match):
    with pytest.raises(ValueError, match=match):
        d.exact_coefficients(params, t)
    with pytest.raises(ValueError, match="integrator must be one of"):
        d.period_coefficients(_plant(20.0), DT, "euler")


def test_the_product_weights_integrate_the_lag_exactly():
    """sum_j W_j(lam) s_j^k = int_0^t s^k e^{-lam s} ds for k <= 3 (what makes a fast lag's layer exact),
    against mpmath, over lam t from 0 to 1e4."""
    mp.mp.dps = 30
    for lam in (0.0, 1e-9, 0.5, 150.0, 199.0, 201.0, 2800.0, 1e6):
        co = d.exact_coefficients(np.array([M, IZZ, lam, 20.0, 20.0]), DT)
        w = co[d.X_W + 4: d.X_W + 8]
        s = co[d.X_S: d.X_S + 4]
        for k in range(4):
            exact = float(mp.quad(lambda u: u ** k * mp.exp(-lam * u), [0, min(DT, 1 / max(lam, 1e-300)), DT]))
            assert abs(np.dot(w, s ** k) - exact) <= 5e-15 * DT ** (k + 1), (lam, k)


def test_a_config_integrates_exactly_by_default_and_rk4_on_request():
    assert SliderConfig().integrator == "exact" and not SliderConfig().rk4_used
    assert SliderConfig(integrator="rk4").rk4_used
    assert SliderConfig(uncertainty={"mass_ratio": (0.9, 1.1)}).rk4_used
    assert SliderConfig(uncertainty={"force": 0.1}).rk4_used
    assert not SliderConfig(uncertainty={"inertia_ratio": (0.9, 1.1), "torque": 0.01, "gain_ratio": (0.5, 2)}).rk4_used
    # the exact decay of a velocity error at any accepted gain, where RK4 with 10 substeps would diverge
    for c in (20.0, 2800.0, 1e6):
        cfg = SliderConfig(c=c)
        co = d.period_coefficients(cfg.plant_params, cfg.dt, cfg.integrator)
        for axis in range(3):
            x = np.zeros(6)
            x[3 + axis] = 1.0
            decay = d.propagate_period(x, np.zeros(3), cfg.dt, cfg.substeps, cfg.plant_params, co)[3 + axis]
            assert abs(decay - math.exp(-c * cfg.dt)) <= 1e-16 + 1e-15 * math.exp(-c * cfg.dt), (c, axis, decay)

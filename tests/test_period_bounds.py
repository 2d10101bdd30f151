"""One period's reachable set (shields.margins.period_bounds, relative_bounds) against the plant itself.

Each bound claims to hold at every instant of the period (continuous time), for any plant within the
declared uncertainty and any estimate within its error. Here the plant is simulated finely (RK4 on
slider_gym.dynamics' closed loop, FINE substeps per period) from a true state, with the command rotated by
the estimated heading, and the quantities the bounds speak of are measured along the path: the residual
acceleration the inner loop does not cancel (from the simulated velocity's finite differences, less the lag
the shield models), the speed, the yaw rate, the excursions from the estimate, and the velocity relative to
a port moving at its speed bound. Nothing of shields.margins enters but the bounds under test and the
parameter vector's definitions of the lag factor (gain / mass ratio).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shields import margins, qp
from shields.certify import certify
from slider_gym import kernels
from slider_gym.config import SliderConfig, Uncertainty
from slider_gym.dynamics import inertial_to_body, propagate_body

FINE = 400  # RK4 substeps per period


def _path(x, cmd, dt, plant, n=FINE):
    """The true states at the ``n + 1`` instants ``0, h, ..., dt`` (``h = dt / n``) from ``x`` under the held body
    command ``cmd``."""
    xs = [x.copy()]
    cur = x.copy()
    for _ in range(n):
        cur = propagate_body(cur, cmd, dt / n, 1, plant)
        xs.append(cur)
    return np.array(xs)


def _residual(xs, cmd, plant, gain_ratio, mass_ratio, c):
    """``|r(t)|`` [m/s^2] at the states ``xs``: the plant's body acceleration (a central difference of one RK4
    step of +-1e-6 s, exact to rounding) less the lag the shield models, ``-gamma C (v - v^d)`` with
    ``gamma = gain_ratio / mass_ratio``: what the inner loop does not cancel (the mass mismatch's Coriolis
    term and the disturbance force)."""
    d = 1e-6
    dv = np.array([(propagate_body(x, cmd, d, 1, plant)[3:5] - propagate_body(x, cmd, -d, 1, plant)[3:5]) / (2 * d)
                   for x in xs])
    lag = -(gain_ratio / mass_ratio) * np.asarray(c[:2]) * (xs[:, 3:5] - cmd[:2])
    return np.linalg.norm(dv - lag, axis=1)


def _bounds(x_hat, box, cfg, port=margins.NO_PORT):
    sp = margins.shield_params(cfg)
    pb, rel = np.empty(9), np.empty(4)
    margins.period_box_bounds(x_hat, np.asarray(port, dtype=np.float64), np.asarray(box, dtype=np.float64), sp, pb,
                              rel)
    return sp, pb, rel


# ----------------------------------------------------------------- the residual acceleration over the period
# P = |1 - 1 / 0.5| = 1; the torque turns the yaw rate beyond its value at the sample within the period
SPIN = SliderConfig(dt=0.05, substeps=40, uncertainty=Uncertainty(mass_ratio=(0.5, 1.0), torque=0.05))


def test_the_residual_bound_holds_while_the_yaw_rate_grows_within_the_period():
    """Moving at the box's corner speed with the command at that corner (the lag at rest), turning at the yaw
    limit with the torque pushing the turn further, on the plant with the lightest mass: the residual
    ``|1 - 1/M| |w| |v|`` grows with ``|w(t)|`` beyond the value at the sample, ``P w0 s0 + A``, and stays
    within ``e_v``, the fixed point over the period's own bounds on the speed and the yaw rate."""
    cfg = SPIN
    un = cfg.uncertainty
    th = 0.3
    u = np.array([0.5, 0.5, 0.5])  # the box's corner: speed sqrt(2) / 2, the yaw limit
    x = np.array([1.5, 0.5, th, *inertial_to_body(th, u)[:2], 0.5])
    box = np.r_[-np.array(cfg.u_max), np.array(cfg.u_max)]
    sp, pb, _ = _bounds(x, box, cfg)
    plant = kernels.plant_vector(cfg, 1.0, un.mass_ratio[0], 1.0, (0.0, 0.0), un.torque)
    cmd = inertial_to_body(th, u)
    xs = _path(x, cmd, cfg.dt, plant)
    r = _residual(xs, cmd, plant, 1.0, un.mass_ratio[0], cfg.c)
    at_sample = sp[margins.P_CORIOLIS] * 0.5 * math.hypot(0.5, 0.5) + sp[margins.P_ACC_V]  # P w0 s0 + A
    assert sp[margins.P_CORIOLIS] == 1.0
    assert r[0] == pytest.approx(at_sample, rel=1e-6)  # at the sample the residual is the bound there
    assert r.max() > at_sample * 1.02  # within the period it exceeds it by 2 %
    assert r.max() <= pb[6]  # e_v bounds it at every instant
    assert np.abs(xs[:, 5]).max() <= pb[1]
    assert np.linalg.norm(xs[:, 3:5], axis=1).max() <= pb[0]


def test_without_a_mass_mismatch_the_residual_bound_is_the_disturbance_alone():
    """P = 0 (the inner loop cancels the Coriolis terms exactly): ``e_v`` is the disturbance force's
    acceleration, bit for bit."""
    cfg = SliderConfig(uncertainty=Uncertainty(force=0.1, torque=0.005, inertia_ratio=(0.9, 1.1)))
    sp, pb, _ = _bounds(np.array([1.0, 0.2, 0.4, 0.3, -0.2, 0.5]), np.r_[-np.array(cfg.u_max), cfg.u_max], cfg)
    assert sp[margins.P_CORIOLIS] == 0.0
    assert pb[6] == sp[margins.P_ACC_V] == 0.1 / cfg.mass


# the plants at the uncertainty's extremes: a light or heavy body, slow or fast gains, a disturbance force and
# torque at their bounds in any direction
WIDE = Uncertainty(gain_ratio=(0.8, 1.2), mass_ratio=(0.7, 1.4), inertia_ratio=(0.8, 1.25), force=0.5, torque=0.02,
                   position_error=1e-3, heading_error=0.05, velocity_error=0.01, yaw_rate_error=0.02)
PERIOD_CASES = {
    "isotropic, dt = 0.05": SliderConfig(dt=0.05, substeps=40, uncertainty=WIDE),
    "anisotropic, dt = 0.02": SliderConfig(dt=0.02, substeps=20, c=(5.0, 40.0, 10.0), uncertainty=WIDE),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(PERIOD_CASES))
@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_the_period_bounds_hold_at_every_instant_on_the_extreme_plants(name, data):
    """From random states (up to twice the box's speed, turning up to twice the yaw limit), estimates at their
    error bounds and commands at the box's corners or inside it, on plants at the uncertainty's corners: the
    residual acceleration, the speed, the yaw rate and the excursions from the estimate stay within
    :func:`shields.margins.period_bounds`' bounds at every instant (with ``c1 != c2`` the per-axis start uses
    the body-frame velocity's own error, no heading term: the body velocity is estimated in the body frame
    and the command's norm does not depend on the heading it is rotated with)."""
    cfg = PERIOD_CASES[name]
    un = cfg.uncertainty
    f = st.floats(-1.0, 1.0)
    umax = np.array(cfg.u_max)
    th = data.draw(st.floats(-math.pi, math.pi))
    v = np.array([data.draw(f), data.draw(f)]) * 2.0 * umax[:2]
    w = data.draw(f) * 2.0 * umax[2]
    x = np.array([data.draw(f), data.draw(f), th, v[0], v[1], w])
    corner = data.draw(st.booleans())
    u = np.array([data.draw(f) for _ in range(3)])
    u = (np.sign(u) if corner else u) * umax
    g = data.draw(st.sampled_from(un.gain_ratio))
    m = data.draw(st.sampled_from(un.mass_ratio))
    inert = data.draw(st.sampled_from(un.inertia_ratio))
    fa = data.draw(st.floats(-math.pi, math.pi))
    force = (un.force * math.cos(fa), un.force * math.sin(fa))
    torque = un.torque * data.draw(st.sampled_from((-1.0, 1.0)))
    # the estimate at its error bounds
    ea, eb = data.draw(st.floats(-math.pi, math.pi)), data.draw(st.floats(-math.pi, math.pi))
    e = np.array([un.position_error * math.cos(ea), un.position_error * math.sin(ea),
                  un.heading_error * data.draw(st.sampled_from((-1.0, 1.0))),
                  un.velocity_error * math.cos(eb), un.velocity_error * math.sin(eb),
                  un.yaw_rate_error * data.draw(st.sampled_from((-1.0, 1.0)))])
    x_hat = x + e
    box = np.r_[-umax, umax]
    sp, pb, _ = _bounds(x_hat, box, cfg)
    plant = kernels.plant_vector(cfg, g, m, inert, force, torque)
    cmd = inertial_to_body(x_hat[2], u)
    xs = _path(x, cmd, cfg.dt, plant)
    r = _residual(xs, cmd, plant, g, m, cfg.c)
    path = xs
    tol = 1e-9
    assert r.max() <= pb[6] + 1e-8  # the derivative's rounding
    assert np.linalg.norm(path[:, 3:5], axis=1).max() <= pb[0] + tol
    assert np.abs(path[:, 5]).max() <= pb[1] + tol
    assert np.linalg.norm(path[:, :2] - x_hat[:2], axis=1).max() <= pb[2] + tol
    assert np.abs(path[:, 2] - x_hat[2]).max() <= pb[3] + tol
    c, s = np.cos(path[:, 2]), np.sin(path[:, 2])
    rd = np.stack([c * path[:, 3] - s * path[:, 4], s * path[:, 3] + c * path[:, 4]], axis=1)
    ch, sh = math.cos(x_hat[2]), math.sin(x_hat[2])
    rd_hat = np.array([ch * x_hat[3] - sh * x_hat[4], sh * x_hat[3] + ch * x_hat[4]])
    assert np.linalg.norm(rd - rd_hat, axis=1).max() <= pb[4] + tol
    assert np.abs(path[:, 5] - x_hat[5]).max() <= pb[5] + tol


# ----------------------------------------------------------------- no bound: a clean rejection
# P = 9 and a yaw limit of 5 rad/s: P W dt >= 1 at the yaw limit, where the fixed point does not exist
NO_FIXED_POINT = SliderConfig(dt=0.05, c=(2.0, 2.0, 2.0), u_max=(0.5, 0.5, 5.0),
                              uncertainty=Uncertainty(mass_ratio=(0.1, 1.0)))


def test_where_the_residual_has_no_bound_every_row_is_infeasible_and_nothing_is_nan():
    cfg = NO_FIXED_POINT
    sp = margins.shield_params(cfg)
    x = np.array([1.0, 0.5, math.pi, 0.1, 0.0, 4.0])
    box = np.r_[-np.array(cfg.u_max), np.array(cfg.u_max)]
    for port in (margins.NO_PORT, np.array([0.0, 0.0, 0.01, 0.0])):
        _, pb, rel = _bounds(x, box, cfg, port)
        assert sp[margins.P_CORIOLIS] * pb[1] * cfg.dt >= 1.0
        assert pb[6] == pb[0] == pb[2] == pb[4] == np.inf  # e_v, S, rho_r, rho_rd
        assert np.all(np.isfinite(pb[[1, 3, 5, 7, 8]]))
        assert np.all(rel == np.inf)
        g, diag = np.empty(3), np.empty(8)
        for kind in (margins.CARDIOID, margins.LOCK_LEFT, margins.LOCK_RIGHT, margins.DISK):
            b, h, bval, dh, db, ok = margins.derived_row(kind, x, port, cfg.theta_v, box, sp, g, diag)
            assert ok and b == np.inf and dh == db == np.inf  # infeasible, and certifies neither h nor B
            assert math.isfinite(h) and math.isfinite(bval) and np.all(np.isfinite(g)) and np.linalg.norm(g) > 0
    # the shield finds no command: the fallback, with a finite action in the box, and no memory
    for mem in (0, qp.MEM_KEEPOUT | qp.MEM_LOCK | qp.MEM_CAPTURE):
        res, act = np.zeros(qp.N_RES), np.zeros(3, np.bool_)
        status, _ = qp.project_one(x, margins.NO_PORT, np.array([0.1, 0.2, 0.3]), -1.0, sp, mem, res, act)
        assert qp.STATUS_NAMES[status] == "fallback"
        u = qp.result_u(res)
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= np.array(cfg.u_max))
        assert qp.result_memory(res) == 0
    # at a small yaw rate the bounds exist
    _, pb, _ = _bounds(np.array([1.0, 0.5, math.pi, 0.1, 0.0, 0.0]), np.r_[-0.5, -0.5, -0.5, 0.5, 0.5, 0.5], cfg)
    assert math.isfinite(pb[6])


def test_a_config_where_the_residual_has_no_bound_on_the_grid_is_rejected():
    # the lag keeps no velocity set there either, which rejects it first; on the grid itself (with the plain box
    # as the velocity set) the row asks for an infinite speed, and the worst point says so
    with pytest.raises(ValueError, match="config rejected"):
        certify(NO_FIXED_POINT, 36)
    from shields import certify as cert
    rec = cert._worst([(margins.shield_params(NO_FIXED_POINT), np.array([1.0, 0.0, 0.0]))], np.array([0.0]), 36)[0]
    assert rec[cert.O_EXCESS] == np.inf and rec[cert.O_NEED] == np.inf


# ----------------------------------------------------------------- relative to a moving port, c1 != c2
SLOW_FAST = SliderConfig(dt=0.02, c=(2.0, 100.0, 20.0), station_motion="constant", station_speed=0.2,
                         uncertainty=Uncertainty(heading_error=0.4))


def _relative_speed_and_bound(cfg, th, port_angle, sign, box_half=0.0):
    vp = cfg.station_speed
    pdot = np.array([vp * math.cos(port_angle), vp * math.sin(port_angle)])
    port = np.array([0.0, 0.0, *pdot])
    x = np.array([1.0, 0.5, th, 0.0, 0.0, 0.0])  # at rest, the port moving at its speed bound
    x_hat = x.copy()
    x_hat[2] = th + sign * cfg.uncertainty.heading_error
    box = np.array([pdot[0] - box_half, pdot[1] - box_half, 0.0, pdot[0] + box_half, pdot[1] + box_half, 0.0])
    _, pb, rel = _bounds(x_hat, box, cfg, port)
    u = np.array([pdot[0] + box_half, pdot[1] - box_half, 0.0])  # a corner of the box
    cmd = inertial_to_body(x_hat[2], u)
    xs = _path(x, cmd, cfg.dt, kernels.plant_vector(cfg))
    p = xs
    q = np.stack([np.cos(p[:, 2]) * p[:, 3] - np.sin(p[:, 2]) * p[:, 4],
                  np.sin(p[:, 2]) * p[:, 3] + np.cos(p[:, 2]) * p[:, 4]], axis=1) - pdot  # constant pdot
    return float(np.linalg.norm(q, axis=1).max()), rel[1]


def test_the_relative_speed_bound_covers_the_heading_error_on_each_body_axis():
    """c1 != c2, the heading error at its bound, the Slider at rest and the port moving at its speed bound, the
    command its velocity: the true relative velocity's body components are the estimate's rotated by the
    heading error, the slow axis keeps its start while the fast one swings to the command, and the true
    relative speed reaches ``|pdot| sqrt(1 + 4 sin^2(e/2))``-ish. It stays within S_q only with the
    per-axis term ``ev + e_th |pdot_0|`` (the estimate's body components miss up to ``e_th |pdot_0|``)."""
    cfg = SLOW_FAST
    speed, bound = _relative_speed_and_bound(cfg, -2.8797932657906435, 0.2617993877991491, 1.0)
    assert speed > 1.01 * cfg.station_speed  # the relative speed grows within the period
    assert speed <= bound


@pytest.mark.slow
@settings(max_examples=80, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(th=st.floats(-math.pi, math.pi), port_angle=st.floats(-math.pi, math.pi), sign=st.sampled_from((-1.0, 1.0)),
       box_half=st.sampled_from((0.0, 0.01, 0.05)))
def test_the_relative_speed_bound_holds_for_any_heading_and_port_direction(th, port_angle, sign, box_half):
    speed, bound = _relative_speed_and_bound(SLOW_FAST, th, port_angle, sign, box_half)
    assert speed <= bound

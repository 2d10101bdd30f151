"""Tests of the Slider plant (slider_gym.dynamics).

The expected formulas are written out here from the paper (equation
``Slider_dynamics``) and from docs/errata.md, point 1 (the sign-corrected inner loop),
not taken from the module under test.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from slider_gym.config import SliderConfig
from slider_gym.dynamics import (
    closed_loop,
    inertial_to_body,
    inertial_velocity,
    inner_loop,
    propagate,
    rollout,
    slider_dynamics,
)

CFG = SliderConfig()
PARAMS = CFG.plant_params
# Distinct gains per channel, so that a swapped channel would be caught.
PARAMS_DISTINCT = np.array([CFG.mass, CFG.inertia, 20.0, 12.0, 35.0])


def _rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def _random_state(rng: np.random.Generator) -> np.ndarray:
    return np.array([
        rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-4 * np.pi, 4 * np.pi),
        rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1),
    ])


def _body_of(theta: float, u: np.ndarray) -> np.ndarray:
    """R(theta)^T (u_x, u_y), u_z -- written independently of the module."""
    return np.concatenate([_rot(theta).T @ u[:2], u[2:3]])


def _inertial_of(theta: float, b: np.ndarray) -> np.ndarray:
    return np.concatenate([_rot(theta) @ b[:2], b[2:3]])


# ----------------------------------------------------------------- the model
def test_slider_dynamics_matches_paper_equation():
    rng = np.random.default_rng(0)
    for _ in range(500):
        s = _random_state(rng)
        f = rng.uniform(-10, 10, size=3)
        m, izz = rng.uniform(0.5, 10), rng.uniform(0.01, 1)
        p = np.array([m, izz, 20.0, 20.0, 20.0])
        rx, ry, th, vx, vy, w = s
        fx, fy, tz = f
        expected = np.array([
            vx * np.cos(th) - vy * np.sin(th),   # rdot = R(theta) v
            vx * np.sin(th) + vy * np.cos(th),
            w,                                   # thetadot = w
            w * vy + fx / m,                     # vdot_x = w v_y + f_x/m
            -w * vx + fy / m,                    # vdot_y = -w v_x + f_y/m
            tz / izz,                            # wdot = tau/Izz
        ])
        got = slider_dynamics(s, f, p)
        np.testing.assert_allclose(got, expected, rtol=1e-13, atol=1e-13)


def test_inner_loop_is_sign_corrected_law():
    rng = np.random.default_rng(1)
    for _ in range(200):
        s = _random_state(rng)
        cmd = rng.uniform(-0.5, 0.5, size=3)
        m, izz = CFG.mass, CFG.inertia
        c1, c2, c3 = PARAMS_DISTINCT[2:]
        vx, vy, w = s[3:]
        corrected = np.array([
            m * (-vy * w - c1 * (vx - cmd[0])),
            m * (vx * w - c2 * (vy - cmd[1])),
            izz * (-c3 * (w - cmd[2])),
        ])
        printed = np.array([  # the paper's printed (wrong-sign) law
            m * (-vy * w + c1 * (vx - cmd[0])),
            m * (vx * w + c2 * (vy - cmd[1])),
            izz * (c3 * (w - cmd[2])),
        ])
        got = inner_loop(s, cmd, PARAMS_DISTINCT)
        np.testing.assert_allclose(got, corrected, rtol=1e-13, atol=1e-13)
        assert not np.allclose(got, printed)
        # closed_loop is the plant driven by that law: vdot = -c (v - v^d) exactly.
        d = closed_loop(s, cmd, PARAMS_DISTINCT)
        np.testing.assert_allclose(d[3:], -PARAMS_DISTINCT[2:] * (s[3:] - cmd), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(d[:3], slider_dynamics(s, corrected, PARAMS_DISTINCT)[:3], rtol=1e-13)


# --------------------------------------------------- inner-loop error decay
def _decay_setup(seed: int):
    rng = np.random.default_rng(seed)
    s0 = _random_state(rng)
    u = rng.uniform(-0.5, 0.5, size=3)                 # inertial command
    cmd_b = np.asarray(inertial_to_body(s0[2], u))     # the held body command
    e0 = s0[3:] - cmd_b
    # Make every component of the error clearly non-zero.
    e0 = np.where(np.abs(e0) < 0.1, np.sign(e0 + 1e-300) * 0.3, e0)
    s0 = s0.copy()
    s0[3:] = cmd_b + e0
    return s0, u, cmd_b, e0


@pytest.mark.parametrize("seed", range(5))
def test_velocity_error_decays_exponentially_single_call(seed):
    s0, u, cmd_b, e0 = _decay_setup(seed)
    T = 20 * CFG.dt
    s = propagate(s0, u, T, 2000, PARAMS_DISTINCT)
    err = s[3:] - cmd_b
    expected = e0 * np.exp(-PARAMS_DISTINCT[2:] * T)
    np.testing.assert_allclose(err, expected, rtol=1e-9, atol=0)
    assert np.all(np.abs(err) < np.abs(e0))


@pytest.mark.parametrize("seed", range(3))
def test_velocity_error_decays_exponentially_held_body_command(seed):
    """20 control periods; the inertial command is recomputed from the current
    heading each period so that the body-frame command stays fixed."""
    s0, _, cmd_b, e0 = _decay_setup(seed + 100)
    s = s0
    for k in range(1, 21):
        u_k = _inertial_of(s[2], cmd_b)
        s = propagate(s, u_k, CFG.dt, 100, PARAMS_DISTINCT)
        expected = e0 * np.exp(-PARAMS_DISTINCT[2:] * k * CFG.dt)
        np.testing.assert_allclose(s[3:] - cmd_b, expected, rtol=1e-9, atol=0)


def test_wrong_sign_loop_does_not_decay():
    """The printed law (gains of the wrong sign) makes the error grow as exp(+ct);
    the module's loop makes it shrink."""
    s0, u, cmd_b, e0 = _decay_setup(7)
    T = 20 * CFG.dt
    good = propagate(s0, u, T, 2000, PARAMS)
    wrong_params = PARAMS.copy()
    wrong_params[2:] *= -1.0  # m(-v_y w + c (v - v^d)): the printed equation
    bad = propagate(s0, u, T, 2000, wrong_params)
    ratio_good = np.abs(good[3:] - cmd_b) / np.abs(e0)
    ratio_bad = np.abs(bad[3:] - cmd_b) / np.abs(e0)
    assert np.all(ratio_good < 1.0)
    np.testing.assert_allclose(ratio_good, np.exp(-20.0 * T), rtol=1e-9)
    assert np.all(ratio_bad > 1.0)
    np.testing.assert_allclose(ratio_bad, np.exp(20.0 * T), rtol=1e-6)


def test_steady_translation_moves_along_inertial_command():
    """Zero velocity error and zero yaw: the Slider translates by u*dt exactly,
    which pins down the direction of the body-frame rotation."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        s0 = _random_state(rng)
        u = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), 0.0])
        s0[3:] = _body_of(s0[2], u)
        s = propagate(s0, u, CFG.dt, CFG.substeps, PARAMS)
        np.testing.assert_allclose(s[:2], s0[:2] + u[:2] * CFG.dt, rtol=0, atol=1e-14)
        assert s[2] == pytest.approx(s0[2], abs=1e-15)
        np.testing.assert_allclose(s[3:], s0[3:], atol=1e-14)


# ------------------------------------------------------ accuracy vs scipy
def _command(t: float) -> np.ndarray:
    return np.array([
        0.5 * np.sin(0.7 * t + 0.3),
        0.4 * np.cos(1.3 * t),
        0.5 * np.sin(2.1 * t + 1.0),
    ])


@pytest.mark.slow
def test_rk4_matches_scipy_over_10_seconds():
    dt, n = CFG.dt, 1000
    commands = np.array([_command(k * dt) for k in range(n)])
    s0 = np.array([2.0, -1.0, 0.4, 0.3, -0.2, 0.1])
    traj = rollout(s0, commands, dt, CFG.substeps, PARAMS)
    assert traj.shape == (n + 1, 6)

    ref = np.empty_like(traj)
    ref[0] = s0
    y = s0.copy()
    for k in range(n):
        cmd_b = _body_of(y[2], commands[k])  # zero-order hold, heading at period start
        sol = solve_ivp(lambda t, x: closed_loop(np.ascontiguousarray(x), cmd_b, PARAMS),
                        (0.0, dt), y, method="DOP853", rtol=1e-10, atol=1e-12)
        assert sol.success
        y = sol.y[:, -1].copy()
        # Fail fast (instead of integrating an exploding ODE) if the loop is unstable.
        assert np.all(np.abs(y[3:]) < 10.0), (k, y)
        assert np.all(np.abs(traj[k + 1] - y) < 1e-3), (k, traj[k + 1], y)
        ref[k + 1] = y

    pos_err = np.max(np.linalg.norm(traj[:, :2] - ref[:, :2], axis=1))
    head_err = np.max(np.abs(traj[:, 2] - ref[:, 2]))
    vel_err = np.max(np.abs(traj[:, 3:] - ref[:, 3:]))
    print(f"pos {pos_err:.2e} m, heading {head_err:.2e} rad, vel {vel_err:.2e}")
    assert pos_err < 1e-6, pos_err
    assert head_err < 1e-6, head_err
    assert vel_err < 1e-6, vel_err
    # The trajectory actually went somewhere (the test is not vacuous).
    assert np.ptp(ref[:, 0]) > 0.5 and np.ptp(ref[:, 2]) > 0.3


def test_rollout_equals_repeated_propagate():
    rng = np.random.default_rng(4)
    s0 = _random_state(rng)
    commands = rng.uniform(-0.5, 0.5, size=(30, 3))
    traj = rollout(s0, commands, CFG.dt, CFG.substeps, PARAMS)
    s = s0
    np.testing.assert_array_equal(traj[0], s0)
    for k in range(30):
        s = propagate(s, commands[k], CFG.dt, CFG.substeps, PARAMS)
        np.testing.assert_allclose(traj[k + 1], s, rtol=0, atol=1e-15)


# ---------------------------------------------------------------- frames
def test_inertial_to_body_and_inertial_velocity_are_consistent():
    rng = np.random.default_rng(5)
    for _ in range(500):
        s = _random_state(rng)
        th = s[2]
        ubar = inertial_velocity(s)
        # inertial_velocity is R(theta) v, w.
        np.testing.assert_allclose(ubar, _inertial_of(th, s[3:]), rtol=1e-13, atol=1e-15)
        # Rotating back gives the body velocity.
        np.testing.assert_allclose(inertial_to_body(th, ubar), s[3:], rtol=1e-12, atol=1e-15)
        # And the other way round.
        u = rng.uniform(-0.5, 0.5, size=3)
        b = inertial_to_body(th, u)
        np.testing.assert_allclose(b, _body_of(th, u), rtol=1e-13, atol=1e-15)
        s2 = s.copy()
        s2[3:] = b
        np.testing.assert_allclose(inertial_velocity(s2), u, rtol=1e-12, atol=1e-15)
        # A rotation keeps the linear speed and the yaw rate.
        assert np.hypot(b[0], b[1]) == pytest.approx(np.hypot(u[0], u[1]), rel=1e-13)
        assert b[2] == u[2]

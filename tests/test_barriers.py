"""Tests of the three barriers and their gradients (slider_gym.barriers).

Reference values are computed here independently (numpy, from the paper's
equations ``barrier_1`` to ``barrier_3`` and docs/errata.md, points 2, 4 and 5).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from slider_gym.barriers import (
    barrier_jacobian,
    barrier_values,
    bearing_error,
    cardioid,
    visual_lock,
    wrap_angle,
)
from slider_gym.config import SliderConfig

CFG = SliderConfig()
A = CFG.a
TV = CFG.theta_v
FD_H = 1e-6


def _wrap_ref(x):
    """Wrap onto [-pi, pi), written independently of the module."""
    return np.mod(np.asarray(x) + np.pi, 2 * np.pi) - np.pi


def _bearing_err_ref(states):
    states = np.asarray(states)
    psi = np.arctan2(-states[..., 1], -states[..., 0])
    return _wrap_ref(psi - states[..., 2])


def _h1_ref(rx, ry, a=A):
    r2 = rx**2 + ry**2
    return r2**2 + 4 * a * rx * r2 - 4 * a**2 * ry**2


def _random_states(rng, n, r_lo=0.2, r_hi=5.0, th_span=6 * np.pi):
    r = rng.uniform(r_lo, r_hi, n)
    phi = rng.uniform(-np.pi, np.pi, n)
    th = rng.uniform(-th_span, th_span, n)
    return np.stack([r * np.cos(phi), r * np.sin(phi), th], axis=-1)


def _away_from_wrap_cut(states, margin=1e-3):
    e = _bearing_err_ref(states)
    return np.pi - np.abs(e) > margin


def _central_fd(states):
    """d(h1, h2, h3)/d(r_x, r_y, theta) by central differences: shape (N, 3, 3)."""
    n = states.shape[0]
    jac = np.empty((n, 3, 3))
    for j in range(3):
        dx = np.zeros(3)
        dx[j] = FD_H
        hp = barrier_values(states + dx, A, TV)
        hm = barrier_values(states - dx, A, TV)
        jac[:, :, j] = (hp - hm) / (2 * FD_H)
    return jac


def _fd_agrees(an, fd, rtol=1e-6):
    """Row-wise relative agreement, relative to the row's gradient norm."""
    scale = np.linalg.norm(an, axis=-1, keepdims=True) + 1e-12
    return np.abs(an - fd) <= rtol * scale


# ----------------------------------------------------------------- gradients
@pytest.mark.slow
def test_jacobian_matches_central_finite_differences():
    rng = np.random.default_rng(10)
    x = _random_states(rng, 3000)
    x = x[_away_from_wrap_cut(x)]
    assert x.shape[0] >= 2000
    an = barrier_jacobian(x, A, TV)
    fd = _central_fd(x)
    ok = _fd_agrees(an, fd)
    bad = np.argwhere(~ok)
    assert ok.all(), f"{len(bad)} mismatches, e.g. state {x[bad[0][0]]}: {an[bad[0][0]]} vs {fd[bad[0][0]]}"
    # The structural entries are exact.
    np.testing.assert_array_equal(an[:, 0, 2], 0.0)
    np.testing.assert_array_equal(an[:, 1, 2], -1.0)
    np.testing.assert_array_equal(an[:, 2, 2], 1.0)
    np.testing.assert_array_equal(an[:, 2, :2], -an[:, 1, :2])


def test_jacobian_matches_notes_formula():
    rng = np.random.default_rng(11)
    x = _random_states(rng, 500)
    rx, ry = x[:, 0], x[:, 1]
    r2 = rx**2 + ry**2
    g1 = np.stack([4 * r2 * rx + 4 * A * r2 + 8 * A * rx**2,
                   4 * r2 * ry + 8 * A * rx * ry - 8 * A**2 * ry], axis=-1)
    an = barrier_jacobian(x, A, TV)
    np.testing.assert_allclose(an[:, 0, :2], g1, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(an[:, 1, :2], np.stack([-ry / r2, rx / r2], axis=-1), rtol=1e-12)


def test_printed_cardioid_gradient_fails_the_fd_check():
    """The paper prints a_11, a_12 with a leading minus; the FD check rejects it."""
    rng = np.random.default_rng(12)
    x = _random_states(rng, 2000)
    rx, ry = x[:, 0], x[:, 1]
    r2 = rx**2 + ry**2
    printed = np.zeros((x.shape[0], 3))
    printed[:, 0] = -(4 * r2 * rx + 4 * A * r2 + 8 * A * rx**2)
    printed[:, 1] = -(4 * r2 * ry + 8 * A * rx * ry - 8 * A**2 * ry)
    fd = _central_fd(x)[:, 0, :]
    ok_printed = _fd_agrees(printed, fd).all(axis=-1)
    assert not ok_printed.any()
    # ... while the module's gradient passes at the same states.
    assert _fd_agrees(barrier_jacobian(x, A, TV)[:, 0, :], fd).all()


# -------------------------------------------------------- 2*pi*k invariance
def _invariance_states(rng):
    rand = _random_states(rng, 400)
    # The docking heading theta ~ pi, on atan2's branch cut (r_x > 0, r_y ~ 0).
    rx = rng.uniform(0.01, 4.0, 200)
    ry = np.concatenate([np.zeros(50), -np.zeros(50), rng.uniform(-1e-9, 1e-9, 100)])
    th = np.pi + np.concatenate([np.zeros(100), rng.uniform(-1e-3, 1e-3, 100)])
    dock = np.stack([rx, ry, th], axis=-1)
    # Theta near pi at arbitrary positions.
    near_pi = _random_states(rng, 200)
    near_pi[:, 2] = np.pi + rng.uniform(-0.1, 0.1, 200)
    x = np.concatenate([rand, dock, near_pi])
    # A genuine discontinuity remains where the port is exactly behind; skip it.
    return x[_away_from_wrap_cut(x, 1e-6)]


@pytest.mark.parametrize("k", range(-3, 4))
def test_values_and_jacobian_invariant_under_2pi_k(k):
    rng = np.random.default_rng(20)
    x = _invariance_states(rng)
    xs = x.copy()
    xs[:, 2] += 2 * np.pi * k
    np.testing.assert_allclose(barrier_values(xs, A, TV), barrier_values(x, A, TV), rtol=0, atol=1e-9)
    np.testing.assert_allclose(barrier_jacobian(xs, A, TV), barrier_jacobian(x, A, TV), rtol=0, atol=1e-9)


def test_docking_heading_is_centred_not_2pi_off():
    """On the +x axis facing the port (theta = pi + 2 pi k) the error is 0, not +-2 pi."""
    for ry in (0.0, -0.0, 1e-12, -1e-12):
        for k in range(-3, 4):
            x = np.array([1.5, ry, np.pi + 2 * np.pi * k])
            h = barrier_values(x, A, TV)
            assert h[1] == pytest.approx(TV, abs=1e-9)
            assert h[2] == pytest.approx(TV, abs=1e-9)


# -------------------------------------------------------------- known points
def test_h1_zero_on_cardioid_negative_inside_positive_outside():
    phi = np.linspace(-np.pi, np.pi, 721)
    phi = phi[np.abs(phi) > 1e-3]  # the cusp itself is checked separately
    r = 2 * A * (1 - np.cos(phi))
    for scale, sign in ((1.0, 0), (0.7, -1), (1.3, +1)):
        x = np.stack([scale * r * np.cos(phi), scale * r * np.sin(phi), np.zeros_like(phi)], axis=-1)
        h1 = barrier_values(x, A, TV)[:, 0]
        rr = scale * r
        size = rr**4 + 4 * A * rr**3 + 4 * A**2 * rr**2
        if sign == 0:
            assert np.all(np.abs(h1) <= 1e-12 * size + 1e-15)
        else:
            assert np.all(np.sign(h1) == sign)
    # Named points.
    for p in ((-4 * A, 0.0), (0.0, 2 * A), (0.0, -2 * A), (0.0, 0.0)):
        assert barrier_values(np.array([*p, 0.3]), A, TV)[0] == pytest.approx(0.0, abs=1e-12)
    assert barrier_values(np.array([-A, 0.0, 0.0]), A, TV)[0] < 0
    assert barrier_values(np.array([1.0, 0.0, 0.0]), A, TV)[0] > 0
    # The keep-out is {h1 < 0}, the same as the printed polynomial.
    rng = np.random.default_rng(21)
    x = rng.uniform(-5, 5, size=(1000, 3))
    np.testing.assert_allclose(barrier_values(x, A, TV)[:, 0], _h1_ref(x[:, 0], x[:, 1]), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cardioid(x, A), _h1_ref(x[:, 0], x[:, 1]), rtol=1e-12, atol=1e-12)


def test_h2_h3_equal_theta_v_when_facing_port():
    rng = np.random.default_rng(22)
    pos = np.concatenate([
        rng.uniform(-5, 5, size=(100, 2)),
        np.stack([rng.uniform(0.05, 5, 20), np.zeros(20)], axis=-1),   # +x axis: theta = pi
        np.stack([-rng.uniform(0.05, 5, 20), np.zeros(20)], axis=-1),  # -x axis: theta = 0
    ])
    for k in range(-2, 3):
        th = np.arctan2(-pos[:, 1], -pos[:, 0]) + 2 * np.pi * k
        x = np.column_stack([pos, th])
        h = barrier_values(x, A, TV)
        np.testing.assert_allclose(h[:, 1], TV, atol=1e-9)
        np.testing.assert_allclose(h[:, 2], TV, atol=1e-9)
    # theta = pi + 2 pi k on the +x axis explicitly.
    for k in range(-2, 3):
        h = barrier_values(np.array([2.0, 0.0, np.pi + 2 * np.pi * k]), A, TV)
        assert h[1] == pytest.approx(TV, abs=1e-9) and h[2] == pytest.approx(TV, abs=1e-9)


def test_locked_iff_bearing_error_within_theta_v():
    rng = np.random.default_rng(23)
    x = _random_states(rng, 5000, r_lo=0.05)
    # Half of them close to the port's direction, so both outcomes are well sampled.
    half = x.shape[0] // 2
    x[:half, 2] = np.arctan2(-x[:half, 1], -x[:half, 0]) + rng.uniform(-2 * TV, 2 * TV, half) \
        + 2 * np.pi * rng.integers(-3, 4, half)
    e = _bearing_err_ref(x)
    keep = (np.abs(np.abs(e) - TV) > 1e-9) & (np.pi - np.abs(e) > 1e-9)
    x, e = x[keep], e[keep]
    h = barrier_values(x, A, TV)
    locked = (h[:, 1] >= 0) & (h[:, 2] >= 0)
    expected = np.abs(e) <= TV
    assert 0.2 < expected.mean() < 0.8
    np.testing.assert_array_equal(locked, expected)
    np.testing.assert_allclose(h[:, 1], TV + e, atol=1e-9)
    np.testing.assert_allclose(h[:, 2], TV - e, atol=1e-9)
    np.testing.assert_allclose(bearing_error(x), e, atol=1e-9)
    np.testing.assert_allclose(visual_lock(x, TV), h[:, 1:], atol=0)


def test_wrap_angle_range_and_values():
    rng = np.random.default_rng(24)
    x = rng.uniform(-50, 50, 10000)
    w = wrap_angle(x)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(x), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(x), atol=1e-12)
    assert wrap_angle(np.pi) == pytest.approx(-np.pi)
    assert wrap_angle(-np.pi) == pytest.approx(-np.pi)


# ------------------------------------------------------------- broadcasting
def test_broadcasting_shapes_are_consistent():
    rng = np.random.default_rng(30)
    x6 = np.column_stack([_random_states(rng, 24), rng.uniform(-1, 1, (24, 3))])
    x3 = x6[:, :3]
    v3, j3 = barrier_values(x3, A, TV), barrier_jacobian(x3, A, TV)
    assert v3.shape == (24, 3) and j3.shape == (24, 3, 3)
    # (N, 6): the velocities are ignored.
    np.testing.assert_array_equal(barrier_values(x6, A, TV), v3)
    np.testing.assert_array_equal(barrier_jacobian(x6, A, TV), j3)
    # (3,) and (6,): single states.
    for i in (0, 5, 23):
        for s in (x3[i], x6[i]):
            v, j = barrier_values(s, A, TV), barrier_jacobian(s, A, TV)
            assert v.shape == (3,) and j.shape == (3, 3)
            np.testing.assert_array_equal(v, v3[i])
            np.testing.assert_array_equal(j, j3[i])
    # (A, B, 3) and (A, B, 6).
    for xb in (x3.reshape(4, 6, 3), x6.reshape(4, 6, 6), x3.reshape(2, 3, 4, 3)):
        v, j = barrier_values(xb, A, TV), barrier_jacobian(xb, A, TV)
        assert v.shape == xb.shape[:-1] + (3,) and j.shape == xb.shape[:-1] + (3, 3)
        np.testing.assert_array_equal(v.reshape(-1, 3), v3)
        np.testing.assert_array_equal(j.reshape(-1, 3, 3), j3)
    # Helpers keep the leading shape.
    xb = x3.reshape(4, 6, 3)
    assert cardioid(xb, A).shape == (4, 6)
    assert visual_lock(xb, TV).shape == (4, 6, 2)
    assert bearing_error(xb).shape == (4, 6)
    # Lists work too; a non-contiguous view too.
    np.testing.assert_array_equal(barrier_values(x3[0].tolist(), A, TV), v3[0])
    np.testing.assert_array_equal(barrier_values(x6[::2, :3], A, TV), v3[::2])


@pytest.mark.parametrize("shape", [(5, 2), (2,), (4, 3, 1), (0,), (3, 0)])
def test_wrong_last_axis_raises(shape):
    x = np.zeros(shape)
    with pytest.raises(ValueError):
        barrier_values(x, A, TV)
    with pytest.raises(ValueError):
        barrier_jacobian(x, A, TV)


def test_scalar_state_raises():
    with pytest.raises(ValueError):
        barrier_values(1.0, A, TV)
    with pytest.raises(ValueError):
        barrier_jacobian(1.0, A, TV)


# ------------------------------------------------------------------- origin
def test_no_nan_at_or_near_the_port():
    ths = np.array([-7.0, -np.pi, 0.0, 1.0, np.pi, 3 * np.pi])
    pts = [(0.0, 0.0), (-0.0, -0.0), (0.0, -0.0), (1e-300, 0.0), (0.0, 1e-160), (1e-155, -1e-155)]
    x = np.array([[px, py, th] for px, py in pts for th in ths])
    v, j = barrier_values(x, A, TV), barrier_jacobian(x, A, TV)
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(j))
    # At the exact origin h1 and its gradient vanish (the cusp).
    origin = np.array([0.0, 0.0, 0.5, 0.1, 0.2, 0.3])
    v0, j0 = barrier_values(origin, A, TV), barrier_jacobian(origin, A, TV)
    assert np.all(np.isfinite(v0)) and np.all(np.isfinite(j0))
    assert v0[0] == 0.0
    np.testing.assert_array_equal(j0[0], 0.0)
    # h2, h3 there are still a consistent pair (h2 + h3 = 2 theta_v).
    assert v0[1] + v0[2] == pytest.approx(2 * TV)


# ------------------------------------------------------------------ headings of any size
def _reduce_exact(theta: float) -> float:
    """``theta`` modulo the true 2 pi onto [-pi, pi), with 80 digits of pi (enough below 1e40 rad; the float is exact in decimal)."""
    import decimal

    ctx = decimal.Context(prec=400)
    pi = decimal.Decimal("3.14159265358979323846264338327950288419716939937510582097494459230781640628620899")
    two_pi = ctx.multiply(2, pi)
    x = decimal.Decimal(theta)
    r = ctx.subtract(x, ctx.multiply(two_pi, ctx.divide_int(ctx.add(x, pi), two_pi)))
    if r < -pi:
        r = ctx.add(r, two_pi)
    return float(r)


HUGE = [1e6, 1e12, 1e17, -1e17, 123456789.123, 7.7e25]


@pytest.mark.parametrize("theta", HUGE)
def test_a_huge_heading_is_wrapped_exactly(theta):
    from slider_gym.barriers import wrap_heading

    ref = _reduce_exact(theta)
    assert -math.pi <= ref < math.pi
    assert abs(wrap_heading(theta) - ref) <= 4e-16
    assert abs(float(wrap_angle(theta)) - ref) <= 4e-16
    assert abs(wrap_angle(np.array([theta, 0.5]))[0] - ref) <= 4e-16
    # the plant's cos and sin agree with the reduced heading
    assert abs(math.cos(theta) - math.cos(ref)) <= 1e-15 and abs(math.sin(theta) - math.sin(ref)) <= 1e-15


@pytest.mark.parametrize("theta", HUGE)
def test_barriers_at_a_huge_heading_are_those_at_the_heading_mod_2pi(theta):
    ref = _reduce_exact(theta)
    rng = np.random.default_rng(3)
    pos = np.concatenate([[[2.0, 0.5], [2.0, 0.0], [-3.0, 1.0]], rng.uniform(-4, 4, (20, 2))])
    big = np.column_stack([pos, np.full(len(pos), theta)])
    small = np.column_stack([pos, np.full(len(pos), ref)])
    np.testing.assert_allclose(barrier_values(big, A, TV), barrier_values(small, A, TV), rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(barrier_jacobian(big, A, TV), barrier_jacobian(small, A, TV))
    # the lock is that of the reduced heading (at [2, 0, 1e17] the float wrap used to report h2 = h3 = theta_v)
    lock_big = np.all(visual_lock(big, TV) >= 0, axis=-1)
    lock_small = np.all(visual_lock(small, TV) >= 0, axis=-1)
    np.testing.assert_array_equal(lock_big, lock_small)


def test_headings_within_the_direct_range_wrap_as_the_plain_formula():
    """Up to WRAP_DIRECT the wrap is the plain formula, bit for bit (the arithmetic of every episode)."""
    from slider_gym.barriers import WRAP_DIRECT, wrap_heading

    x = np.linspace(-WRAP_DIRECT, WRAP_DIRECT, 10001)
    plain = x - 2 * np.pi * np.floor((x + np.pi) / (2 * np.pi))
    assert wrap_angle(x).tobytes() == plain.tobytes()
    assert all(wrap_heading(v) == p for v, p in zip(x[::97], plain[::97]))

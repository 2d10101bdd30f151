"""The continuum verification (shields.continuum): its enclosure holds the row, its certificates re-prove, and it
finds the hole the grid stepped over."""

import dataclasses
import math

import numpy as np
import pytest

from shields import continuum, envelope
from shields.certify import ConfigRejected, certify
from shields.delay import design_config
from slider_gym.config import REALISTIC, SliderConfig, Uncertainty

CONFIGS = {
    "default": SliderConfig(),
    "cubic, k = 5": SliderConfig(alpha="cubic", k=5.0),
    "20 Hz, c = 40, k = 20": SliderConfig(dt=0.05, c=40.0, k=20.0, u_max=1.0),
    "the estimate": SliderConfig(uncertainty=Uncertainty(position_error=1e-3, heading_error=1e-3,
                                                         velocity_error=1e-3, yaw_rate_error=1e-3)),
    "the plant": SliderConfig(uncertainty=Uncertainty(gain_ratio=(0.9, 1.1), mass_ratio=(0.96, 1.04),
                                                      inertia_ratio=(0.96, 1.04), force=0.08, torque=0.004)),
    "realistic": SliderConfig(uncertainty=REALISTIC),
}


def _boxes(cfg, rng, n, row):
    """Random boxes of widths from 1e-9 to 1e-1: for the keep-out, around the cardioid's boundary, the funnel near
    the port and the velocity set's corners; for the capture disk's row, in and around the disk."""
    _, _, lo, hi = continuum.domain_params(cfg, row)
    for i in range(n):
        if row == "capture":
            rad, ang = cfg.capture * math.sqrt(rng.uniform(0.0, 1.1)), rng.uniform(-math.pi, math.pi)
            cx, cy = rad * math.cos(ang), rad * math.sin(ang)
        elif i % 3 == 0:
            cx, cy = rng.uniform(0.045, 0.3), rng.uniform(-0.03, 0.03)
        else:
            phi = rng.uniform(-math.pi, math.pi)
            r = 2.0 * cfg.a * (1.0 - math.cos(phi)) * rng.uniform(0.98, 1.3)
            cx, cy = r * math.cos(phi), r * math.sin(phi)
        q = rng.uniform(lo[2], hi[2], 2) if i % 2 else np.sign(rng.uniform(-1, 1, 2)) * rng.uniform(0.0, 0.06, 2)
        centre = np.array([cx, cy, q[0], q[1], rng.uniform(lo[4], hi[4])])
        top = 1e-2 if row == "capture" else 1e-1
        half = np.array([1.0, 1.0, 0.3, 0.3, 0.5]) * top * 10.0 ** rng.uniform(-8, 0) * rng.uniform(0.2, 1.0, 5)
        yield centre - half, centre + half


@pytest.mark.parametrize("row", continuum.ROWS)
@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_the_enclosure_bounds_the_row_at_every_point_of_a_box_and_is_tight_on_small_ones(name, row):
    """At points of random boxes (half at the corners of the velocity and the yaw rate), the row's ``b - reach`` as
    shields.margins.derived_row computes it is at most the box's bound, and no box holding a point of the domain is
    called outside it; on boxes 1e-10 wide the bound is within 1e-6 of the row's size of the point's value (a term
    dropped or doubled fails one or the other)."""
    cfg = CONFIGS[name]
    params = continuum.domain_params(cfg, row)
    sp, dom, _, _ = params
    rng = np.random.default_rng(7)
    n_in = 0
    for lo, hi in _boxes(cfg, rng, 1500, row):
        status, upper, scale = continuum._cell_bound(lo, hi, sp, dom)
        for k in range(8):
            u = rng.uniform(0.0, 1.0, 5)
            if k % 2:
                u[2:] = np.round(u[2:])
            p = lo + u * (hi - lo)
            value, inside = continuum.point_excess(cfg, p, heading=rng.uniform(-math.pi, math.pi), row=row,
                                                   params=params)
            if not inside:
                continue
            n_in += 1
            assert status != continuum.OUTSIDE, (lo, hi, p)
            assert value <= upper + 1e-12 * (abs(upper) + scale), (lo, hi, p, value, upper)
    assert n_in > 1500
    tight = 0
    for lo, hi in _boxes(cfg, rng, 600, row):
        mid = 0.5 * (lo + hi)
        value, inside = continuum.point_excess(cfg, mid, row=row, params=params)
        if not inside:
            continue
        status, upper, scale = continuum._cell_bound(mid - 1e-10, mid + 1e-10, sp, dom)
        assert value <= upper and upper - value <= 1e-6 * scale, (mid, value, upper, scale)
        tight += 1
    assert tight > 100


SHIPPED = {"default": SliderConfig(), "realistic": SliderConfig(uncertainty=REALISTIC)}
"""The configs of the shipped certificates (shields/certificates/NAME.npz, NAME-capture.npz)."""


@pytest.fixture(scope="module")
def default_certificate():
    codes, digest, config, row = continuum.load(continuum.CERT_DIR / "default.npz")
    assert row == "keepout"
    return codes, digest, config


@pytest.mark.parametrize("name", sorted(SHIPPED))
@pytest.mark.parametrize("row", continuum.ROWS)
def test_the_shipped_certificates_are_re_proved_by_the_current_code(name, row):
    """Every leaf of each shipped certificate is again outside the envelope or proved, the tree tiles the root box
    (the replay reads it to its end), and it was built for these very parameters."""
    path = continuum.CERT_DIR / (f"{name}.npz" if row == "keepout" else f"{name}-{row}.npz")
    codes, digest, config, saved_row = continuum.load(path)
    assert config == repr(SHIPPED[name]) and saved_row == row
    cert = continuum.check(SHIPPED[name], codes, row)
    assert cert.holds and cert.open == 0 and cert.whole
    assert cert.digest == digest
    assert cert.proved > 40 and cert.worst < 0.0
    if row == "keepout":
        assert cert.proved > 100_000 and cert.outside > 100_000


def test_a_tampered_certificate_fails(default_certificate):
    """A tree that ends early or has a node left over does not tile the box (an error); a tree whose root is a leaf
    leaves the whole table unproved; the default's tree does not prove a config with a slower loop."""
    codes, digest, _ = default_certificate
    with pytest.raises(ValueError, match="does not tile"):
        continuum.check(SliderConfig(), codes[:1])
    with pytest.raises(ValueError, match="does not tile"):
        continuum.check(SliderConfig(), np.zeros(2, dtype=np.uint8))
    assert continuum.check(SliderConfig(), np.zeros(1, dtype=np.uint8)).open == 1
    other = continuum.check(SliderConfig(dt=0.02), codes)
    assert not other.holds and other.open > 0 and other.digest != digest


def test_the_search_proves_a_small_table_whole_and_its_certificate_re_proves():
    """The search itself, over a whole domain: a config with a small cardioid (a = 0.15 m) on a 2 m table is proved
    with no open piece, for both rows, and the trees it writes re-prove."""
    small = SliderConfig(table_half_x=1.0, table_half_y=1.0, start_r_min=0.5, start_r_max=0.9, a=0.15)
    for row in continuum.ROWS:
        cert, open_boxes = continuum.verify(small, row, max_depth=60)
        assert cert.holds and cert.whole and len(open_boxes) == 0 and cert.proved > 40
        again = continuum.check(small, cert.codes, row)
        assert again.holds and (again.proved, again.outside) == (cert.proved, cert.outside)


OLD_REALISTIC = dataclasses.replace(REALISTIC, gain_ratio=(0.99, 1.01), mass_ratio=(0.99, 1.01),
                                    inertia_ratio=(0.99, 1.01))
"""The realistic preset of 0.8.0 and 0.9.0 (gains, mass and inertia to 1%), which the grid certified while it
sampled the true velocities only."""


def test_the_hole_the_grid_stepped_over_is_an_estimate_outside_the_velocity_set():
    """With the gains to 1% and a one-period delay the prediction's velocity can be 6.9 mm/s off. A true state in the
    envelope (on the funnel's axis at 5.02 cm, at the velocity set's corner, turning at its bound) has a prediction
    within that error where the row (shields.margins.derived_row) asks for more than the box delivers: no command
    is feasible there, and before the grid sampled the estimate's velocities the shield fell back there. The grid
    now rejects the config (so the shield refuses it); the realistic preset (0.5%) is certified."""
    cfg = SliderConfig(uncertainty=OLD_REALISTIC)
    design = design_config(cfg)
    _, dom, _, _ = continuum.domain_params(design)
    true = np.array([0.0502, 0.0, 0.0, -0.02850678, 0.02850678, 0.5020633])
    assert envelope(true, design).keepout
    spread = dom[continuum.D_EV] * 0.999 / math.sqrt(2.0)
    est = true + np.array([0.0, 0.0, 0.0, -spread, spread, 0.00046])
    assert math.hypot(*(est - true)[3:5]) <= dom[continuum.D_EV]
    value, inside = continuum.point_excess(design, [est[0], est[1], est[3], est[4], est[5]])
    assert inside and value > 0.0
    with pytest.raises(ConfigRejected) as rejected:
        certify(cfg)
    assert rejected.value.where == "the safe set near the port"
    assert certify(SliderConfig(uncertainty=REALISTIC)) > 0.0
    # the search, looking at a box of estimates around it, cannot prove it and samples a state with no command
    half = np.array([2e-4, 2e-4, 2e-4, 2e-4, 2e-3])
    p = np.array([est[0], est[1], est[3], est[4], est[5]])
    cert, open_boxes = continuum.verify(design, root=(p - half, p + half), max_depth=8, n_open=64)
    assert not cert.holds and not cert.whole and len(open_boxes) > 0
    worst, where = continuum.worst_in(design, open_boxes, n=40)
    assert worst > 0.0 and continuum.point_excess(design, where) == (worst, True)
    with pytest.raises(ValueError, match="whole domain"):
        cert.save("unused.npz")


@pytest.mark.parametrize("kw, match", [(dict(c=(20.0, 18.0, 20.0)), "gains differ"),
                                       (dict(station_motion="circle"), "port moves"),
                                       (dict(margin=0.0), "plain QP")])
def test_configs_it_does_not_cover_are_refused_by_name(kw, match):
    cfg = SliderConfig(**kw)
    assert match in continuum.applies(cfg)
    with pytest.raises(ValueError, match=match):
        continuum.verify(cfg)

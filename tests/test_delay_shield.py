"""The shield through an actuation delay: the prediction is the plant's own period on the exact model, and its
error bound holds on every plant within the declared uncertainty (``shields.delay``)."""

import dataclasses
import math

import numpy as np
import pytest

from experiments.falsification import boundary_starts
from shields import Shield, envelope
from shields.infos import EnvelopeFlag
from shields.delay import design_config, predict_into, prediction_errors
from shields.envelope import velocity_set
from slider_gym import kernels
from slider_gym.config import INTEGRATOR_RTOL, SliderConfig, Uncertainty

EST = dict(position_error=2e-4, heading_error=2e-4, velocity_error=4e-4, yaw_rate_error=4e-4)
PLANT = dict(gain_ratio=(0.99, 1.01), mass_ratio=(0.98, 1.02), inertia_ratio=(0.98, 1.02), force=0.08, torque=0.004)


def _period(x, u, theta_cmd, plant, task):
    out_state, out = np.empty(6), np.empty(kernels.N_OUT)
    assert kernels.task_period(x, u, theta_cmd, plant, task, out_state, out) == kernels.OK
    return out_state


@pytest.mark.parametrize("d", [1, 2, 3])
def test_the_prediction_is_the_plants_period_on_the_exact_model(d):
    cfg = SliderConfig(uncertainty=Uncertainty(delay=d))
    plant, task = kernels.plant_vector(cfg), kernels.task_params(cfg)
    rng = np.random.default_rng(d)
    umax = np.asarray(cfg.u_max)
    for _ in range(50):
        x = np.concatenate([rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi, 1), rng.uniform(-0.5, 0.5, 3)])
        pending = rng.uniform(-0.7, 0.7, (d, 3))  # beyond the box too: both clip it
        truth = x.copy()
        for k in range(d):
            truth = _period(truth, pending[k], truth[2], plant, task)
        pred = np.empty(6)
        predict_into(x, pending, d, plant, cfg.dt, cfg.substeps, umax, pred)
        assert np.array_equal(pred, truth)


def _corners(lo, hi):
    return (lo, hi) if lo != hi else (lo,)


CASES = [
    ("estimate", dict(EST), (20.0, 20.0, 20.0)),
    ("plant", dict(PLANT), (20.0, 20.0, 20.0)),
    ("force", dict(force=0.08), (20.0, 20.0, 20.0)),
    ("all", dict(EST, **PLANT), (20.0, 20.0, 20.0)),
    ("all, c1 != c2", dict(EST, **PLANT), (20.0, 19.0, 20.0)),
]


@pytest.mark.parametrize("d", [1, 2])
@pytest.mark.parametrize("name,un,c", CASES, ids=[c[0] for c in CASES])
def test_the_prediction_error_bound_holds_on_every_declared_plant(name, un, c, d):
    """From true states in the velocity set, commands at the box's corners, the estimate's error at its bound in
    random directions, the plant at its corners and the command rotated with a heading error at its bound each
    period: the true state after ``d`` periods is within :func:`prediction_errors` of the prediction, per
    component; and the bound is not loose by more than a few times (so a dropped term would show)."""
    cfg = SliderConfig(c=c, uncertainty=Uncertainty(delay=d, **un))
    design = design_config(cfg)
    vs = velocity_set(design)
    speed = math.hypot(vs.absolute(cfg, 0), vs.absolute(cfg, 1))
    yaw_rate = vs.yaw_rate(cfg)
    bound = np.array(prediction_errors(cfg, speed, yaw_rate))
    model, task = kernels.plant_vector(cfg), kernels.task_params(cfg)
    u_ = cfg.uncertainty
    plants = [kernels.plant_vector(cfg, g, m, i, (fx, fy), tz)
              for g in _corners(*u_.gain_ratio) for m in _corners(*u_.mass_ratio) for i in _corners(*u_.inertia_ratio)
              for fx, fy in ([(u_.force, 0.0), (0.0, -u_.force)] if u_.force else [(0.0, 0.0)])
              for tz in _corners(-u_.torque, u_.torque)]
    rng = np.random.default_rng(7)
    umax = np.asarray(cfg.u_max)
    # where a disturbance acts the simulator integrates the period by RK4, which follows the model's lag within
    # INTEGRATOR_RTOL of the velocity's distance to its command (slider_gym.config); the prediction is exact
    lag = d * INTEGRATOR_RTOL * (math.hypot(*umax[:2]) + speed + umax[2] + yaw_rate)
    slack = np.array([lag * d * cfg.dt, lag * d * cfg.dt, lag, lag])
    worst = np.zeros(4)
    for _ in range(300):
        lim = [vs.absolute(cfg, 0), vs.absolute(cfg, 1)]
        vi = rng.choice([-1.0, 1.0], 2) * lim * rng.uniform(0.7, 1.0, 2)  # inertial, in the set
        th = rng.uniform(-np.pi, np.pi)
        cth, sth = math.cos(th), math.sin(th)
        x = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), th, cth * vi[0] + sth * vi[1], -sth * vi[0] + cth * vi[1],
                      rng.choice([-1.0, 1.0]) * yaw_rate * rng.uniform(0.7, 1.0)])
        pending = rng.choice([-1.0, 1.0], (d, 3)) * umax
        dirs = rng.normal(size=(2, 2))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        err = np.array([*(u_.position_error * dirs[0]), rng.choice([-1, 1]) * u_.heading_error,
                        *(u_.velocity_error * dirs[1]), rng.choice([-1, 1]) * u_.yaw_rate_error])
        x_hat = x + err
        pred = np.empty(6)
        predict_into(x_hat, pending, d, model, cfg.dt, cfg.substeps, umax, pred)
        plant = plants[rng.integers(len(plants))]
        truth = x.copy()
        for k in range(d):
            rot = rng.choice([-1.0, 1.0]) * u_.heading_error
            truth = _period(truth, pending[k], truth[2] + rot, plant, task)
        dev = np.array([math.hypot(*(truth[:2] - pred[:2])), abs(truth[2] - pred[2]),
                        math.hypot(*(truth[3:5] - pred[3:5])), abs(truth[5] - pred[5])])
        worst = np.maximum(worst, dev)
        assert np.all(dev <= bound * (1 + 1e-9) + slack), (name, dev, bound)
    # not loose beyond a few times: the largest components are within 10x of what was reached
    big = bound > 1e-9
    assert np.all(worst[big] >= 0.1 * bound[big]), (name, worst, bound)


def test_the_design_takes_the_predictions_errors_and_the_exact_model_none():
    exact = SliderConfig(uncertainty=Uncertainty(delay=2))
    assert design_config(exact).uncertainty == Uncertainty()  # the exact model's prediction is exact
    cfg = SliderConfig(uncertainty=Uncertainty(delay=1, **EST, force=0.04))
    un = design_config(cfg).uncertainty
    assert un.delay == 0 and un.force == 0.04
    assert un.position_error > EST["position_error"] and un.heading_error > EST["heading_error"]
    # the fixed point: the errors from the design's own velocity set do not exceed its errors
    vs = velocity_set(design_config(cfg))
    e = prediction_errors(cfg, math.hypot(vs.absolute(cfg, 0), vs.absolute(cfg, 1)), vs.yaw_rate(cfg))
    assert all(a <= b for a, b in zip(e, (un.position_error, un.heading_error, un.velocity_error,
                                          un.yaw_rate_error)))


def test_a_delay_with_a_moving_station_or_too_much_gain_error_is_rejected_by_name():
    with pytest.raises(ValueError, match="delay"):
        Shield(SliderConfig(station_motion="constant", uncertainty=Uncertainty(delay=1)))
    with pytest.raises(ValueError, match="delay"):
        Shield(SliderConfig(uncertainty=Uncertainty(delay=2, gain_ratio=(0.8, 1.2))))


def test_the_delayed_shield_needs_the_commands_in_flight_and_projects_at_the_prediction():
    cfg = SliderConfig(uncertainty=Uncertainty(delay=2))
    sh = Shield(cfg)
    x = np.array([2.0, 0.3, np.pi, 0.1, 0.0, 0.05])
    pending = np.array([[-0.2, 0.0, 0.0], [-0.3, 0.1, 0.0]])
    with pytest.raises(ValueError, match="pending is required"):
        sh.project(x, [-0.3, 0.0, 0.0])
    with pytest.raises(ValueError, match="pending"):
        sh.project(x, [-0.3, 0.0, 0.0], pending=pending[:1])
    with pytest.raises(ValueError, match="pending is required"):
        sh.project_batch(x[None, :], np.array([[-0.3, 0.0, 0.0]]))
    plain = Shield(SliderConfig())
    at = sh.predict(x, pending)
    batch = sh.project_batch(np.array([x, x]), np.array([[-0.5, 0.5, 0.5]] * 2), theta_v=np.full(2, cfg.theta_v),
                             pending=np.array([pending, pending]))
    single = sh.project(x, [-0.5, 0.5, 0.5], pending=pending)
    assert np.array_equal(batch.u[0], single.u) and np.array_equal(batch.u[1], single.u)
    assert not np.array_equal(at, x)
    r, r0 = sh.project(x, [-0.5, 0.5, 0.5], pending=pending), plain.project(at, [-0.5, 0.5, 0.5])
    assert np.array_equal(r.u, r0.u) and r.status == r0.status  # the exact model: the undelayed shield at it


def test_the_envelope_leaves_out_starts_whose_flight_breaks_the_keepout():
    """Starts on the keep-out's boundary (B1 = 0), moving: without a delay each is in the envelope (the shield
    brakes at once); with zero commands in flight many are not, and the envelope names the flight."""
    base = SliderConfig()
    starts = boundary_starts(base, 100, np.random.default_rng(0), moving=True)
    assert all(envelope(s, base).keepout for s in starts)
    for d in (1, 2):
        cfg = dataclasses.replace(base, uncertainty=Uncertainty(delay=d))
        covers = [envelope(s, cfg) for s in starts]
        out = [c for c in covers if not c.keepout]
        assert 10 <= len(out) <= 95
        assert all("in flight" in c.reason and c.flags & EnvelopeFlag.DELAY for c in out)


def test_the_realistic_preset_is_certified_with_its_delay():
    """``slider_gym.config.REALISTIC`` (``evaluate.py --preset realistic``): its design carries the estimate's
    errors through one period, larger than declared, and the certification accepts it."""
    from shields.certify import certify
    from slider_gym.config import PRESETS, REALISTIC

    assert PRESETS["realistic"] is REALISTIC and REALISTIC.delay == 1 and PRESETS["paper"] == Uncertainty()
    cfg = SliderConfig(uncertainty=REALISTIC)
    un = design_config(cfg).uncertainty
    assert un.position_error > REALISTIC.position_error and un.velocity_error > REALISTIC.velocity_error
    assert certify(cfg) > 0.0

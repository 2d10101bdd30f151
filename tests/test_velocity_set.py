"""The envelope's velocity set (``shields.envelope.velocity_set``) is kept by the lagged plant.

The shield holds each command within its box at the sample (``u_max``, and ``port_speed_gain`` times the distance
about the port's velocity). The body velocity lags towards the command, the box shrinks as the Slider closes in,
and the heading turns the velocity: the plain box is not invariant, and the certification and the envelope use the
enlarged set instead (docs/safety.md, "The velocity set"). These tests drive the plant with the box's corners,
the commands that overshoot most, and check the set at every sample and at instants between them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from shields.envelope import envelope, velocity_set
from slider_gym import kernels
from slider_gym.config import SliderConfig
from slider_gym.dynamics import inertial_to_body, propagate_body

CONFIGS = {"default": {}, "c=5": {"c": 5.0}, "c=40": {"c": 40.0}, "dt=0.05": {"dt": 0.05},
           "c=5, u_max=1": {"c": 5.0, "u_max": 1.0}, "c=5, dt=0.05": {"c": 5.0, "dt": 0.05}}
FINE = 8  # instants per period at which the set is checked between samples


def _run(cfg: SliderConfig, seed: int, plant=None, start: str = "set"):
    """Drive the plant from the corner of the velocity set (``start="set"``) or of the plain box (``"box"``),
    heading for the port, with box-corner commands towards it and the yaw command at its limit; returns the
    largest ratios of the velocity's components (and the yaw rate) to the set's bounds, and of the components to
    the plain box's, over the samples and FINE instants between them."""
    vs = velocity_set(cfg)
    rng = np.random.default_rng(seed)
    plant = kernels.plant_vector(cfg) if plant is None else plant
    d0 = rng.uniform(0.2, 3.0)
    ang = rng.uniform(-math.pi, math.pi)
    r = d0 * np.array([math.cos(ang), math.sin(ang)])
    lim = vs.limits(cfg, d0) if start == "set" else [min(cfg.u_max[j], cfg.port_speed_gain * d0) for j in range(2)]
    vel = -np.sign(r) * np.array(lim) * 0.999  # at the corner, towards the port
    theta = rng.uniform(-math.pi, math.pi)
    x = np.array([r[0], r[1], theta, *inertial_to_body(theta, np.r_[vel, 0.0])[:2],
                  rng.choice((-1.0, 1.0)) * cfg.u_max[2]])
    worst_set, worst_box = 0.0, 0.0
    turn = rng.choice((-1.0, 1.0))
    for _ in range(int(round(4.0 / cfg.dt))):
        d = math.hypot(x[0], x[1])
        box = [min(cfg.u_max[j], cfg.port_speed_gain * max(d, cfg.capture)) for j in range(2)]
        side = -np.sign(x[:2]) if rng.uniform() < 0.8 else rng.choice((-1.0, 1.0), size=2)
        u = np.r_[side * box, turn * cfg.u_max[2]]
        if rng.uniform() < 0.05:
            turn = -turn
        cmd = inertial_to_body(x[2], u)
        cur = x
        for _ in range(FINE):
            cur = propagate_body(cur, cmd, cfg.dt / FINE, 1, plant)
            c, s = math.cos(cur[2]), math.sin(cur[2])
            rd = np.array([c * cur[3] - s * cur[4], s * cur[3] + c * cur[4]])
            dist = math.hypot(cur[0], cur[1])
            bound = vs.limits(cfg, dist)
            plain = [min(cfg.u_max[j], cfg.port_speed_gain * max(dist, cfg.capture)) for j in range(2)]
            worst_set = max(worst_set, *(abs(rd[j]) / bound[j] for j in range(2)),
                            abs(cur[5]) / vs.yaw_rate(cfg))
            worst_box = max(worst_box, *(abs(rd[j]) / plain[j] for j in range(2)))
        x = cur
        if math.hypot(x[0], x[1]) < 0.5 * cfg.capture:
            break
    return worst_set, worst_box


@pytest.mark.parametrize("name", CONFIGS)
def test_the_lagged_plant_stays_in_the_velocity_set(name):
    cfg = SliderConfig(**CONFIGS[name])
    worst_set = max(_run(cfg, seed)[0] for seed in range(12))
    assert worst_set <= 1.0 + 1e-9, worst_set
    # from the plain box's corner the same commands carry the velocity out of the plain box: it is not kept
    worst_box = max(_run(cfg, seed, start="box")[1] for seed in range(12))
    assert worst_box > 1.005, worst_box


def test_the_velocity_set_holds_on_the_slowest_declared_plant():
    cfg = SliderConfig(c=10.0, uncertainty={"gain_ratio": (0.8, 1.25), "mass_ratio": (0.95, 1.05)})
    slow = kernels.plant_vector(cfg, gain_ratio=0.8, mass_ratio=1.05)
    worst = max(_run(cfg, seed, slow)[0] for seed in range(12))
    assert worst <= 1.0 + 1e-9, worst


def test_the_envelope_uses_the_velocity_set():
    cfg = SliderConfig()
    vs = velocity_set(cfg)
    assert 1.0 < vs.lam < 1.2 and vs.delta == 0.0
    d = 0.4
    lim = cfg.port_speed_gain * d
    inside = [d, 0.0, math.pi, -(vs.lam * lim) * 0.999, 0.0, 0.0]  # heading pi: body +x is inertial -x
    outside = [d, 0.0, math.pi, -(vs.lam * lim) * 1.001, 0.0, 0.0]
    assert envelope(inside, cfg).keepout
    assert not envelope(outside, cfg).keepout and "velocity set" in envelope(outside, cfg).reason

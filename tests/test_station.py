"""A moving docking station: the trajectories, the task relative to the port, and the shield's guarantee.

The two tests that carry the moving station's claim are
:func:`test_on_a_moving_port_the_shielded_nominal_docks_without_violations` and
:func:`test_a_fixed_port_shield_on_a_moving_port_violates`.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import slider_gym  # noqa: F401  (registers SliderDock-v0)
from agents.nominal import NominalController
from shields import Shield, ShieldWrapper
from shields.certify import certify
from shields.infos import Status
from slider_gym import station
from slider_gym.config import SliderConfig
from slider_gym.wrappers import ExactState

MOTIONS = ("constant", "circle", "random")


def _path(cfg: SliderConfig, seed: int = 0, t_end: float = 200.0, n: int = 20001) -> tuple[np.ndarray, np.ndarray]:
    traj = station.trajectory(cfg, np.random.default_rng(seed))
    t = np.linspace(0.0, t_end, n)
    out = np.empty((n, 6))
    for i, ti in enumerate(t):
        station.port_state(traj, ti, out[i])
    return t, out


@pytest.mark.parametrize("motion", MOTIONS)
@pytest.mark.parametrize("speed, turn", [(0.05, 0.1), (0.2, 0.5)])
def test_trajectories_start_at_the_origin_and_respect_their_bounds(motion, speed, turn):
    cfg = SliderConfig(station_motion=motion, station_speed=speed, station_turn_rate=turn)
    vmax, amax = station.bounds(cfg)
    for seed in range(3):
        t, p = _path(cfg, seed)
        assert np.all(p[0, :2] == 0.0)
        sp = np.hypot(p[:, 2], p[:, 3])
        acc = np.hypot(p[:, 4], p[:, 5])
        assert sp.max() <= vmax * (1 + 1e-12) and acc.max() <= amax * (1 + 1e-12) + 1e-15
        assert sp.max() > 0.5 * vmax  # it does move
        # the velocity and acceleration are the derivatives of the position and velocity (central
        # differences: error <= dt^2 / 6 times the next derivative, at most speed * turn^2 and speed * turn^3)
        dt = t[1] - t[0]
        for pos, vel, bound in ((0, 2, speed * turn ** 2), (1, 3, speed * turn ** 2), (2, 4, speed * turn ** 3),
                                (3, 5, speed * turn ** 3)):
            np.testing.assert_allclose(np.gradient(p[:, pos], dt)[1:-1], p[1:-1, vel], rtol=0, atol=dt ** 2 * bound)


def test_the_random_path_is_seeded():
    cfg = SliderConfig(station_motion="random")
    a, b, c = (station.trajectory(cfg, np.random.default_rng(s)) for s in (1, 1, 2))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    with pytest.raises(ValueError, match="random generator"):
        station.trajectory(cfg)


def test_station_config_is_validated():
    with pytest.raises(ValueError, match="station_motion"):
        SliderConfig(station_motion="wobbly")
    with pytest.raises(ValueError, match="station_speed"):
        SliderConfig(station_speed=0.3)  # u_max / 2 = 0.25: the Slider could not keep up
    with pytest.raises(ValueError, match="station_turn_rate"):
        SliderConfig(station_turn_rate=0.0)


def test_the_fixed_port_is_the_paper_task():
    env = gym.make("SliderDock-v0")
    _, info = env.reset(seed=3)
    assert np.all(info["port"] == 0.0)
    _, _, _, _, info = env.step(np.zeros(3))
    assert np.all(info["port"] == 0.0)


@pytest.mark.parametrize("motion", MOTIONS)
def test_the_task_is_relative_to_the_port(motion):
    """Observation, barriers, distance and the docked test are all in the port's frame; the env's
    port follows the trajectory at the period's end."""
    env = gym.make("SliderDock-v0", config={"station_motion": motion})
    obs, info = env.reset(seed=5)
    base = env.unwrapped
    for k in range(200):
        obs, _, term, trunc, info = env.step(np.array([0.05, -0.02, 0.01]))
        expect = np.empty(6)
        station.port_state(base.trajectory, (k + 1) * base.config.dt, expect)
        np.testing.assert_array_equal(info["port"], expect)
        s, p = info["state"], info["port"]
        rel = s[:2] - p[:2]
        np.testing.assert_allclose(obs[:2], rel, rtol=1e-6, atol=1e-6)
        c, sn = math.cos(s[2]), math.sin(s[2])
        vrel = np.array([c * s[3] - sn * s[4], sn * s[3] + c * s[4]]) - p[2:4]
        np.testing.assert_allclose(obs[4:6], vrel, rtol=1e-5, atol=1e-6)
        r2 = rel @ rel
        h1 = r2 * r2 + 4 * base.config.a * rel[0] * r2 - 4 * base.config.a ** 2 * rel[1] ** 2
        assert info["h"][0] == pytest.approx(h1, rel=1e-12, abs=1e-15)
    assert np.hypot(*info["port"][:2]) > 0.05  # it moved


def test_exact_state_relative_to_the_port():
    env = ExactState(gym.make("SliderDock-v0", config={"station_motion": "constant"}), port=True)
    obs, _ = env.reset(seed=0)
    for _ in range(50):
        obs, *_ = env.step(np.array([0.1, 0.0, 0.0]))
    base = env.unwrapped
    s, p = base.state, base.port
    assert obs.shape == (8,)
    np.testing.assert_allclose(obs[:2], s[:2] - p[:2])
    c, sn = math.cos(s[2]), math.sin(s[2])
    # the relative body-frame velocity, rotated back, is the inertial velocity minus the port's
    vrel = np.array([c * obs[3] - sn * obs[4], sn * obs[3] + c * obs[4]])
    vin = np.array([c * s[3] - sn * s[4], sn * s[3] + c * s[4]])
    np.testing.assert_allclose(vrel, vin - p[2:4], atol=1e-15)
    np.testing.assert_array_equal(obs[6:], p[2:4])


# ----------------------------------------------------------------- the shield on a moving port
def _run(motion: str, seed: int, shield: str) -> dict:
    """The nominal controller on a moving port: ``shield`` is ``"tracked"`` (ShieldWrapper, told the port's
    motion), ``"fixed"`` (a fixed-port shield, told where the port is but not how it moves) or ``"off"``."""
    cfg = SliderConfig(station_motion=motion, terminate_on_collision=False)
    env = gym.make("SliderDock-v0", config=cfg)
    if shield == "tracked":
        env = ShieldWrapper(env)
    env = ExactState(env, port=True)
    blind = Shield(cfg.replace(station_motion="fixed")) if shield == "fixed" else None
    ctl = NominalController()
    obs, info = env.reset(seed=seed)
    base = env.unwrapped
    memory, min_h1, violations, statuses, moved = 0, math.inf, 0, set(), 0.0
    for _ in range(6000):
        a, _ = ctl.predict(obs)
        if blind is not None:
            p = base.port
            res = blind.project(base.estimate, a, theta_v="auto", memory=memory, port=[p[0], p[1], 0.0, 0.0])
            memory, a = res.memory, res.u
        obs, _, term, trunc, info = env.step(a)
        if shield == "tracked":
            statuses.add(info["shield_status"])
        rel = info["state"][:2] - info["port"][:2]
        moved = max(moved, float(np.hypot(*info["port"][:2])))
        if np.hypot(*rel) > cfg.capture:
            min_h1 = min(min_h1, info["h"][0])
            violations += info["h"][0] < 0.0
        if term or trunc:
            break
    return {"docked": info["docked"], "violations": violations, "min_h1": min_h1, "statuses": statuses,
            "moved": moved}


@pytest.mark.slow
@pytest.mark.parametrize("motion", MOTIONS)
def test_on_a_moving_port_the_shielded_nominal_docks_without_violations(motion):
    for seed in range(3):
        r = _run(motion, seed, "tracked")
        assert r["docked"] and r["violations"] == 0 and r["min_h1"] >= 0.0, (motion, seed, r)
        assert r["statuses"] == {Status.OPTIMAL} and r["moved"] > 0.2, r  # the port went places


@pytest.mark.slow
def test_a_fixed_port_shield_on_a_moving_port_violates():
    """The same nominal controller and moving port, under a shield for a fixed port (it knows where the
    port is, not that it moves): the keep-out is entered in every episode, and it never docks."""
    for motion in ("constant", "circle"):
        for seed in range(3):
            r = _run(motion, seed, "fixed")
            assert r["violations"] > 0 and r["min_h1"] < 0.0 and not r["docked"], (motion, seed, r)


def test_the_shield_rejects_a_port_faster_than_declared():
    moving = Shield(SliderConfig(station_motion="circle"))
    x = [2.0, 0.0, math.pi, 0, 0, 0]
    assert moving.project(x, [0, 0, 0], port=[0.0, 0.0, 0.05, 0.0]).status == "optimal"
    with pytest.raises(ValueError, match="faster than the config declares"):
        moving.project(x, [0, 0, 0], port=[0.0, 0.0, 0.06, 0.0])
    with pytest.raises(ValueError, match="declare the station's motion"):
        Shield(SliderConfig()).project(x, [0, 0, 0], port=[0.0, 0.0, 0.01, 0.0])
    with pytest.raises(ValueError, match="port"):
        moving.project(x, [0, 0, 0], port=[0.0, 0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="faster"):
        moving.project_batch(np.array([x, x]), np.zeros((2, 3)), ports=[[0, 0, 0, 0], [0, 0, 0.1, 0]])


def test_the_paper_row_with_a_moving_port_has_the_time_derivative():
    """margin = 0: the row is grad h . (u - pdot) >= -k h, the paper's row plus dh/dt from the port's motion:
    the answer for a proposal straight into the keep-out moves with the port's velocity along the normal."""
    cfg = SliderConfig(margin=0.0, station_motion="constant")
    shield = Shield(cfg)
    x = np.array([0.0, 1.5 + 1e-3, -math.pi / 2, 0, 0, 0])  # on the boundary, beside the station
    fixed = shield.project(x, [0.0, -0.3, 0.0], theta_v=0.5, port=[0, 0, 0, 0])
    moving = shield.project(x, [0.0, -0.3, 0.0], theta_v=0.5, port=[0, 0, 0.0, 0.05])  # moving at the Slider
    assert fixed.active[0] and moving.active[0] and not fixed.active[1:].any() and not moving.active[1:].any()
    r2 = x[0] ** 2 + x[1] ** 2
    g = np.array([4 * r2 * x[0] + 4 * cfg.a * r2 + 8 * cfg.a * x[0] ** 2,
                  4 * r2 * x[1] + 8 * cfg.a * x[0] * x[1] - 8 * cfg.a ** 2 * x[1], 0.0])
    shift = moving.u - fixed.u  # the projection onto the row moved by dh/dt = -grad h . pdot, along grad h
    assert g @ shift == pytest.approx(g[1] * 0.05, rel=1e-9)
    np.testing.assert_allclose(shift, (g @ shift) / (g @ g) * g, atol=1e-12)


@pytest.mark.slow
def test_the_moving_station_configs_are_certified():
    for motion in MOTIONS:
        for speed in (0.05, 0.2):
            assert certify(SliderConfig(station_motion=motion, station_speed=speed)) > 0.0

"""The maps over the start space (experiments.maps, ``evaluate.py maps``) on tiny grids.

The feasibility map must be the shield's own answer point by point (Shield.project), show all
three statuses where the paper says they are (optimal facing the port, relaxed with the port far
out of view, fallback only inside the keep-out), and its heading cone must be where the status
flips. The time-to-dock map must hold finite times where the episode docked, the times of a
direct run, from starts outside the cardioid.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from evaluate import MapsConfig, maps
from experiments.figures import dock_time_figure
from experiments.maps import DockTimeMap, dock_episode, dock_starts, dock_time_map, feasibility_map, grid_centres
from shields import Shield
from slider_gym import SliderConfig
from slider_gym.barriers import barrier_values

CFG = SliderConfig()


@pytest.fixture(scope="module")
def fmap():
    return feasibility_map(CFG, resolution=9, scan=6)


def test_grid_centres():
    np.testing.assert_allclose(grid_centres(4.0, 4), [-3.0, -1.0, 1.0, 3.0])
    assert 0.0 not in grid_centres(4.0, 16) and 0.0 in grid_centres(4.0, 9)
    with pytest.raises(ValueError, match="resolution"):
        grid_centres(4.0, 0)


@pytest.mark.slow
def test_feasibility_map_is_the_shields_answer_point_by_point(fmap):
    shield = Shield(CFG)
    assert fmap.status.shape == (5, 9, 9)
    np.testing.assert_allclose(fmap.offsets, [0.0, CFG.theta_v, 2 * CFG.theta_v, math.pi / 2, math.pi])
    names = ("optimal", "relaxed", "fallback")
    for k in range(len(fmap.offsets)):
        for i, s in enumerate(fmap.states(k)):
            res = shield.project(s, np.zeros(3))
            assert names[fmap.status[k].flat[i]] == res.status, (k, s)
            assert fmap.capture[k].flat[i] == res.in_capture
            assert s[3:].tolist() == [0.0, 0.0, 0.0]
            # the heading is the port's bearing plus the offset
            assert math.isclose(math.remainder(s[2] - math.atan2(-s[1], -s[0]) - fmap.offsets[k], 2 * math.pi), 0.0,
                                abs_tol=1e-12)


@pytest.mark.slow
def test_feasibility_statuses_where_the_paper_puts_them(fmap):
    outside = (fmap.h1 >= 0.0) & (np.hypot(*np.meshgrid(fmap.x, fmap.y)) > CFG.capture)
    facing, behind = fmap.status[0], fmap.status[-1]
    assert np.all(facing[outside] == 0)  # facing the port: the hard QP is feasible everywhere outside
    assert np.all(behind[outside] == 1)  # the port behind: the lock rows must be relaxed (Proposition 3)
    assert np.all(fmap.status[:, outside] != 2)  # the cardioid row never fails outside the keep-out
    assert np.any(fmap.status == 2) and np.all(fmap.h1[np.any(fmap.status == 2, axis=0)] < 0)
    assert {0, 1, 2} <= set(np.unique(fmap.status))


@pytest.mark.slow
def test_the_heading_cone_is_where_the_status_flips(fmap):
    shield = Shield(CFG)
    step = math.pi / 6
    gx, gy = np.meshgrid(fmap.x, fmap.y)
    outside = (fmap.h1 >= 0.0) & (np.hypot(gx, gy) > CFG.capture)
    assert np.all((fmap.cone >= 0) & (fmap.cone <= math.pi))
    assert np.all(fmap.cone[outside] >= 2 * CFG.theta_v)  # a turn by 2 theta_v is always feasible outside
    for iy, ix in zip(*np.nonzero(outside)):
        c = fmap.cone[iy, ix]
        psi = math.atan2(-gy[iy, ix], -gx[iy, ix])
        state = lambda off: [gx[iy, ix], gy[iy, ix], psi + off, 0.0, 0.0, 0.0]  # noqa: E731
        assert shield.project(state(c), np.zeros(3)).status == "optimal"
        if c < math.pi:
            assert shield.project(state(c + step), np.zeros(3)).status != "optimal"


def test_dock_starts_lie_outside_the_cardioid_on_the_table():
    x, y, starts = dock_starts(CFG, resolution=6)
    assert len(x) == len(y) == 6 and 0 < len(starts) < 36
    h1 = barrier_values(starts, CFG.a, CFG.theta_v)[:, 0]
    assert np.all(h1 > 0)
    np.testing.assert_allclose(starts[:, 2], np.arctan2(-starts[:, 1], -starts[:, 0]))  # facing the port
    assert np.all(starts[:, 3:] == 0.0)


@pytest.mark.slow
def test_dock_time_map_in_two_workers_matches_direct_runs():
    (m,) = dock_time_map(["nominal"], CFG, resolution=2, workers=2, progress=False).values()
    assert len(m.starts) == 4 and np.all(m.outcome == "docked") and not m.stalled.any()
    assert np.all(np.isfinite(m.time)) and np.all((m.time > 5.0) & (m.time < 60.0))
    assert np.isfinite(m.grid()).sum() == 4
    # the same episode in this process gives the same time (deterministic policy, exact start)
    direct = dock_episode(("nominal", tuple(m.starts[1]), ()))
    assert direct["time"] == m.time[1] and direct["outcome"] == "docked"
    # the shielded PPO docks from there too, and faster
    ppo = dock_episode(("ppo-shielded", tuple(m.starts[1]), ()))
    assert ppo["outcome"] == "docked" and np.isfinite(ppo["time"]) and ppo["time"] < direct["time"]


def test_dock_time_figure_marks_failures(tmp_path):
    x, y, starts = dock_starts(CFG, resolution=4)
    n = len(starts)
    time = np.linspace(10, 40, n)
    time[0] = np.nan
    outcome = np.array(["timeout"] + ["docked"] * (n - 1))
    m = DockTimeMap("nominal", x, y, starts, time, outcome, np.zeros(n, dtype=bool))
    assert np.isnan(m.grid()).sum() == 16 - n + 1
    dock_time_figure({"nominal": m}, CFG, tmp_path / "d.png")
    assert (tmp_path / "d.png").stat().st_size > 10_000


@pytest.mark.slow
def test_maps_command_writes_the_figures_and_the_data(tmp_path, capsys):
    facts = maps(MapsConfig(out=tmp_path, resolution=2, feasibility_resolution=12, scan=3, agents=("nominal",),
                            workers=1))
    for name in ("feasibility.png", "dock_time.png", "maps.json"):
        assert (tmp_path / name).stat().st_size > 1000
    data = json.loads((tmp_path / "maps.json").read_text())
    assert len(data["feasibility"]["fractions"]) == 5 and data["feasibility"]["u_policy"] == [0.0, 0.0, 0.0]
    assert all(abs(sum(f.values()) - 1.0) < 1e-12 for f in data["feasibility"]["fractions"])
    assert data["dock_time"]["nominal"]["outcome"] == ["docked"] * 4
    assert facts["dock_time"]["nominal"]["time"].shape == (4,)
    printed = capsys.readouterr().out
    assert "nominal: docked 4/4" in printed and "theta - psi = 3.142 rad: optimal   0.0%" in printed


@pytest.mark.slow
def test_dock_time_map_on_a_moving_station_measures_relative_to_the_port():
    """The circle station: the same starts (relative to the port, at the origin at t = 0) dock, and the episode's
    end is at the moving port, not at the origin; the maps command names the figure after the station."""
    kw = {"station_motion": "circle"}
    (m,) = dock_time_map(["nominal"], CFG, resolution=2, workers=1, progress=False, env_kwargs=kw).values()
    assert np.all(m.outcome == "docked") and not m.stalled.any() and np.all(np.isfinite(m.time))
    from experiments.evaluation import make_agent
    from experiments.rollout import make_agent_env, run_episode

    agent = make_agent("nominal", 0, CFG.replace(**kw))
    env = make_agent_env(agent, shield=True, **kw)
    ep = run_episode(env, agent, seed=0, options={"state": m.starts[0]})
    assert ep.docked and ep.time == m.time[0]
    assert np.hypot(*ep.relative[-1]) <= CFG.dock_radius  # docked at the port ...
    assert np.hypot(*ep.states[-1, :2]) > 0.2  # ... which has moved away from the origin
    fixed = dock_episode(("nominal", tuple(m.starts[0]), ()))
    assert fixed["time"] != m.time[0]

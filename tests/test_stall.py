"""The stall (deadlock) metric on constructed episodes: one that stalls, and one change at a time
that makes it not a stall (moving, turning, near the port, no intervention, no shield, too short).

A stall is: at rest (speed < STALL_SPEED, |w_z| < STALL_YAW_RATE), farther than STALL_DISTANCE
from the port, the shield correcting the policy, for longer than STALL_TIME.
"""

from __future__ import annotations

import numpy as np
import pytest

from experiments import metrics
from experiments.metrics import COLUMNS, STALL_TIME, episode_metrics, format_table, longest_stall, summary
from experiments.rollout import Episode
from slider_gym import SliderConfig

CFG = SliderConfig()
T = 800  # 8 s of control periods, longer than STALL_TIME = 5 s


def _episode(n=T, pos=(2.0, 0.5), vel=(0.0, 0.0, 0.0), u_policy=(-0.3, -0.1, 0.0), u_applied=(0.0, 0.0, 0.0),
             status="optimal", port_velocity=(0.0, 0.0)) -> Episode:
    """The Slider held at ``pos`` relative to a port moving at ``port_velocity`` (inertial), with body
    velocity ``vel`` (heading pi) while the policy asks ``u_policy`` and the plant gets ``u_applied``:
    the CBF deadlock, by construction."""
    t = np.arange(n + 1)[:, None] * CFG.dt
    ports = np.zeros((n + 1, 6))
    ports[:, :2] = t * np.asarray(port_velocity)
    ports[:, 2:4] = port_velocity
    states = np.tile(np.array([*pos, np.pi, *vel]), (n + 1, 1))
    states[:, :2] += ports[:, :2]  # the position relative to the port stays pos
    h = np.tile(np.array([1.0, 0.1, 0.1]), (n + 1, 1))
    return Episode(states=states, ports=ports, h=h, u_policy=np.tile(u_policy, (n, 1)).astype(float),
                   u_applied=np.tile(u_applied, (n, 1)).astype(float), status=np.full(n, status),
                   lock_mode=np.full(n, "locked"), in_capture=np.zeros(n, dtype=bool), reward=np.zeros(n),
                   docked=False, collided_any=False, truncated=True, time=n * CFG.dt, off_table=False)


def test_a_constructed_deadlock_is_a_stall():
    ep = _episode()
    assert longest_stall(ep, CFG) == pytest.approx(T * CFG.dt)
    m = episode_metrics(ep, CFG)
    assert m["stalled"] is True and m["longest_stall"] == pytest.approx(8.0)
    assert set(m) == set(metrics.EPISODE_METRICS)


@pytest.mark.parametrize("why, ep", [
    ("moving at 5 cm/s", _episode(vel=(0.05, 0.0, 0.0))),
    ("turning on the spot at 0.1 rad/s", _episode(vel=(0.0, 0.0, 0.1))),
    ("at rest 0.1 m from the port", _episode(pos=(0.1, 0.0))),
    ("the shield did not intervene", _episode(u_policy=(0.0, 0.0, 0.0))),
    ("no shield at all", _episode(status="none")),
    ("only 4.5 s", _episode(n=450)),
])
def test_what_is_not_a_stall(why, ep):
    assert not episode_metrics(ep, CFG)["stalled"], why


def test_on_a_moving_port_rest_is_relative_to_the_port():
    # heading pi: the body velocity (0, -0.05) is the inertial (0, 0.05), the port's velocity
    riding = _episode(vel=(0.0, -0.05, 0.0), port_velocity=(0.0, 0.05))
    assert np.allclose(riding.relative, (2.0, 0.5)) and np.allclose(riding.relative_velocity, 0.0, atol=1e-15)
    assert episode_metrics(riding, CFG)["stalled"]
    # at rest on the table while the port moves away at 5 cm/s: not at rest relative to it (and
    # the distance is measured to the moving port)
    left = _episode(port_velocity=(0.0, 0.05))
    left.states[:, :2] = left.states[0, :2]
    assert not episode_metrics(left, CFG)["stalled"]
    assert longest_stall(left, CFG) == 0.0


def test_the_longest_run_counts_not_the_total():
    # two 3 s stalls with 1 s of motion between them: 6 s in total, but no run is longer than 5 s
    ep = _episode(n=700)
    ep.states[301:401, 3] = 0.2
    assert longest_stall(ep, CFG) == pytest.approx(3.0)
    assert not episode_metrics(ep, CFG)["stalled"]
    ep.states[301:401, 3] = 0.0
    assert longest_stall(ep, CFG) == pytest.approx(7.0) and 7.0 > STALL_TIME


def test_summary_and_table_report_the_stalls():
    rows = [episode_metrics(_episode(), CFG), episode_metrics(_episode(vel=(0.05, 0.0, 0.0)), CFG)]
    s = summary(rows)
    assert s["stalled_episodes"] == 1 and s["stall_episode_rate"] == 0.5
    text = format_table([{"agent": "x", "shield": True, **s}], ("agent", "shield", "stall_episode_rate"))
    assert COLUMNS["stall_episode_rate"][0] == "stalled"
    assert text.splitlines()[0].split()[-1] == "stalled" and text.splitlines()[-1].split()[-1] == "50%"

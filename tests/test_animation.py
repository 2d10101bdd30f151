"""The episode animation (experiments.animation, ``evaluate.py animate``): the frame schedule, a tiny
GIF opened with Pillow (frame count, size, timing), the three arrows in their colours, and a port
pose per frame that moves the keep-out."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

from evaluate import AnimateConfig, animate
from experiments.animation import EpisodeFrames, animate_episode, frame_indices, gif_frame_ms
from experiments.rollout import Episode
from slider_gym import SliderConfig

CFG = SliderConfig()


def _episode(n=60) -> Episode:
    """A straight slide towards the port from (2, 1), the shield turning the command aside."""
    states = np.zeros((n + 1, 6))
    states[:, 0] = np.linspace(2.0, 1.7, n + 1)
    states[:, 1] = 1.0
    states[:, 2] = math.atan2(-1.0, -2.0)
    return Episode(states=states, ports=np.zeros((n + 1, 6)), h=np.ones((n + 1, 3)), u_policy=np.tile([-0.4, -0.3, 0.1], (n, 1)),
                   u_applied=np.tile([-0.1, 0.3, 0.05], (n, 1)), status=np.full(n, "optimal"),
                   lock_mode=np.full(n, "locked"), in_capture=np.zeros(n, dtype=bool), reward=np.zeros(n),
                   docked=False, collided_any=False, truncated=True, time=n * CFG.dt, off_table=False)


def test_frame_schedule():
    np.testing.assert_array_equal(frame_indices(60, 0.01, fps=20, speed=1.0), np.arange(0, 61, 5))
    idx = frame_indices(63, 0.01, fps=20, speed=1.0)
    assert idx[-1] == 63 and idx[-2] == 60  # the last state is always drawn
    thinned = frame_indices(6000, 0.01, fps=20, speed=2.0, max_frames=100)
    assert len(thinned) == 100 and thinned[0] == 0 and thinned[-1] == 6000
    assert gif_frame_ms(20) == 50 and gif_frame_ms(15) == 70


@pytest.mark.slow
def test_tiny_gif_has_the_expected_frames_and_shows_the_arrows(tmp_path):
    ep = _episode()
    res = animate_episode(ep, CFG, tmp_path / "tiny.gif", fps=20, speed=1.0, size_px=200, title="tiny")
    assert res["frames"] == 13 and res["seconds"] == pytest.approx(13 * 0.05)
    with Image.open(tmp_path / "tiny.gif") as im:
        assert im.format == "GIF" and im.size == (200, 200) and im.n_frames == 13
        assert im.info["duration"] == 50 and im.info.get("loop") == 0
        frames = []
        for k in range(im.n_frames):
            im.seek(k)
            frames.append(np.asarray(im.convert("RGB")))
    assert all(np.any(a != b) for a, b in zip(frames, frames[1:]))  # each frame differs (time, position)


def test_the_arrows_are_the_command_the_applied_command_and_their_difference():
    from experiments.animation import _APPLIED, _COMMAND, _CORRECTION

    ep = _episode()
    drawer = EpisodeFrames(CFG, ep.states, ep.u_policy, ep.u_applied, ep.status, size_px=300)
    bare = EpisodeFrames(CFG, ep.states, size_px=300, extent=drawer.extent)  # the same view, no commands
    k = 10
    frame, plain = drawer.frame(k), bare.frame(k)
    x, y = ep.states[k, :2]
    tip_p, tip_a = (x, y) + drawer.arrow_scale * ep.u_policy[k, :2], (x, y) + drawer.arrow_scale * ep.u_applied[k, :2]
    for (a, b), colour in (((x, y), tip_p), _COMMAND), (((x, y), tip_a), _APPLIED), ((tip_p, tip_a), _CORRECTION):
        rgb = np.array([int(colour[i:i + 2], 16) for i in (1, 3, 5)])
        for t in (0.35, 0.6):  # two points along each arrow's shaft
            r, c = drawer.pixel(*(np.asarray(a) + t * (np.asarray(b) - np.asarray(a))))
            patch = frame[r - 1:r + 2, c - 1:c + 2].reshape(-1, 3).astype(float)
            assert np.linalg.norm(patch - rgb, axis=1).min() < 30, (colour, t)
            assert np.any(plain[r - 1:r + 2, c - 1:c + 2] != frame[r - 1:r + 2, c - 1:c + 2])
    # the last state has no command: no arrows, as in the bare drawing
    r, c = drawer.pixel(*(np.asarray(ep.states[-1, :2]) + 0.5 * drawer.arrow_scale * ep.u_policy[-1, :2]))
    assert np.array_equal(drawer.frame(len(ep.states) - 1)[r - 1:r + 2, c - 1:c + 2],
                          bare.frame(len(ep.states) - 1)[r - 1:r + 2, c - 1:c + 2])


def test_a_port_pose_per_frame_moves_the_keep_out():
    states = np.tile([3.0, 2.5, math.pi, 0.0, 0.0, 0.0], (3, 1))
    pose = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, math.pi / 2]])
    drawer = EpisodeFrames(CFG, states, port_pose=pose, size_px=200, extent=(-4.0, 4.0, -4.0, 4.0))
    frames = [drawer.frame(k) for k in range(3)]

    def keepout_centroid(f):
        r, g, b = (f[..., i].astype(int) for i in range(3))
        pink = (r > 230) & (g > 190) & (g < 235) & (b > 190) & (b < 235) & (r - g > 15)
        rows, cols = np.nonzero(pink)
        return cols.mean(), rows.mean(), pink.sum()

    (c0, r0, n0), (c1, r1, n1), (c2, r2, n2) = (keepout_centroid(f) for f in frames)
    px = 200 / 8.0  # pixels per metre: column = (x + 4) px, row = (4 - y) px
    assert n0 > 500 and abs(n1 - n0) < 0.05 * n0 and abs(n2 - n0) < 0.05 * n0
    xbar = c0 / px - 4.0  # the keep-out's centroid in the port's frame (about -5 * 2a / 6 = -1.25 m)
    assert xbar == pytest.approx(-1.25, abs=0.1) and r0 == pytest.approx(4.0 * px, abs=2)
    assert c1 == pytest.approx(c0 + px, abs=2) and r1 == pytest.approx(r0, abs=2)  # the port 1 m along +x
    # the port at (0, 1) turned by pi/2: the centroid goes to (0, 1) + R(pi/2) (xbar, 0) = (0, 1 + xbar)
    assert c2 == pytest.approx(4.0 * px, abs=2) and r2 == pytest.approx((3.0 - xbar) * px, abs=2)
    with pytest.raises(ValueError, match="port_pose"):
        EpisodeFrames(CFG, states, port_pose=pose[:2])


@pytest.mark.slow
def test_animate_command_writes_a_small_gif_of_a_docking(tmp_path, capsys):
    res = animate(AnimateConfig(agent="nominal", out=tmp_path / "a.gif", fps=10, speed=4.0, max_frames=30, size=160))
    assert res["docked"] and res["frames"] <= 30
    with Image.open(tmp_path / "a.gif") as im:
        assert im.n_frames == res["frames"] and im.size == (160, 160)
    assert res["bytes"] < 3e6
    assert "docked in" in capsys.readouterr().out


@pytest.mark.slow
def test_animate_episode_draws_the_port_where_the_episode_had_it(tmp_path):
    """An Episode whose port moves 1 m along +y: animate_episode takes the poses from ep.ports (no port_pose
    given), so the keep-out moves with it and the port's dashed path appears; the fixed port has no path."""
    from experiments.animation import _PORT_PATH

    n = 40
    ep = _episode(n)
    ep.ports[:, 1] = np.linspace(0.0, 1.0, n + 1)
    ep.ports[:, 3] = 1.0 / (n * CFG.dt)
    res = animate_episode(ep, CFG, tmp_path / "moving.gif", fps=10, speed=0.4, size_px=240)
    assert list(res["indices"]) == [0, 4, 8, 12, 16, 20, 24, 28, 32, 36, 40]
    ext = EpisodeFrames(CFG, ep.states, port_pose=np.column_stack([ep.ports[:, :2], np.zeros(n + 1)])).extent
    moving = EpisodeFrames(CFG, ep.states, port_pose=np.column_stack([ep.ports[:, :2], np.zeros(n + 1)]),
                           size_px=240, extent=ext)
    fixed = EpisodeFrames(CFG, ep.states, size_px=240, extent=ext)
    assert moving.port_moves and not fixed.port_moves
    last_m, last_f = moving.frame(n), fixed.frame(n)
    rgb = np.array([int(_PORT_PATH[i:i + 2], 16) for i in (1, 3, 5)])

    def near_path(f):  # pixels of the port's path colour along the path, (0, 0.1) to (0, 0.9)
        (r0, c), (r1, _) = moving.pixel(0.0, 0.9), moving.pixel(0.0, 0.1)
        patch = f[r0:r1 + 1, c - 2:c + 3].reshape(-1, 3).astype(float)
        return int((np.linalg.norm(patch - rgb, axis=1) < 40).sum())

    assert near_path(last_m) > 0 and near_path(last_f) == 0
    # the keep-out's pink is shifted up by the port's 1 m between the first and the last frame
    def pink_rows(f):
        r, g, b = (f[..., i].astype(int) for i in range(3))
        return np.nonzero((r > 230) & (g > 190) & (g < 235) & (b > 190) & (b < 235) & (r - g > 15))[0].mean()

    px = 240 / (ext[1] - ext[0])
    assert pink_rows(moving.frame(0)) - pink_rows(last_m) == pytest.approx(1.0 * px, abs=2)
    assert pink_rows(fixed.frame(0)) == pytest.approx(pink_rows(last_f), abs=0.5)


@pytest.mark.slow
def test_animate_command_on_a_moving_station(tmp_path, capsys):
    res = animate(AnimateConfig(agent="nominal", station="moving", out=tmp_path / "m.gif", fps=10, speed=4.0,
                                max_frames=20, size=160))
    assert res["docked"] and res["frames"] <= 20
    with Image.open(tmp_path / "m.gif") as im:
        assert im.n_frames == res["frames"]
    out = capsys.readouterr().out
    assert "moving port" in out and "docked in" in out

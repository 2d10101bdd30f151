"""Tests of slider_gym.render: frame shape and content, lazy matplotlib import, artists."""

from __future__ import annotations

import math
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from slider_gym.config import SliderConfig
from slider_gym.render import FrameRenderer, cardioid_xy, draw_fov_wedge, draw_scene

ROOT = pathlib.Path(__file__).resolve().parents[1]
CFG = SliderConfig()
STATE_A = np.array([2.5, 0.0, math.pi, 0.0, 0.0, 0.0])
STATE_B = np.array([-1.0, 2.6, -0.5 * math.pi, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def renderer():
    fr = FrameRenderer(CFG)
    yield fr
    fr.close()


def _pixel(frame, x, y, extent=(-4.5, 4.5, -4.5, 4.5)):
    """The RGB value at the data point (x, y) [m] of a square frame with ``extent``."""
    h, w, _ = frame.shape
    x0, x1, y0, y1 = extent
    col = int((x - x0) / (x1 - x0) * w)
    row = int((y1 - y) / (y1 - y0) * h)
    return frame[row, col].astype(int)


def test_rgb_array_shape_and_dtype(renderer):
    frame = renderer.rgb_array(STATE_A, None)
    assert frame.shape == (480, 480, 3)
    assert frame.dtype == np.uint8
    fr = FrameRenderer(CFG, size_px=(320, 240))
    try:
        frame = fr.rgb_array(STATE_A[:3], np.array([[3.0, 0.0], [2.5, 0.0]]))
        assert frame.shape == (240, 320, 3)  # size_px is (width, height)
        assert frame.dtype == np.uint8
    finally:
        fr.close()


def test_frames_differ_between_states(renderer):
    trail = np.array([[3.5, 0.0], [3.0, 0.0], [2.5, 0.0]])
    fa = renderer.rgb_array(STATE_A, trail)
    fb = renderer.rgb_array(STATE_B, trail)
    assert not np.array_equal(fa, fb)
    assert np.array_equal(renderer.rgb_array(STATE_A, trail), fa)  # deterministic redraw


def test_frame_not_blank(renderer):
    frame = renderer.rgb_array(STATE_A, None)
    colors = np.unique(frame.reshape(-1, 3), axis=0)
    assert len(colors) >= 8
    assert frame.std() > 5.0


def test_frame_geometry(renderer):
    """Keep-out on the -x side of the port, free space in the cusp's funnel on +x."""
    frame = renderer.rgb_array(None, None)
    assert renderer.extent == (-4.5, 4.5, -4.5, 4.5)
    inside = _pixel(frame, -1.5, 0.5)  # inside the cardioid: light red
    assert inside[0] > inside[1] + 25 and inside[0] > inside[2] + 25
    funnel = _pixel(frame, 0.3, 0.05)  # in the funnel, outside the keep-out
    assert abs(funnel[0] - funnel[1]) < 20
    behind = _pixel(frame, -3.3, 0.5)  # beyond the cardioid's far end at (-4a, 0)
    assert abs(behind[0] - behind[1]) < 20
    station = _pixel(frame, -0.15, 0.05)
    assert station.max() < 80  # dark


def test_view_grows_to_hold_the_slider():
    fr = FrameRenderer(CFG, size_px=(160, 160))
    try:
        fr.rgb_array([6.0, 1.0, 0.0], None)
        x0, x1, y0, y1 = fr.extent
        assert x0 < -4.0 and x1 > 6.0 and y1 > 1.0
        fr.reset_view()
        assert fr.extent == (-4.5, 4.5, -4.5, 4.5)
        fixed = FrameRenderer(CFG, size_px=(160, 160), extent=(-1, 1, -1, 1))
        fixed.rgb_array([6.0, 1.0, 0.0], None)
        assert fixed.extent == (-1.0, 1.0, -1.0, 1.0)
    finally:
        fr.close()


def test_import_does_not_import_matplotlib():
    code = ("import sys, slider_gym.render; "
            "assert 'matplotlib' not in sys.modules, sorted(m for m in sys.modules if 'matplotlib' in m)")
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, timeout=60)


def test_missing_matplotlib_raises_dependency_not_installed():
    code = (
        "import sys; sys.modules['matplotlib'] = None\n"
        "import gymnasium.error\n"
        "from slider_gym.config import SliderConfig\n"
        "from slider_gym.render import FrameRenderer\n"
        "try:\n"
        "    FrameRenderer(SliderConfig()).rgb_array([2.0, 0.0, 3.0], None)\n"
        "except gymnasium.error.DependencyNotInstalled as e:\n"
        "    assert 'pip install matplotlib' in str(e)\n"
        "else:\n"
        "    raise SystemExit('no DependencyNotInstalled')\n"
    )
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, timeout=60)


def test_draw_scene_artists():
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon

    ax = Figure().add_subplot()
    arts = draw_scene(ax, CFG)
    assert {"cardioid", "cardioid_line", "station", "port"} <= arts.keys()
    assert "fov" not in arts and "body" not in arts
    xy = arts["cardioid"].get_xy()
    assert xy[:, 0].min() == pytest.approx(-4 * CFG.a, abs=1e-3)
    assert xy[:, 0].max() == pytest.approx(CFG.a / 2, abs=1e-3)

    ax = Figure().add_subplot()
    state = [2.0, 0.5, math.pi, 0.1, 0.0, 0.0]
    arts = draw_scene(ax, CFG, state=state, trail=[[3.0, 0.5], [2.0, 0.5]])
    assert {"cardioid", "fov", "body", "heading", "trail"} <= arts.keys()
    fov = arts["fov"]
    assert isinstance(fov, Polygon) and fov in ax.patches
    wedge = fov.get_xy()
    assert np.allclose(wedge[0], [2.0, 0.5])  # apex at the Slider
    half_angles = np.arctan2(wedge[1:-1, 1] - 0.5, wedge[1:-1, 0] - 2.0)
    assert np.abs(np.abs(half_angles) - math.pi).max() <= CFG.theta_v + 1e-9
    assert np.hypot(*(wedge[1:-1] - [2.0, 0.5]).T) == pytest.approx(0.6)
    assert "fov" not in draw_scene(Figure().add_subplot(), CFG, state=state, show_fov=False)


def test_draw_fov_wedge_kwargs():
    from matplotlib.figure import Figure

    ax = Figure().add_subplot()
    w = draw_fov_wedge(ax, [1.0, 1.0, 0.3], CFG.theta_v, 0.5, color="tab:blue", alpha=0.3)
    assert w in ax.patches and w.get_alpha() == 0.3


def test_cardioid_points_on_boundary():
    xy = cardioid_xy(CFG.a, 181)
    r2 = (xy**2).sum(axis=1)
    h1 = r2**2 + 4 * CFG.a * xy[:, 0] * r2 - 4 * CFG.a**2 * xy[:, 1] ** 2
    assert np.abs(h1).max() < 1e-9

"""Animate a docking episode as a GIF (matplotlib's Agg canvas for the frames, Pillow for the file).

Each frame shows the keep-out (the cardioid), the station and the port, the Slider
with its heading and its field of view (green with the port in view, orange
without), the trail so far, the simulated time and the shield's status, and three
arrows from the Slider's centre, in the plane (velocities times ``arrow_scale``
seconds):

- the policy's command ``u_policy`` (``info["shield_u_policy"]``), blue;
- the applied command ``u`` (``info["shield_u"]``, green; the recorder's ``Episode.u_applied`` is the
  plant's ``info["applied_action"]``, which is ``shield_u`` itself: the shield's action lies in U, so the
  plant's clip leaves it unchanged);
- the shield's correction ``u - u_policy``, red, from the command's tip to the
  applied command's tip.

The yaw-rate components are printed. The drawing takes plain arrays (an
:class:`experiments.rollout.Episode`'s ``states``, ``u_policy``, ``u_applied`` and
``status``), and an optional pose of the port per frame, ``port_pose`` (T + 1, 3):
``(p_x [m], p_y [m], heading [rad])``; the keep-out, the station and the port are
drawn in the port's frame, moved to its pose in each frame, over the fixed table.
:func:`animate_episode` takes the poses from ``Episode.ports`` (the station of
SliderDock-v0 translates, its docking axis along +x: heading 0); a port that moves
also leaves its path, dashed brown, and its speed is printed.
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from slider_gym.barriers import barrier_kernel
from slider_gym.config import SliderConfig
from slider_gym.render import cardioid_xy, draw_scene, slider_shapes

_COMMAND, _APPLIED, _CORRECTION = "#1f5fbf", "#1a9e3a", "#d7263d"
_FOV_IN = ((0.10, 0.70, 0.20, 0.28), (0.05, 0.45, 0.10, 0.9))
_FOV_OUT = ((1.00, 0.60, 0.00, 0.28), (0.75, 0.40, 0.00, 0.9))
_BODY, _BODY_HIT = (0.27, 0.51, 0.71, 1.0), (0.85, 0.08, 0.18, 1.0)
_PORT_PATH = "#8c5a00"


def _hex_rgb(colour: str) -> tuple[int, int, int]:
    return tuple(int(colour[i:i + 2], 16) for i in (1, 3, 5))


def frame_indices(periods: int, dt: float, fps: float = 20.0, speed: float = 2.0,
                  max_frames: int = 240) -> np.ndarray:
    """The state rows to draw for an episode of ``periods`` control periods of ``dt`` [s].

    One frame every ``speed / fps`` simulated seconds (``speed`` simulated seconds per
    second of GIF), rounded to whole periods, always ending on the last state; if that
    is more than ``max_frames``, ``max_frames`` rows evenly spaced from the first to the
    last instead.
    """
    if periods < 0 or not (fps > 0 and speed > 0 and dt > 0) or max_frames < 2:
        raise ValueError(f"need periods >= 0, fps, speed, dt > 0 and max_frames >= 2; got {periods}, {fps}, "
                         f"{speed}, {dt}, {max_frames}")
    stride = max(1, int(round(speed / fps / dt)))
    idx = np.arange(0, periods + 1, stride)
    if idx[-1] != periods:
        idx = np.append(idx, periods)
    if len(idx) > max_frames:
        idx = np.unique(np.round(np.linspace(0, periods, int(max_frames))).astype(int))
    return idx


def _default_extent(states: np.ndarray, port_pose: np.ndarray, config: SliderConfig,
                    tips: list[np.ndarray]) -> tuple[float, ...]:
    """A square view [m] holding the path, the arrows' tips, and the keep-out at (up to 50 of) the port's poses."""
    outline = cardioid_xy(config.a, 73)
    pts = [states[:, :2], *tips]
    for px, py, pth in port_pose[np.unique(np.linspace(0, len(port_pose) - 1, 50).astype(int))]:
        c, s = math.cos(pth), math.sin(pth)
        pts.append(outline @ np.array([[c, s], [-s, c]]) + (px, py))
    xy = np.concatenate(pts)
    x0, y0 = xy.min(axis=0) - 0.6
    x1, y1 = xy.max(axis=0) + 0.6
    half = 0.5 * max(x1 - x0, y1 - y0)
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    return (cx - half, cx + half, cy - half, cy + half)


class EpisodeFrames:
    """Draws frames of one episode from its arrays.

    Parameters
    ----------
    config : SliderConfig
        Reads ``a``, ``theta_v``, ``dt`` and the table.
    states : (T + 1, 6)
        The exact states (``Episode.states``).
    u_policy, u_applied : (T, 3), optional
        The policy's and the applied commands of each period (``Episode.u_policy``,
        ``Episode.u_applied``); row ``t`` is applied from state ``t``. Without them no arrows.
    status : (T,) str, optional
        The shield's status per period (``Episode.status``).
    port_pose : (T + 1, 3), optional
        ``(p_x [m], p_y [m], heading [rad])`` of the port at each state; default the origin, heading 0.
        A pose that changes draws the port's path so far.
    title : str
        Printed at the top of every frame.
    size_px : int
        Frames are ``size_px`` x ``size_px`` pixels.
    extent : (x_min, x_max, y_min, y_max), optional
        The view [m]; default a square around the path, the port and the keep-out.
    arrow_scale : float
        Seconds: an arrow is the velocity times this long [m].
    """

    def __init__(self, config: SliderConfig, states, u_policy=None, u_applied=None, status=None, port_pose=None,
                 title: str = "", size_px: int = 480, extent=None, arrow_scale: float = 3.0):
        self.config = config
        self.states = np.asarray(states, dtype=float)
        if self.states.ndim != 2 or self.states.shape[1] < 3 or len(self.states) < 1:
            raise ValueError(f"states must be (T + 1, >= 3), got shape {self.states.shape}")
        n = len(self.states)
        self.u_policy = None if u_policy is None else np.asarray(u_policy, dtype=float).reshape(-1, 3)
        self.u_applied = None if u_applied is None else np.asarray(u_applied, dtype=float).reshape(-1, 3)
        for name, arr in (("u_policy", self.u_policy), ("u_applied", self.u_applied)):
            if arr is not None and len(arr) != n - 1:
                raise ValueError(f"{name} must have one row per period ({n - 1}), got {len(arr)}")
        self.status = None if status is None else np.asarray(status)
        if port_pose is None:
            self.port_pose = np.zeros((n, 3))
        else:
            self.port_pose = np.asarray(port_pose, dtype=float)
            if self.port_pose.shape != (n, 3):
                raise ValueError(f"port_pose must be (T + 1, 3) = ({n}, 3) (p_x, p_y, heading), "
                                 f"got shape {self.port_pose.shape}")
        self.port_moves = bool(np.any(self.port_pose != self.port_pose[0]))
        self.title = title
        self.size_px = int(size_px)
        self.arrow_scale = float(arrow_scale)
        tips = [self.states[:-1, :2] + self.arrow_scale * u[:, :2] for u in (self.u_policy, self.u_applied)
                if u is not None]
        self.extent = (_default_extent(self.states, self.port_pose, config, tips) if extent is None
                       else tuple(float(v) for v in extent))
        self._setup()

    # ------------------------------------------------------------------ artists
    def _setup(self) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.lines import Line2D
        from matplotlib.patches import FancyArrowPatch, Polygon, Rectangle

        cfg = self.config
        fig = Figure(figsize=(self.size_px / 100.0, self.size_px / 100.0), dpi=100, facecolor="white")
        self._canvas = FigureCanvasAgg(fig)
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        x0, x1, y0, y1 = self.extent
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, color=(0.9, 0.9, 0.9), lw=0.6)
        ax.set_axisbelow(True)
        ax.tick_params(length=0, labelbottom=False, labelleft=False)
        # the table's edge (dashed), where it is in view
        ax.add_patch(Rectangle((-cfg.table_half_x, -cfg.table_half_y), 2 * cfg.table_half_x, 2 * cfg.table_half_y,
                               fill=False, ls="--", lw=1.0, ec=(0.4, 0.4, 0.4)))
        self._port_arts = [a for k, a in draw_scene(ax, cfg).items()]  # in the port's frame, moved per frame
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        (self._trail,) = ax.plot([], [], color=(0.2, 0.2, 0.2, 0.8), lw=1.0, zorder=5)
        (self._port_trail,) = ax.plot([], [], color=_PORT_PATH, lw=1.2, ls=(0, (4, 2)), zorder=5)
        self._port_trail.set_visible(self.port_moves)
        shapes = slider_shapes(0.0, 0.0, 0.0, cfg.theta_v, 0.6)
        self._fov = ax.add_patch(Polygon(shapes["fov"], closed=True, lw=0.8, zorder=6))
        self._body = ax.add_patch(Polygon(shapes["body"], closed=True, ec=(0.05, 0.1, 0.25), lw=1.0, zorder=7))
        self._heading = ax.add_patch(Polygon(shapes["heading"], closed=True, fc="k", ec="none", zorder=8))
        style = dict(arrowstyle="-|>", mutation_scale=12, lw=2.0, zorder=9, shrinkA=0, shrinkB=0)
        self._arrows = {name: ax.add_patch(FancyArrowPatch((0, 0), (0, 0), color=color, **style))
                        for name, color in (("command", _COMMAND), ("applied", _APPLIED),
                                            ("correction", _CORRECTION))}
        box = dict(boxstyle="round,pad=0.3", fc=(1, 1, 1, 0.85), ec=(0.7, 0.7, 0.7))
        font = max(4.5, 8.5 * self.size_px / 480)
        self._text = ax.text(0.02, 0.98, "", transform=ax.transAxes, va="top", ha="left", fontsize=font,
                             family="monospace", bbox=box, zorder=10)
        handles = [Line2D([], [], color=c, lw=2, label=n) for c, n in
                   ((_COMMAND, "policy command"), (_APPLIED, "applied (shield)"), (_CORRECTION, "correction"))]
        if self.port_moves:
            handles.append(Line2D([], [], color=_PORT_PATH, lw=1.2, ls=(0, (4, 2)), label="port's path"))
        ax.legend(handles=handles, loc="lower right", fontsize=0.9 * font, framealpha=0.85)
        self._fig, self._ax = fig, ax
        # Everything that changes is animated: the static rest (grid, table, legend) is drawn once and
        # cached, and each frame draws only these over it (blitting: much cheaper than a full draw).
        self._dynamic = [*self._port_arts, self._trail, self._port_trail, self._fov, self._body, self._heading,
                         *self._arrows.values(), self._text]
        for art in self._dynamic:
            art.set_animated(True)
        self._background = None

    # ------------------------------------------------------------------ frames
    def __len__(self) -> int:
        return len(self.states)

    def pixel(self, x: float, y: float) -> tuple[int, int]:
        """The (row, column) of the point ``(x, y)`` [m] in a frame."""
        dx, dy = self._ax.transData.transform((x, y))
        return int(round(self.size_px - dy - 0.5)), int(round(dx - 0.5))

    def frame(self, k: int) -> np.ndarray:
        """The frame of state row ``k``: (size_px, size_px, 3) uint8."""
        from matplotlib.transforms import Affine2D

        cfg, ax = self.config, self._ax
        s, (px, py, pth) = self.states[k], self.port_pose[k]
        x, y, th = float(s[0]), float(s[1]), float(s[2])
        move = Affine2D().rotate(pth).translate(px, py) + ax.transData
        for art in self._port_arts:
            art.set_transform(move)
        self._trail.set_data(self.states[:k + 1, 0], self.states[:k + 1, 1])
        self._port_trail.set_data(self.port_pose[:k + 1, 0], self.port_pose[:k + 1, 1])
        shapes = slider_shapes(x, y, th, cfg.theta_v, 0.6)
        # the barriers relative to the port: the bearing in the inertial frame, h1 in the port's frame
        rx, ry = x - px, y - py
        c, sn = math.cos(pth), math.sin(pth)
        h1 = barrier_kernel(c * rx + sn * ry, -sn * rx + c * ry, 0.0, cfg.a, cfg.theta_v)[0]
        _, h2, h3, *_ = barrier_kernel(rx, ry, th, cfg.a, cfg.theta_v)
        in_view = h2 >= 0.0 and h3 >= 0.0
        face, edge = _FOV_IN if in_view else _FOV_OUT
        self._fov.set_xy(shapes["fov"])
        self._fov.set_facecolor(face)
        self._fov.set_edgecolor(edge)
        self._body.set_xy(shapes["body"])
        inside = h1 < 0.0 and math.hypot(rx, ry) > cfg.capture
        self._body.set_facecolor(_BODY_HIT if inside else _BODY)
        self._heading.set_xy(shapes["heading"])
        lines = [f"t = {k * cfg.dt:6.2f} s   d = {math.hypot(rx, ry):.2f} m"]
        if self.port_moves:
            j = max(k, 1)  # the port's speed from its path (a difference of poses)
            step = self.port_pose[j, :2] - self.port_pose[j - 1, :2]
            lines.append(f"port at ({px:+.2f}, {py:+.2f}) m, {math.hypot(*step) / cfg.dt:.3f} m/s")
        have = self.u_policy is not None and self.u_applied is not None and k < len(self.states) - 1
        for art in self._arrows.values():
            art.set_visible(have)
        if have:
            up, ua = self.u_policy[k], self.u_applied[k]
            tip_p = (x + self.arrow_scale * up[0], y + self.arrow_scale * up[1])
            tip_a = (x + self.arrow_scale * ua[0], y + self.arrow_scale * ua[1])
            self._arrows["command"].set_positions((x, y), tip_p)
            self._arrows["applied"].set_positions((x, y), tip_a)
            self._arrows["correction"].set_positions(tip_p, tip_a)
            self._arrows["correction"].set_visible(bool(np.hypot(*(ua[:2] - up[:2])) > 1e-6))
            lines.append(f"w_z cmd {up[2]:+.2f}  applied {ua[2]:+.2f} rad/s")
            lines.append(f"|correction| = {np.linalg.norm(ua - up):.3f}")
        if self.status is not None and k < len(self.status):
            lines.append(f"shield: {self.status[k]}, port {'in view' if in_view else 'out of view'}")
        if self.title:
            lines.insert(0, self.title)
        self._text.set_text("\n".join(lines))
        if self._background is None:
            self._canvas.draw()
            self._background = self._canvas.copy_from_bbox(self._fig.bbox)
        else:
            self._canvas.restore_region(self._background)
        for art in self._dynamic:
            if art.get_visible():
                ax.draw_artist(art)
        buf = np.asarray(self._canvas.buffer_rgba())[..., :3]
        return np.array(buf[:self.size_px, :self.size_px], dtype=np.uint8, copy=True)

    def close(self) -> None:
        self._fig = self._canvas = self._ax = self._background = None


def gif_frame_ms(fps: float) -> int:
    """A GIF frame's duration [ms] at ``fps``: GIF stores whole centiseconds, so ``100 / fps`` is rounded
    (exact for 10, 20, 25 or 50 fps; 15 fps plays at 1 / 0.07 = 14.3)."""
    return 10 * max(2, int(round(100.0 / fps)))


def save_gif(frames: list[np.ndarray], path: str | Path, fps: float = 20.0, colors: int = 64) -> Path:
    """Write RGB ``frames`` as a looping GIF at ``fps`` with one shared ``colors``-colour palette (Pillow).

    Consecutive frames that are pixel-identical are merged by Pillow into one longer
    frame; the frames drawn here always differ (the time is printed).
    """
    from PIL import Image

    if not frames:
        raise ValueError("save_gif needs at least one frame")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not 16 <= colors <= 256:
        raise ValueError(f"colors must be in [16, 256], got {colors}")
    # One palette for all frames: the median cut of a few frames, plus the colours of the small artists
    # (the arrows, the body, the port), which a median cut of mostly white frames would merge away.
    sample = [frames[i] for i in np.unique(np.linspace(0, len(frames) - 1, min(6, len(frames))).astype(int))]
    keys = [_hex_rgb(c) for c in (_COMMAND, _APPLIED, _CORRECTION, _PORT_PATH)] + [
        tuple(int(round(255 * v)) for v in c[:3]) for c in (_BODY, _BODY_HIT, _FOV_IN[1], _FOV_OUT[1])] + [
        (255, 204, 0), (0, 0, 0), (255, 255, 255)]
    base = Image.fromarray(np.concatenate(sample, axis=0)).quantize(colors=colors - len(keys),
                                                                    method=Image.Quantize.MEDIANCUT)
    entries = base.getpalette()[:3 * (colors - len(keys))] + [v for c in keys for v in c]
    palette = Image.new("P", (1, 1))
    palette.putpalette(entries + entries[-3:] * (256 - len(entries) // 3))
    images = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    buf = io.BytesIO()
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], duration=gif_frame_ms(fps), loop=0,
                   disposal=1)
    path.write_bytes(buf.getvalue())
    return path


def animate_episode(ep, config: SliderConfig, path: str | Path, fps: float = 20.0, speed: float = 2.0,
                    max_frames: int = 240, port_pose=None, title: str = "", size_px: int = 480) -> dict[str, Any]:
    """Write a GIF of an :class:`experiments.rollout.Episode` (see the module docstring).

    ``port_pose`` (T + 1, 3) defaults to the episode's port, ``(p_x, p_y, 0)`` from ``ep.ports``.

    Returns
    -------
    dict
        ``path``, ``frames`` (the number written), ``indices`` (the state rows drawn),
        ``bytes`` (the file's size) and ``seconds`` (the GIF's duration, :func:`gif_frame_ms`).
    """
    idx = frame_indices(ep.steps, config.dt, fps=fps, speed=speed, max_frames=max_frames)
    if port_pose is None:
        port_pose = np.column_stack([ep.ports[:, :2], np.zeros(len(ep.ports))])
    drawer = EpisodeFrames(config, ep.states, ep.u_policy, ep.u_applied, ep.status, port_pose=port_pose, title=title,
                           size_px=size_px)
    try:
        frames = [drawer.frame(int(k)) for k in idx]
    finally:
        drawer.close()
    out = save_gif(frames, path, fps=fps)
    return {"path": out, "frames": len(frames), "indices": idx, "bytes": out.stat().st_size,
            "seconds": len(frames) * gif_frame_ms(fps) / 1000.0}

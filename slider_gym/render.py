"""Drawing the docking scene: the cardioid keep-out, the station, the port and the Slider.

A pure drawing module, shared by :meth:`SliderDockEnv.render` and the figure scripts.
Lengths are in metres and angles in radians, in the inertial frame of the port. The
port is at the origin and the docking station lies just behind it, on the ``-x`` side.
The keep-out is the inside of the cardioid ``r = 2a(1 - cos(phi))`` (``h1 < 0``, see
:mod:`slider_gym.barriers`). It reaches ``(-4a, 0)`` and has its cusp at the port,
opening towards ``+x``.

- :func:`draw_scene` draws on a matplotlib ``Axes`` you supply.
- :func:`draw_fov_wedge` draws one field-of-view wedge (for example, a few along a path).
- :class:`FrameRenderer` makes ``rgb_array`` frames off screen with the Agg canvas.
  It reuses one figure and blits the moving artists over a cached background. Its
  :meth:`FrameRenderer.show` draws into a pyplot window for ``render_mode="human"``.

matplotlib is imported only inside the functions, never when this module is
imported. If it is missing they raise ``gymnasium.error.DependencyNotInstalled``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from slider_gym.barriers import barrier_kernel

__all__ = ["draw_scene", "draw_fov_wedge", "cardioid_xy", "slider_shapes", "FrameRenderer"]

_MPL_MISSING = "matplotlib is not installed, run `pip install matplotlib`"

BODY_SIDE = 0.3
"""Side of the Slider's drawn square body [m]."""

HEADING_LENGTH = 0.45
"""Length of the drawn heading arrow from the body's centre [m]."""

# Colours and stacking order, in one place.
_KEEPOUT_FACE = (0.96, 0.62, 0.62, 0.45)
_KEEPOUT_EDGE = (0.70, 0.10, 0.10, 1.0)
_STATION = (0.18, 0.18, 0.22, 1.0)
_PORT = (1.0, 0.80, 0.0, 1.0)
_BODY = (0.27, 0.51, 0.71, 1.0)
_BODY_HIT = (0.85, 0.08, 0.18, 1.0)
_BODY_EDGE = (0.05, 0.10, 0.25, 1.0)
_HEADING = (0.0, 0.0, 0.0, 1.0)
_FOV_IN = ((0.10, 0.70, 0.20, 0.28), (0.05, 0.45, 0.10, 0.9))
_FOV_OUT = ((1.00, 0.60, 0.00, 0.28), (0.75, 0.40, 0.00, 0.9))
_TRAIL = (0.20, 0.20, 0.20, 0.8)
_Z = {"cardioid": 1, "cardioid_line": 2, "station": 3, "port": 4, "trail": 5,
      "fov": 6, "body": 7, "heading": 8}


# --------------------------------------------------------------------------- imports
def _require_matplotlib():
    """Import and return ``matplotlib`` or raise ``DependencyNotInstalled``."""
    try:
        import matplotlib
    except ImportError as exc:
        from gymnasium.error import DependencyNotInstalled

        raise DependencyNotInstalled(_MPL_MISSING) from exc
    return matplotlib


def _patches():
    _require_matplotlib()
    from matplotlib.patches import Polygon, Rectangle

    return Polygon, Rectangle


# --------------------------------------------------------------------------- geometry
def _pose(state) -> tuple[float, float, float]:
    s = np.asarray(state, dtype=np.float64).ravel()
    if s.shape[0] < 3:
        raise ValueError(f"state must hold at least (r_x, r_y, theta), got shape {np.shape(state)}")
    return float(s[0]), float(s[1]), float(s[2])


def _trail_xy(trail) -> np.ndarray:
    t = np.asarray(trail, dtype=np.float64)
    if t.ndim != 2 or t.shape[1] < 2:
        raise ValueError(f"trail must be an (N, >=2) array of positions, got shape {t.shape}")
    return t[:, :2]


def cardioid_xy(a: float, n: int = 361) -> np.ndarray:
    """Points ``(n, 2)`` [m] on the cardioid ``r = 2a(1 - cos(phi))``, phi in [0, 2 pi].

    Parameters
    ----------
    a : float
        Cardioid size [m] (``SliderConfig.a``).
    n : int
        Number of points; the first and the last are both the cusp at the origin.
    """
    phi = np.linspace(0.0, 2.0 * math.pi, int(n))
    r = 2.0 * a * (1.0 - np.cos(phi))
    return np.column_stack((r * np.cos(phi), r * np.sin(phi)))


def _body_xy(x: float, y: float, th: float, side: float = BODY_SIDE) -> np.ndarray:
    h = 0.5 * side
    corners = np.array([[h, h], [-h, h], [-h, -h], [h, -h]])
    c, s = math.cos(th), math.sin(th)
    return corners @ np.array([[c, s], [-s, c]]) + (x, y)


def _arrow_xy(x: float, y: float, th: float, length: float) -> np.ndarray:
    """A heading arrow from (x, y) along th, ``length`` [m] long, as a polygon."""
    w, hw, hl = 0.11 * length, 0.32 * length, 0.28 * length
    pts = np.array([[0.0, -w / 2], [length - hl, -w / 2], [length - hl, -hw], [length, 0.0],
                    [length - hl, hw], [length - hl, w / 2], [0.0, w / 2]])
    c, s = math.cos(th), math.sin(th)
    return pts @ np.array([[c, s], [-s, c]]) + (x, y)


def _wedge_xy(x: float, y: float, th: float, theta_v: float, length: float, n: int = 17) -> np.ndarray:
    ang = th + np.linspace(-theta_v, theta_v, n)
    arc = np.column_stack((x + length * np.cos(ang), y + length * np.sin(ang)))
    return np.vstack(([x, y], arc))


def slider_shapes(x: float, y: float, theta: float, theta_v: float, fov_length: float) -> dict[str, np.ndarray]:
    """The polygons [m] the Slider is drawn with, for callers that build their own artists (animations).

    Returns
    -------
    dict
        ``"body"`` (4, 2): the ``BODY_SIDE`` square turned by ``theta``; ``"heading"`` (7, 2): the
        heading arrow; ``"fov"`` (n, 2): the field-of-view wedge of half-angle ``theta_v`` [rad]
        and radius ``fov_length`` [m], its apex at ``(x, y)``.
    """
    return {"body": _body_xy(x, y, theta), "heading": _arrow_xy(x, y, theta, HEADING_LENGTH),
            "fov": _wedge_xy(x, y, theta, theta_v, fov_length)}


def _port_in_view(x: float, y: float, th: float, theta_v: float) -> bool:
    """Whether the port is within ``theta_v`` of the heading (``h2, h3 >= 0``)."""
    _, h2, h3, *_ = barrier_kernel(x, y, th, 1.0, theta_v)
    return h2 >= 0.0 and h3 >= 0.0


def _in_keepout(x: float, y: float, a: float) -> bool:
    return barrier_kernel(x, y, 0.0, a, 0.1)[0] < 0.0


def _station_box(a: float) -> tuple[float, float, float, float]:
    """``(x0, y0, width, height)`` [m] of the docking station, inside the cardioid."""
    return (-0.4 * a, -0.2 * a, 0.4 * a, 0.4 * a)


# --------------------------------------------------------------------------- artists
def draw_fov_wedge(ax, state, theta_v: float, length: float, **kw):
    """Draw the camera's field of view as a translucent wedge.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The axes to draw on.
    state : array_like, shape (>=3,)
        ``(r_x [m], r_y [m], theta [rad], ...)``; the wedge's apex is at
        ``(r_x, r_y)`` and it is centred on the heading ``theta``.
    theta_v : float
        Half-angle of the field of view [rad] (``SliderConfig.theta_v``).
    length : float
        Radius of the wedge [m].
    **kw
        Passed to ``matplotlib.patches.Polygon`` (for example ``facecolor``,
        ``edgecolor``, ``alpha``, ``zorder``). By default the wedge is green
        when the port is within the field of view and orange when it is not.

    Returns
    -------
    matplotlib.patches.Polygon
        The wedge, already added to ``ax``.
    """
    Polygon, _ = _patches()
    x, y, th = _pose(state)
    if "color" not in kw:
        face, edge = _FOV_IN if _port_in_view(x, y, th, theta_v) else _FOV_OUT
        if not ({"facecolor", "fc"} & kw.keys()):
            kw["facecolor"] = face
        if not ({"edgecolor", "ec"} & kw.keys()):
            kw["edgecolor"] = edge
    if not ({"linewidth", "lw"} & kw.keys()):
        kw["linewidth"] = 0.8
    kw.setdefault("zorder", _Z["fov"])
    patch = Polygon(_wedge_xy(x, y, th, theta_v, length), closed=True, **kw)
    ax.add_patch(patch)
    return patch


def _static_artists(ax, cfg) -> dict[str, Any]:
    Polygon, Rectangle = _patches()
    xy = cardioid_xy(cfg.a)
    arts: dict[str, Any] = {}
    arts["cardioid"] = ax.add_patch(Polygon(xy, closed=True, facecolor=_KEEPOUT_FACE,
                                            edgecolor="none", zorder=_Z["cardioid"]))
    (arts["cardioid_line"],) = ax.plot(xy[:, 0], xy[:, 1], color=_KEEPOUT_EDGE, lw=1.5,
                                       zorder=_Z["cardioid_line"])
    x0, y0, w, h = _station_box(cfg.a)
    arts["station"] = ax.add_patch(Rectangle((x0, y0), w, h, facecolor=_STATION,
                                             edgecolor="none", zorder=_Z["station"]))
    (arts["port"],) = ax.plot([0.0], [0.0], linestyle="none", marker="o", markersize=6,
                              markerfacecolor=_PORT, markeredgecolor="k",
                              markeredgewidth=1.0, zorder=_Z["port"])
    return arts


def _slider_artists(ax, cfg, state, fov_length: float, show_fov: bool) -> dict[str, Any]:
    Polygon, _ = _patches()
    x, y, th = _pose(state)
    arts: dict[str, Any] = {}
    if show_fov:
        arts["fov"] = draw_fov_wedge(ax, state, cfg.theta_v, fov_length)
    face = _BODY_HIT if _in_keepout(x, y, cfg.a) else _BODY
    arts["body"] = ax.add_patch(Polygon(_body_xy(x, y, th), closed=True, facecolor=face,
                                        edgecolor=_BODY_EDGE, linewidth=1.0, zorder=_Z["body"]))
    arts["heading"] = ax.add_patch(Polygon(_arrow_xy(x, y, th, HEADING_LENGTH), closed=True,
                                           facecolor=_HEADING, edgecolor="none",
                                           zorder=_Z["heading"]))
    return arts


def _update_slider(arts: dict[str, Any], cfg, state, fov_length: float) -> None:
    """Move the Slider's artists (made by :func:`_slider_artists`) to ``state``."""
    x, y, th = _pose(state)
    arts["body"].set_xy(_body_xy(x, y, th))
    arts["body"].set_facecolor(_BODY_HIT if _in_keepout(x, y, cfg.a) else _BODY)
    arts["heading"].set_xy(_arrow_xy(x, y, th, HEADING_LENGTH))
    if "fov" in arts:
        face, edge = _FOV_IN if _port_in_view(x, y, th, cfg.theta_v) else _FOV_OUT
        arts["fov"].set_xy(_wedge_xy(x, y, th, cfg.theta_v, fov_length))
        arts["fov"].set_facecolor(face)
        arts["fov"].set_edgecolor(edge)


def draw_scene(ax, cfg, state=None, trail=None, fov_length: float = 0.6, show_fov: bool = True):
    """Draw the docking scene on ``ax`` and set an equal aspect.

    Draws the cardioid keep-out (filled light red, with its boundary line), the
    docking station (a dark rectangle inside the cardioid, x in [-0.4a, 0],
    y in [-0.2a, 0.2a], just behind the port), and the port (a yellow marker at
    the origin). With ``state``, it also draws the Slider: a ``BODY_SIDE`` [m]
    square turned by theta (red if its centre is inside the keep-out), a heading
    arrow, and the field-of-view wedge (green when the port is in view, orange
    when not). With ``trail``, it draws the path as a thin line.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The axes to draw on. Its limits are left to autoscaling.
    cfg : SliderConfig
        Reads ``a`` [m] and ``theta_v`` [rad].
    state : array_like, shape (3,) or (6,), optional
        ``(r_x [m], r_y [m], theta [rad], ...)``; the velocities are ignored.
    trail : array_like, shape (N, >=2), optional
        Past positions ``(r_x, r_y)`` [m]; further columns are ignored.
    fov_length : float
        Radius of the field-of-view wedge [m].
    show_fov : bool
        Whether to draw the wedge.

    Returns
    -------
    dict
        The artists by name: ``"cardioid"`` (filled Polygon), ``"cardioid_line"``
        (Line2D), ``"station"`` (Rectangle), ``"port"`` (Line2D), and, when drawn,
        ``"body"`` and ``"heading"`` (Polygon), ``"fov"`` (Polygon) and ``"trail"``
        (Line2D). Artists that were not drawn are left out.
    """
    arts = _static_artists(ax, cfg)
    if trail is not None:
        t = _trail_xy(trail)
        (arts["trail"],) = ax.plot(t[:, 0], t[:, 1], color=_TRAIL, lw=0.9, zorder=_Z["trail"])
    if state is not None:
        arts.update(_slider_artists(ax, cfg, state, fov_length, show_fov))
    ax.set_aspect("equal")
    return arts


# --------------------------------------------------------------------------- frames
class FrameRenderer:
    """Renders the scene to RGB frames off screen, or into a pyplot window.

    Parameters
    ----------
    cfg : SliderConfig
        Reads ``a`` [m], ``theta_v`` [rad] and ``start_r_max`` [m].
    size_px : tuple of int
        ``(width, height)`` of a frame in pixels; frames have shape
        ``(height, width, 3)``.
    extent : tuple of float, optional
        Fixed view ``(x_min, x_max, y_min, y_max)`` [m]. By default the view is
        the square ``[-L, L]^2`` centred on the port with
        ``L = max(6a, start_r_max + 0.5)`` (4.5 m for the defaults). It holds the
        whole cardioid and every start. If the Slider or its trail goes outside,
        the view grows in 1 m steps and stays grown until :meth:`reset_view`.
        When the frame is not square, the shorter side is widened to keep an
        equal aspect.
    fov_length : float
        Radius of the field-of-view wedge [m].

    Notes
    -----
    :meth:`rgb_array` uses ``matplotlib.figure.Figure`` with ``FigureCanvasAgg``
    and never touches pyplot. The static scene is rendered once and cached. Each
    frame restores it and draws only the Slider, the wedge and the trail over it, so a
    frame costs a small fraction of a full redraw.
    """

    _DYNAMIC = ("trail", "fov", "body", "heading")

    def __init__(self, cfg, size_px: tuple[int, int] = (480, 480), extent=None,
                 fov_length: float = 0.6):
        w, h = (int(v) for v in size_px)
        if w < 16 or h < 16:
            raise ValueError(f"size_px must be at least (16, 16), got {size_px!r}")
        self.cfg = cfg
        self.size_px = (w, h)
        self.fov_length = float(fov_length)
        self._auto = extent is None
        self._base_extent = self._default_extent(cfg) if extent is None else self._check_extent(extent)
        self._extent = self._base_extent
        self._fig = self._canvas = self._ax = self._arts = self._background = None
        self._plt_fig = self._plt_ax = self._plt_arts = self._plt_extent = None

    # ---------------------------------------------------------------- view
    @staticmethod
    def _default_extent(cfg) -> tuple[float, float, float, float]:
        half = max(6.0 * cfg.a, float(getattr(cfg, "start_r_max", 0.0)) + 0.5)
        return (-half, half, -half, half)

    @staticmethod
    def _check_extent(extent) -> tuple[float, float, float, float]:
        e = tuple(float(v) for v in extent)
        if len(e) != 4 or not all(map(math.isfinite, e)) or e[1] <= e[0] or e[3] <= e[2]:
            raise ValueError(f"extent must be (x_min, x_max, y_min, y_max) with max > min, got {extent!r}")
        return e

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """The requested view ``(x_min, x_max, y_min, y_max)`` [m], before the aspect fit."""
        return self._extent

    def reset_view(self) -> None:
        """Go back to the initial view (for example, at the start of an episode)."""
        if self._extent != self._base_extent:
            self._extent = self._base_extent
            self._background = None

    def _grow_to(self, state, trail) -> None:
        if not self._auto:
            return
        pts = []
        pad = max(self.fov_length, BODY_SIDE) + 0.2
        if state is not None:
            x, y, _ = _pose(state)
            pts.append(max(abs(x), abs(y)) + pad)
        if trail is not None and len(trail):
            t = _trail_xy(trail)
            finite = t[np.isfinite(t).all(axis=1)]
            if len(finite):
                pts.append(float(np.abs(finite).max()) + 0.2)
        if not pts:
            return
        need = max(pts)
        if not math.isfinite(need):
            return
        half = self._extent[1]
        if need > half:
            half = float(math.ceil(need))
            self._extent = (-half, half, -half, half)
            self._background = None

    # ---------------------------------------------------------------- Agg frames
    def _setup_agg(self) -> None:
        _require_matplotlib()
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        w, h = self.size_px
        dpi = 100.0
        fig = Figure(figsize=(w / dpi, h / dpi), dpi=dpi, facecolor="white")
        canvas = FigureCanvasAgg(fig)
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        self._style_axes(ax, fitted=True)
        arts = _static_artists(ax, self.cfg)
        (arts["trail"],) = ax.plot([], [], color=_TRAIL, lw=0.9, zorder=_Z["trail"])
        arts.update(_slider_artists(ax, self.cfg, (0.0, 0.0, 0.0), self.fov_length, True))
        for name in self._DYNAMIC:
            arts[name].set_animated(True)
        self._fig, self._canvas, self._ax, self._arts = fig, canvas, ax, arts
        self._background = None

    @staticmethod
    def _style_axes(ax, fitted: bool) -> None:
        ax.set_facecolor("white")
        # Off screen the limits are fitted to the frame's shape (see _apply_extent),
        # so the axes can fill the frame; in a window, keep the aspect on resizing.
        ax.set_aspect("auto" if fitted else "equal", adjustable="box")
        ax.grid(True, color=(0.88, 0.88, 0.88), lw=0.6, zorder=0)
        ax.set_axisbelow(True)
        ax.tick_params(which="both", length=0, labelbottom=False, labelleft=False)
        for spine in ax.spines.values():
            spine.set_visible(False)

    def _apply_extent(self, ax, fit: bool) -> None:
        import matplotlib.ticker as mticker

        x0, x1, y0, y1 = self._extent
        if fit:  # widen the shorter span so that one metre is as long on both axes
            w, h = self.size_px
            dx, dy = x1 - x0, y1 - y0
            if dx / dy < w / h:
                grow = 0.5 * (dy * w / h - dx)
                x0, x1 = x0 - grow, x1 + grow
            else:
                grow = 0.5 * (dx * h / w - dy)
                y0, y1 = y0 - grow, y1 + grow
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.xaxis.set_major_locator(mticker.MultipleLocator(1.0))
        ax.yaxis.set_major_locator(mticker.MultipleLocator(1.0))

    def rgb_array(self, state=None, trail=None) -> np.ndarray:
        """One frame of the scene.

        Parameters
        ----------
        state : array_like, shape (3,) or (6,), optional
            ``(r_x [m], r_y [m], theta [rad], ...)``. Without it only the scene is drawn.
        trail : array_like, shape (N, >=2), optional
            Past positions [m], drawn as a thin line.

        Returns
        -------
        numpy.ndarray, shape (height, width, 3), dtype uint8
            A new array (not a view into the canvas).
        """
        if self._fig is None:
            self._setup_agg()
        self._grow_to(state, trail)
        canvas, ax, arts = self._canvas, self._ax, self._arts
        if self._background is None:
            self._apply_extent(ax, fit=True)
            canvas.draw()
            self._background = canvas.copy_from_bbox(self._fig.bbox)
        else:
            canvas.restore_region(self._background)

        if trail is not None and len(trail):
            t = _trail_xy(trail)
            arts["trail"].set_data(t[:, 0], t[:, 1])
            ax.draw_artist(arts["trail"])
        if state is not None:
            _update_slider(arts, self.cfg, state, self.fov_length)
            for name in ("fov", "body", "heading"):
                ax.draw_artist(arts[name])

        buf = np.asarray(canvas.buffer_rgba())
        frame = buf[..., :3]
        w, h = self.size_px
        if frame.shape[:2] != (h, w):  # guard against a rounding of figsize * dpi
            out = np.full((h, w, 3), 255, dtype=np.uint8)
            hh, ww = min(h, frame.shape[0]), min(w, frame.shape[1])
            out[:hh, :ww] = frame[:hh, :ww]
            return out
        return np.array(frame, dtype=np.uint8, copy=True)

    # ---------------------------------------------------------------- human
    def show(self, state=None, trail=None) -> None:
        """Draw the scene in a persistent interactive pyplot window (``render_mode="human"``)."""
        _require_matplotlib()
        import matplotlib.pyplot as plt

        if self._plt_fig is None or not plt.fignum_exists(self._plt_fig.number):
            plt.ion()
            w, h = self.size_px
            self._plt_fig = plt.figure("SliderDock-v0", figsize=(w / 100.0, h / 100.0))
            self._plt_fig.clf()
            ax = self._plt_fig.add_axes((0.0, 0.0, 1.0, 1.0))
            self._style_axes(ax, fitted=False)
            arts = _static_artists(ax, self.cfg)
            (arts["trail"],) = ax.plot([], [], color=_TRAIL, lw=0.9, zorder=_Z["trail"])
            arts.update(_slider_artists(ax, self.cfg, (0.0, 0.0, 0.0), self.fov_length, True))
            self._plt_ax, self._plt_arts = ax, arts
            self._plt_extent = None
        ax, arts = self._plt_ax, self._plt_arts
        self._grow_to(state, trail)
        if self._plt_extent != self._extent:
            self._apply_extent(ax, fit=False)
            self._plt_extent = self._extent
        if trail is not None and len(trail):
            t = _trail_xy(trail)
            arts["trail"].set_data(t[:, 0], t[:, 1])
        else:
            arts["trail"].set_data([], [])
        visible = state is not None
        if visible:
            _update_slider(arts, self.cfg, state, self.fov_length)
        for name in ("fov", "body", "heading"):
            arts[name].set_visible(visible)
        self._plt_fig.canvas.draw_idle()
        plt.pause(0.001)

    def close(self) -> None:
        """Release the off-screen figure and close the pyplot window, if any."""
        self._fig = self._canvas = self._ax = self._arts = self._background = None
        if self._plt_fig is not None:
            import matplotlib.pyplot as plt

            plt.close(self._plt_fig)
            self._plt_fig = self._plt_ax = self._plt_arts = self._plt_extent = None

"""Reject a config whose derived margin leaves no feasible action at the boundary (``docs/safety.md``).

The guarantee needs the cardioid row to be feasible wherever the state can be:
above all on the boundary of the envelope, ``B1 = 0``, where the row asks for the
most, and near the port, where B1 is small everywhere and the class-K term gives
the row little slack. :func:`certify` evaluates the row on dense grids there, each state with the box the shield
uses at its position and a velocity inside that box (the envelope's):

- the cardioid from just outside the capture radius to the point behind the station, on both sides: on the
  boundary moving along it; and moving in each of 12 directions (8 evenly spaced, and the 4 towards the box's
  corners, at up to sqrt(2) times the per-axis limit), on the boundary where the motion is inwards, else just
  inside it by as much as ``B1 = 0`` allows;
- a polar grid of the safe set between the capture radius and 0.75 m (across the funnel, and on its axis), with
  velocities in those 12 directions;
- every fraction of the speed to the box's edge in each direction, both turning directions at the yaw limit and
  none; one heading where the translational gains are equal (the rows do not depend on it then), else
  :data:`HEADINGS_ANISOTROPIC` of them over [0, pi) (in parallel over numba's threads);
- with a moving station, the port at its speed bound along each row's normal, against it and across it;
- and the capture disk's row at its edge;

and raises ``ValueError`` naming the worst point if any row there asks for more than the box can deliver.

It is a necessary condition checked on a grid, not a proof over the continuum; the falsification harness
(``benchmarks/falsify.py``) probes between the points, and ``tests/test_margins.py`` holds the states that coarser
grids stepped over.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit, prange

from shields import margins, qp
from slider_gym.config import SliderConfig

TERMS = ("command's coefficient", "lag mismatch", "curvature", "rotation", "class-K shrink", "disturbance")


@njit(cache=True)
def _box(sp, dist, pvx, pvy, box, umag):
    """The keep-out mode's box at distance ``dist`` [m] from a port moving at ``(pvx, pvy)`` [m/s]
    (as :func:`shields.qp.mode_rows`): ``box`` (6,) lower then upper bounds, ``umag`` (3,) ``max |u_j|``."""
    lim = sp[margins.P_KAPPA] * dist
    umax = (sp[margins.P_UMAX_X], sp[margins.P_UMAX_Y], sp[margins.P_UMAX_W])
    pv = (pvx, pvy)
    for j in range(2):
        box[j] = max(-umax[j], pv[j] - lim)
        box[3 + j] = min(umax[j], pv[j] + lim)
    box[2], box[5] = -umax[2], umax[2]
    for j in range(3):
        umag[j] = max(-box[j], box[3 + j])


@njit(cache=True)
def _excess(kind, state, port, tv, box, sp, g, diag, out):
    """``need - reach`` [normalised] of one row: what it asks along its normal beyond what the box
    delivers; ``-inf`` where the row is undefined or has no gradient. ``out`` gets (need, reach, h, B)."""
    b, h, bval, dh, db, ok = margins.derived_row(kind, state, port, tv, box, sp, g, diag)
    if not ok:
        return -np.inf
    n = math.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
    if n == 0.0:
        return -np.inf
    reach = 0.0
    for j in range(3):
        reach += max(g[j] * box[j], g[j] * box[3 + j])
    out[0], out[1], out[2], out[3] = b / n, reach / n, h, bval
    return (b - reach) / n


@njit(cache=True)
def _edge_speed(box, pvx, pvy, dx, dy):
    """How fast [m/s] the Slider can move relative to a port moving at ``(pvx, pvy)`` along the unit
    direction ``(dx, dy)`` with its inertial velocity in the box (lower bounds ``box[:2]``, upper
    ``box[3:5]``): up to ``sqrt(2)`` times the smallest half-width along a diagonal."""
    s = np.inf
    for j, (d, pv) in enumerate(((dx, pvx), (dy, pvy))):
        if d > 0.0:
            s = min(s, (box[3 + j] - pv) / d)
        elif d < 0.0:
            s = min(s, (box[j] - pv) / d)
    return max(s, 0.0)


@njit(cache=True)
def _in_box(box, vx, vy):
    """Whether the inertial velocity ``(vx, vy)`` [m/s] is within the box's translational bounds (to rounding)."""
    tol = 1e-12
    return box[0] - tol <= vx <= box[3] + tol and box[1] - tol <= vy <= box[4] + tol


@njit(cache=True)
def _directions(box, pvx, pvy, out):
    """The grid's directions of relative motion: 8 evenly spaced and the 4 towards the box's corners
    (which the 8 miss when the port moves), as unit vectors in ``out`` (12, 2)."""
    for i in range(8):
        ang = 2.0 * math.pi * i / 8
        out[i, 0], out[i, 1] = math.cos(ang), math.sin(ang)
    for i in range(4):
        cx = (box[3] if i % 2 == 0 else box[0]) - pvx
        cy = (box[4] if i < 2 else box[1]) - pvy
        n = math.hypot(cx, cy)
        out[8 + i, 0], out[8 + i, 1] = (cx / n, cy / n) if n > 0.0 else (1.0, 0.0)


@njit(cache=True)
def _port_velocities(sp, nx, ny):
    """The port velocities the grid tries at a point with outward normal ``(nx, ny)``: none for a
    fixed port; for a moving one, at the speed bound along the normal, against it and across it."""
    vp = sp[margins.P_PORT_V]
    if vp == 0.0:
        return np.zeros((1, 2))
    out = np.zeros((5, 2))
    out[1, 0], out[1, 1] = vp * nx, vp * ny
    out[2, 0], out[2, 1] = -vp * nx, -vp * ny
    out[3, 0], out[3, 1] = -vp * ny, vp * nx
    out[4, 0], out[4, 1] = vp * ny, -vp * nx
    return out


@njit(cache=True)
def _grid_worst(sp, n_phi, speeds, yaws, headings, out):
    """The largest ``(need - reach)`` [m/s, normalised] of the cardioid row over the grid; fills
    ``out`` with (excess, r_x, r_y, speed, yaw, heading, need, reach, kind, port v_x, port v_y) of the
    worst point. Positions and velocities are relative to the port (at the origin)."""
    a, cap, tv = sp[margins.P_A], sp[margins.P_CAPTURE], sp[margins.P_THETA_V]
    phi_min = math.acos(max(-1.0, 1.0 - cap / (2.0 * a)))
    loc = np.empty(7)
    g = np.empty(3)
    diag = np.empty(8)
    box = np.empty(6)
    umag = np.empty(3)
    port = np.zeros(4)
    state = np.zeros(6)
    res = np.empty(4)
    dirs = np.empty((12, 2))
    box_at = np.empty(6)
    worst = -np.inf
    for ip in range(n_phi):
        phi = phi_min + (math.pi - phi_min) * (ip + 0.5) / n_phi
        for side in (-1.0, 1.0):
            ph = side * phi
            r = 2.0 * a * (1.0 - math.cos(ph))
            r0x, r0y = r * math.cos(ph), r * math.sin(ph)
            margins.barrier_local(margins.CARDIOID, r0x, r0y, 0.0, a, tv, cap, loc)
            gn = math.hypot(loc[1], loc[2])
            nx, ny = loc[1] / gn, loc[2] / gn
            pvs = _port_velocities(sp, nx, ny)
            for ipv in range(pvs.shape[0]):
                port[2], port[3] = pvs[ipv, 0], pvs[ipv, 1]
                _box(sp, math.hypot(r0x, r0y), port[2], port[3], box, umag)
                _directions(box, port[2], port[3], dirs)
                for th in headings:
                    for ks in range(speeds.shape[0]):
                        # 0, 1: on the boundary moving along it (both ways); 2: approaching along the normal;
                        # 3 ..: along each grid direction (the box's corners among them, at up to sqrt(2) times
                        # the per-axis limit); a state moving outwards sits inside by its normal speed / c_hat
                        # (h1 ~ d |g|), so that B1 ~ 0 there
                        for mode in range(3 + dirs.shape[0]):
                            for yaw in yaws:
                                rx, ry = r0x, r0y
                                sgn = 1.0 if mode == 0 else -1.0
                                if mode < 2:
                                    s = speeds[ks] * _edge_speed(box, port[2], port[3], -ny * sgn, nx * sgn)
                                    vx, vy = -ny * s * sgn, nx * s * sgn
                                else:
                                    dx, dy = (-nx, -ny) if mode == 2 else (dirs[mode - 3, 0], dirs[mode - 3, 1])
                                    s = speeds[ks] * _edge_speed(box, port[2], port[3], dx, dy)
                                    d = max(0.0, -(nx * dx + ny * dy)) * s / sp[margins.P_CHAT]
                                    # the box where the state is: within it (the envelope), the row's own box
                                    _box(sp, math.hypot(r0x + nx * d, r0y + ny * d), port[2], port[3], box_at, umag)
                                    s = min(s, speeds[ks] * _edge_speed(box_at, port[2], port[3], dx, dy))
                                    d = max(0.0, -(nx * dx + ny * dy)) * s / sp[margins.P_CHAT]
                                    rx, ry = r0x + nx * d, r0y + ny * d
                                    vx, vy = dx * s, dy * s
                                vx, vy = vx + port[2], vy + port[3]  # inertial
                                c, sn = math.cos(th), math.sin(th)
                                state[0], state[1], state[2] = rx, ry, th
                                state[3], state[4] = c * vx + sn * vy, -sn * vx + c * vy
                                state[5] = yaw * box[5]
                                _box(sp, math.hypot(rx, ry), port[2], port[3], box_at, umag)
                                if not _in_box(box_at, vx, vy):  # outside the envelope (the box shrank inwards)
                                    continue
                                e = _excess(margins.CARDIOID, state, port, tv, box_at, sp, g, diag, res)
                                if e > worst:
                                    worst = e
                                    out[0], out[1], out[2], out[3] = e, rx, ry, s
                                    out[4], out[5], out[6], out[7], out[8] = state[5], th, res[0], res[1], 0.0
                                    out[9], out[10] = port[2], port[3]
    # the safe set near the port, where B1 is small everywhere (h1 ~ 4 a x^3 in the funnel) and the row has the
    # least class-K slack: a polar grid from the capture radius outwards, each position with velocities of
    # every direction and speed in the box that keep it in the envelope (B1 >= 0)
    n_r = n_phi // 6
    for ir in range(n_r):
        rr = cap * (1.0 + 1e-3) * (0.75 / cap) ** (ir / max(n_r - 1, 1))
        phi_edge = math.acos(max(-1.0, 1.0 - rr / (2.0 * a)))  # the cardioid crosses this circle at +-phi_edge
        for ia in range(n_r + 1):  # n_r midpoints across the funnel, then its axis (y = 0 relative to the port)
            ph = phi_edge * (2.0 * (ia + 0.5) / n_r - 1.0) if ia < n_r else 0.0
            rx, ry = rr * math.cos(ph), rr * math.sin(ph)
            margins.barrier_local(margins.CARDIOID, rx, ry, 0.0, a, tv, cap, loc)
            gn = math.hypot(loc[1], loc[2])
            nx, ny = (loc[1] / gn, loc[2] / gn) if gn > 0.0 else (1.0, 0.0)
            pvs = _port_velocities(sp, nx, ny)
            for ipv in range(pvs.shape[0]):
                port[2], port[3] = pvs[ipv, 0], pvs[ipv, 1]
                _box(sp, rr, port[2], port[3], box, umag)
                _directions(box, port[2], port[3], dirs)
                for th in headings:
                    for ks in range(speeds.shape[0]):
                        for idir in range(dirs.shape[0]):
                            s = speeds[ks] * _edge_speed(box, port[2], port[3], dirs[idir, 0], dirs[idir, 1])
                            vx, vy = s * dirs[idir, 0] + port[2], s * dirs[idir, 1] + port[3]
                            for yaw in yaws:
                                c, sn = math.cos(th), math.sin(th)
                                state[0], state[1], state[2] = rx, ry, th
                                state[3], state[4] = c * vx + sn * vy, -sn * vx + c * vy
                                state[5] = yaw * box[5]
                                e = _excess(margins.CARDIOID, state, port, tv, box, sp, g, diag, res)
                                if not (res[2] >= 0.0 and res[3] >= 0.0):
                                    continue
                                if e > worst:
                                    worst = e
                                    out[0], out[1], out[2], out[3] = e, rx, ry, s
                                    out[4], out[5], out[6], out[7], out[8] = state[5], th, res[0], res[1], 2.0
                                    out[9], out[10] = port[2], port[3]
    # the capture disk at its edge, moving along it at the capture box's speed
    for ip in range(4 * n_phi):
        ph = 2.0 * math.pi * ip / (4 * n_phi)
        rx, ry = cap * math.cos(ph), cap * math.sin(ph)
        pvs = _port_velocities(sp, math.cos(ph), math.sin(ph))
        for ipv in range(pvs.shape[0]):
            port[2], port[3] = pvs[ipv, 0], pvs[ipv, 1]
            _box(sp, cap, port[2], port[3], box, umag)
            smax = _edge_speed(box, port[2], port[3], -math.sin(ph), math.cos(ph))
            for ks in range(speeds.shape[0]):
                s = speeds[ks] * smax
                state[0], state[1], state[2] = rx, ry, 0.0
                state[3], state[4], state[5] = -math.sin(ph) * s + port[2], math.cos(ph) * s + port[3], 0.0
                e = _excess(margins.DISK, state, port, tv, box, sp, g, diag, res)
                if e > worst:
                    worst = e
                    out[0], out[1], out[2], out[3] = e, rx, ry, s
                    out[4], out[5], out[6], out[7], out[8] = 0.0, 0.0, res[0], res[1], 1.0
                    out[9], out[10] = port[2], port[3]
    return worst


HEADINGS_ANISOTROPIC = 32
"""Headings the grid tries, evenly over [0, pi), when the translational gains differ (c1 != c2): with 5 of them,
in-envelope states at headings between the grid's points had no feasible action (``tests/test_margins.py``)."""


@njit(cache=True, parallel=True)
def _grid_worst_headings(sp, n_phi, speeds, yaws, headings, outs):
    """:func:`_grid_worst` at each heading separately, over numba's threads: ``outs`` (H, 11) receives each
    heading's worst point; returns the index of the worst heading."""
    for j in prange(headings.shape[0]):
        _grid_worst(sp, n_phi, speeds, yaws, headings[j:j + 1], outs[j])
    return int(np.argmax(outs[:, 0]))


def _changed_fields(config: SliderConfig) -> str:
    """The fields of ``config`` that differ from the paper's defaults, as a sentence for a rejection."""
    default = SliderConfig().to_dict()
    changed = [f"{k} = {v!r}" for k, v in config.to_dict().items() if v != default[k]]
    return ("Fields changed from the defaults: " + ", ".join(changed) + "." if changed
            else "The config is the default.")


@functools.lru_cache(maxsize=256)
def certify(config: SliderConfig, n_phi: int = 360) -> float:
    """Check that the derived margin leaves a feasible action at the envelope's boundary.

    Returns the smallest slack found, ``reach - need`` [m/s] (normalised rows); raises
    ``ValueError`` naming the worst point and the limit otherwise. A config with
    ``margin = 0`` (the paper's plain QP) is not checked: it claims nothing on the plant.
    """
    if config.margin == 0.0:
        return math.inf
    sp = margins.shield_params(config)
    speeds = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    yaws = np.array([-1.0, 0.0, 1.0])
    # with c1 = c2 the rows do not depend on the heading; otherwise through K = R C R^T, of period pi
    headings = np.array([0.0]) if config.c[0] == config.c[1] else np.linspace(0.0, math.pi, HEADINGS_ANISOTROPIC + 1)[:-1]
    outs = np.full((headings.shape[0], 11), -np.inf)
    if headings.shape[0] == 1:  # serial: an isotropic config starts no threads
        _grid_worst(sp, n_phi, speeds, yaws, headings, outs[0])
        out = outs[0]
    else:
        out = outs[_grid_worst_headings(sp, n_phi, speeds, yaws, headings, outs)]
    worst = out[0]
    if worst > qp.PRIMAL_TOL:
        where = ("the keep-out boundary", "the capture disk's edge", "the safe set near the port")[int(out[8])]
        raise ValueError(
            f"config rejected: the derived sampled-data margin leaves no feasible action at {where}: at "
            f"r = ({out[1]:.4g}, {out[2]:.4g}) m moving at {out[3]:.3g} m/s (yaw rate {out[4]:.3g} rad/s)"
            + (f" with the port moving at ({out[9]:.3g}, {out[10]:.3g}) m/s" if config.station_motion != "fixed" else "")
            + f" the row needs "
            f"{out[6]:.4g} m/s along its normal but the box delivers {out[7]:.4g} m/s. The margin grows with dt "
            f"(now {config.dt}), with k*dt (k = {config.k}), with the box u_max (now {config.u_max}), the "
            f"port_speed_gain (now {config.port_speed_gain}), the safety factor margin (now {config.margin}), the "
            f"station's speed and acceleration and the declared uncertainty, and the slack near the port shrinks "
            f"with the capture_radius (now {config.capture}); reduce them, or enlarge capture_radius "
            f"(limit: need <= reach). {_changed_fields(config)}"
            + (". With alpha='cubic' the class-K term vanishes near the port (h1 ~ 4 a x^3 in the funnel, alpha ~ "
               "x^9) and absorbs nothing there; alpha='linear' keeps k h1 of slack" if config.alpha == "cubic" else ""))
    return -worst

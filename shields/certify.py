"""Reject a config whose derived margin leaves no feasible action at the boundary (``docs/safety.md``).

The guarantee needs the cardioid row to be feasible wherever the state can be:
above all on the boundary of the envelope, ``B1 = 0``, where the row asks for the
most, and near the port, where B1 is small everywhere and the class-K term gives
the row little slack. :func:`certify` evaluates the row on dense grids there, each state with the box the shield
uses at its position and a velocity in the envelope's velocity set there (:func:`shields.envelope.velocity_set`:
the box enlarged to what the lagged plant keeps):

- the cardioid from just outside the capture radius to the point behind the station, on both sides: on the
  boundary moving along it; and moving in each of 12 directions (8 evenly spaced, and the 4 towards the box's
  corners, at up to sqrt(2) times the per-axis limit), on the boundary where the motion is inwards, else just
  inside it by as much as ``B1 = 0`` allows;
- a polar grid of the safe set between the capture radius and 0.75 m (across the funnel, and on its axis), with
  velocities in those 12 directions;
- every fraction of the speed to the velocity set's edge in each direction, both turning directions at its yaw
  limit and none; one heading where the translational gains are equal (the rows do not depend on it then), else
  :data:`HEADINGS_ANISOTROPIC` of them over [0, pi) (in parallel over numba's threads);
- with a moving station, the port at its speed bound along each row's normal, against it and across it;
- and the capture disk's row at its edge;

and raises ``ValueError`` naming the worst point if any row there asks for more than the box can deliver.

The velocities are the estimate's: the set widened by the estimate's error (:func:`_spread`), since the shield
writes its rows at the estimate.

It is a necessary condition checked on a grid. :mod:`shields.continuum` verifies the same rows over the continuum
where the translational gains are equal and the port is fixed; elsewhere the falsification harness
(``benchmarks/falsify.py``) probes between the points, and ``tests/test_margins.py`` holds the states that coarser
grids stepped over.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable

import numpy as np
from numba import njit, prange

from shields import margins, qp
from shields.envelope import velocity_set
from slider_gym.config import SliderConfig, Uncertainty

TERMS = ("command's coefficient", "lag mismatch", "curvature", "rotation", "class-K shrink", "disturbance")
"""The margin's terms, in :func:`shields.margins.derived_row`'s ``out_diag`` order (``d_au``, ``d_res``, ``d_curv``,
``d_cor``, the class-K shrink, ``e_bar``)."""

N_OUT = 13
"""The size of a worst-point record (:func:`_grid_worst`)."""
(O_EXCESS, O_RX, O_RY, O_SPEED, O_YAW, O_HEADING, O_NEED, O_REACH, O_KIND, O_PVX, O_PVY, O_VBX, O_VBY) = range(N_OUT)
WHERE = ("the keep-out boundary", "the capture disk's edge", "the safe set near the port")
"""The grid's families, by a record's ``kind``."""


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
def _vbox(sp, vs, dist, pvx, pvy, box):
    """The envelope's velocity set (:class:`shields.envelope.VelocitySet` ``vs = (lam, delta, delta_w)``) for an
    estimate at distance ``dist`` [m] from a port moving at ``(pvx, pvy)`` [m/s]: at the true distance, up to
    ``dist + e_r``, and the yaw rate widened by its error ``e_w``. ``box`` (6,) the lower then upper bounds of the
    inertial velocity [m/s] and the yaw rate [rad/s]. The estimate's velocity is within :func:`_spread` of the
    box (:func:`_edge_speed`)."""
    lam, delta = vs[0], vs[1]
    lim = lam * sp[margins.P_KAPPA] * (dist + sp[margins.P_EPS_R]) + delta
    umax = (sp[margins.P_UMAX_X], sp[margins.P_UMAX_Y])
    pv = (pvx, pvy)
    for j in range(2):
        box[j] = max(-(lam * umax[j] + delta), pv[j] - lim)
        box[3 + j] = min(lam * umax[j] + delta, pv[j] + lim)
    box[5] = sp[margins.P_UMAX_W] + vs[2] + sp[margins.P_EPS_W]
    box[2] = -box[5]


@njit(cache=True)
def _spread(sp, vs):
    """How far [m/s] the estimated inertial velocity can be from the true one: ``e_v + e_th |v|``, with ``|v|`` at
    the velocity set's corner (``shields.margins.relative_bounds``). The shield evaluates its rows at the estimate:
    with the true set alone, the grid missed estimates near the port where no command is feasible
    (``shields.continuum``)."""
    lam, delta = vs[0], vs[1]
    top = math.hypot(lam * sp[margins.P_UMAX_X] + delta, lam * sp[margins.P_UMAX_Y] + delta)
    return sp[margins.P_EPS_V] + sp[margins.P_EPS_TH] * top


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
def _gap(box, vx, vy):
    """The distance [m/s] from the inertial velocity ``(vx, vy)`` to the box's translational bounds (0 within)."""
    gx = max(0.0, box[0] - vx, vx - box[3])
    gy = max(0.0, box[1] - vy, vy - box[4])
    return math.hypot(gx, gy)


@njit(cache=True)
def _edge_speed(box, pvx, pvy, dx, dy, e):
    """How fast [m/s] the Slider's estimate can move relative to a port moving at ``(pvx, pvy)`` along the unit
    direction ``(dx, dy)`` with its inertial velocity within ``e`` [m/s] of the box (lower bounds ``box[:2]``,
    upper ``box[3:5]``): to the box's edge (up to ``sqrt(2)`` times the smallest half-width along a diagonal), and
    on until the distance to the box reaches ``e``."""
    s = np.inf
    far, far_d = 0.0, 0.0  # the exit from the slab of the larger direction component
    for j, (d, pv) in enumerate(((dx, pvx), (dy, pvy))):
        t = np.inf
        if d > 0.0:
            t = (box[3 + j] - pv) / d
        elif d < 0.0:
            t = (box[j] - pv) / d
        s = min(s, t)
        if abs(d) > far_d:
            far, far_d = t, abs(d)
    s = max(s, 0.0)
    if e <= 0.0:
        return s
    # beyond the box the distance to it is convex and increasing along the ray: bisect for where it reaches e,
    # below the larger component's slab exit plus e / |d_j| (there the gap alone is e)
    lo, hi = s, max(far, s) + e / far_d
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if _gap(box, pvx + mid * dx, pvy + mid * dy) <= e:
            lo = mid
        else:
            hi = mid
    return lo


@njit(cache=True)
def _in_box(box, e, vx, vy):
    """Whether the inertial velocity ``(vx, vy)`` [m/s] is within ``e`` [m/s] of the box's translational bounds
    (to rounding)."""
    return _gap(box, vx, vy) <= e + 1e-12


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
def _grid_worst(sp, vs, n_phi, speeds, yaws, headings, out):
    """The largest ``(need - reach)`` [m/s, normalised] of the cardioid row over the grid, with velocities in the
    envelope's velocity set ``vs`` (:func:`_vbox`) and each row in the shield's command box there; fills
    ``out`` (:data:`N_OUT`) with (excess, r_x, r_y, speed, yaw, heading, need, reach, kind, port v_x, port v_y,
    body v_x, body v_y) of the worst point. Positions and velocities are relative to the port (at the origin)."""
    a, cap, tv = sp[margins.P_A], sp[margins.P_CAPTURE], sp[margins.P_THETA_V]
    ew = _spread(sp, vs)  # the estimate's velocity is within ew of the set (_vbox)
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
    cbox = np.empty(6)  # the shield's command box where the state is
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
                _vbox(sp, vs, math.hypot(r0x, r0y), port[2], port[3], box)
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
                                    s = speeds[ks] * _edge_speed(box, port[2], port[3], -ny * sgn, nx * sgn, ew)
                                    vx, vy = -ny * s * sgn, nx * s * sgn
                                else:
                                    dx, dy = (-nx, -ny) if mode == 2 else (dirs[mode - 3, 0], dirs[mode - 3, 1])
                                    s = speeds[ks] * _edge_speed(box, port[2], port[3], dx, dy, ew)
                                    d = max(0.0, -(nx * dx + ny * dy)) * s / sp[margins.P_CHAT]
                                    # the box where the state is: within it (the envelope), the row's own box
                                    _vbox(sp, vs, math.hypot(r0x + nx * d, r0y + ny * d), port[2], port[3], box_at)
                                    s = min(s, speeds[ks] * _edge_speed(box_at, port[2], port[3], dx, dy, ew))
                                    d = max(0.0, -(nx * dx + ny * dy)) * s / sp[margins.P_CHAT]
                                    rx, ry = r0x + nx * d, r0y + ny * d
                                    vx, vy = dx * s, dy * s
                                vx, vy = vx + port[2], vy + port[3]  # inertial
                                c, sn = math.cos(th), math.sin(th)
                                state[0], state[1], state[2] = rx, ry, th
                                state[3], state[4] = c * vx + sn * vy, -sn * vx + c * vy
                                state[5] = yaw * box[5]
                                _vbox(sp, vs, math.hypot(rx, ry), port[2], port[3], box_at)
                                if not _in_box(box_at, ew, vx, vy):  # outside the envelope (the set shrank inwards)
                                    continue
                                _box(sp, math.hypot(rx, ry), port[2], port[3], cbox, umag)
                                e = _excess(margins.CARDIOID, state, port, tv, cbox, sp, g, diag, res)
                                if e > worst:
                                    worst = e
                                    out[0], out[1], out[2], out[3] = e, rx, ry, s
                                    out[4], out[5], out[6], out[7], out[8] = state[5], th, res[0], res[1], 0.0
                                    out[9], out[10], out[11], out[12] = port[2], port[3], state[3], state[4]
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
                _vbox(sp, vs, rr, port[2], port[3], box)
                _box(sp, rr, port[2], port[3], cbox, umag)
                _directions(box, port[2], port[3], dirs)
                for th in headings:
                    for ks in range(speeds.shape[0]):
                        for idir in range(dirs.shape[0]):
                            s = speeds[ks] * _edge_speed(box, port[2], port[3], dirs[idir, 0], dirs[idir, 1], ew)
                            vx, vy = s * dirs[idir, 0] + port[2], s * dirs[idir, 1] + port[3]
                            for yaw in yaws:
                                c, sn = math.cos(th), math.sin(th)
                                state[0], state[1], state[2] = rx, ry, th
                                state[3], state[4] = c * vx + sn * vy, -sn * vx + c * vy
                                state[5] = yaw * box[5]
                                e = _excess(margins.CARDIOID, state, port, tv, cbox, sp, g, diag, res)
                                if not (res[2] >= 0.0 and res[3] >= 0.0):
                                    continue
                                if e > worst:
                                    worst = e
                                    out[0], out[1], out[2], out[3] = e, rx, ry, s
                                    out[4], out[5], out[6], out[7], out[8] = state[5], th, res[0], res[1], 2.0
                                    out[9], out[10], out[11], out[12] = port[2], port[3], state[3], state[4]
    # the capture disk at its edge, moving along it at the capture box's speed
    for ip in range(4 * n_phi):
        ph = 2.0 * math.pi * ip / (4 * n_phi)
        rx, ry = cap * math.cos(ph), cap * math.sin(ph)
        pvs = _port_velocities(sp, math.cos(ph), math.sin(ph))
        for ipv in range(pvs.shape[0]):
            port[2], port[3] = pvs[ipv, 0], pvs[ipv, 1]
            _vbox(sp, vs, cap, port[2], port[3], box)
            _box(sp, cap, port[2], port[3], cbox, umag)
            smax = _edge_speed(box, port[2], port[3], -math.sin(ph), math.cos(ph), ew)
            for ks in range(speeds.shape[0]):
                s = speeds[ks] * smax
                state[0], state[1], state[2] = rx, ry, 0.0
                state[3], state[4], state[5] = -math.sin(ph) * s + port[2], math.cos(ph) * s + port[3], 0.0
                e = _excess(margins.DISK, state, port, tv, cbox, sp, g, diag, res)
                if e > worst:
                    worst = e
                    out[0], out[1], out[2], out[3] = e, rx, ry, s
                    out[4], out[5], out[6], out[7], out[8] = 0.0, 0.0, res[0], res[1], 1.0
                    out[9], out[10], out[11], out[12] = port[2], port[3], state[3], state[4]
    return worst




HEADINGS_ANISOTROPIC = 32
"""Headings the grid tries, evenly over [0, pi), when the translational gains differ (c1 != c2): with 5 of them,
in-envelope states at headings between the grid's points had no feasible action (``tests/test_margins.py``)."""

SPEEDS = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
"""The grid's speeds, as fractions of the speed to the box's edge in each direction."""
YAWS = np.array([-1.0, 0.0, 1.0])
"""The grid's yaw rates, as fractions of the box's yaw limit."""

SEARCH_N_PHI = 48
"""The boundary grid's resolution while a rejection's search for the nearest passing configs screens candidates
(about a fortieth of the certification's points); every config it names is then certified at full resolution."""
SEARCH_POINTS = 10
"""Candidates per screening pass along one field (two passes: a bracket, then within it)."""
SEARCH_CONFIRMS = 3
"""How many screened candidates along one field are certified in full before the search gives the field up."""


def _headings(config: SliderConfig) -> np.ndarray:
    """The headings [rad] the grid tries: one where c1 = c2 (the rows do not depend on the heading), else
    :data:`HEADINGS_ANISOTROPIC` over [0, pi) (they depend on it through ``K = R C R^T``, of period pi)."""
    if config.c[0] == config.c[1]:
        return np.array([0.0])
    return np.linspace(0.0, math.pi, HEADINGS_ANISOTROPIC + 1)[:-1]


@njit(cache=True, parallel=True)
def _grid_worst_many(sps, vss, n_phi, speeds, yaws, headings, outs):
    """:func:`_grid_worst` for each parameter vector of ``sps`` (M, N_PARAMS) and velocity set of ``vss`` (M, 3) at
    each heading separately,
    over numba's threads: row ``i * H + j`` of ``outs`` (M * H, N_OUT) receives vector i's worst point at
    heading j."""
    nh = headings.shape[0]
    for t in prange(sps.shape[0] * nh):
        i, j = t // nh, t % nh
        _grid_worst(sps[i], vss[i], n_phi, speeds, yaws, headings[j:j + 1], outs[t])


def _params(config: SliderConfig) -> tuple[np.ndarray, np.ndarray]:
    """The shield's parameter vector and the envelope's velocity set ``(lam, delta, delta_w)`` of ``config``
    (a ``ValueError`` where the lag keeps no velocity set: :func:`shields.envelope.velocity_set`)."""
    vs = velocity_set(config)
    return margins.shield_params(config), np.array([vs.lam, vs.delta, vs.delta_w])


def _worst(params: list[tuple[np.ndarray, np.ndarray]], headings: np.ndarray, n_phi: int) -> np.ndarray:
    """The worst point (:data:`N_OUT` record) of each config's :func:`_params` over the grid at ``headings``, as
    an (M, N_OUT) array. A single config at a single heading runs serially (no threads)."""
    sps = np.array([p[0] for p in params])
    vss = np.array([p[1] for p in params])
    m, nh = sps.shape[0], headings.shape[0]
    outs = np.full((m * nh, N_OUT), -np.inf)
    if m * nh == 1:
        _grid_worst(sps[0], vss[0], n_phi, SPEEDS, YAWS, headings, outs[0])
    else:
        _grid_worst_many(sps, vss, n_phi, SPEEDS, YAWS, headings, outs)
    outs = outs.reshape(m, nh, N_OUT)
    return outs[np.arange(m), np.argmax(outs[:, :, O_EXCESS], axis=1)]


@functools.lru_cache(maxsize=1024)
def _check(config: SliderConfig, n_phi: int) -> tuple[float, ...]:
    """The worst point of ``config``'s grid, as a tuple (a cached :data:`N_OUT` record); its excess
    ``need - reach`` [m/s] is ``<= qp.PRIMAL_TOL`` where the config passes."""
    rec = _worst([_params(config)], _headings(config), n_phi)[0]
    return tuple(float(v) for v in rec)


def _passes(rec) -> bool:
    return rec[O_EXCESS] <= qp.PRIMAL_TOL


# ----------------------------------------------------------------------------- a rejection, explained
def terms_at(config: SliderConfig, rec) -> dict[str, float]:
    """The margin's terms at a grid point (a worst-point record), in m/s along the row's normal: how much of the
    row's need each of :data:`TERMS` makes up (the row divides its need by the command's coefficient,
    ``gamma_v_lo |K g| / c_hat``, as the shield's row does)."""
    sp = margins.shield_params(config)
    kind = margins.DISK if int(rec[O_KIND]) == 1 else margins.CARDIOID
    state = np.array([rec[O_RX], rec[O_RY], rec[O_HEADING], rec[O_VBX], rec[O_VBY], rec[O_YAW]])
    port = np.array([0.0, 0.0, rec[O_PVX], rec[O_PVY]])
    box, umag = np.empty(6), np.empty(3)
    _box(sp, math.hypot(rec[O_RX], rec[O_RY]), port[2], port[3], box, umag)
    g, diag = np.empty(3), np.empty(8)
    margins.derived_row(kind, state, port, sp[margins.P_THETA_V], box, sp, g, diag)
    n = math.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
    if not n > 0.0:
        return {name: math.nan for name in TERMS}
    scale = 1.0 / (sp[margins.P_GV_LO] * n)
    m = sp[margins.P_MARGIN]
    values = (m * diag[0], m * diag[1], m * diag[2], m * diag[3], diag[4], m * diag[5])
    return {name: float(v * scale) for name, v in zip(TERMS, values)}


def _box_limit(config: SliderConfig, rec) -> str:
    """What sets the box at a grid point: the near-port limit ``port_speed_gain x distance``, or ``u_max``."""
    dist = math.hypot(rec[O_RX], rec[O_RY])
    lim = config.port_speed_gain * dist
    if lim < min(config.u_max[0], config.u_max[1]):
        return (f"the box there is the near-port limit, port_speed_gain x distance = {config.port_speed_gain:g} x "
                f"{dist:.4g} m = {lim:.3g} m/s per axis about the port's velocity")
    return f"the box there is u_max = {config.u_max}"


@dataclasses.dataclass(frozen=True)
class Passing:
    """A config that passes, nearest to a rejected one along one field (the rest as given)."""

    field: str
    """The field changed (``"uncertainty"``: every declared bound scaled by one factor)."""
    value: Any
    """Its value in :attr:`config`."""
    config: SliderConfig
    slack: float
    """:func:`certify`'s smallest slack for :attr:`config` [m/s]."""

    def describe(self) -> str:
        if self.field == "uncertainty":
            return f"uncertainty scaled by {self.value:g} ({_short_uncertainty(self.config) or 'none declared'})"
        return f"{self.field} = {self.value!r}"


def _short_uncertainty(config: SliderConfig) -> str:
    default = Uncertainty().to_dict()
    return ", ".join(f"{k} = {v!r}" for k, v in config.uncertainty.to_dict().items() if v != default[k])


def _sig(x: float, up: bool) -> float:
    """``x`` rounded to 3 significant digits, up or down."""
    if x == 0.0:
        return 0.0
    e = math.floor(math.log10(abs(x))) - 2
    n = math.ceil(x / 10.0 ** e - 1e-9) if up else math.floor(x / 10.0 ** e + 1e-9)
    return float(f"{n}e{e}")


def _scaled_uncertainty(un: Uncertainty, f: float) -> Uncertainty:
    """``un`` with every deviation from the exact plant scaled by ``f`` (the ratios about 1)."""
    ratio = lambda r: (round(1.0 + f * (r[0] - 1.0), 12), round(1.0 + f * (r[1] - 1.0), 12))  # noqa: E731
    return Uncertainty(gain_ratio=ratio(un.gain_ratio), mass_ratio=ratio(un.mass_ratio),
                       inertia_ratio=ratio(un.inertia_ratio), force=_sig(un.force * f, False),
                       torque=_sig(un.torque * f, False), position_error=_sig(un.position_error * f, False),
                       heading_error=_sig(un.heading_error * f, False),
                       velocity_error=_sig(un.velocity_error * f, False),
                       yaw_rate_error=_sig(un.yaw_rate_error * f, False))


def _fields(config: SliderConfig) -> list[tuple[str, Callable[[float], tuple[Any, dict]], float]]:
    """The fields a rejection's search moves, one at a time, each the way that relaxes the margin: ``(name,
    change, far)`` with ``change(f)`` giving the reported value and the config's change at the factor ``f`` (1:
    the config as given) and ``far`` the factor where the search stops."""
    out = [("dt", lambda f: (v := _sig(config.dt * f, False), dict(dt=v)), 1.0 / 32.0),
           ("u_max", lambda f: (v := tuple(_sig(u * f, False) for u in config.u_max), dict(u_max=v)), 1.0 / 16.0)]
    if config.uncertainty != Uncertainty():
        out.append(("uncertainty", lambda f: (v := _sig(f, False),
                                              dict(uncertainty=_scaled_uncertainty(config.uncertainty, v))), 0.0))
    if config.station_motion != "fixed":
        out.append(("station_speed", lambda f: (v := _sig(config.station_speed * f, False), dict(station_speed=v)),
                    0.0))
    if config.c[0] != config.c[1]:
        mid = 0.5 * (config.c[0] + config.c[1])
        out.append(("c", lambda f: (v := (_sig(mid + f * (config.c[0] - mid), False),
                                          _sig(mid + f * (config.c[1] - mid), False), config.c[2]), dict(c=v)), 0.0))
    out.append(("port_speed_gain", lambda f: (v := _sig(config.port_speed_gain * f, False),
                                              dict(port_speed_gain=v)), 1.0 / 8.0))
    out.append(("capture_radius", lambda f: (v := _sig(config.capture * f, True), dict(capture_radius=v)), 8.0))
    return out


def _factors(lo: float, hi: float, n: int, geometric: bool) -> list[float]:
    """``n`` factors from just past ``lo`` to ``hi`` (``lo`` excluded), evenly in log or in value."""
    t = np.arange(1, n + 1) / n
    fs = lo * (hi / lo) ** t if geometric and lo > 0.0 and hi > 0.0 else lo + (hi - lo) * t
    return [float(f) for f in fs]


def _screen(config: SliderConfig, spans: list, headings: np.ndarray, n_phi: int) -> list[list]:
    """One screening pass over several fields at once (one parallel grid call): ``spans`` holds, per field,
    ``(change, factors)`` or None; returns per field a list of ``(factor, value, config, excess)``, the excess
    [m/s] on the screening grid."""
    todo, params = [], []
    for k, span in enumerate(spans):
        if span is None:
            continue
        change, factors = span
        for f in factors:
            value, kw = change(f)
            try:
                cand = config.replace(**kw)
                params.append(_params(cand))
            except ValueError:  # not a valid config (say, dt too small for its substeps), or no velocity set
                continue
            todo.append((k, f, value, cand))
    out = [[] for _ in spans]
    if todo:
        recs = _worst(params, headings, n_phi)
        for (k, f, value, cand), rec in zip(todo, recs):
            out[k].append((f, value, cand, float(rec[O_EXCESS])))
    return out


def nearest_passing(config: SliderConfig) -> tuple[tuple[str, Passing | None], ...]:
    """For a rejected ``config``, the nearest config along each field that relaxes the margin (``dt``, ``u_max``,
    the declared uncertainty, the station's speed, the translational gains' spread where ``c1 != c2``,
    ``port_speed_gain``, ``capture_radius``), one field at a time and each certified
    by :func:`certify`'s full grid: ``(field, Passing or None)`` pairs, None where none passes within the
    search's limits (dt / 32, u_max / 16, no uncertainty, a station at rest, port_speed_gain / 8, 8 times the capture radius).

    Two screening passes on a coarser grid (:data:`SEARCH_N_PHI`, and every fourth heading plus the worst one
    where c1 != c2) bracket each field's change, then the nearest screened candidate that passes is certified
    in full; if it fails there, the next one screened is (:data:`SEARCH_CONFIRMS` at most per field). Where
    c1 != c2 a full check takes seconds: the search stops at the nearest field that passes (by relative change),
    and the others are None.
    """
    headings = _headings(config)
    try:
        full = _check(config, 360)
    except ValueError:  # no velocity set: no grid to compare with
        full = None
    if headings.shape[0] > 1:
        step = headings[1]
        extra = [] if full is None else [full[O_HEADING] + d for d in (-step, 0.0, step)]
        headings = np.unique(np.concatenate([headings[::4], np.mod(extra, math.pi)]))
    # how far the screening grid underestimates the excess, here; a candidate is certified only where its screened
    # excess is below minus this gap (raised each time a certified check fails)
    gap = 0.0 if full is None else max(0.0, full[O_EXCESS] - float(_worst([_params(config)], headings,
                                                                              SEARCH_N_PHI)[0, O_EXCESS]))
    fields = _fields(config)
    first = _screen(config, [(ch, _factors(1.0, far, SEARCH_POINTS, far > 0.0)) for _, ch, far in fields],
                    headings, SEARCH_N_PHI)
    spans = []
    for (_, ch, far), cands in zip(fields, first):
        j = next((i for i, c in enumerate(cands) if c[3] <= -gap), None)
        spans.append(None if j is None else
                     (ch, _factors(1.0 if j == 0 else cands[j - 1][0], cands[j][0], SEARCH_POINTS, far > 0.0)))
    fine = _screen(config, spans, headings, SEARCH_N_PHI)
    # nearest first: each field's screened candidates, the fields in the order of their nearest one's change
    queue = []
    for (name, _, _), cands, refined in zip(fields, first, fine):
        passing = sorted((c for c in refined + cands if c[3] <= qp.PRIMAL_TOL), key=lambda c: abs(math.log(c[0]))
                         if c[0] > 0.0 else math.inf)
        if passing:
            queue.append((abs(math.log(passing[0][0])) if passing[0][0] > 0.0 else math.inf, name, passing))
    queue.sort(key=lambda q: q[0])
    anisotropic = config.c[0] != config.c[1]
    found: dict[str, Passing] = {}
    for _, name, passing in queue:
        if anisotropic and found:  # a full check costs seconds there: the nearest field that passes is enough
            break
        field_gap, tried = gap, 0
        while tried < SEARCH_CONFIRMS:
            cand = next((c for c in passing if c[3] <= -field_gap), None)
            if cand is None:
                break
            passing.remove(cand)
            tried += 1
            rec = _check(cand[2], 360)
            if _passes(rec):
                found[name] = Passing(name, cand[1], cand[2], -rec[O_EXCESS])
                break
            field_gap = max(field_gap, rec[O_EXCESS] - cand[3])
    out = [(name, found.get(name)) for name, _, _ in fields]
    return tuple(out)


def _changed_fields(config: SliderConfig) -> str:
    """The fields of ``config`` that differ from the paper's defaults, as a sentence for a rejection."""
    default = SliderConfig().to_dict()
    changed = [f"{k} = {v!r}" for k, v in config.to_dict().items() if v != default[k]]
    return ("Fields changed from the defaults: " + ", ".join(changed) + "." if changed
            else "The config is the default.")


_POINT_KEYS = ("excess", "r_x", "r_y", "speed", "yaw_rate", "heading", "need", "reach", "kind", "port_v_x",
               "port_v_y", "body_v_x", "body_v_y")


@functools.lru_cache(maxsize=256)
def _nearest_text(config: SliderConfig) -> tuple[tuple, str]:
    """:func:`nearest_passing` and its sentence for a rejection (cached: the search is a rejection's slow part)."""
    nearest = nearest_passing(config)
    found = [p.describe() + f" (slack {p.slack:.2g} m/s)" for _, p in nearest if p is not None]
    none = [name for name, p in nearest if p is None]
    if not found:
        return nearest, "The search found no config that passes by changing one field, within its limits."
    if config.c[0] != config.c[1]:  # the search stopped at the nearest field that passes (nearest_passing)
        return nearest, f"The nearest config that passes, changing one field (certified): {found[0]}."
    return nearest, (f"The nearest configs that pass, changing one field (each certified): {'; '.join(found)}."
                     + (f" The search found none changing only {', '.join(none)}, within its limits." if none else ""))


class ConfigRejected(ValueError):
    """A config whose derived margin leaves no feasible action somewhere on the certification's grid, or whose
    lag keeps no velocity set of the envelope's form (:func:`shields.envelope.velocity_set`: then ``point`` is
    None, ``binding`` is ``"velocity set"`` and the summary is that function's reason).

    Attributes: ``config``; ``where`` (the grid's family); ``point`` (the worst point, as a dict of the
    record's fields); ``need`` and ``reach`` [m/s] of the row there; ``terms`` (:func:`terms_at`) and
    ``binding`` (the largest of them); ``summary``, the message without the nearest configs; and
    ``nearest`` (:func:`nearest_passing`).

    The message names the nearest configs that pass. Their search takes seconds (half a minute where c1 != c2), so
    it runs when the message is first read (``str``, a printed traceback) or ``nearest`` is, once per config:
    code that catches the rejection and moves on does not pay for it.
    """

    def __init__(self, config: SliderConfig, rec: tuple | None, reason: str = ""):
        self.config = config
        if rec is None:  # the lag keeps no velocity set of the envelope's form: rejected before the grid
            self.point, self.terms, self.binding, self.where = None, {}, "velocity set", "the velocity set"
            self.need = self.reach = math.nan
            self.summary = reason
            super().__init__(self.summary)
            return
        self.point = dict(zip(_POINT_KEYS, rec))
        self.terms = terms_at(config, rec)
        self.binding = max(self.terms, key=lambda k: self.terms[k] if math.isfinite(self.terms[k]) else -math.inf)
        self.where = WHERE[int(rec[O_KIND])]
        self.need, self.reach = rec[O_NEED], rec[O_REACH]
        share = ", ".join(f"{k} {v:.3g}" for k, v in sorted(self.terms.items(), key=lambda kv: -abs(kv[1])))
        self.summary = (
            f"config rejected: the derived sampled-data margin leaves no feasible action at {self.where}: at r = "
            f"({rec[O_RX]:.4g}, {rec[O_RY]:.4g}) m relative to the port, moving at {rec[O_SPEED]:.3g} m/s (yaw rate "
            f"{rec[O_YAW]:.3g} rad/s, heading {rec[O_HEADING]:.3g} rad)"
            + (f" with the port moving at ({rec[O_PVX]:.3g}, {rec[O_PVY]:.3g}) m/s"
               if config.station_motion != "fixed" else "")
            + f", the row needs {rec[O_NEED]:.4g} m/s along its normal but the box delivers {rec[O_REACH]:.4g} m/s "
            f"(limit: need <= reach). Binding there: the {self.binding} term of the margin (the terms, in m/s of the "
            f"need: {share}); {_box_limit(config, rec)}. {_changed_fields(config)}"
            + (" With alpha='cubic' the class-K term vanishes near the port (h1 ~ 4 a x^3 in the funnel, alpha ~ "
               "x^9) and absorbs nothing there; alpha='linear' keeps k h1 of slack." if config.alpha == "cubic" else ""))
        super().__init__(self.summary)

    @property
    def nearest(self) -> tuple[tuple[str, Passing | None], ...]:
        return _nearest_text(self.config)[0]

    def __str__(self) -> str:
        return f"{self.summary} {_nearest_text(self.config)[1]}"

    def __reduce__(self):
        if self.point is None:
            return (type(self), (self.config, None, self.summary))
        return (type(self), (self.config, tuple(self.point.values())))


def certify(config: SliderConfig, n_phi: int = 360) -> float:
    """Check that the derived margin leaves a feasible action at the envelope's boundary.

    Returns the smallest slack found, ``reach - need`` [m/s] (normalised rows); raises
    :class:`ConfigRejected` (a ``ValueError``) naming the worst point, the margin's binding term there and
    the nearest configs that pass otherwise. A config with ``margin = 0`` (the paper's plain QP) is not
    checked: it claims nothing on the plant. The grid's answer is cached per config, a rejection's too. With an
    actuation delay the grid is the design config's (:func:`shields.delay.design_config`: the shield projects at
    the prediction through the delay); a delay that leaves no design is rejected with the reason, naming it.
    """
    if config.margin == 0.0:
        return math.inf
    try:
        rec = _check(config, n_phi)
    except ValueError as exc:  # no velocity set (shields.envelope.velocity_set): the reason is its message
        raise ConfigRejected(config, None, str(exc)) from None
    if not _passes(rec):
        raise ConfigRejected(config, rec)
    return -rec[O_EXCESS]

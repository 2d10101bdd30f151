"""The derived margin, checked against what it claims, independently of its own formulas.

The claim (docs/safety.md): if the shield's row for a barrier h holds for the command u
at the start of a period, then at every instant of the period, on the real plant
(any plant within the declared uncertainty, any estimate error within its bound),

    psi(t) = dB/dt + k alpha(B) >= 0,    B = h + (dh/dt) / c_hat,

so that B, and with it h, stays >= 0. Here the plant is simulated finely (200 RK4
substeps per period, the project's one model of it), h is evaluated along the path
with the formula of docs/errata.md (point 2) written in this file, dh/dt and d2h/dt2 come from finite
differences in time, and psi is checked at every interior instant. Nothing of
shields.margins enters but c_hat, whose definition docs/safety.md states.

The check has teeth: with the paper's plain rows (margin = 0) the same simulation
finds psi < 0.
"""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from shields import Shield, envelope, margins, qp
from shields.envelope import velocity_set
from shields.certify import TERMS, ConfigRejected, _nearest_text, certify
from slider_gym import kernels
from slider_gym.config import SliderConfig, Uncertainty
from slider_gym.dynamics import inertial_to_body, propagate_body

FINE = 200  # RK4 substeps per period in the check


def _h1(rx, ry, a):
    r2 = rx * rx + ry * ry
    return r2 * r2 + 4 * a * rx * r2 - 4 * a * a * ry * ry


def _c_hat(cfg):
    un = cfg.uncertainty
    gv = (un.gain_ratio[0] / un.mass_ratio[1], un.gain_ratio[1] / un.mass_ratio[0])
    return 0.5 * (gv[0] * min(cfg.c[0], cfg.c[1]) + gv[1] * max(cfg.c[0], cfg.c[1]))


def _psi_along_period(cfg, x, x_hat, u, plant):
    """psi(t) of the cardioid at the interior fine instants of one period from the true state x, the
    command u rotated with the estimated heading, on the given plant."""
    dt = cfg.dt
    h = dt / FINE
    cmd = inertial_to_body(x_hat[2], u)
    xs = [x.copy()]
    cur = x.copy()
    # one extra substep on each side, for the differences at the period's ends
    before = propagate_body(x, cmd, -h, 1, plant)
    for _ in range(FINE + 1):
        cur = propagate_body(cur, cmd, h, 1, plant)
        xs.append(cur)
    xs = np.array([before, *xs])
    hv = _h1(xs[:, 0], xs[:, 1], cfg.a)
    hd = (hv[2:] - hv[:-2]) / (2 * h)
    hdd = (hv[2:] - 2 * hv[1:-1] + hv[:-2]) / (h * h)
    c_hat = _c_hat(cfg)
    b = hv[1:-1] + hd / c_hat
    alpha = b if cfg.alpha == "linear" else b ** 3
    psi = hd + hdd / c_hat + cfg.k[0] * alpha
    scale = np.abs(hd) + np.abs(hdd) / c_hat + 1e-9  # for the finite differences' error
    return psi[1:-1], scale[1:-1], b[1:-1]


def _starts(cfg, rng, n):
    """In-envelope states near the keep-out: on or just outside the cardioid, moving within the box,
    all regions, and near the port."""
    out = []
    a = cfg.a
    while len(out) < n:
        phi = rng.uniform(0.35, math.pi) * rng.choice((-1, 1))
        r = 2 * a * (1 - math.cos(phi)) * (1 + rng.uniform(0, 0.02))
        th = rng.uniform(-math.pi, math.pi)
        s = rng.uniform(0, 1) * min(cfg.u_max[0], cfg.port_speed_gain * r)
        ang = rng.uniform(-math.pi, math.pi)
        vx, vy = s * math.cos(ang), s * math.sin(ang)
        c, sn = math.cos(th), math.sin(th)
        x = np.array([r * math.cos(phi), r * math.sin(phi), th, c * vx + sn * vy, -sn * vx + c * vy,
                      rng.uniform(-1, 1) * cfg.u_max[2]])
        if envelope(x, cfg).keepout:
            out.append(x)
    return out


def _plants(cfg, rng):
    """The plant at each corner of the declared uncertainty, and a random one."""
    un = cfg.uncertainty
    out = []
    for g in un.gain_ratio:
        for m in un.mass_ratio:
            out.append(kernels.plant_vector(cfg, g, m, un.inertia_ratio[0]))
    ang = rng.uniform(-math.pi, math.pi)
    out.append(kernels.plant_vector(cfg, rng.uniform(*un.gain_ratio), rng.uniform(*un.mass_ratio),
                                    rng.uniform(*un.inertia_ratio), (un.force * math.cos(ang), un.force * math.sin(ang)),
                                    rng.uniform(-un.torque, un.torque)))
    return out


def _estimate(x, un, rng):
    e = np.zeros(6)
    ang = rng.uniform(-math.pi, math.pi)
    e[0], e[1] = un.position_error * math.cos(ang), un.position_error * math.sin(ang)
    e[2] = un.heading_error * rng.choice((-1, 1))
    ang = rng.uniform(-math.pi, math.pi)
    e[3], e[4] = un.velocity_error * math.cos(ang), un.velocity_error * math.sin(ang)
    e[5] = un.yaw_rate_error * rng.choice((-1, 1))
    return x + e


CASES = {
    "exact": SliderConfig(),
    "k=5, c=40": SliderConfig(k=5.0, c=40.0),
    "dt=0.05, k=5": SliderConfig(dt=0.05, k=5.0),
    "cubic, k=5": SliderConfig(alpha="cubic", k=5.0),
    "declared uncertainty": SliderConfig(uncertainty=Uncertainty(
        gain_ratio=(0.94, 1.06), mass_ratio=(0.96, 1.04), inertia_ratio=(0.96, 1.04), force=0.08, torque=0.004,
        position_error=4e-4, heading_error=4e-4, velocity_error=8e-4, yaw_rate_error=8e-4)),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_the_row_keeps_psi_nonnegative_through_the_period(name):
    """For the shield's answer to adversarial and random proposals (which satisfies the cardioid row),
    psi >= 0 at every instant of the period on every plant within the declared uncertainty."""
    cfg = CASES[name]
    rng = np.random.default_rng(sum(map(ord, name)))
    shield = Shield(cfg)
    worst, n_checked, n_tight = np.inf, 0, 0
    for x in _starts(cfg, rng, 40):
        for plant in _plants(cfg, rng):
            x_hat = _estimate(x, cfg.uncertainty, rng)
            # proposals: straight into the keep-out, random, and the zero command
            g = np.array([4 * (x[0] ** 2 + x[1] ** 2) * x[0] + 4 * cfg.a * (x[0] ** 2 + x[1] ** 2) + 8 * cfg.a * x[0] ** 2,
                          4 * (x[0] ** 2 + x[1] ** 2) * x[1] + 8 * cfg.a * x[0] * x[1] - 8 * cfg.a ** 2 * x[1]])
            into = np.r_[-g / np.linalg.norm(g), rng.uniform(-1, 1)]
            for up in (into, rng.uniform(-1, 1, 3), np.zeros(3)):
                res = shield.project(x_hat, up * np.array(cfg.u_max))
                assert res.status != "fallback", (name, x, up)
                psi, scale, b = _psi_along_period(cfg, x, x_hat, res.u, plant)
                rel = psi / scale
                worst = min(worst, float(rel.min()))
                n_checked += 1
                n_tight += bool(res.active[0])
    assert worst >= -1e-6, (name, worst)
    assert n_checked >= 40 * 3 * 5
    assert n_tight > 0.1 * n_checked  # the cardioid row is active in many of them: the check is not vacuous


def test_the_paper_rows_let_psi_go_negative():
    """The same check with margin = 0 (the paper's plain QP) finds psi < 0: the check has teeth."""
    cfg = SliderConfig()
    paper = Shield(cfg.replace(margin=0.0))
    rng = np.random.default_rng(0)
    worst = np.inf
    for x in _starts(cfg, rng, 40):
        g = np.array([4 * (x[0] ** 2 + x[1] ** 2) * x[0] + 4 * cfg.a * (x[0] ** 2 + x[1] ** 2) + 8 * cfg.a * x[0] ** 2,
                      4 * (x[0] ** 2 + x[1] ** 2) * x[1] + 8 * cfg.a * x[0] * x[1] - 8 * cfg.a ** 2 * x[1]])
        up = np.r_[-0.5 * g / np.linalg.norm(g), 0.5]
        res = paper.project(x, up)
        psi, scale, _ = _psi_along_period(cfg, x, x, res.u, kernels.plant_vector(cfg))
        worst = min(worst, float((psi / scale).min()))
    assert worst < -1e-3


# ----------------------------------------------------------------- construction-time certification
def test_the_default_config_is_certified_with_slack():
    slack = certify(SliderConfig())
    assert 0.0 < slack < 0.5  # [m/s] how much the box has left over the row's worst need on the grid


@pytest.mark.parametrize("kw, words", [
    ({"dt": 0.05, "k": 5.0, "u_max": 1.0}, ["keep-out boundary", "needs", "delivers"]),
    ({"alpha": "cubic", "c": 5.0}, ["alpha='cubic'", "near the port"]),
    ({"uncertainty": {"gain_ratio": (0.5, 2.0)}}, ["uncertainty scaled by", "needs"]),
])
def test_a_config_without_a_feasible_action_is_rejected_naming_the_limit(kw, words):
    """A rejection names the worst point, the margin's largest term there, and the nearest configs that pass,
    one field changed: each of them is certified, differs from the config in that field alone, and lies
    close to the limit (a tenth of the way back along dt is rejected again)."""
    cfg = SliderConfig(**kw)
    with pytest.raises(ConfigRejected) as err:
        Shield(cfg)
    rej = err.value
    text = str(rej)
    for w in words:
        assert w in text, (w, text)
    assert rej.binding in TERMS and f"the {rej.binding} term" in text
    assert rej.terms[rej.binding] == max(rej.terms.values()) > 0.0
    assert rej.need > rej.reach
    found = [(name, p) for name, p in rej.nearest if p is not None]
    assert found, text
    base = cfg.to_dict()
    for name, p in found:
        assert p.describe() in text
        assert certify(p.config) == pytest.approx(p.slack) and p.slack >= 0.0
        changed = {k for k, v in p.config.to_dict().items() if v != base[k]}
        assert changed == {name}, (name, changed)
    dt = dict(found).get("dt")
    if dt is not None:
        with pytest.raises(ConfigRejected):
            certify(cfg.replace(dt=min(cfg.dt, dt.value * 1.1)))


def test_a_config_with_no_velocity_set_is_rejected_naming_what_passes():
    """Where the lag keeps no velocity set (gains 41% apart), the rejection says so and names the nearest config
    that passes: here by bringing the translational gains closer, or another field, each certified."""
    cfg = SliderConfig(c=(20.0, 11.8, 20.0))
    with pytest.raises(ConfigRejected) as err:
        certify(cfg)
    rej = err.value
    assert rej.point is None and rej.binding == "velocity set" and "no velocity set" in rej.summary
    found = [(name, p) for name, p in rej.nearest if p is not None]
    assert len(found) == 1 and found[0][1].describe() in str(rej)  # c1 != c2: the nearest field only
    name, p = found[0]
    assert certify(p.config) == pytest.approx(p.slack) and p.slack >= 0.0
    assert {k for k, v in p.config.to_dict().items() if v != cfg.to_dict()[k]} == {name}
    assert str(pickle.loads(pickle.dumps(rej))) == str(rej)


def test_a_rejection_is_cached_and_its_search_runs_only_when_read():
    cfg = SliderConfig(dt=0.05, k=(5.0, 5.0, 5.0), u_max=(1.0, 1.0, 1.0))
    _nearest_text.cache_clear()
    for _ in range(2):
        with pytest.raises(ConfigRejected) as err:
            certify(cfg)
        assert "leaves no feasible action" in err.value.summary
        assert _nearest_text.cache_info().currsize == 0  # raising it did not search
    first = str(err.value)
    assert "The nearest configs that pass" in first and _nearest_text.cache_info().currsize == 1
    assert str(pickle.loads(pickle.dumps(err.value))) == first


@pytest.mark.slow
def test_the_box_corner_speed_near_the_port_is_certified():
    """The box lets the Slider move at up to sqrt(2) times the per-axis limit along a diagonal. The
    falsification sweep found, for dt = 0.05 (k = 1), an in-envelope state 5.5 cm from the port moving
    at 1.35 times the per-axis limit at which the cardioid row misses the box (the shield fell back);
    a grid of speeds up to the per-axis limit accepted the config. It is rejected now, naming the
    place, and the shield's fallback at that state shows the rejection is warranted."""
    cfg = SliderConfig(dt=0.05)
    with pytest.raises(ValueError, match="the safe set near the port"):
        certify(cfg)
    x = np.array([0.05527, -0.000585, -3.2334, -0.02809, 0.02485, -0.4683])  # the sweep's state
    assert envelope(x, cfg).keepout
    c, s = math.cos(x[2]), math.sin(x[2])
    v = np.array([c * x[3] - s * x[4], s * x[3] + c * x[4]])
    lim = cfg.port_speed_gain * math.hypot(x[0], x[1])
    assert np.all(np.abs(v) <= lim) and np.hypot(*v) > 1.3 * lim  # inside the box, beyond its inscribed disk
    # the compiled kernel (Shield refuses the config): no memory and no proposal finds a feasible row there
    sp = margins.shield_params(cfg)
    for memory in range(8):
        for up in ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 0.0, 1.0)):
            res, active = np.zeros(qp.N_RES), np.zeros(3, dtype=np.bool_)
            status, _ = qp.project_one(x, margins.NO_PORT.copy(), np.array(up), qp.AUTO_LOCK, sp, memory, res, active)
            assert status == qp.FALLBACK and qp.result_fields(res).slack[0] > 1e-6  # the cardioid row misses the box
    assert certify(cfg.replace(k=5.0)) > 0.0  # a larger k buys the slack back


# In-envelope states where no action is feasible, in configs that a coarser certification grid accepted: a
# velocity towards the box's corner on the boundary (the grid tried the tangent and the normal only), the funnel's
# axis (the polar grid took midpoints, never y = 0) and a heading between the grid's five when c1 != c2.
HOLES = {
    "box corner, k=5": (dict(k=5.0, c=20.0, dt=0.05, u_max=1.0), [-1.0962, -2.0014, 0.0, -0.9999, 0.9999, -1.0]),
    "box corner, k=20": (dict(k=20.0, c=20.0, dt=0.05, u_max=1.0), [-1.0962, -2.0014, 0.0, -0.9999, 0.9999, -1.0]),
    "funnel axis": (dict(k=1.0, c=5.0, u_max=1.0), [0.05005, 0.0, 0.0, -0.025024, 0.025024, 1.0]),
    "c1 != c2 heading": (dict(c=(20.0, 11.8, 20.0)),
                         [0.05005, -0.0006, 1.7671458676442586, -0.01966342912096729, 0.02942840133620403, -0.5]),
}


def _no_action_is_feasible(x, cfg) -> bool:
    """Whether the compiled kernel falls back at ``x`` from every certificate memory and several proposals."""
    sp = margins.shield_params(cfg)
    for memory in range(qp.MEM_ALL + 1):
        for up in ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)):
            res, active = np.zeros(qp.N_RES), np.zeros(3, dtype=np.bool_)
            status, _ = qp.project_one(x, margins.NO_PORT.copy(), np.array(up), qp.AUTO_LOCK, sp, memory, res, active)
            if status != qp.FALLBACK:
                return False
    return True


@pytest.mark.parametrize("name", sorted(HOLES))
def test_a_config_with_an_envelope_state_where_no_action_is_feasible_is_rejected(name):
    """Each hole is in the envelope and no action is feasible there (the kernel, which Shield would refuse to
    build, falls back from every memory and proposal): the certification now samples it and rejects the config."""
    kw, x = HOLES[name]
    cfg, x = SliderConfig(**kw), np.array(x)
    assert _no_action_is_feasible(x, cfg)
    try:
        velocity_set(cfg)
    except ValueError:
        # the lag keeps no velocity set of the envelope's form (c1 != c2 far apart): rejected before the grid
        with pytest.raises(ValueError, match="config rejected: no velocity set"):
            Shield(cfg)
        return
    assert envelope(x, cfg).keepout
    with pytest.raises(ValueError, match="config rejected: the derived sampled-data margin leaves no feasible"):
        Shield(cfg)


# configs near the certification's limits (the holes' among them) and the default
EDGE_CONFIGS = [SliderConfig(), *(SliderConfig(**kw) for kw, _ in HOLES.values()), SliderConfig(k=5.0, c=20.0, dt=0.05),
                SliderConfig(k=20.0, c=20.0, dt=0.05), SliderConfig(k=5.0, c=5.0, u_max=1.0),
                SliderConfig(c=(11.8, 20.0, 20.0), k=5.0)]


_SHIELDS: dict[SliderConfig, Shield | None] = {}


def _accepted(cfg: SliderConfig) -> Shield | None:
    """``Shield(cfg)``, or None where the certification rejects ``cfg`` (once per config: a rejection is not
    cached by certify, and takes seconds with c1 != c2)."""
    if cfg not in _SHIELDS:
        try:
            _SHIELDS[cfg] = Shield(cfg)
        except ValueError:
            _SHIELDS[cfg] = None
    return _SHIELDS[cfg]


def _edge_state(cfg: SliderConfig, where: str, s: float, gap: float, heading: float, ang: float, frac: float,
                yaw: float) -> np.ndarray:
    """A hard state of ``cfg``: on the cardioid at parameter ``s`` (0..1 from the capture radius to behind the
    station, either side) pushed in by ``gap`` [m] (``where="boundary"``), or in the funnel at radius
    ``capture * (1 + gap)`` and angle ``s`` across it (``"funnel"``); its velocity at ``frac`` of the velocity set's
    edge in direction ``ang`` (its corners at sqrt(2) times the per-axis limit), its yaw rate at ``yaw`` of the set's
    (``shields.envelope.velocity_set``)."""
    a, cap = cfg.a, cfg.capture
    if where == "boundary":
        phi_min = math.acos(max(-1.0, 1.0 - cap / (2.0 * a)))
        ph = math.copysign(phi_min + (math.pi - phi_min) * abs(s), s)
        r = 2.0 * a * (1.0 - math.cos(ph)) + gap
    else:
        r = cap * (1.0 + gap)
        ph = s * math.acos(max(-1.0, 1.0 - r / (2.0 * a)))
    rx, ry = r * math.cos(ph), r * math.sin(ph)
    vset = velocity_set(cfg)
    lim = vset.limits(cfg, math.hypot(rx, ry))
    dx, dy = math.cos(ang), math.sin(ang)
    edge = min(lim[0] / max(abs(dx), 1e-300), lim[1] / max(abs(dy), 1e-300)) * frac
    c, sn = math.cos(heading), math.sin(heading)
    vx, vy = dx * edge, dy * edge
    return np.array([rx, ry, heading, c * vx + sn * vy, -sn * vx + c * vy, yaw * vset.yaw_rate(cfg)])


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(i=st.integers(0, len(EDGE_CONFIGS) - 1), where=st.sampled_from(["boundary", "funnel"]),
       s=st.floats(-1.0, 1.0), gap=st.floats(0.0, 0.02), heading=st.floats(-math.pi, math.pi),
       ang=st.sampled_from([k * math.pi / 4 for k in range(-4, 4)]) | st.floats(-math.pi, math.pi),
       frac=st.sampled_from([1.0]) | st.floats(0.0, 1.0), yaw=st.sampled_from([-1.0, 1.0]) | st.floats(-1.0, 1.0))
@example(i=1, where="boundary", s=-0.5, gap=0.0, heading=0.0, ang=0.75 * math.pi, frac=1.0, yaw=-1.0)
@example(i=3, where="funnel", s=0.0, gap=1e-3, heading=0.0, ang=0.75 * math.pi, frac=1.0, yaw=1.0)
@example(i=4, where="funnel", s=0.0, gap=1e-3, heading=1.7671458676442586, ang=0.75 * math.pi, frac=1.0, yaw=-1.0)
def test_an_accepted_config_has_a_feasible_action_at_every_hard_envelope_state(i, where, s, gap, heading, ang, frac,
                                                                               yaw):
    """Wherever the certification accepts a config, the shield does not fall back at a state of its envelope: on
    the boundary and in the funnel (its axis too), moving towards the box's corners, at any heading. Until the
    feasibility is proved over the continuum (docs/safety.md), this is the property the grid must keep; the
    examples are the states a coarser grid missed (HOLES), whose configs must be rejected or feasible there."""
    cfg = EDGE_CONFIGS[i]
    shield = _accepted(cfg)
    assume(shield is not None)
    x = _edge_state(cfg, where, s, gap, heading, ang, frac, yaw)
    assume(envelope(x, cfg).keepout)
    for memory in (0, qp.MEM_ALL):
        for up in ((0.0, 0.0, 0.0), (-x[0], -x[1], 0.0)):
            assert shield.project(x, up, memory=memory).status != "fallback", (cfg, x, memory, up)


def test_the_paper_qp_is_not_certified_and_its_envelope_is_empty():
    cfg = SliderConfig(margin=0.0)
    assert certify(cfg) == math.inf  # not checked: it claims nothing on the sampled plant
    assert not envelope([2.0, 0.0, math.pi, 0, 0, 0], cfg).keepout


# ----------------------------------------------------------------- the envelope
def test_envelope_classifies_states():
    cfg = SliderConfig()
    assert envelope([2.0, 0.0, math.pi, 0, 0, 0], cfg) == envelope([2.0, 0.0, math.pi, 0, 0, 0], cfg)
    far = envelope([2.0, 0.0, math.pi, 0, 0, 0], cfg)
    assert far.keepout and far.lock and far.reason == ""
    inside = envelope([-1.5, 0.3, 0.0, 0, 0, 0], cfg)
    assert not inside.keepout and "h1" in inside.reason
    # moving into the keep-out faster than the lag allows: on the boundary, inward
    onb = envelope([0.0, 1.5, -math.pi / 2, 0.3, 0.0, 0.0], cfg)  # body +x = inertial -y: into the keep-out
    assert not onb.keepout and "B1" in onb.reason
    fast_near_port = envelope([0.2, 0.0, math.pi, 0.2, 0.0, 0.0], cfg)  # 0.2 m/s at 0.2 m: box is 0.1 m/s
    assert not fast_near_port.keepout and "exceeds the velocity set there" in fast_near_port.reason
    turned = envelope([2.0, 0.0, 0.0, 0, 0, 0], cfg)  # port behind: keep-out covered, lock not
    assert turned.keepout and not turned.lock
    in_disk_keepout = envelope([0.0, 0.04, -math.pi / 2, 0, 0, 0], cfg)  # inside the capture disk, h1 < 0
    assert in_disk_keepout.keepout
    noisy = cfg.replace(uncertainty={"position_error": 0.01})
    assert not envelope([0.0, 1.505, -math.pi / 2, 0, 0, 0], noisy).keepout  # 5 mm out, 1 cm error: not certain
    assert envelope([0.0, 1.6, -math.pi / 2, 0, 0, 0], noisy).keepout


NOISY = SliderConfig(uncertainty={"position_error": 0.004, "heading_error": 0.01, "velocity_error": 0.004,
                                   "yaw_rate_error": 0.004})


def _envelope_edge(cfg, phi, speed, turn, heading):
    """A true state on the envelope's edge: outwards from the cardioid's point at polar angle ``phi`` until the
    envelope covers it, moving along the boundary at ``speed`` [m/s] (relative to the normal: ``turn`` rad)."""
    a = cfg.a
    r0 = 2 * a * (1 - math.cos(phi))
    p0 = np.array([r0 * math.cos(phi), r0 * math.sin(phi)])
    g = np.array([4 * (p0 @ p0) * p0[0] + 4 * a * (p0 @ p0) + 8 * a * p0[0] ** 2,
                  4 * (p0 @ p0) * p0[1] + 8 * a * p0[0] * p0[1] - 8 * a * a * p0[1]])
    n = g / np.linalg.norm(g)
    t = np.array([-n[1], n[0]])
    vel = speed * (math.cos(turn) * t + math.sin(turn) * n)
    c, s_ = math.cos(heading), math.sin(heading)
    body = np.array([c * vel[0] + s_ * vel[1], -s_ * vel[0] + c * vel[1]])

    def state(d):
        q = p0 + d * n
        return np.array([q[0], q[1], heading, body[0], body[1], 0.3 * cfg.u_max[2]])

    lo, hi = 0.0, 0.5
    assert envelope(state(hi), cfg).keepout
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if envelope(state(mid), cfg).keepout else (mid, hi)
    return state(hi)


@given(phi=st.floats(0.6, 3.0), side=st.sampled_from([-1.0, 1.0]), speed=st.floats(0.0, 0.3),
       turn=st.floats(-0.5, 0.5), heading=st.floats(-math.pi, math.pi), ang=st.floats(0.0, 2 * math.pi),
       signs=st.tuples(*[st.sampled_from([-1.0, 1.0])] * 3), frac=st.floats(0.0, 1.0))
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_the_shield_certifies_the_keep_out_from_every_estimate_of_an_envelope_state(phi, side, speed, turn, heading,
                                                                                    ang, signs, frac):
    """The envelope's allowance is argued at the estimate (shields.envelope.allowance_params): from a true state on
    the envelope's edge, every estimate within the declared error certifies the keep-out's set (h_hat - dh >= 0,
    B_hat - dB >= 0 at the estimate, with the allowances the shield computes there)."""
    cfg = NOISY
    un = cfg.uncertainty
    x = _envelope_edge(cfg, side * phi, speed, turn, heading)
    err = np.array([un.position_error * math.cos(ang), un.position_error * math.sin(ang)])
    x_hat = x.copy()
    x_hat[:2] += err * frac + (1 - frac) * un.position_error * -_unit_grad(x[:2], cfg.a)  # towards the keep-out
    x_hat[2] += signs[0] * un.heading_error
    vdir = np.array([math.cos(ang + 1.0), math.sin(ang + 1.0)])
    x_hat[3:5] += signs[1] * un.velocity_error * vdir
    x_hat[5] += signs[2] * un.yaw_rate_error
    sp = margins.shield_params(cfg)
    box = np.r_[-np.asarray(cfg.u_max), np.asarray(cfg.u_max)]
    g, diag = np.empty(3), np.empty(8)
    _, h, b, dh, db, ok = margins.derived_row(margins.CARDIOID, x_hat, margins.NO_PORT, cfg.theta_v, box, sp, g, diag)
    assert ok and h - dh >= 0.0 and b - db >= 0.0, (x, x_hat, h - dh, b - db)


def _unit_grad(p, a):
    g = np.array([4 * (p @ p) * p[0] + 4 * a * (p @ p) + 8 * a * p[0] ** 2,
                  4 * (p @ p) * p[1] + 8 * a * p[0] * p[1] - 8 * a * a * p[1]])
    return g / np.linalg.norm(g)


def test_the_envelope_allowance_is_wider_than_the_estimate_error_alone():
    """At the envelope's edge with an estimate error, the true h1 exceeds twice the estimate-side allowance: the
    widened allowance (doubled ball) is what the envelope asks, and without any error the edge is h1 = 0."""
    x = _envelope_edge(NOISY, 1.5, 0.0, 0.0, 0.0)
    sp = margins.shield_params(NOISY)
    box = np.r_[-np.asarray(NOISY.u_max), np.asarray(NOISY.u_max)]
    g, diag = np.empty(3), np.empty(8)
    _, h, _, dh, _, _ = margins.derived_row(margins.CARDIOID, x, margins.NO_PORT, NOISY.theta_v, box, sp, g, diag)
    assert h >= 2 * dh > 0.0
    exact = _envelope_edge(SliderConfig(), 1.5, 0.0, 0.0, 0.0)
    _, h0, b0, dh0, db0, _ = margins.derived_row(margins.CARDIOID, exact, margins.NO_PORT, NOISY.theta_v, box,
                                                 margins.shield_params(SliderConfig()), g, diag)
    assert dh0 == db0 == 0.0 and 0.0 <= h0 < 1e-9


# ----------------------------------------------------------------- a moving port
def _psi_along_period_port(cfg, x, x_hat, u, plant, port0, acc):
    """psi(t) of the cardioid relative to a port that starts at ``port0`` (p, v) and accelerates at ``acc``
    through the period, at the interior fine instants."""
    dt = cfg.dt
    h = dt / FINE
    cmd = inertial_to_body(x_hat[2], u)
    cur = x.copy()
    xs = [propagate_body(x, cmd, -h, 1, plant), x.copy()]
    for _ in range(FINE + 1):
        cur = propagate_body(cur, cmd, h, 1, plant)
        xs.append(cur)
    xs = np.array(xs)
    tau = h * np.arange(-1, FINE + 2)
    px = port0[0] + port0[2] * tau + 0.5 * acc[0] * tau ** 2
    py = port0[1] + port0[3] * tau + 0.5 * acc[1] * tau ** 2
    hv = _h1(xs[:, 0] - px, xs[:, 1] - py, cfg.a)
    hd = (hv[2:] - hv[:-2]) / (2 * h)
    hdd = (hv[2:] - 2 * hv[1:-1] + hv[:-2]) / (h * h)
    c_hat = _c_hat(cfg)
    b = hv[1:-1] + hd / c_hat
    psi = hd + hdd / c_hat + cfg.k[0] * (b if cfg.alpha == "linear" else b ** 3)
    scale = np.abs(hd) + np.abs(hdd) / c_hat + 1e-9
    return psi[1:-1], scale[1:-1]


MOVING = {
    "circle at 0.05 m/s": SliderConfig(station_motion="circle"),
    "random at 0.2 m/s": SliderConfig(station_motion="random", station_speed=0.2),
    # at 0.01 m/s: at 0.015 m/s the funnel's axis has no feasible action with this uncertainty (rejected)
    "circle at 0.01 m/s, declared uncertainty": CASES["declared uncertainty"].replace(station_motion="circle",
                                                                                      station_speed=0.01),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(MOVING))
def test_the_row_keeps_psi_nonnegative_relative_to_a_moving_port(name):
    """The same check relative to a port moving at up to its speed bound and accelerating at its bound
    (towards the Slider, or in a random direction) through the period: psi >= 0 at every instant."""
    from slider_gym import station

    cfg = MOVING[name]
    vmax, amax = station.bounds(cfg)
    rng = np.random.default_rng(sum(map(ord, name)))
    shield = Shield(cfg)
    worst, n_checked, n_tight = np.inf, 0, 0
    while n_checked < 300:
        # the port somewhere, moving at its bound in a random direction; the Slider near the keep-out,
        # moving within the box around the port's velocity
        ang = rng.uniform(-math.pi, math.pi)
        port0 = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), vmax * math.cos(ang), vmax * math.sin(ang)])
        rel = _starts(cfg, rng, 1)[0]
        c, sn = math.cos(rel[2]), math.sin(rel[2])
        x = rel.copy()
        x[:2] += port0[:2]
        x[3] += c * port0[2] + sn * port0[3]
        x[4] += -sn * port0[2] + c * port0[3]
        if not envelope(x, cfg, port0).keepout:
            continue
        towards = (x[:2] - port0[:2]) / np.linalg.norm(x[:2] - port0[:2])
        a_dir = rng.uniform(-math.pi, math.pi)
        for acc in (amax * towards, amax * np.array([math.cos(a_dir), math.sin(a_dir)])):
            plant = _plants(cfg, rng)[rng.integers(0, 5)]
            x_hat = _estimate(x, cfg.uncertainty, rng)
            r = x[:2] - port0[:2]
            g = np.array([4 * (r @ r) * r[0] + 4 * cfg.a * (r @ r) + 8 * cfg.a * r[0] ** 2,
                          4 * (r @ r) * r[1] + 8 * cfg.a * r[0] * r[1] - 8 * cfg.a ** 2 * r[1]])
            into = np.r_[-g / np.linalg.norm(g), rng.uniform(-1, 1)]
            for up in (into, rng.uniform(-1, 1, 3)):
                res = shield.project(x_hat, up * np.array(cfg.u_max), port=port0)
                assert res.status != "fallback", (name, x, port0, up)
                psi, scale = _psi_along_period_port(cfg, x, x_hat, res.u, plant, port0, acc)
                worst = min(worst, float((psi / scale).min()))
                n_checked += 1
                n_tight += bool(res.active[0])
    assert worst >= -1e-6, (name, worst)
    assert n_tight > 0.1 * n_checked


def test_a_shield_for_a_fixed_port_lets_psi_go_negative_on_a_moving_one():
    """Teeth: told where the port is but not how it moves (a fixed-port shield, the port's velocity
    taken as 0), the rows let psi < 0 relative to a port moving at 0.05 m/s."""
    cfg = SliderConfig(station_motion="circle")
    blind = Shield(cfg.replace(station_motion="fixed"))
    rng = np.random.default_rng(1)
    worst = np.inf
    for rel in _starts(cfg, rng, 40):
        r = rel[:2]
        towards = r / np.linalg.norm(r)
        port0 = np.array([0.0, 0.0, *(0.05 * towards)])  # the port moving at the Slider
        x = rel.copy()
        c, sn = math.cos(x[2]), math.sin(x[2])
        x[3] += c * port0[2] + sn * port0[3]
        x[4] += -sn * port0[2] + c * port0[3]
        g = np.array([4 * (r @ r) * r[0] + 4 * cfg.a * (r @ r) + 8 * cfg.a * r[0] ** 2,
                      4 * (r @ r) * r[1] + 8 * cfg.a * r[0] * r[1] - 8 * cfg.a ** 2 * r[1]])
        res = blind.project(x, np.r_[-0.5 * g / np.linalg.norm(g), 0.0], port=[0.0, 0.0, 0.0, 0.0])
        psi, scale = _psi_along_period_port(cfg, x, x, res.u, kernels.plant_vector(cfg), port0, np.zeros(2))
        worst = min(worst, float((psi / scale).min()))
    assert worst < -1e-3

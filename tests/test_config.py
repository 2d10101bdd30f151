"""Tests of the frozen, validated configuration (slider_gym.config)."""

from __future__ import annotations

import dataclasses
import json
import math

import gymnasium as gym
import numpy as np
import pytest

import slider_gym  # noqa: F401  (registers SliderDock-v0)
from slider_gym.config import SliderConfig

FIELDS = [f.name for f in dataclasses.fields(SliderConfig)]


def test_defaults_are_the_papers_values():
    cfg = SliderConfig()
    assert cfg.mass == 4.82
    assert cfg.inertia == 0.11
    assert cfg.a == 0.75
    assert cfg.theta_v == math.pi / 15
    assert cfg.c == (20.0, 20.0, 20.0)
    assert cfg.dt == 0.01
    assert cfg.u_max == (0.5, 0.5, 0.5)
    np.testing.assert_array_equal(cfg.plant_params, [4.82, 0.11, 20.0, 20.0, 20.0])
    assert cfg.plant_params.dtype == np.float64


def test_frozen():
    cfg = SliderConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.mass = 5.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.c = (1.0, 1.0, 1.0)
    assert cfg.mass == 4.82 and cfg.c == (20.0, 20.0, 20.0)
    hash(cfg)  # frozen dataclasses of plain values are hashable


def test_vector_fields_are_normalised_to_float_tuples():
    cfg = SliderConfig(c=15, u_max=np.array([0.4, 0.3, 0.2]), k=[1, 2, 3])
    assert cfg.c == (15.0, 15.0, 15.0)
    assert cfg.u_max == (0.4, 0.3, 0.2)
    assert cfg.k == (1.0, 2.0, 3.0)
    assert all(type(v) is float for v in (*cfg.c, *cfg.u_max, *cfg.k))
    with pytest.raises(ValueError, match="c"):
        SliderConfig(c=(1.0, 2.0))


# The message must start with the field name; "theta_v" must not be satisfied by
# a message about "theta_v_bar".
def _name(field: str) -> str:
    return rf"^{field}(?![A-Za-z0-9_])"


@pytest.mark.parametrize("field, value", [
    ("mass", 0.0), ("mass", -1.0),
    ("inertia", 0.0),
    ("a", 0.0), ("a", -0.75),
    ("dt", 0.0), ("dt", -0.01),
    ("c", 0.0), ("c", -20.0), ("c", (20.0, 0.0, 20.0)), ("c", (20.0, 20.0, -1.0)),
    ("u_max", (0.5, 0.0, 0.5)),
    ("theta_v", 0.0), ("theta_v", -0.1), ("theta_v", math.pi / 2), ("theta_v", 2.0),
    ("substeps", 0), ("substeps", 2.5),
])
def test_invalid_values_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=_name(field)):
        SliderConfig(**{field: value})
    with pytest.raises(ValueError, match=_name(field)):
        SliderConfig.from_dict({field: value})


def test_boundary_values_just_inside_are_accepted():
    assert SliderConfig(theta_v=math.pi / 2 - 1e-9).theta_v == math.pi / 2 - 1e-9
    assert SliderConfig(c=(1e-9, 20.0, 20.0)).c[0] == 1e-9
    assert SliderConfig(mass=1e-9).mass == 1e-9


def test_unknown_key_raises_value_error():
    with pytest.raises(ValueError, match="foo"):
        SliderConfig(foo=1)
    with pytest.raises(ValueError, match="foo"):
        SliderConfig.from_dict({"foo": 1})
    with pytest.raises(ValueError, match="foo"):
        SliderConfig.from_dict({"mass": 5.0}, foo=1)
    with pytest.raises(ValueError, match="foo"):
        SliderConfig().replace(foo=1)


@pytest.mark.parametrize("field", FIELDS)
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_nan_and_inf_raise_naming_the_field(field, bad):
    with pytest.raises(ValueError, match=_name(field)):
        SliderConfig(**{field: bad})


@pytest.mark.parametrize("field", ["c", "u_max", "k"])
def test_nan_in_one_component_raises(field):
    with pytest.raises(ValueError, match=_name(field)):
        SliderConfig(**{field: (1.0, math.nan, 1.0)} if field != "u_max" else {field: (0.5, math.nan, 0.5)})


def test_replace_validates_and_copies():
    cfg = SliderConfig()
    new = cfg.replace(mass=5.5, c=(10, 11, 12))
    assert new.mass == 5.5 and new.c == (10.0, 11.0, 12.0)
    assert cfg.mass == 4.82 and cfg.c == (20.0, 20.0, 20.0)  # original untouched
    assert new.replace() == new
    with pytest.raises(ValueError, match=_name("mass")):
        cfg.replace(mass=-1.0)
    with pytest.raises(ValueError, match=_name("theta_v")):
        cfg.replace(theta_v=math.pi / 2)
    with pytest.raises(ValueError, match=_name("dt")):
        cfg.replace(dt=math.nan)


@pytest.mark.parametrize("cfg", [
    SliderConfig(),
    SliderConfig(mass=3.0, c=(10.0, 15.0, 25.0), alpha="cubic", capture_radius=0.02,
                 start_view="any", terminate_on_collision=False, substeps=4),
])
def test_to_dict_round_trips(cfg):
    d = cfg.to_dict()
    assert set(d) == set(FIELDS)
    assert SliderConfig.from_dict(d) == cfg
    assert SliderConfig(**d) == cfg
    # JSON-serialisable, and still round-trips (tuples come back as lists).
    back = SliderConfig.from_dict(json.loads(json.dumps(d)))
    assert back == cfg
    assert back.c == cfg.c and isinstance(back.c, tuple)


@pytest.mark.parametrize("make", [lambda: gym.make("SliderDock-v0", frameskip=4),
                                  lambda: gym.make_vec("SliderDock-v0", num_envs=2, frameskip=4),
                                  lambda: SliderConfig(frameskip=4), lambda: SliderConfig().replace(frameskip=4)])
def test_an_unknown_keyword_is_a_type_error_that_says_unexpected_keyword_argument(make):
    """As Python's own error for a function (TorchRL's GymEnv retries without ``frameskip`` on exactly this),
    and still a ValueError, as every other bad configuration value."""
    with pytest.raises(TypeError, match="unexpected keyword argument 'frameskip'") as err:
        make()
    assert isinstance(err.value, ValueError)


# ------------------------------------------------------------------ the integrator against the inner loop
def _simulated_decay(cfg: SliderConfig, axis: int, gain_ratio: float = 1.0, mass_ratio: float = 1.0,
                     inertia_ratio: float = 1.0) -> float:
    """The velocity error's decay over one period through the real plant (propagate_body, zero command)."""
    from slider_gym.dynamics import propagate_body
    from slider_gym.kernels import plant_vector

    plant = plant_vector(cfg, gain_ratio, mass_ratio, inertia_ratio)
    s0 = np.zeros(6)
    s0[3 + axis] = 1.0
    return propagate_body(s0, np.zeros(3), cfg.dt, cfg.substeps, plant)[3 + axis]


def _limits(message: str) -> tuple[float, int]:
    import re

    c_max = float(re.search(r"needs c\d <= ([0-9.e+-]+) 1/s", message).group(1))
    n_min = int(re.search(r"substeps >= (\d+)", message).group(1))
    return c_max, n_min


@pytest.mark.parametrize("dt", [0.01, 0.05])
def test_every_accepted_gain_is_simulated_within_the_stated_tolerance(dt):
    """With integrator "rk4", a sweep of c up to 1e6 and of substeps: each config is rejected (naming c,
    substeps, dt and the limits, which pass) or its simulated decay per period is within INTEGRATOR_RTOL of
    exp(-c dt) on every axis. The exact integrator accepts them all."""
    from slider_gym.config import INTEGRATOR_RTOL

    accepted = rejected = 0
    for n in (1, 2, 5, 10, 50, 1000):
        for c in np.geomspace(1.0, 1e6, 19):
            SliderConfig(c=float(c), substeps=n, dt=dt)  # integrator "exact"
            try:
                cfg = SliderConfig(c=float(c), substeps=n, dt=dt, integrator="rk4")
            except ValueError as exc:
                msg = str(exc)
                assert "c = " in msg and "substeps" in msg and "dt" in msg and "tolerance" in msg, msg
                c_max, n_min = _limits(msg)
                assert c_max < c and n_min > n
                SliderConfig(c=c_max, substeps=n, dt=dt, integrator="rk4")  # the limits stated pass
                SliderConfig(c=float(c), substeps=n_min, dt=dt, integrator="rk4")
                with pytest.raises(ValueError):
                    SliderConfig(c=float(c), substeps=n_min - 1, dt=dt, integrator="rk4")
                rejected += 1
                continue
            accepted += 1
            for axis in range(3):
                decay = _simulated_decay(cfg, axis)
                assert abs(decay / math.exp(-c * dt) - 1.0) <= INTEGRATOR_RTOL, (c, n, dt, axis, decay)
    assert accepted >= 20 and rejected >= 40
    with pytest.raises(ValueError, match="substeps"):
        SliderConfig(c=1e6, integrator="rk4")  # at construction, not at the first step


def test_the_integrator_check_uses_the_declared_gain_and_mass_ratios():
    """The fastest declared plant (gain ratio hi, mass and inertia ratios lo) is what must be simulated."""
    from slider_gym.config import INTEGRATOR_RTOL

    ok = SliderConfig(c=60.0, integrator="rk4")
    assert abs(_simulated_decay(ok, 0) / math.exp(-0.6) - 1.0) <= INTEGRATOR_RTOL
    with pytest.raises(ValueError, match="uncertainty.*substeps >= "):
        SliderConfig(c=60.0, uncertainty={"gain_ratio": (1.0, 2.0)}, integrator="rk4")
    SliderConfig(c=60.0, uncertainty={"gain_ratio": (1.0, 2.0), "inertia_ratio": (0.5, 1.0)})  # exact: no limit
    with pytest.raises(ValueError, match="uncertainty"):
        SliderConfig(c=60.0, uncertainty={"mass_ratio": (0.5, 1.0)}, integrator="rk4")
    # a declared mass mismatch or force has no closed form: RK4 integrates those plants, so the check applies
    for un in ({"mass_ratio": (0.5, 1.0)}, {"gain_ratio": (1.0, 2.0), "force": 0.01}):
        with pytest.raises(ValueError, match="integrator 'exact', but the declared uncertainty's mass_ratio or force"):
            SliderConfig(c=60.0, uncertainty=un)
    cfg = SliderConfig(c=40.0, uncertainty={"gain_ratio": (0.8, 1.25), "mass_ratio": (0.9, 1.1),
                                            "inertia_ratio": (0.9, 1.1)})
    for axis, ratio in ((0, "mass_ratio"), (2, "inertia_ratio")):
        kw = {"gain_ratio": 1.25, ratio: 0.9}
        rate = 40.0 * 1.25 / 0.9
        assert abs(_simulated_decay(cfg, axis, **kw) / math.exp(-rate * cfg.dt) - 1.0) <= INTEGRATOR_RTOL


@pytest.mark.parametrize("value", ["euler", "RK4", "", None, 4, ("exact",)])
def test_an_unknown_integrator_is_refused_naming_the_field(value):
    with pytest.raises(ValueError, match=r"^integrator must be one of \('exact', 'rk4'\), got "):
        SliderConfig(integrator=value)


@pytest.mark.parametrize("value", [0.0, -0.01])
def test_a_capture_radius_that_would_divide_by_zero_is_rejected(value):
    with pytest.raises(ValueError, match="capture_radius must be > 0"):
        SliderConfig(capture_radius=value)


def test_a_config_file_reads_as_from_dict(tmp_path):
    """``SliderConfig.from_file``: JSON and YAML give the config ``from_dict`` gives; unknown fields, bad values,
    other suffixes and files that hold no mapping are refused naming the file or the field."""
    from slider_gym.config import Uncertainty, UnknownFieldError

    want = SliderConfig(dt=0.02, k=(2.0, 2.0, 2.0), uncertainty=Uncertainty(force=0.1, gain_ratio=(0.9, 1.1)))
    (tmp_path / "a.json").write_text(json.dumps(want.to_dict()))
    (tmp_path / "b.yaml").write_text("dt: 0.02\nk: [2, 2, 2]\nuncertainty:\n  force: 0.1\n  gain_ratio: [0.9, 1.1]\n")
    assert SliderConfig.from_file(tmp_path / "a.json") == want == SliderConfig.from_file(str(tmp_path / "b.yaml"))
    (tmp_path / "c.json").write_text('{"dt": 0.02, "dtt": 1}')
    with pytest.raises(UnknownFieldError, match="dtt"):
        SliderConfig.from_file(tmp_path / "c.json")
    (tmp_path / "d.json").write_text('{"uncertainty": {"force": -1}}')
    with pytest.raises(ValueError, match="force"):
        SliderConfig.from_file(tmp_path / "d.json")
    for name, text, says in (("e.toml", "dt = 1", "must be .json"), ("f.json", "[1]", "one mapping"),
                             ("g.yaml", "dt: [1, 2", "not valid YAML"), ("missing.json", None, "cannot read")):
        if text is not None:
            (tmp_path / name).write_text(text)
        with pytest.raises(ValueError, match=says):
            SliderConfig.from_file(tmp_path / name)

"""A property test of the configuration's validation (slider_gym.config).

Hypothesis draws SliderConfig fields over wide ranges (zero, negative, tiny and huge values
included), or moderately around the defaults (where the shield runs). Each config is either rejected with a ValueError that names one of the fields drawn,
or it simulates its inner loop within the stated tolerance of the model, runs 100 control periods
with finite states and observations in the space, and, where
the shield accepts it, a short greedy adversary (experiments.falsification) finds no violation
from any start inside the shield's envelope.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from experiments.falsification import Case, run_case
from shields import Shield
from slider_gym import SliderConfig, SliderDockEnv, kernels
from slider_gym.config import INTEGRATOR_RTOL
from slider_gym.dynamics import period_coefficients, propagate_period


def _wide(lo: float, hi: float, specials=(0.0, -1.0)):
    """Log-uniform positives in [lo, hi], with a few special values (zero, negative) mixed in."""
    logs = st.floats(math.log10(lo), math.log10(hi)).map(lambda e: float(10.0 ** e))
    return st.one_of(logs, logs, logs, st.sampled_from(specials))


FIELDS = {
    "mass": _wide(1e-3, 1e3),
    "inertia": _wide(1e-4, 1e2),
    "c": st.one_of(_wide(1e-2, 1e7), st.tuples(_wide(1.0, 1e3), _wide(1.0, 1e3), _wide(1.0, 1e3))),
    "dt": _wide(1e-4, 0.5),
    "substeps": st.one_of(st.integers(-1, 3), st.integers(1, 200)),
    "a": _wide(0.05, 2.0),
    "theta_v": st.floats(-0.1, 1.7),
    "u_max": _wide(1e-3, 1e3),
    "k": _wide(1e-3, 1e3),
    "margin": st.sampled_from([0.0, 0.5, 1.0, 1.0, 2.0, 10.0]),
    "port_speed_gain": _wide(1e-3, 1e2),
    "capture_radius": st.one_of(st.none(), _wide(1e-6, 1.0)),
    "dock_radius": _wide(1e-4, 1.0),
    "start_r_min": _wide(0.1, 5.0),
    "start_margin": _wide(1e-3, 1.0),
    "table_half_x": _wide(1.0, 50.0),
    "uncertainty": st.fixed_dictionaries({}, optional={
        "gain_ratio": st.tuples(_wide(0.1, 1.0), _wide(1.0, 10.0)),
        "mass_ratio": st.tuples(_wide(0.1, 1.0), _wide(1.0, 10.0)),
        "force": _wide(1e-4, 10.0),
        "velocity_error": _wide(1e-5, 0.1),
        "heading_error": _wide(1e-5, 1.0),
    }),
}


def _near(lo: float, hi: float):
    return st.floats(lo, hi)


NEAR = {  # moderate changes around the defaults, where most configs are accepted and the shield runs
    "c": st.one_of(_near(5.0, 300.0), st.tuples(_near(5.0, 60.0), _near(5.0, 60.0), _near(5.0, 60.0))),
    "dt": _near(0.004, 0.05),
    "substeps": st.integers(2, 40),
    "a": _near(0.4, 0.9),
    "u_max": _near(0.1, 1.0),
    "k": _near(0.2, 10.0),
    "margin": st.sampled_from([1.0, 1.5, 3.0]),
    "capture_radius": st.one_of(st.none(), _near(0.02, 0.3)),
    "port_speed_gain": _near(0.1, 1.0),
    "uncertainty": st.fixed_dictionaries({}, optional={
        "gain_ratio": st.tuples(_near(0.8, 1.0), _near(1.0, 1.2)),
        "mass_ratio": st.tuples(_near(0.9, 1.0), _near(1.0, 1.1)),
        "force": _near(0.0, 0.2),
    }),
}


def _names_a_field(message: str, drawn: dict) -> bool:
    names = set(drawn) | set(drawn.get("uncertainty", {}))
    return any(re.search(rf"\b{re.escape(n)}\b", message) for n in names)


@pytest.mark.slow
@settings(max_examples=45, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(st.one_of(st.fixed_dictionaries({}, optional=FIELDS), st.fixed_dictionaries({}, optional=NEAR)))
def test_a_config_is_rejected_naming_a_field_or_simulated_faithfully_and_safely(drawn):
    try:
        cfg = SliderConfig(**drawn, terminate_on_collision=False)
    except ValueError as exc:
        assert _names_a_field(str(exc), drawn), (drawn, str(exc))
        event("rejected by SliderConfig")
        return
    # the inner loop as simulated (the real plant, the fastest declared plant, by the config's integrator)
    # follows the model's decay
    un = cfg.uncertainty
    plant = kernels.plant_vector(cfg, un.gain_ratio[1], un.mass_ratio[0], un.inertia_ratio[0])[:kernels.N_PLANT_PARAMS]
    coeffs = period_coefficients(plant, cfg.dt, cfg.integrator)
    for axis in range(3):
        s0 = np.zeros(6)
        s0[3 + axis] = 1.0
        decay = propagate_period(s0, np.zeros(3), cfg.dt, cfg.substeps, plant, coeffs)[3 + axis]
        ratio = (un.mass_ratio[0] if axis < 2 else un.inertia_ratio[0])
        rate = cfg.c[axis] * un.gain_ratio[1] / ratio
        assert abs(decay / math.exp(-rate * cfg.dt) - 1.0) <= INTEGRATOR_RTOL, (drawn, axis, decay)
    # 100 periods through the environment under random actions in U (new episodes as they end)
    env = SliderDockEnv(config=cfg)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    high = np.asarray(cfg.u_max)
    for t in range(100):
        assert env.observation_space.contains(obs), (drawn, t, obs)
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-high, high))
        assert np.all(np.isfinite(info["state"])) and math.isfinite(reward), (drawn, t)
        if terminated or truncated:
            obs, _ = env.reset(seed=t + 1)
    # where the shield accepts the config, a short greedy adversary finds no in-envelope violation
    try:
        Shield(cfg)
    except ValueError as exc:
        assert _names_a_field(str(exc), drawn) or "Fields changed from the defaults" in str(exc), str(exc)
        event("simulated; rejected by the shield")
        return
    if cfg.margin == 0.0:
        event("simulated; margin 0")
        return  # the paper's plain QP certifies nothing on the sampled plant (its envelope is empty)
    steps = max(10, min(60, int(round(0.6 / cfg.dt))))
    r = run_case(Case("hypothesis", cfg, "greedy", "keepout", "mixed", episodes=6, steps=steps, seed=1,
                      plant="hi" if not cfg.uncertainty.exact else "nominal",
                      adversarial=("force",) if cfg.uncertainty.force > 0 else ()))
    assert r["nonfinite_episodes"] == 0, (drawn, r)
    assert r["violating_episodes"] == 0, (drawn, r)
    event(f"simulated; adversary ({r['in_envelope']} of 6 starts in the envelope)")

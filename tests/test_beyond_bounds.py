"""benchmarks/beyond_bounds.py: the truth outside the declared uncertainty, one kind at a time."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture()
def beyond(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))  # the script imports its sibling falsify.py
    import beyond_bounds

    return beyond_bounds


def test_each_kind_scales_its_own_bounds_and_nothing_else(beyond):
    from falsify import DECLARED

    declared = DECLARED["all together"]
    assert all(beyond.scaled(declared, kind, 1.0) == declared for kind in beyond.KINDS)
    gains = beyond.scaled(declared, "inner-loop gain", 3.0)
    assert gains.gain_ratio == pytest.approx((0.82, 1.18)) and gains.mass_ratio == declared.mass_ratio
    body = beyond.scaled(declared, "mass and inertia", 2.0)
    assert body.mass_ratio == pytest.approx((0.92, 1.08)) and body.inertia_ratio == pytest.approx((0.92, 1.08))
    assert body.force == declared.force and body.gain_ratio == declared.gain_ratio
    push = beyond.scaled(declared, "disturbance", 1.5)
    assert (push.force, push.torque) == pytest.approx((0.12, 0.006)) and push.position_error == declared.position_error
    seen = beyond.scaled(declared, "estimate error", 3.0)
    assert (seen.position_error, seen.heading_error, seen.velocity_error, seen.yaw_rate_error) == pytest.approx(
        (1.2e-3, 1.2e-3, 2.4e-3, 2.4e-3)) and seen.force == declared.force
    every = beyond.scaled(declared, "all kinds", 2.0)
    assert every.gain_ratio == pytest.approx((0.88, 1.12)) and every.force == pytest.approx(0.16)
    assert every.position_error == pytest.approx(8e-4)
    with pytest.raises(ValueError, match="unknown kind 'wind'"):
        beyond.scaled(declared, "wind", 2.0)


@pytest.mark.slow
def test_within_the_declared_bounds_nothing_violates_and_the_run_is_written(tmp_path):
    """At factor 1 the truth is the declared uncertainty: the claim covers it, so no in-envelope episode of any
    kind violates, loses a certified lock or falls back (the script exits 1 otherwise), and the table, the JSON
    and the figure are written."""
    out = tmp_path / "bb"
    run = subprocess.run([sys.executable, "benchmarks/beyond_bounds.py", "--episodes", "6", "--factors", "1",
                          "--out", str(out)], cwd=ROOT, capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert run.returncode == 0, run.stdout + run.stderr
    data = json.loads((out / "beyond_bounds.json").read_text())
    rows = data["rows"]
    assert {r["kind"] for r in rows} == {"inner-loop gain", "mass and inertia", "disturbance", "estimate error",
                                         "all kinds"}
    assert all(r["in_envelope"] > 0 and r["violating"] == 0 and r["lock_lost"] == 0 and r["fallback_steps"] == 0
               and r["min_h1"] > 0.0 for r in rows)
    assert (out / "beyond_bounds.png").stat().st_size > 10_000
    assert "worst:" in run.stdout

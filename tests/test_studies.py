"""The paper's two simulation studies: the claims of its figures, checked on the data."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.studies import run_case
from slider_gym.config import SliderConfig

CFG = SliderConfig()


@pytest.fixture(scope="module")
def cases():
    return {c: run_case(c) for c in (1, 2)}


@pytest.mark.parametrize("case", [1, 2])
def test_both_cases_dock(cases, case):
    ep = cases[case].episode
    assert ep.docked and not ep.truncated
    final = ep.states[-1]
    assert np.hypot(final[0], final[1]) <= CFG.dock_radius
    assert abs(np.mod(final[2], 2 * np.pi) - np.pi) <= CFG.dock_heading_tol


def test_case1_all_barriers_stay_nonnegative(cases):
    res = cases[1]
    h = res.episode.h
    assert np.all(np.minimum(h[0, 1], h[0, 2]) >= 0), "case 1 must start with the port in view"
    assert np.all(h >= 0.0), f"min h = {h.min(axis=0)}"
    assert res.lock_time == 0.0


def test_case2_lock_reached_in_finite_time_and_kept(cases):
    res = cases[2]
    ep = res.episode
    lock = np.minimum(ep.h[:, 1], ep.h[:, 2])
    assert lock[0] < -1.0, "case 2 must start with the port far out of view"
    assert np.all(ep.h[:, 0] >= 0.0)
    assert 0.0 < res.lock_time < 10.0
    i = int(round(res.lock_time / CFG.dt))
    assert np.all(lock[i:] >= 0.0), "the lock, once reached, is kept to the end"
    # the finite-time mode was in force before the lock and released after it
    assert np.all(ep.lock_mode[:i] == "acquiring") and np.all(ep.lock_mode[i:] == "locked")


@pytest.mark.parametrize("case", [1, 2])
def test_commands_stay_in_U_and_are_tracked(cases, case):
    res = cases[case]
    assert np.all(np.abs(res.commanded) <= np.array(CFG.u_max))
    # the inner loop tracks the command: 0.5 s after any step the error is small
    lag = int(0.5 / CFG.dt)
    err = np.abs(res.tracked[1 + lag:] - res.commanded[lag:])
    assert np.median(err) < 1e-3


@pytest.mark.slow
def test_reproduce_writes_figures(tmp_path):
    from evaluate import ReproduceConfig, reproduce

    facts = reproduce(ReproduceConfig(out=tmp_path))
    for case in (1, 2):
        png = tmp_path / f"case{case}.png"
        assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert facts[case]["docked"] and facts[case]["min_h1"] >= 0
    assert (tmp_path / "cases.json").is_file()

"""The one period loop (slider_gym.kernels.hold_loop): every environment steps through it, its serial and
parallel drivers are the only ones, and its thin wrappers load from numba's cache.

The bit-for-bit comparisons of the vector environment against N single environments (with and
without the shield, with a hold) are in ``tests/test_vector_env.py``; here, one environment of each
kind from the same start, generator and actions.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import slider_gym  # noqa: F401  (registers SliderDock-v0)
from slider_gym.config import SliderConfig, Uncertainty
from slider_gym.vector import SliderDockVectorEnv

ROOT = Path(__file__).resolve().parents[1]
NOISY_MOVING = SliderConfig(uncertainty=Uncertainty(gain_ratio=(0.9, 1.1), position_error=5e-4, heading_error=5e-4,
                                                    velocity_error=1e-3, yaw_rate_error=1e-3),
                            station_motion="circle", station_speed=0.05)


def test_the_single_env_is_the_vector_env_at_one_environment_bit_for_bit():
    single = gym.make("SliderDock-v0", config=NOISY_MOVING, max_episode_steps=None).unwrapped
    vector = SliderDockVectorEnv(1, config=NOISY_MOVING)
    obs1, _ = single.reset(seed=4)
    obs2, _ = vector.reset(seed=4)
    rng = np.random.default_rng(0)
    assert obs1.tobytes() == obs2[0].tobytes()
    for t in range(200):
        a = rng.uniform(-0.3, 0.3, 3).astype(np.float32)
        obs1, r1, term1, trunc1, info1 = single.step(a)
        obs2, r2, term2, trunc2, info2 = vector.step(a[None])
        assert obs1.tobytes() == obs2[0].tobytes(), t
        assert single.state.tobytes() == vector.states[0].tobytes(), t
        assert single.estimate.tobytes() == vector.estimates[0].tobytes(), t
        assert single.port.tobytes() == vector.ports[0].tobytes(), t
        assert (r1, term1, trunc1) == (r2[0], term2[0], trunc2[0]), t
        assert info1["cost"] == info2["cost"][0]
        if term1 or trunc1:
            break
    assert not np.array_equal(single.estimate, single.state)  # the estimate's error was drawn
    # the generator's stream is the same after the compiled draws
    assert single.np_random.random() == vector.np_random[0].random()


def test_the_single_env_refuses_a_non_finite_action_and_changes_nothing():
    env = gym.make("SliderDock-v0", config=NOISY_MOVING).unwrapped
    env.reset(seed=1)
    state, estimate, port, steps = env.state.copy(), env.estimate.copy(), env.port.copy(), env.steps
    for bad in (np.array([np.inf, 0.0, 0.0], np.float32), np.array([0.0, np.nan, 0.0])):
        with pytest.raises(ValueError, match="finite"):
            env.step(bad)
        assert env.state.tobytes() == state.tobytes() and env.estimate.tobytes() == estimate.tobytes()
        assert env.port.tobytes() == port.tobytes() and env.steps == steps


def test_the_loop_returns_fresh_arrays_not_its_own_rows():
    env = gym.make("SliderDock-v0", config=NOISY_MOVING).unwrapped
    env.reset(seed=2)
    obs, _, _, _, info = env.step(np.zeros(3, np.float32))
    kept = {k: info[k].copy() for k in ("state", "estimate", "port", "h", "applied_action")}
    state, obs_kept = env.state.copy(), obs.copy()
    env.step(np.full(3, 0.1, np.float32))
    for k, v in kept.items():
        assert info[k].tobytes() == v.tobytes(), k
    assert obs.tobytes() == obs_kept.tobytes()
    assert not np.array_equal(env.state, state)


def _prange_sites():
    """Every ``prange(`` in the library's modules, as ``path:function``."""
    sites = []
    for path in sorted(p for d in ("slider_gym", "shields", "agents", "experiments") for p in (ROOT / d).rglob("*.py")):
        function = None
        for line in path.read_text().splitlines():
            m = re.match(r"def (\w+)\(", line)
            if m:
                function = m.group(1)
            if "prange(" in line and not line.lstrip().startswith(("#", "from ", "import ")):
                sites.append(f"{path.relative_to(ROOT).as_posix()}:{function}")
    return sorted(set(sites))


def test_every_parallel_environment_loop_is_the_one_driver():
    # kernels.run_parallel is the environments' parallel driver (the vector and the shielded vector env, with
    # kernels.step_chunk); the QP's batch projection has its own, of states, not of environments; the
    # falsification harness's episode batch is listed as it stands; the certification spreads its headings and a rejection's candidate configs
    assert _prange_sites() == ["experiments/falsification.py:run_batch", "shields/certify.py:_grid_worst_many",
                               "shields/qp/batch.py:project_batch_parallel", "slider_gym/kernels.py:run_parallel"]


_CACHE_PROBE = """
import time, numpy as np, gymnasium as gym
import slider_gym
from slider_gym import kernels
from shields import vector as sv
from shields.vector import ShieldedVectorEnv
t = time.perf_counter()
for parallel in (False, True):
    env = ShieldedVectorEnv(gym.make_vec("SliderDock-v0", num_envs=4, parallel=parallel))
    env.reset(seed=0); env.step(np.zeros((4, 3)))
    env = gym.make_vec("SliderDock-v0", num_envs=4, parallel=parallel)
    env.reset(seed=0); env.step(np.zeros((4, 3)))
single = gym.make("SliderDock-v0").unwrapped
single.reset(seed=0); single.step(np.zeros(3, np.float32))
fns = (kernels.vector_step, kernels.vector_step_parallel, sv.shielded_step, sv.shielded_step_parallel,
       kernels.single_step)
print(sum(sum(f.stats.cache_hits.values()) for f in fns), sum(sum(f.stats.cache_misses.values()) for f in fns),
      round(time.perf_counter() - t, 2))
"""


@pytest.mark.slow
def test_the_loops_load_from_the_cache_in_a_new_process(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT)}
    run = lambda: subprocess.run([sys.executable, "-c", _CACHE_PROBE], env=env, cwd=ROOT, capture_output=True,  # noqa: E731
                                 text=True, check=True).stdout.split()
    first = run()
    hits, misses, _ = run()
    assert int(first[1]) == 5  # a fresh cache: each wrapper compiled once
    assert (int(hits), int(misses)) == (5, 0)


def test_the_falsification_draws_the_products_estimate():
    from experiments import falsification
    from shields import margins
    from slider_gym import kernels, pcg64

    cfg = NOISY_MOVING
    task, sp = kernels.task_params(cfg), margins.shield_params(cfg)
    row = np.zeros(4, np.uint64)
    pcg64.pack(np.random.default_rng(8), row)
    x = np.array([1.0, -0.4, 2.9, 0.02, -0.01, 0.03])
    for _ in range(20):
        d = np.array([pcg64.next_double(row) for _ in range(kernels.N_DRAWS)])
        harness, product = np.empty(6), np.empty(6)
        falsification._estimate(x, np.zeros(6), sp, task, 0, d, harness)
        kernels.estimate_error(x, d, task, product)
        assert harness.tobytes() == product.tobytes()
        assert not np.array_equal(harness, x)
    # the adversarial estimate is the harness's own: at the bound, not a draw
    adv = np.empty(6)
    falsification._estimate(x, np.zeros(6), sp, task, falsification.ADV_NOISE, d, adv)
    assert np.isclose(np.hypot(*(adv[:2] - x[:2])), cfg.uncertainty.position_error)


def test_a_copied_single_env_steps_on_its_own_row():
    import copy
    import pickle

    env = gym.make("SliderDock-v0", config=NOISY_MOVING).unwrapped
    env.reset(seed=5)
    env.step(np.full(3, 0.1, np.float32))
    for make_copy in (copy.deepcopy, lambda e: pickle.loads(pickle.dumps(e))):
        twin = make_copy(env)
        state = env.state.copy()
        a = twin.step(np.full(3, -0.1, np.float32))
        b = env.step(np.full(3, -0.1, np.float32))
        assert a[0].tobytes() == b[0].tobytes() and twin.state.tobytes() == env.state.tobytes()
        assert not np.array_equal(env.state, state)
        env = twin  # the original no longer shares its row with the copy

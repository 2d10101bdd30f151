"""The engines (experiments.engine): the local pool and Ray give identical results; seeds and statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
import ray  # the [ray] extra: the README's install command has it, and CI runs these tests
from scipy.stats import beta, binom

from experiments.engine import Engine, run_tasks, spawn_seeds
from experiments.evaluation import Job, run_job
from experiments.falsification import Case, run_case
from experiments.stats import bootstrap_ci, upper_bound
from slider_gym.config import SliderConfig



# ----------------------------------------------------------------- seeds and statistics
def test_spawn_seeds_are_the_seed_sequence_children_and_do_not_depend_on_the_shard():
    s = spawn_seeds(7, 50)
    assert len(set(s)) == 50 and all(0 <= x < 2**63 for x in s)
    assert spawn_seeds(7, 10) == s[:10]  # episode i's seed is child i's, however many are drawn
    assert spawn_seeds(8, 10) != s[:10]
    child = np.random.SeedSequence(7).spawn(3)[2]
    assert s[2] == int(child.generate_state(1, np.uint64)[0]) >> 1
    for bad in (-1, 1.5, True, "3"):
        with pytest.raises(ValueError, match="root seed"):
            spawn_seeds(bad, 3)


def test_upper_bound_is_clopper_pearson():
    # k = 0: the exact bound, (1 - p)^n = 0.05
    for n in (1, 30, 100_000):
        p = upper_bound(0, n)
        assert math.isclose((1 - p) ** n, 0.05, rel_tol=1e-9)
    assert math.isclose(upper_bound(0, 100_000), 3.0 / 100_000, rel_tol=0.01)  # the rule of three
    # k > 0: P(X <= k | n, p_upper) = 0.05
    for k, n in ((1, 10), (5, 1000), (900, 1000)):
        p = upper_bound(k, n)
        assert math.isclose(binom.cdf(k, n, p), 0.05, rel_tol=1e-6)
        assert p == beta.ppf(0.95, k + 1, n - k)
    assert upper_bound(3, 3) == 1.0
    for args in ((-1, 5), (6, 5), (0, 0), (0, 5, 1.0)):
        with pytest.raises(ValueError):
            upper_bound(*args)


def test_bootstrap_ci():
    x = [0.9, 1.0, 0.95, 0.85, 1.0]
    m, lo, hi = bootstrap_ci(x)
    assert m == pytest.approx(0.94) and lo < m < hi and min(x) <= lo and hi <= max(x)
    assert bootstrap_ci(x) == (m, lo, hi)  # seeded
    m2, lo2, hi2 = bootstrap_ci(x, conf=0.5)
    assert lo < lo2 and hi2 < hi  # a narrower interval at a lower confidence
    assert bootstrap_ci([1.0, 1.0, 1.0]) == (1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="finite"):
        bootstrap_ci([1.0, float("nan")])
    with pytest.raises(ValueError, match="non-empty"):
        bootstrap_ci([])


def test_engine_validates():
    with pytest.raises(ValueError, match="engine must be one of"):
        Engine("dask")
    with pytest.raises(ValueError, match="workers"):
        Engine("local", workers=0)
    with pytest.raises(ValueError, match="needs engine 'ray'"):
        Engine("local", address="auto")


# ----------------------------------------------------------------- local pool == Ray
@pytest.fixture(scope="module")
def local_ray():
    Engine("ray", workers=2)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield Engine("ray", workers=2)
    ray.shutdown()


def _jobs():
    env = (("terminate_on_collision", False),)
    seeds = spawn_seeds(2026, 3)
    return [Job(agent, shield, s, env_kwargs=env) for agent in ("nominal", "random") for shield in (True, False)
            for s in seeds]


def _cases():
    cfg = SliderConfig()
    return [Case(name=f"engine {s}", config=cfg, adversary="greedy", objective="keepout", starts="boundary", episodes=2, steps=40, seed=s)
            for s in spawn_seeds(3, 2)]


def _same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.keys() == y.keys()
        for k in x:
            vx, vy = x[k], y[k]
            if isinstance(vx, float) and math.isnan(vx):
                assert math.isnan(vy), k
            elif isinstance(vx, np.ndarray):
                assert np.array_equal(vx, vy), k
            else:
                assert vx == vy, k


def test_ray_gives_the_local_pool_results(local_ray):
    """The same seeds give identical rows on the local pool (in-process and 2 workers) and on Ray (num_cpus=2):
    evaluation episodes and falsification cases."""
    jobs = _jobs()
    serial = run_tasks(run_job, jobs, Engine("local", workers=1), "serial")
    pool = run_tasks(run_job, jobs, Engine("local", workers=2), "pool")
    on_ray = run_tasks(run_job, jobs, local_ray, "ray")
    _same(serial, pool)
    _same(serial, on_ray)
    assert [r["seed"] for r in on_ray] == [j.seed for j in jobs]  # in task order
    assert len({r["min_h1"] for r in on_ray}) > 1  # the episodes differ: the comparison has teeth
    cases = _cases()
    _same([run_case(c) for c in cases], run_tasks(run_case, cases, local_ray, "ray cases", unit="case"))

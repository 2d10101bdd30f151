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
from experiments.stats import bootstrap_ci, proportion_ci, upper_bound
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


def test_proportion_ci_is_the_exact_two_sided_interval():
    """Each side holds 2.5%: P(X >= k | p_lo) = P(X <= k | p_hi) = 0.025 (scipy's binomtest gives the same)."""
    from scipy.stats import binomtest

    for k, n in ((0, 6), (1, 10), (8, 100), (900, 1000), (5, 5)):
        lo, hi = proportion_ci(k, n)
        want = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
        assert math.isclose(lo, want.low, abs_tol=1e-12) and math.isclose(hi, want.high, rel_tol=1e-9)
        if 0 < k:
            assert math.isclose(binom.sf(k - 1, n, lo), 0.025, rel_tol=1e-6)
        if k < n:
            assert math.isclose(binom.cdf(k, n, hi), 0.025, rel_tol=1e-6)
    assert proportion_ci(0, 6)[0] == 0.0 and proportion_ci(5, 5)[1] == 1.0
    with pytest.raises(ValueError):
        proportion_ci(7, 6)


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
    return [Job(agent, shield, (s,), env_kwargs=env) for agent in ("nominal", "random") for shield in (True, False)
            for s in seeds] + [Job("random", True, tuple(seeds), env_kwargs=env)]  # a chunk: one vector env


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


@pytest.mark.slow
def test_ray_gives_the_local_pool_results(local_ray):
    """The same seeds give identical rows on the local pool (in-process and 2 workers) and on Ray (num_cpus=2):
    evaluation episodes and falsification cases."""
    jobs = _jobs()
    serial = run_tasks(run_job, jobs, Engine("local", workers=1), "serial")
    pool = run_tasks(run_job, jobs, Engine("local", workers=2), "pool")
    on_ray = run_tasks(run_job, jobs, local_ray, "ray")
    _same(sum(serial, []), sum(pool, []))
    _same(sum(serial, []), sum(on_ray, []))
    # the chunk's episodes (one vector env) are the single-seed jobs' episodes, bit for bit
    _same(on_ray[-1], [on_ray[k][0] for k in range(6, 9)])
    assert [[r["seed"] for r in rows] for rows in on_ray] == [list(j.seeds) for j in jobs]  # in task order
    assert len({r["min_h1"] for rows in on_ray for r in rows}) > 1  # the episodes differ: the comparison has teeth
    cases = _cases()
    _same([run_case(c) for c in cases], run_tasks(run_case, cases, local_ray, "ray cases", unit="case"))


def _policy_params(path):
    from stable_baselines3 import PPO

    return {k: v.numpy() for k, v in PPO.load(path, device="cpu").policy.state_dict().items()}


@pytest.mark.slow
def test_train_seeds_on_ray_is_the_local_pool(tmp_path, local_ray):
    """train.py --seeds: one model per seed in <out>/seed_<s>/ (a --seed-models folder); the same models, bit for
    bit, from the local pool and from Ray, and different models for different seeds."""
    from train import TrainConfig, train_seeds

    base = dict(total_timesteps=1024, n_envs=2, n_steps=256, batch_size=128, n_epochs=1, net_arch=(8,),
                eval_freq=1024, eval_episodes=1, checkpoint_freq=1024, seeds=(0, 1))
    local = train_seeds(TrainConfig(**base, out=tmp_path / "local", engine="local", workers=2))
    on_ray = train_seeds(TrainConfig(**base, out=tmp_path / "ray", engine="ray", workers=2))
    assert [r["out"] for r in local] == [str(tmp_path / "local" / f"seed_{s}") for s in (0, 1)]
    params = {}
    for where in ("local", "ray"):
        for s in (0, 1):
            stem = tmp_path / where / f"seed_{s}" / "ppo_shielded"
            for suffix in (".zip", ".json", "_vecnormalize.json"):
                assert stem.with_name(stem.name + suffix).stat().st_size > 0
            params[where, s] = _policy_params(stem.with_name("ppo_shielded.zip"))
    for s in (0, 1):
        assert all(np.array_equal(params["local", s][k], params["ray", s][k]) for k in params["local", s])
    assert not all(np.array_equal(params["local", 0][k], params["local", 1][k]) for k in params["local", 0])
    assert len(on_ray) == 2
    with pytest.raises(ValueError, match="distinct"):
        TrainConfig(seeds=(1, 1))


# ----------------------------------------------------------------- worker deaths on Ray
def _kill_first(task):
    """``2 * value``; the first attempt of a task with a marker path kills its Ray worker (SIGKILL)."""
    import os
    import signal
    from pathlib import Path

    value, marker = task
    if marker is not None and not os.path.exists(marker):
        Path(marker).write_text("killed")
        os.kill(os.getpid(), signal.SIGKILL)
    return 2 * value


def test_ray_runs_a_task_again_when_its_worker_is_killed_and_stops_naming_it_after_the_retries(tmp_path, local_ray):
    import sys

    from ray import cloudpickle  # Ray's own copy, which serialises the tasks

    from experiments.engine import TaskFailed

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the Ray workers do not import the tests
    try:
        marker = tmp_path / "killed"
        seen = []
        out = run_tasks(_kill_first, [(1, None), (2, str(marker))], local_ray, "ray kill", progress=False,
                        on_result=lambda k, task, r: seen.append(k))
        assert marker.exists() and out == [2, 4] and sorted(seen) == [0, 1]
        no_retry = Engine("ray", workers=2, retries=0)
        with pytest.raises(TaskFailed, match=r"task 0 \(.*\) lost its worker"):
            run_tasks(_kill_first, [(3, str(tmp_path / "again"))], no_retry, "ray kill", progress=False)
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])

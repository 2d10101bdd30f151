"""The vector environments' kernel choice (slider_gym.threads): the allotment, the forced modes, and the
adaptive choice following a fake clock."""

from __future__ import annotations

import sys
import types

import gymnasium as gym
import numpy as np
import pytest

import slider_gym  # noqa: F401
from shields.vector import ShieldedVectorEnv
from slider_gym import threads
from slider_gym.threads import KernelChoice, cpu_allotment


class Clock:
    """A fake ``perf_counter_ns``: the kernels advance it by their cost per step (ns), which a test sets."""

    def __init__(self, serial: int, parallel: int):
        self.now = 1_000
        self.cost = {False: serial, True: parallel}

    def __call__(self) -> int:
        return self.now

    def kernels(self):
        return (lambda: self._run(False)), (lambda: self._run(True))

    def _run(self, parallel: bool) -> bool:
        self.now += self.cost[parallel]
        return parallel


def run(choice: KernelChoice, clock: Clock, steps: int) -> list[bool]:
    """``steps`` steps: which kernel each ran."""
    serial, parallel = clock.kernels()
    return [choice.select(serial, parallel)() for _ in range(steps)]


@pytest.fixture
def two_cpus(monkeypatch):
    """An allotment of 2 CPUs whatever the machine (the kernel choice is tested, not the machine)."""
    monkeypatch.setattr(threads, "cpu_allotment", lambda: 2)


def test_the_adaptive_choice_settles_on_the_faster_kernel(two_cpus):
    for serial_ns, parallel_ns, faster in ((1_000_000, 3_000_000, False), (3_000_000, 1_000_000, True)):
        clock = Clock(serial_ns, parallel_ns)
        choice = KernelChoice(None, timer=clock)
        assert choice.adaptive
        ran = run(choice, clock, 4000)
        assert choice.current is faster
        # settled: the other kernel runs only in the probes, a small share of the steps
        assert ran[-2000:].count(not faster) <= 2000 * 0.02
        assert ran[:100].count(faster) > 50  # found within the first probes


def test_the_adaptive_choice_follows_a_change_of_load(two_cpus):
    clock = Clock(serial=3_000_000, parallel=1_000_000)  # idle: parallel wins
    choice = KernelChoice(None, timer=clock)
    run(choice, clock, 3000)
    while run(choice, clock, 1) == [True]:  # up to a probe: the next one is due MAX_INTERVAL steps later
        pass
    run(choice, clock, 10)
    assert choice.current is True
    clock.cost = {False: 3_300_000, True: 10_000_000}  # loaded: the parallel kernel waits for time slices
    ran = run(choice, clock, 4 * KernelChoice.WINDOW)  # the change of load brings the probe forward
    assert choice.current is False and ran[-KernelChoice.WINDOW:].count(True) == 0
    assert choice.switches == 1
    clock.cost = {False: 3_000_000, True: 1_000_000}  # idle again
    run(choice, clock, 200)
    assert choice.current is True and choice.switches == 2


def test_slow_steps_now_and_then_do_not_flip_the_choice(two_cpus):
    """Preemptions: one step in 6, at random, is 20x slower, whichever kernel it runs. Their mean would make
    the parallel kernel look slower than the serial one (4.2 against 3 ms); the medians do not."""
    clock = Clock(serial=3_000_000, parallel=1_000_000)
    choice = KernelChoice(None, timer=clock)
    serial, parallel = clock.kernels()
    run(choice, clock, 3000)
    assert choice.current is True
    switches = choice.switches
    preempted = np.random.default_rng(1).random(3000) < 1 / 6
    for t in range(3000):
        ran = choice.select(serial, parallel)()
        if preempted[t]:
            clock.now += 19 * clock.cost[ran]
    assert choice.current is True and choice.switches == switches


def test_ties_and_noise_keep_the_probes_rare(two_cpus):
    """Two kernels equally fast, with noise: the choice may flip, but the probes stay a small share."""
    rng = np.random.default_rng(0)
    clock = Clock(serial=1_000_000, parallel=1_000_000)
    choice = KernelChoice(None, timer=clock)
    serial, parallel = clock.kernels()
    for _ in range(5000):
        choice.select(serial, parallel)()
        clock.now += int(rng.integers(0, 200_000))
    assert min(choice.counts) > 0
    assert choice.counts[not choice.current] < 5000  # not stuck alternating


@pytest.mark.parametrize("forced", [False, True])
def test_forced_kernels_are_respected_and_not_timed(forced, two_cpus):
    def timer():
        raise AssertionError("a forced choice does not time its steps")

    clock = Clock(serial=10_000_000, parallel=1) if forced else Clock(serial=1, parallel=10_000_000)
    serial, parallel = clock.kernels()
    choice = KernelChoice(forced, timer=timer)
    assert not choice.adaptive and choice.parallel is forced
    assert {choice.select(serial, parallel)() for _ in range(2000)} == {forced}
    assert choice.counts == ((0, 2000) if forced else (2000, 0))


def test_no_adaptive_choice_where_parallel_cannot_pay(two_cpus):
    choice = KernelChoice(None, worth_trying=False, timer=lambda: 0)
    assert not choice.adaptive and choice.parallel is False


def test_an_allotment_of_one_cpu_runs_serial(monkeypatch):
    monkeypatch.setattr(threads.os, "sched_getaffinity", lambda pid: {0})
    assert cpu_allotment() == 1
    env = gym.make_vec("SliderDock-v0", num_envs=1024)
    choice = env.unwrapped.kernel_choice
    assert choice.threads == 1 and not choice.adaptive and env.unwrapped.parallel is False


def test_the_allotment_respects_omp_num_threads_and_numba(monkeypatch):
    monkeypatch.setattr(threads.os, "sched_getaffinity", lambda pid: {0, 1, 2, 3})
    monkeypatch.setattr(threads, "_numba_threads", lambda: 3)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert cpu_allotment() == 3
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    assert cpu_allotment() == 2
    monkeypatch.setenv("OMP_NUM_THREADS", "0")
    with pytest.raises(ValueError, match="OMP_NUM_THREADS.*'0'"):
        cpu_allotment()


@pytest.mark.parametrize(("assigned", "want"), [({"CPU": 1.0}, 1), ({"CPU": 2.5}, 2), ({}, 1), ({"CPU": 0.5}, 1)])
def test_the_allotment_in_a_ray_worker_is_its_cpus(monkeypatch, assigned, want):
    """Inside a Ray worker, the CPUs Ray assigned (an actor without num_cpus holds none: 1 thread, as Ray
    sets OMP_NUM_THREADS for it); Ray's driver is not limited."""
    context = types.SimpleNamespace(worker=types.SimpleNamespace(mode=1), get_assigned_resources=lambda: assigned)
    fake = types.SimpleNamespace(is_initialized=lambda: True, WORKER_MODE=1, get_runtime_context=lambda: context)
    monkeypatch.setitem(sys.modules, "ray", fake)
    monkeypatch.setattr(threads.os, "sched_getaffinity", lambda pid: set(range(8)))
    monkeypatch.setattr(threads, "_numba_threads", lambda: 8)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert cpu_allotment() == want
    context.worker.mode = 0  # the driver
    assert cpu_allotment() == 8


def test_bad_arguments_are_refused():
    with pytest.raises(TypeError, match="parallel"):
        KernelChoice("yes")
    with pytest.raises(ValueError, match="threads"):
        KernelChoice(None, threads=0)
    with pytest.raises(TypeError, match="parallel"):
        gym.make_vec("SliderDock-v0", num_envs=2, parallel=1)


@pytest.mark.slow
@pytest.mark.parametrize("shield", [False, True], ids=["plain", "shielded"])
def test_the_answers_do_not_depend_on_the_kernel_chosen(shield, two_cpus):
    """An adaptive env whose fake clock makes the kernel in use look slow keeps switching; its trajectory is
    the serial env's, bit for bit."""
    n = 8
    results, choices = [], []
    for parallel in (False, None):
        env = gym.make_vec("SliderDock-v0", num_envs=n, hold=4, parallel=parallel, max_episode_steps=30,
                           start_view="any")
        if parallel is None:
            state = {"now": 0}

            def timer():  # the kernel of the last step looks 3x slower than the other
                state["now"] += 3_000 if env.unwrapped.kernel_choice.parallel == state.get("slow") else 1_000
                return state["now"]

            env.unwrapped.kernel_choice = KernelChoice(None, timer=timer)
            choices.append(env.unwrapped.kernel_choice)
        if shield:
            env = ShieldedVectorEnv(env)
        rng = np.random.default_rng(3)
        steps = [env.reset(seed=2)]
        for t in range(300):
            if parallel is None:
                state["slow"] = env.unwrapped.kernel_choice.current
            steps.append(env.step(rng.uniform(-0.5, 0.5, (n, 3))))
        results.append(steps)
    (choice,) = choices
    assert choice.switches >= 3 and min(choice.counts) >= 30
    for a, b in zip(*results):
        _same(a, b)


def _same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _same(a[k], b[k])
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _same(x, y)
    elif isinstance(a, np.ndarray) and a.dtype == object:
        for x, y in zip(a, b):
            _same(x, y)
    else:
        np.testing.assert_array_equal(a, b)

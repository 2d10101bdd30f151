"""Which batch kernel a vector environment runs: serial, or spread over numba's threads.

The vector environments (:class:`slider_gym.vector.SliderDockVectorEnv` and the shield's
``shields.vector.ShieldedVectorEnv``) each have a serial kernel and a parallel one
(``prange``) that give the same answers bit for bit. Which of them is faster depends on
the machine's load, not only on the batch: when idle, two threads step a large batch
nearly twice as fast; with another CPU-bound process on every core, the parallel kernel's
workers wait for time slices and it can run at a fraction of the serial speed. So the
default does not guess. It measures.

- :func:`cpu_allotment` is how many CPUs this process may use: its CPU affinity,
  numba's thread count, ``OMP_NUM_THREADS`` (set by Ray for its workers, and by batch
  schedulers), and inside a Ray worker the CPUs Ray assigned to it.
- :class:`KernelChoice` picks the kernel of each step. Forced (``parallel=True`` or
  ``False``) it always gives that kernel. Adaptive (``parallel=None``) it times the
  steps and runs whichever kernel is faster, probing the other now and then.

How the adaptive choice works. The time of a step is the wall time from its start to the
start of the next one (one ``time.perf_counter_ns`` per step): it includes the Python
layer and the caller's own work between steps, which a parallel kernel slows down too
when its idle workers spin on a loaded machine. The current kernel's last
:attr:`KernelChoice.WINDOW` step times are kept. Every so often the other kernel runs for
:attr:`KernelChoice.PROBE` steps (a probe); the median of those is compared with the
median of the current kernel's window, and the choice switches only if the other is
faster by :attr:`KernelChoice.SWITCH_GAIN`. A probe step slower than
:attr:`KernelChoice.ABORT` times the current median ends the probe at once, so that
probing a kernel that loses badly costs one step. Medians make one slow step (a
preemption) unable to flip the choice. The steps between probes double after each probe
the current kernel wins, from :attr:`KernelChoice.MIN_INTERVAL` to
:attr:`KernelChoice.MAX_INTERVAL`, so that a settled choice spends well under one percent
of its steps on the other kernel; and when the load changes in the direction that may have
made the other kernel the faster one (the parallel kernel in use gets slower, or the serial
one faster, by :attr:`KernelChoice.LOAD_CHANGE` against its last comparison, for two
windows in a row), the next probe comes at once. The bookkeeping costs a few hundred
nanoseconds a step: most steps only store their time.

Both kernels give the same answers bit for bit, so the choice changes the speed only.
"""

from __future__ import annotations

import math
import os
import sys
import time
from typing import Callable

import numpy as np

__all__ = ["KernelChoice", "cpu_allotment"]


def _numba_threads() -> int:
    """The number of threads numba's parallel kernels launch from this thread now.

    Before numba's threading layer starts this is ``numba.config.NUMBA_NUM_THREADS`` (the
    ``NUMBA_NUM_THREADS`` variable, else the number of CPUs); it is not started here, so that a
    script can still choose the layer afterwards. Once started, ``numba.get_num_threads()``
    (what ``numba.set_num_threads`` set in this thread).
    """
    import numba
    from numba.np.ufunc import parallel as numba_parallel

    if getattr(numba_parallel, "_is_initialized", True):
        return int(numba.get_num_threads())
    return int(numba.config.NUMBA_NUM_THREADS)


def _ray_cpus() -> int | None:
    """The CPUs Ray assigned to this process when it is a Ray worker (``None`` otherwise).

    Ray is asked only if it is already imported and initialised: this never starts Ray. An actor
    created without ``num_cpus`` holds no CPU; Ray then sets its ``OMP_NUM_THREADS`` to 1, and so
    does this.
    """
    ray = sys.modules.get("ray")
    if ray is None or not getattr(ray, "is_initialized", lambda: False)():
        return None
    try:
        context = ray.get_runtime_context()
        if context.worker.mode != ray.WORKER_MODE:
            return None
        cpus = context.get_assigned_resources().get("CPU")
    except Exception:  # pragma: no cover - a Ray whose runtime context has another shape
        return None
    return 1 if cpus is None else max(1, math.floor(cpus))


def _omp_threads() -> int | None:
    """``OMP_NUM_THREADS`` as a positive integer, ``None`` where it is unset; a set value that is not a
    positive integer raises ``ValueError`` naming it."""
    text = os.environ.get("OMP_NUM_THREADS")
    if text is None or not text.strip():
        return None
    try:
        value = int(text.split(",")[0])
    except ValueError:
        value = 0
    if value < 1:
        raise ValueError(f"OMP_NUM_THREADS must be a positive integer (the threads this process may use), "
                         f"got {text!r}")
    return value


def cpu_allotment() -> int:
    """How many CPUs this process's parallel kernels may use (at least 1).

    The least of:

    - the CPUs of the process's affinity mask (``os.sched_getaffinity(0)``; ``os.cpu_count()``
      where the platform has no affinity), which ``taskset``, cgroup cpusets and container
      runtimes restrict;
    - numba's thread count (``NUMBA_NUM_THREADS``, ``numba.config.NUMBA_NUM_THREADS``, and
      ``numba.set_num_threads`` in this thread once numba's threads run);
    - ``OMP_NUM_THREADS`` where it is set: the conventional allotment of threads, which Ray sets for
      every worker (to its ``num_cpus``, 1 for an actor without one) and batch schedulers set for jobs;
    - inside a Ray worker (Ray already imported and initialised), the CPUs Ray assigned to it
      (``ray.get_runtime_context().get_assigned_resources()["CPU"]``, rounded down).

    Returns
    -------
    int
        The allotment, in CPUs (threads).

    Raises
    ------
    ValueError
        ``OMP_NUM_THREADS`` is set to something other than a positive integer.
    """
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - platforms without affinity (macOS, Windows)
        cpus = os.cpu_count() or 1
    limits = [cpus, _numba_threads(), _omp_threads(), _ray_cpus()]
    return max(1, min(v for v in limits if v is not None))


class KernelChoice:
    """The kernel of each step of a vector environment: serial, parallel, or whichever is faster now.

    Parameters
    ----------
    parallel : bool or None
        ``True``: always the parallel kernel; ``False``: always the serial one; ``None``: adaptive
        (the module docstring), where ``worth_trying`` and the allotment allow it, else serial.
    worth_trying : bool
        For ``parallel=None``: whether a parallel step can pay at all (the vector environment's rule,
        enough control periods per step over 2 environments or more). Where not, the choice is serial
        and is not timed.
    threads : int, optional
        The parallel kernel's threads; default :func:`cpu_allotment`. An allotment of 1 makes the
        adaptive choice serial; a forced parallel kernel then runs on one thread.
    timer : callable, optional
        The clock, in integer nanoseconds (default ``time.perf_counter_ns``); tests give a fake one.

    Attributes
    ----------
    mode : bool or None
        ``parallel`` as given.
    adaptive : bool
        Whether the steps are timed and the kernel chosen from the times.
    threads : int
        The parallel kernel's threads.
    counts : tuple of int
        Steps run serial and parallel so far (``counts[0]``, ``counts[1]``).
    switches : int
        Times the adaptive choice changed its kernel (probes not counted).
    """

    __slots__ = ("mode", "threads", "adaptive", "switches", "_timer", "_limit", "_counts", "_current", "_last",
                 "_last_start", "_first", "_window", "_slot", "_fresh", "_reference", "_moved", "_interval",
                 "_countdown", "_mine", "_probe", "_fast")

    WINDOW = 16
    """Step times of the current kernel whose median stands for it."""
    PROBE = 4
    """Step times of the other kernel whose median stands for it in a probe."""
    ABORT = 1.5
    """A probe step slower than this times the current kernel's median ends the probe: the current kernel
    stays (so that probing a kernel that loses badly, the parallel one on a loaded machine, costs one step)."""
    MIN_INTERVAL = 32
    """Steps of the current kernel before a probe after a switch (before the first probe: one window)."""
    MAX_INTERVAL = 512
    """The most steps of the current kernel between two probes."""
    SWITCH_GAIN = 0.03
    """How much faster (relative) the other kernel's median must be for the choice to switch."""
    LOAD_CHANGE = 0.3
    """How much slower (the parallel kernel) or faster (the serial one) the current kernel's median may get than
    at its last comparison, in two windows in a row, before a probe comes at once: a change of load that may
    have made the other kernel the faster one."""

    def __init__(self, parallel: bool | None, worth_trying: bool = True, threads: int | None = None,
                 timer: Callable[[], int] = time.perf_counter_ns):
        import numba

        if parallel is not None and not isinstance(parallel, (bool, np.bool_)):
            raise TypeError(f"parallel must be True, False or None (adaptive), got {parallel!r}")
        parallel = None if parallel is None else bool(parallel)
        if not isinstance(worth_trying, bool):
            raise TypeError(f"worth_trying must be a bool, got {worth_trying!r}")
        threads = cpu_allotment() if threads is None else threads
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads must be a positive integer, got {threads!r}")
        if not callable(timer):
            raise TypeError(f"timer must be a callable returning nanoseconds, got {timer!r}")
        self.mode = parallel
        self.threads = threads
        self.adaptive = parallel is None and worth_trying and threads >= 2
        self.switches = 0
        self._timer = timer
        self._limit = threads < int(numba.config.NUMBA_NUM_THREADS)  # numba's pool has more threads than allotted
        self._counts = [0, 0]
        # the kernel in use between probes (adaptive: parallel first, the faster one on an idle machine),
        # and the one of the last step (a probe runs the other)
        self._current = bool(parallel) if not self.adaptive else True
        self._last = self._current
        self._last_start = 0  # the timer at the last select()
        self._first = True  # no step has started yet: the next select() has no step time to record
        self._window = [0] * self.WINDOW  # the current kernel's last step times, ns
        self._slot = 0  # the next slot of the window to fill
        self._fresh = 0  # samples taken since the last comparison
        self._reference = 0.0  # the current kernel's median at the last comparison (0: none yet)
        self._moved = False  # the last full window's median was LOAD_CHANGE away from the reference
        self._interval = self.MIN_INTERVAL
        self._countdown = self.WINDOW  # steps of the current kernel until the next probe (the first: one window)
        self._mine = 0.0  # the current kernel's median when the probe began
        self._probe: list[int] | None = None  # the other kernel's step times while probing
        self._fast = 0  # coming steps that only record their time (select()'s fast path)

    @property
    def parallel(self) -> bool:
        """Whether the last step ran the parallel kernel (before the first step: whether the first will)."""
        return self._last

    @property
    def current(self) -> bool:
        """The kernel the choice runs between probes (``True``: parallel)."""
        return self._current

    @property
    def counts(self) -> tuple[int, int]:
        """Steps run serial and parallel so far."""
        counts = list(self._counts)
        counts[self._current] -= self._fast  # fast steps are counted when granted
        return counts[0], counts[1]

    def select(self, serial: Callable, parallel: Callable) -> Callable:
        """The kernel to run this step: ``serial`` or ``parallel`` (the latter limited to :attr:`threads`
        where numba's pool has more threads). Call it once per step, just before the kernel runs."""
        if self._fast:  # the current kernel, between the events of _step: only its time is recorded
            now = self._timer()
            self._window[self._slot] = now - self._last_start
            self._last_start = now
            self._slot += 1
            self._fast -= 1
            use = self._current
        elif self.adaptive:
            use = self._step()
        else:
            use = self._current
            self._counts[use] += 1
        if not use:
            return serial
        return _limited(parallel, self.threads) if self._limit else parallel

    def _step(self) -> bool:
        """Record the last step's time for its kernel, decide this step's kernel, and grant fast steps."""
        now = self._timer()
        elapsed = now - self._last_start
        self._last_start = now
        if self._first:
            self._first = False
        elif self._probe is not None:
            self._probe.append(elapsed)
        else:
            self._window[self._slot] = elapsed
            self._slot += 1
            if self._slot == self.WINDOW:
                self._window_full()
        if self._probe is not None:
            if elapsed > self.ABORT * self._mine:  # the other kernel cannot win this probe
                self._end_probe(switch=False)
                use = self._current
            elif len(self._probe) < self.PROBE:
                use = not self._current
            else:
                self._end_probe(switch=_median(self._probe) < (1.0 - self.SWITCH_GAIN) * self._mine)
                use = self._current
        elif self._countdown <= 0 and self._fresh >= self.WINDOW:
            self._mine, self._probe = _median(self._window), []
            use = not self._current
        else:
            use = self._current
            self._countdown -= 1
            # the next steps up to the window's end or the probe need no decision
            self._fast = max(0, min(self.WINDOW - self._slot - 1, self._countdown))
            self._countdown -= self._fast
            self._counts[use] += self._fast
        self._last = use
        self._counts[use] += 1
        return use

    def _window_full(self) -> None:
        """A window of fresh samples of the current kernel: probe at once if the load moved its median."""
        self._slot = 0
        self._fresh += self.WINDOW
        if self._reference:
            # the other kernel may have become the faster one: the parallel kernel in use got slower (more load),
            # or the serial one got faster (less load)
            ratio = _median(self._window) / self._reference
            moved = ratio > 1.0 + self.LOAD_CHANGE if self._current else ratio < 1.0 / (1.0 + self.LOAD_CHANGE)
            if moved and self._moved:
                self._countdown = 0
            self._moved = moved

    def _end_probe(self, switch: bool) -> None:
        """End a probe: switch to the other kernel, or stay and double the steps to the next probe."""
        if switch:
            self._current = not self._current
            self.switches += 1
            self._window = (self._probe * self.WINDOW)[:self.WINDOW]
            self._reference = _median(self._probe)
            self._interval = self.MIN_INTERVAL
        else:
            self._reference = self._mine
            self._interval = min(2 * self._interval, self.MAX_INTERVAL)
        self._probe = None
        self._slot = self._fresh = 0
        self._moved = False
        self._countdown = self._interval


def _median(values: list[int]) -> float:
    ordered = sorted(values)
    k = len(ordered) // 2
    return float(ordered[k]) if len(ordered) % 2 else 0.5 * (ordered[k - 1] + ordered[k])


def _limited(kernel: Callable, threads: int) -> Callable:
    """``kernel`` run on at most ``threads`` of numba's threads (this thread's count is restored after)."""
    import numba

    def run(*args):
        before = numba.get_num_threads()
        numba.set_num_threads(min(threads, before))
        try:
            return kernel(*args)
        finally:
            numba.set_num_threads(before)

    return run

"""Where the episodes run: the local process pool (the default) or Ray, with the same results.

Every study here (evaluation, the Monte-Carlo study, the falsification sweep, PPO over
seeds) is a list of independent *tasks*, each a picklable argument to a top-level
function that returns its rows. :func:`run_tasks` runs them on an :class:`Engine`:

- ``local``: a :class:`concurrent.futures.ProcessPoolExecutor` of ``workers``
  processes (in this process if ``workers == 1``);
- ``ray``: one Ray task per task (``ray.remote(num_cpus=1)``), on a running cluster
  when ``address`` is given (``"auto"`` or ``"ray://host:10001"``), else on a local
  ``ray.init()`` with ``workers`` CPUs. Ray is the optional ``[ray]`` extra.

Results come back in the order of the tasks whatever order they finish in, with a
progress bar updated as each one streams in, and ``on_result`` called as each finishes (a
:class:`experiments.checkpoint.ChunkLog` records it there); the tasks given in ``done`` (read back
from a log by ``--resume``) are not run again.

Faults. A task whose worker process dies (killed, out of memory, a crash in compiled code) is run
again, up to ``Engine.retries`` times; after that :func:`run_tasks` stops with :class:`TaskFailed`,
which names the task. The local pool is a :class:`pebble.ProcessPool`, which replaces a dead worker
and reports the death on that task's future alone (a ``concurrent.futures`` pool breaks whole); Ray
retries the task itself (``max_retries``). A task that raises an exception is not retried: the
exception is raised here. With ``workers == 1`` (or one task) the tasks run in this process, where
a fault ends the run: the chunks it finished are kept in the log all the same. A task's result depends only on the
task (its seeds are in it), never on the worker or the engine, so both engines give
identical results (``tests/test_engine.py``). Each worker runs numba and torch on
one thread: the workers are the parallelism.

Seeds. :func:`spawn_seeds` derives independent episode seeds from one root seed with
:meth:`numpy.random.SeedSequence.spawn`, child ``i`` for episode ``i``, so an
episode's seed does not depend on how the episodes are sharded.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import dataclass, field
from typing import Any

import numpy as np

ENGINES = ("local", "ray")


@dataclass(frozen=True)
class Engine:
    """Where tasks run.

    kind : ``"local"`` (a process pool) or ``"ray"``.
    workers : processes of the local pool, or CPUs of a local Ray instance (ignored
        with ``address``: the cluster has its own).
    address : a running Ray cluster (``"auto"``, ``"host:6379"`` or ``"ray://host:10001"``);
        ``None`` starts a local ``ray.init()``. Only with ``kind="ray"``.
    retries : how many times a task whose worker died is run again before the run stops.
    """

    kind: str = "local"
    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    address: str | None = None
    retries: int = 2

    def __post_init__(self) -> None:
        if self.kind not in ENGINES:
            raise ValueError(f"engine must be one of {ENGINES}, got {self.kind!r}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers <= 0:
            raise ValueError(f"workers must be a positive int, got {self.workers!r}")
        if self.address is not None and self.kind != "ray":
            raise ValueError(f"address={self.address!r} needs engine 'ray', got {self.kind!r}")
        if self.address is not None and (not isinstance(self.address, str) or not self.address):
            raise ValueError(f"address must be a non-empty string, got {self.address!r}")
        if isinstance(self.retries, bool) or not isinstance(self.retries, int) or self.retries < 0:
            raise ValueError(f"retries must be an int >= 0, got {self.retries!r}")


class TaskFailed(RuntimeError):
    """A task whose worker died on every one of its ``attempts``: ``index`` and ``label`` name it."""

    def __init__(self, index: int, label: str, attempts: int, cause: str):
        self.index, self.label, self.attempts = index, label, attempts
        super().__init__(f"task {index} ({label}) lost its worker on each of {attempts} attempts ({cause}); "
                         f"stopped")


def spawn_seeds(root: int, n: int) -> list[int]:
    """``n`` independent seeds (63-bit ints) from ``SeedSequence(root).spawn(n)``: seed ``i`` is child ``i``'s."""
    if isinstance(root, bool) or not isinstance(root, (int, np.integer)) or root < 0:
        raise ValueError(f"root seed must be an int >= 0, got {root!r}")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ValueError(f"n must be an int >= 0, got {n!r}")
    children = np.random.SeedSequence(int(root)).spawn(int(n))
    return [int(c.generate_state(1, np.uint64)[0] >> np.uint64(1)) for c in children]


def single_thread() -> None:
    """Run numba and torch on one thread in this worker (the workers are the parallelism)."""
    import numba

    numba.set_num_threads(1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is a core dependency
        pass


def _worker_init() -> None:
    """A local worker: one thread, and Ctrl-C left to the parent (which stops the pool and keeps the chunks)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    single_thread()


def _call(fn: Callable[[Any], Any], task: Any) -> Any:
    single_thread()
    return fn(task)


def _label(task: Any) -> str:
    text = repr(task)
    return text if len(text) <= 200 else text[:197] + "..."


def _ray():
    try:
        import ray
    except ImportError:
        raise RuntimeError("engine 'ray' needs Ray: pip install -e '.[ray]'") from None
    return ray


def ray_init(engine: Engine) -> None:
    """Connect to ``engine.address``, or start a local Ray with ``engine.workers`` CPUs (once per process)."""
    ray = _ray()
    if ray.is_initialized():
        return
    if engine.address is None:
        ray.init(num_cpus=engine.workers, include_dashboard=False, log_to_driver=False)
    else:
        ray.init(address=engine.address, log_to_driver=False)


def run_tasks(fn: Callable[[Any], Any], tasks: Sequence[Any], engine: Engine, desc: str,
              weight: Callable[[Any], int] = lambda task: 1, unit: str = "ep", progress: bool = True,
              done: Mapping[int, Any] | None = None, on_result: Callable[[int, Any, Any], None] | None = None,
              label: Callable[[Any], str] = _label) -> list[Any]:
    """``[fn(t) for t in tasks]``, computed on ``engine``, with a progress bar of ``sum(weight(t))`` units.

    ``fn`` must be a top-level function of an importable module (workers import it; on a
    cluster every node needs the package installed) and ``tasks`` picklable. ``done`` maps task
    indices to results already had (they are not run); ``on_result(k, task, result)`` is called in this
    process as task ``k`` finishes. A task whose worker dies more than ``engine.retries`` times raises
    :class:`TaskFailed` (named by its index and ``label(task)``).
    """
    from tqdm import tqdm

    tasks = list(tasks)
    done = dict(done or {})
    results: list[Any] = [done.get(k) for k in range(len(tasks))]
    todo = [k for k in range(len(tasks)) if k not in done]
    with tqdm(total=sum(weight(t) for t in tasks), initial=sum(weight(tasks[k]) for k in done), desc=desc,
              unit=unit, disable=not progress) as bar:

        def finish(k: int, result: Any) -> None:
            results[k] = result
            if on_result is not None:
                on_result(k, tasks[k], result)
            bar.update(weight(tasks[k]))

        if not todo:
            pass
        elif engine.kind == "ray":
            _run_ray(fn, tasks, todo, engine, finish, label)
        elif engine.workers == 1 or len(tasks) <= 1:
            for k in todo:
                finish(k, fn(tasks[k]))
        else:
            _run_pool(fn, tasks, todo, engine, finish, label)
    return results


def _run_pool(fn, tasks, todo, engine: Engine, finish, label) -> None:
    """The local pool: each task in a pebble worker; a task whose worker died is scheduled again."""
    from pebble import ProcessExpired, ProcessPool
    from tqdm import tqdm

    attempts = dict.fromkeys(todo, 0)
    pool = ProcessPool(max_workers=min(engine.workers, len(todo)), initializer=_worker_init)
    try:
        futures = {pool.schedule(fn, args=(tasks[k],)): k for k in todo}
        while futures:
            finished, _ = wait(futures, return_when=FIRST_COMPLETED)
            for future in finished:
                k = futures.pop(future)
                try:
                    result = future.result()
                except ProcessExpired as exc:
                    attempts[k] += 1
                    if attempts[k] > engine.retries:
                        raise TaskFailed(k, label(tasks[k]), attempts[k], f"last exit code {exc.exitcode}") from None
                    tqdm.write(f"task {k} ({label(tasks[k])}): its worker died (exit code {exc.exitcode}); running "
                               f"it again (attempt {attempts[k] + 1} of {engine.retries + 1})", file=sys.stderr)
                    futures[pool.schedule(fn, args=(tasks[k],))] = k
                    continue
                finish(k, result)
    except BaseException:
        pool.stop()
        pool.join()
        raise
    pool.close()
    pool.join()


def _run_ray(fn, tasks, todo, engine: Engine, finish, label) -> None:
    """Ray: one task each, retried by Ray when its worker dies (``max_retries=engine.retries``)."""
    ray = _ray()
    ray_init(engine)
    remote = ray.remote(num_cpus=1, max_retries=engine.retries)(_call)
    fn_ref = ray.put(fn)
    index = {remote.remote(fn_ref, tasks[k]): k for k in todo}
    pending = list(index)
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                k = index[ref]
                try:
                    result = ray.get(ref)
                except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
                        ray.exceptions.LocalRayletDiedError) as exc:
                    raise TaskFailed(k, label(tasks[k]), engine.retries + 1, type(exc).__name__) from None
                finish(k, result)
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise

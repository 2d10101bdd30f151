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
progress bar updated as each one streams in. A task's result depends only on the
task (its seeds are in it), never on the worker or the engine, so both engines give
identical results (``tests/test_engine.py``). Each worker runs numba and torch on
one thread: the workers are the parallelism.

Seeds. :func:`spawn_seeds` derives independent episode seeds from one root seed with
:meth:`numpy.random.SeedSequence.spawn`, child ``i`` for episode ``i``, so an
episode's seed does not depend on how the episodes are sharded.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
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
    """

    kind: str = "local"
    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    address: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in ENGINES:
            raise ValueError(f"engine must be one of {ENGINES}, got {self.kind!r}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers <= 0:
            raise ValueError(f"workers must be a positive int, got {self.workers!r}")
        if self.address is not None and self.kind != "ray":
            raise ValueError(f"address={self.address!r} needs engine 'ray', got {self.kind!r}")
        if self.address is not None and (not isinstance(self.address, str) or not self.address):
            raise ValueError(f"address must be a non-empty string, got {self.address!r}")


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


def _call(fn: Callable[[Any], Any], task: Any) -> Any:
    single_thread()
    return fn(task)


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
              weight: Callable[[Any], int] = lambda task: 1, unit: str = "ep", progress: bool = True) -> list[Any]:
    """``[fn(t) for t in tasks]``, computed on ``engine``, with a progress bar of ``sum(weight(t))`` units.

    ``fn`` must be a top-level function of an importable module (workers import it; on a
    cluster every node needs the package installed) and ``tasks`` picklable.
    """
    from tqdm import tqdm

    tasks = list(tasks)
    results: list[Any] = [None] * len(tasks)
    with tqdm(total=sum(weight(t) for t in tasks), desc=desc, unit=unit, disable=not progress) as bar:
        if engine.kind == "ray":
            ray = _ray()
            ray_init(engine)
            remote = ray.remote(num_cpus=1)(_call)
            fn_ref = ray.put(fn)
            index = {remote.remote(fn_ref, t): k for k, t in enumerate(tasks)}
            pending = list(index)
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    k = index[ref]
                    results[k] = ray.get(ref)
                    bar.update(weight(tasks[k]))
        elif engine.workers == 1 or len(tasks) <= 1:
            for k, t in enumerate(tasks):
                results[k] = fn(t)
                bar.update(weight(t))
        else:
            with ProcessPoolExecutor(max_workers=min(engine.workers, len(tasks)), initializer=single_thread) as pool:
                futures = {pool.submit(fn, t): k for k, t in enumerate(tasks)}
                for future in as_completed(futures):
                    k = futures[future]
                    results[k] = future.result()
                    bar.update(weight(tasks[k]))
    return results

"""Chunk logs: a long run keeps what it finished, and ``--resume`` continues it.

A long job (an evaluation, the Monte-Carlo study, the falsification sweep, PPO over seeds) is a
list of independent tasks (:func:`experiments.engine.run_tasks`). Its :class:`ChunkLog` is an
append-only JSON Lines file in the output folder:

- the first line is the header: the job's name, its settings (the options that define the tasks),
  the code's revision, and the number and digest of the tasks;
- each further line is one finished task (a *chunk*): its index, its task's digest and its result,
  written as soon as it comes back, flushed and fsynced, so that a kill (of a worker, of the run, of
  the machine) loses at most the chunks still running.

Without ``resume`` a run starts a new log (replacing an older one in that folder). With ``resume`` it
reads the log, refuses if its header differs from the run's (naming each differing setting), and
skips the chunks it holds: their results are read back exactly (the codec below keeps numpy types
and arrays, and floats round-trip), so the run's outputs are the same as an uninterrupted run's.
A torn last line (the run was killed while writing it) is dropped; any other unreadable line is an
error naming it.

:func:`guard` turns Ctrl-C and a task that keeps killing its worker into a message that says how many
chunks are kept and the exact command that resumes the run.
"""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import hashlib
import json
import os
import shlex
import subprocess
import sys
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "slider-dock chunk log"
VERSION = 1
REPO = Path(__file__).resolve().parent.parent


# ----------------------------------------------------------------------------- the codec
def encode(obj: Any) -> Any:
    """``obj`` as plain JSON values, with tags that :func:`decode` turns back into the same types:
    numpy scalars (``{"__np__": dtype, "v": value}``), numpy arrays (``{"__nd__": dtype, "shape": ...,
    "b64": their bytes in base64}``) and tuples (``{"__tuple__": [...]}``). Floats (also nan and inf)
    round-trip exactly.
    Any other type is a ``TypeError`` naming it: nothing is stored in a form it does not come back in."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, np.generic):
        if obj.dtype.kind not in "biuf":
            raise TypeError(f"cannot store a numpy {obj.dtype} scalar in a chunk log")
        return {"__np__": obj.dtype.str, "v": obj.item()}
    if isinstance(obj, (int, float)):
        if type(obj) not in (int, float):
            raise TypeError(f"cannot store a {type(obj).__name__} in a chunk log")
        return obj
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in "biuf":
            raise TypeError(f"cannot store a numpy array of {obj.dtype} in a chunk log")
        return {"__nd__": obj.dtype.str, "shape": list(obj.shape),
                "b64": base64.b64encode(np.ascontiguousarray(obj).tobytes()).decode("ascii")}
    if isinstance(obj, tuple):
        return {"__tuple__": [encode(v) for v in obj]}
    if isinstance(obj, list):
        return [encode(v) for v in obj]
    if isinstance(obj, dict):
        bad = [k for k in obj if not isinstance(k, str) or k in ("__np__", "__nd__", "__tuple__")]
        if bad:
            raise TypeError(f"cannot store a dict with the keys {bad!r} in a chunk log")
        return {k: encode(v) for k, v in obj.items()}
    raise TypeError(f"cannot store a {type(obj).__name__} in a chunk log")


def decode(obj: Any) -> Any:
    """The inverse of :func:`encode`."""
    if isinstance(obj, list):
        return [decode(v) for v in obj]
    if isinstance(obj, dict):
        if "__np__" in obj:
            return np.dtype(obj["__np__"]).type(obj["v"])
        if "__nd__" in obj:
            flat = np.frombuffer(base64.b64decode(obj["b64"]), dtype=np.dtype(obj["__nd__"]))
            return flat.reshape(obj["shape"]).copy()
        if "__tuple__" in obj:
            return tuple(decode(v) for v in obj["__tuple__"])
        return {k: decode(v) for k, v in obj.items()}
    return obj


def _dumps(obj: Any) -> str:
    return json.dumps(obj, separators=(",", ":"))


def task_digest(task: Any) -> str:
    """A digest of a task (of its ``repr``: the tasks are frozen dataclasses of plain values)."""
    return hashlib.sha256(repr(task).encode()).hexdigest()[:16]


def file_digests(paths: Sequence[Path]) -> dict[str, str]:
    """``{path: sha256}`` of the files in ``paths`` that exist (the models a run reads), for its settings."""
    out = {}
    for p in paths:
        p = Path(p)
        if p.is_file():
            out[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def code_revision(repo: Path = REPO) -> str:
    """``git describe --always --dirty`` of ``repo``, or ``"unknown"``."""
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=repo, capture_output=True, text=True,
                             check=True, timeout=10)
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def plain(settings: Mapping[str, Any]) -> dict[str, Any]:
    """``settings`` as JSON values (paths as strings, tuples as lists), as the header stores them."""
    def conv(v):
        if isinstance(v, Path):
            return str(v)
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        if isinstance(v, dict):
            return {str(k): conv(x) for k, x in v.items()}
        if isinstance(v, np.generic):
            return v.item()
        return v
    return json.loads(_dumps(conv(dict(settings))))


# ----------------------------------------------------------------------------- the log
class ChunkLog:
    """The chunk log of one run, at ``path``: :meth:`open` it, :meth:`record` each finished task, read the
    finished ones (from a resumed run) in :attr:`done`."""

    def __init__(self, path: Path, header: dict[str, Any], done: dict[int, Any]):
        self.path = Path(path)
        self.header = header
        self.done = done
        """The finished tasks' results, by task index."""
        self.resumed = len(done)
        """How many chunks came from the log (0 for a new run)."""

    @classmethod
    def open(cls, path: Path, job: str, settings: Mapping[str, Any], tasks: Sequence[Any], resume: bool,
             revision: str | None = None) -> "ChunkLog":
        """A new log at ``path`` for ``tasks`` (``resume=False``; an older log there is replaced), or the log
        there continued (``resume=True``): a ``ValueError`` if there is none, if it is of another job, or if its
        settings, revision or tasks differ from these (naming each differing setting)."""
        path = Path(path)
        digests = [task_digest(t) for t in tasks]
        header = {"format": FORMAT, "version": VERSION, "job": job, "settings": plain(settings),
                  "revision": code_revision() if revision is None else revision, "tasks": len(digests),
                  "tasks_digest": hashlib.sha256("".join(digests).encode()).hexdigest()[:16]}
        if not resume:
            tmp = path.with_name(path.name + ".tmp")
            with open(tmp, "w") as fh:
                fh.write(_dumps(header) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
            return cls(path, header, {})
        if not path.is_file():
            raise ValueError(f"--resume: there is no chunk log {str(path)!r} to resume (run without --resume to "
                             f"start the run)")
        data = path.read_bytes()
        lines = data.split(b"\n")
        good_end = len(data) - len(lines[-1])  # the bytes up to the last newline
        complete = lines[:-1]
        torn = bool(lines[-1])  # a last line without its newline: the run was killed while writing it
        records = []
        for i, raw in enumerate(complete):
            try:
                records.append(json.loads(raw))
            except ValueError:
                if i == len(complete) - 1 and i > 0:  # a damaged last line (a crash of the machine): dropped
                    good_end -= len(raw) + 1
                    torn = True
                    break
                raise ValueError(f"--resume: line {i + 1} of the chunk log {str(path)!r} is not readable") from None
        if not records or not isinstance(records[0], dict) or records[0].get("format") != FORMAT:
            raise ValueError(f"--resume: {str(path)!r} is not a chunk log (no header line)")
        old = records[0]
        if old.get("version") != VERSION:
            raise ValueError(f"--resume: the chunk log {str(path)!r} is of version {old.get('version')!r}, this "
                             f"code writes version {VERSION}")
        if old.get("job") != job:
            raise ValueError(f"--resume: the chunk log {str(path)!r} is of a {old.get('job')!r} run, not {job!r}")
        diff = _differences(old["settings"], header["settings"])
        if old.get("revision") != header["revision"]:
            diff.append(f"revision: {old.get('revision')!r} in the log, {header['revision']!r} now")
        if diff:
            raise ValueError(f"--resume: the run in {str(path)!r} was made with other settings: " + "; ".join(diff)
                             + " (resume with the log's settings, or run without --resume to start anew)")
        if (old.get("tasks"), old.get("tasks_digest")) != (header["tasks"], header["tasks_digest"]):
            raise ValueError(f"--resume: the tasks of {str(path)!r} differ from this run's although the settings "
                             f"are the same ({old.get('tasks')} tasks in the log, {header['tasks']} now)")
        done: dict[int, Any] = {}
        for rec in records[1:]:
            k = rec.get("chunk")
            if not isinstance(k, int) or not 0 <= k < len(digests) or rec.get("task") != digests[k]:
                raise ValueError(f"--resume: the chunk log {str(path)!r} holds a chunk ({k!r}) that is not one of "
                                 f"this run's tasks")
            done.setdefault(k, decode(rec["result"]))
        if torn:
            with open(path, "r+b") as fh:
                fh.truncate(good_end)
                fh.flush()
                os.fsync(fh.fileno())
        return cls(path, old, done)

    def record(self, k: int, task: Any, result: Any) -> None:
        """Append task ``k``'s result as one line, flushed and fsynced."""
        line = _dumps({"chunk": int(k), "task": task_digest(task), "result": encode(result)}) + "\n"
        with open(self.path, "a") as fh:
            fh.write(line)
            fh.flush()
            os.fsync(fh.fileno())

    def kept(self) -> int:
        """How many chunks the log holds now."""
        with open(self.path, "rb") as fh:
            return max(0, sum(1 for line in fh if line.endswith(b"\n")) - 1)


def _differences(old: dict, new: dict) -> list[str]:
    keys = list(old) + [k for k in new if k not in old]
    missing = object()
    out = []
    for k in keys:
        a, b = old.get(k, missing), new.get(k, missing)
        if a != b:
            out.append(f"{k}: {'(none)' if a is missing else repr(a)} in the log, "
                       f"{'(none)' if b is missing else repr(b)} now")
    return out


# ----------------------------------------------------------------------------- commands and stops
def resume_command(script: str, args: Sequence[str]) -> str:
    """The command that resumes a run of ``script`` started with ``args``: the same with ``--resume``."""
    args = [a for a in args if a != "--resume"]
    return shlex.join(["python", script, *args, "--resume"])


def tyro_args(cfg: Any) -> list[str]:
    """The command-line arguments that give the tyro config ``cfg`` (a dataclass): one flag per field that
    differs from its default, and one for each field whose default is computed (e.g. the machine's core count,
    which may differ where the run is resumed); ``--no-<field>`` for a false boolean, a tuple's items after its
    flag."""
    out: list[str] = []
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if f.default is not dataclasses.MISSING and value == f.default:
            continue
        flag = "--" + f.name.replace("_", "-")
        if isinstance(value, bool):
            out.append(flag if value else "--no-" + f.name.replace("_", "-"))
        elif isinstance(value, (tuple, list)):
            out += [flag, *(str(v) for v in value)]
        else:
            out += [flag, str(value)]
    return out


@contextlib.contextmanager
def guard(log: ChunkLog, command: str, prog: str) -> Iterator[None]:
    """Run the block; on Ctrl-C, or a task that kept killing its worker
    (:class:`experiments.engine.TaskFailed`), stop with a message saying how many chunks ``log`` keeps and
    the ``command`` that resumes the run (``SystemExit``: code 130 for Ctrl-C)."""
    from experiments.engine import TaskFailed

    total = log.header["tasks"]
    try:
        yield
    except KeyboardInterrupt:
        print(f"\n{prog}: interrupted; {log.kept()} of {total} chunks are finished and kept in {log.path}\n"
              f"resume with: {command}", file=sys.stderr, flush=True)
        raise SystemExit(130) from None
    except TaskFailed as exc:
        raise SystemExit(f"{prog}: error: {exc}; {log.kept()} of {total} chunks are finished and kept in "
                         f"{log.path}\nresume with: {command}") from None

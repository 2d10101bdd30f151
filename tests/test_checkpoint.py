"""Long runs keep what they finished: chunk logs, --resume, worker deaths retried, Ctrl-C (experiments.checkpoint,
experiments.engine)."""

from __future__ import annotations

import json
import math
import os
import re
import shlex
import signal
from pathlib import Path

import numpy as np
import pytest

from experiments import evaluation
from experiments.checkpoint import ChunkLog, decode, encode
from experiments.engine import Engine, TaskFailed, run_tasks

ROOT = Path(__file__).resolve().parent.parent


# ----------------------------------------------------------------------------- tasks that kill their worker
def kill_once(task):
    """``2 * value``; on the first attempt of a task with a marker path, the worker kills itself (SIGKILL)."""
    value, marker = task
    if marker is not None and not os.path.exists(marker):
        Path(marker).write_text("killed")
        os.kill(os.getpid(), signal.SIGKILL)
    return 2 * value


def always_kill(task):
    """Count the attempt in the file ``task[1]``, then kill the worker, every time (for ``task[0] == 'bad'``)."""
    name, counter = task
    if name == "bad":
        with open(counter, "a") as fh:
            fh.write("x")
        os.kill(os.getpid(), signal.SIGKILL)
    return name


KILL: dict = {}
"""Set by a test before its pool starts (the workers are forked, so they see it): ``marker``, the file whose
absence makes :func:`killing_run_job` kill its worker, and ``job``, the predicate of the job it does it in."""


def killing_run_job(job):
    """:func:`experiments.evaluation.run_job`, but the first attempt of the job ``KILL["job"]`` picks kills its
    worker (SIGKILL)."""
    if KILL["job"](job) and not os.path.exists(KILL["marker"]):
        Path(KILL["marker"]).write_text("killed")
        os.kill(os.getpid(), signal.SIGKILL)
    return REAL_RUN_JOB(job)


REAL_RUN_JOB = evaluation.run_job


# ----------------------------------------------------------------------------- the codec and the log
def test_the_codec_gives_back_the_same_types_and_values_and_refuses_what_it_cannot():
    x = {"f": np.float64(1 / 3), "i": np.int64(-7), "b": np.bool_(True), "a": np.arange(6.0).reshape(2, 3) / 7,
         "a32": np.linspace(0, 1, 5, dtype=np.float32), "t": (1, 2.5, "s"), "l": [math.nan, math.inf, None],
         "e": np.zeros((0, 2))}
    y = decode(json.loads(json.dumps(encode(x))))
    assert y.keys() == x.keys()
    for k in ("f", "i", "b"):
        assert type(y[k]) is type(x[k]) and y[k] == x[k]
    for k in ("a", "a32", "e"):
        assert y[k].dtype == x[k].dtype and y[k].shape == x[k].shape and np.array_equal(y[k], x[k])
    assert y["t"] == x["t"] and type(y["t"]) is tuple
    assert math.isnan(y["l"][0]) and y["l"][1:] == [math.inf, None]
    for bad in (object(), 1j, {1: 2}, {"__np__": 1}, np.array(["s"]), Path("x")):
        with pytest.raises(TypeError, match="cannot store"):
            encode(bad)


def test_a_log_resumes_its_chunks_drops_a_torn_last_line_and_refuses_other_settings(tmp_path):
    path = tmp_path / "run.chunks.jsonl"
    tasks = [("a", 1), ("b", 2), ("c", 3)]
    log = ChunkLog.open(path, "job", {"n": 3, "out": Path("x")}, tasks, resume=False, revision="r1")
    log.record(0, tasks[0], {"v": np.float64(0.1)})
    log.record(2, tasks[2], [1, 2])
    with open(path, "ab") as fh:  # killed while writing the next line
        fh.write(b'{"chunk":1,"task":"')
    resumed = ChunkLog.open(path, "job", {"n": 3, "out": Path("x")}, tasks, resume=True, revision="r1")
    assert resumed.done == {0: {"v": np.float64(0.1)}, 2: [1, 2]} and resumed.resumed == 2
    assert path.read_bytes().endswith(b"\n") and resumed.kept() == 2  # the torn line is gone
    resumed.record(1, tasks[1], "b")
    assert ChunkLog.open(path, "job", {"n": 3, "out": "x"}, tasks, resume=True, revision="r1").done[1] == "b"
    # other settings, revision, job or tasks: refused, naming what differs
    with pytest.raises(ValueError, match=r"n: 3 in the log, 4 now"):
        ChunkLog.open(path, "job", {"n": 4, "out": "x"}, tasks, resume=True, revision="r1")
    with pytest.raises(ValueError, match=r"extra: \(none\) in the log, 1 now"):
        ChunkLog.open(path, "job", {"n": 3, "out": "x", "extra": 1}, tasks, resume=True, revision="r1")
    with pytest.raises(ValueError, match="revision: 'r1' in the log, 'r2' now"):
        ChunkLog.open(path, "job", {"n": 3, "out": "x"}, tasks, resume=True, revision="r2")
    with pytest.raises(ValueError, match="of a 'job' run, not 'other'"):
        ChunkLog.open(path, "other", {"n": 3, "out": "x"}, tasks, resume=True, revision="r1")
    with pytest.raises(ValueError, match="tasks .* differ"):
        ChunkLog.open(path, "job", {"n": 3, "out": "x"}, tasks[:2], resume=True, revision="r1")
    with pytest.raises(ValueError, match="no chunk log"):
        ChunkLog.open(tmp_path / "none.jsonl", "job", {}, tasks, resume=True)
    lines = path.read_bytes().split(b"\n")
    lines[1] = b"garbage"
    path.write_bytes(b"\n".join(lines))
    with pytest.raises(ValueError, match="line 2 .* is not readable"):
        ChunkLog.open(path, "job", {"n": 3, "out": "x"}, tasks, resume=True, revision="r1")
    # without resume a new log replaces the old one
    assert ChunkLog.open(path, "job", {"n": 3}, tasks, resume=False).kept() == 0


# ----------------------------------------------------------------------------- the engine's retries
def test_the_local_pool_runs_a_task_again_when_its_worker_is_killed(tmp_path):
    marker = tmp_path / "killed"
    tasks = [(1, None), (2, str(marker)), (3, None), (4, None)]
    seen = []
    out = run_tasks(kill_once, tasks, Engine("local", workers=2), "t", progress=False,
                    on_result=lambda k, task, r: seen.append((k, r)))
    assert marker.read_text() == "killed"  # the worker of task 1 was killed once
    assert out == [2, 4, 6, 8] and sorted(seen) == [(0, 2), (1, 4), (2, 6), (3, 8)]
    # done tasks are not run again (task 1 would kill its worker: its marker is removed)
    marker.unlink()
    out = run_tasks(kill_once, tasks, Engine("local", workers=2, retries=0), "t", progress=False, done={1: "kept"})
    assert out == [2, "kept", 6, 8] and not marker.exists()


def test_the_local_pool_stops_naming_the_task_after_its_retries(tmp_path):
    counter = tmp_path / "attempts"
    tasks = [("a", None), ("bad", str(counter)), ("c", None)]
    with pytest.raises(TaskFailed, match=r"task 1 \(bad-task\) lost its worker on each of 2 attempts") as info:
        run_tasks(always_kill, tasks, Engine("local", workers=2, retries=1), "t", progress=False,
                  label=lambda t: f"{t[0]}-task")
    assert counter.read_text() == "xx" and info.value.index == 1  # one retry, then the stop
    with pytest.raises(ValueError, match="retries"):
        Engine("local", retries=-1)


# ----------------------------------------------------------------------------- evaluate.py
def _evaluate_cfg(out, **kw):
    from evaluate import EvaluateConfig

    return EvaluateConfig(agents=("nominal",), episodes=4, workers=2, trajectories=1, out=out, **kw)


def _outputs(out: Path) -> dict[str, bytes]:
    """summary.csv and summary.json as bytes, the wall time (the one figure that differs run to run) zeroed."""
    js = re.sub(rb'"wall_s": [0-9.e+-]+', b'"wall_s": 0', (out / "summary.json").read_bytes())
    return {"csv": (out / "summary.csv").read_bytes(), "json": js}


@pytest.mark.slow
def test_evaluate_interrupted_and_resumed_writes_the_bytes_of_an_uninterrupted_run(tmp_path, monkeypatch, capsys):
    """4 jobs (nominal, shield on/off, 2 chunks of 2 episodes). Uninterrupted; then a worker killed on the first
    attempt of a job (run again) and Ctrl-C once 2 chunks are recorded; a torn line; --resume: the same
    summary.csv and summary.json, byte for byte (but the wall time)."""
    from evaluate import EvaluateConfig, main

    out = tmp_path / "eval"
    main(_evaluate_cfg(out))
    reference = _outputs(out)
    log_path = out / "evaluate.chunks.jsonl"
    assert len(log_path.read_text().splitlines()) == 5  # the header and 4 chunks
    (out / "summary.csv").unlink()
    (out / "summary.json").unlink()

    marker = tmp_path / "killed"
    monkeypatch.setitem(KILL, "marker", str(marker))
    monkeypatch.setitem(KILL, "job", lambda job: job.shield is False and job.seeds[0] == 100_000)
    monkeypatch.setattr(evaluation, "run_job", killing_run_job)
    record = ChunkLog.record

    def interrupted(self, k, task, result):  # Ctrl-C arrives once 2 chunks are recorded
        record(self, k, task, result)
        if self.kept() == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(ChunkLog, "record", interrupted)
    with pytest.raises(SystemExit) as stop:
        main(_evaluate_cfg(out))
    assert stop.value.code == 130 and not (out / "summary.csv").exists()
    assert marker.exists()  # a worker was killed (its job ran again)
    err = capsys.readouterr().err
    assert f"2 of 4 chunks are finished and kept in {log_path}" in err
    assert len(log_path.read_text().splitlines()) == 3
    command = err.split("resume with: ")[1].strip()
    args = shlex.split(command)
    assert args[:2] == ["python", "evaluate.py"] and args[-1] == "--resume"
    import tyro

    assert tyro.cli(EvaluateConfig, args=args[2:]) == _evaluate_cfg(out, resume=True)  # the exact command
    monkeypatch.setattr(ChunkLog, "record", record)
    with open(log_path, "ab") as fh:
        fh.write(b'{"chunk": 3, "tas')  # a torn last line
    main(_evaluate_cfg(out, resume=True))
    assert _outputs(out) == reference
    assert "resuming: 2 of 4 jobs read from" in capsys.readouterr().out
    # other settings: refused before any work, naming the setting
    with pytest.raises(ValueError, match="episodes: 4 in the log, 6 now"):
        main(EvaluateConfig(agents=("nominal",), episodes=6, workers=2, trajectories=1, out=out, resume=True))


# ----------------------------------------------------------------------------- the Monte-Carlo study
@pytest.mark.slow
def test_the_montecarlo_study_resumed_after_a_kill_writes_the_json_of_an_uninterrupted_run(tmp_path, monkeypatch,
                                                                                            capsys):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import safety_montecarlo

    args = ["--policies", "nominal", "--episodes", "6", "--chunk", "2", "--workers", "2", "--seed", "3"]
    ref_dir, out = tmp_path / "ref", tmp_path / "run"
    safety_montecarlo.main(args + ["--out", str(ref_dir)])
    reference = re.sub(rb'"wall_s": [0-9.e+-]+', b"", (ref_dir / "montecarlo.json").read_bytes())

    # the whole run killed after 2 chunks: only the log is left (kept to its first 3 lines)
    safety_montecarlo.main(args + ["--out", str(out)])
    log = out / "montecarlo.chunks.jsonl"
    lines = log.read_bytes().split(b"\n")
    assert len(lines) == 8  # the header, 6 chunks, the end
    log.write_bytes(b"\n".join(lines[:3]) + b"\n" + lines[3][:10])
    (out / "montecarlo.json").unlink()
    # and a worker killed on the resumed run's first attempt of an unshielded job: run again
    marker = tmp_path / "killed"
    monkeypatch.setitem(KILL, "marker", str(marker))
    monkeypatch.setitem(KILL, "job", lambda job: not job.shield)
    monkeypatch.setattr(evaluation, "run_job", killing_run_job)
    safety_montecarlo.main(args + ["--out", str(out), "--resume"])
    assert marker.exists()
    assert "resuming: 2 of 6 jobs read from" in capsys.readouterr().out
    assert re.sub(rb'"wall_s": [0-9.e+-]+', b"", (out / "montecarlo.json").read_bytes()) == reference
    with pytest.raises(SystemExit):
        safety_montecarlo.main(["--policies", "nominal", "--episodes", "8", "--chunk", "2", "--workers", "2",
                                "--seed", "3", "--out", str(out), "--resume"])
    assert "episodes: 6 in the log, 8 now" in capsys.readouterr().err


# ----------------------------------------------------------------------------- the falsification sweep
def test_the_falsification_sweep_resumed_runs_only_the_missing_cases_and_writes_the_same_json(tmp_path, monkeypatch,
                                                                                             capsys):
    from benchmarks import falsify
    from experiments.falsification import Case, run_case
    from slider_gym.config import SliderConfig

    base = SliderConfig(terminate_on_collision=False)
    cases = [(f"group {i % 2}", Case(f"case {i}", base, "greedy", "keepout", "boundary", 3, 15, seed=i))
             for i in range(3)]
    monkeypatch.setattr(falsify, "build_cases", lambda scale, seed: (list(cases), []))
    ran = []

    def counted(case):
        ran.append(case.name)
        return run_case(case)

    monkeypatch.setattr(falsify, "run_case", counted)
    falsify.main(["--out", str(tmp_path / "ref")])
    strip = lambda p: re.sub(rb'"wall_s": [0-9.e+-]+', b"", p.read_bytes())  # noqa: E731
    reference = strip(tmp_path / "ref" / "falsify.json")
    record = ChunkLog.record

    def interrupted(self, k, task, result):  # Ctrl-C once the first case is recorded
        record(self, k, task, result)
        raise KeyboardInterrupt

    monkeypatch.setattr(ChunkLog, "record", interrupted)
    ran.clear()
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as stop:
        falsify.main(["--out", str(out)])
    assert stop.value.code == 130 and ran == ["case 0"]
    assert "resume with: python benchmarks/falsify.py --out" in capsys.readouterr().err
    monkeypatch.setattr(ChunkLog, "record", record)
    ran.clear()
    falsify.main(["--out", str(out), "--resume"])
    assert ran == ["case 1", "case 2"] and strip(out / "falsify.json") == reference
    with pytest.raises(SystemExit):
        falsify.main(["--out", str(out), "--resume", "--scale", "0.5"])
    assert "scale: 1.0 in the log, 0.5 now" in capsys.readouterr().err


# ----------------------------------------------------------------------------- train.py --seeds
@pytest.mark.slow
def test_train_seeds_resumed_trains_only_the_missing_seed_and_gives_the_uninterrupted_models(tmp_path, monkeypatch,
                                                                                           capsys):
    import tyro
    from stable_baselines3 import PPO

    from train import TrainConfig, train_seeds

    base = dict(total_timesteps=512, n_envs=2, n_steps=128, batch_size=128, n_epochs=1, net_arch=(8,),
                eval_freq=512, eval_episodes=1, checkpoint_freq=512, seeds=(0, 1), workers=2)
    reference = train_seeds(TrainConfig(**base, out=tmp_path / "ref"))
    record = ChunkLog.record

    def interrupted(self, k, task, result):  # Ctrl-C once the first seed is recorded
        record(self, k, task, result)
        raise KeyboardInterrupt

    monkeypatch.setattr(ChunkLog, "record", interrupted)
    out = tmp_path / "run"
    cfg = TrainConfig(**base, out=out)
    with pytest.raises(SystemExit) as stop:
        train_seeds(cfg)
    assert stop.value.code == 130
    command = capsys.readouterr().err.split("resume with: ")[1].strip()
    assert tyro.cli(TrainConfig, args=shlex.split(command)[2:]) == TrainConfig(**base, out=out, resume=True)
    monkeypatch.setattr(ChunkLog, "record", record)
    (first,) = [decode(json.loads(line)["result"]) for line in (out / "seeds.chunks.jsonl").read_text().splitlines()[1:]]
    kept = Path(first["model"]).read_bytes()
    resumed = train_seeds(TrainConfig(**base, out=out, resume=True))
    assert "resuming: 1 of 2 seeds read from" in capsys.readouterr().out
    k = [str(out / f"seed_{s}") for s in (0, 1)].index(first["out"])
    assert Path(first["model"]).read_bytes() == kept and json.dumps(resumed[k]) == json.dumps(first)
    for s in (0, 1):
        a = PPO.load(tmp_path / "ref" / f"seed_{s}" / "ppo_shielded.zip", device="cpu").policy.state_dict()
        b = PPO.load(out / f"seed_{s}" / "ppo_shielded.zip", device="cpu").policy.state_dict()
        assert all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in a)
    def evals(results):  # the last evaluation's figures, but its wall time
        return json.dumps([{m: v for m, v in r["last_eval"].items() if m != "wall_s"} for r in results])

    assert evals(resumed) == evals(reference)
    with pytest.raises(ValueError, match="--resume continues a --seeds run"):
        TrainConfig(resume=True)

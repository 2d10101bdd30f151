"""evaluate.py, run in-process with small N, asserting on its JSON output."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from evaluate import EvaluateConfig, cli, main


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    main(EvaluateConfig(agents=("nominal", "random"), episodes=6, workers=1, out=out, trajectories=3))
    return out, json.loads((out / "summary.json").read_text())


def row(data, agent, shield):
    (r,) = [r for r in data["table"] if r["agent"] == agent and r["shield"] == shield]
    return r


@pytest.mark.slow
def test_shield_removes_the_nominal_controllers_violations(result):
    _, data = result
    on, off = row(data, "nominal", True), row(data, "nominal", False)
    assert on["violation_episode_rate"] == 0.0 and on["min_h1"] >= 0.0
    assert off["violation_episode_rate"] > 0.0 and off["min_h1"] < 0.0
    assert on["success_rate"] == 1.0


@pytest.mark.slow
def test_same_seeds_in_every_row(result):
    _, data = result
    seeds = {}
    for e in data["episodes"]:
        seeds.setdefault((e["agent"], e["shield"]), []).append(e["seed"])
    assert len({tuple(v) for v in seeds.values()}) == 1
    assert len(seeds) == 4


@pytest.mark.slow
def test_outputs_written(result):
    out, data = result
    for name in ("summary.csv", "summary.json", "rates.png", "trajectories.png"):
        assert (out / name).stat().st_size > 0
    keys = {"success_rate", "violation_episode_rate", "lock_lost_episode_rate", "min_h1", "violation_time_fraction",
            "median_time_to_dock", "mean_correction", "relaxed_solves", "fallback_solves", "stall_episode_rate",
            "off_table_episode_rate"}
    assert keys <= set(data["table"][0])


@pytest.mark.slow
def test_no_stall_and_no_exit_for_the_shielded_nominal_controller(result):
    _, data = result
    on = row(data, "nominal", True)
    assert on["stalled_episodes"] == 0 and on["off_table_episodes"] == 0
    assert all(e["longest_stall"] == 0.0 for e in data["episodes"] if e["agent"] == "nominal" and e["shield"])


@pytest.mark.parametrize("argv, message", [
    (["--agents", "nobody"], "unknown agent"),
    (["--episodes", "0"], "episodes must be > 0"),
    (["--agents", "ppo-shielded", "--models-dir", "/nonexistent"], "model file"),
])
def test_bad_input_names_the_value(argv, message, capsys):
    with pytest.raises(SystemExit):
        cli(argv)
    captured = capsys.readouterr()
    assert message in captured.err + captured.out


def _usage_text(capsys) -> str:
    """What was printed, with tyro's box and line breaks taken out."""
    captured = capsys.readouterr()
    return " ".join((captured.err + captured.out).replace("\u2502", " ").split())


def test_unwritable_output_folder(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    for sub in ("evaluate", "maps", "reproduce"):
        with pytest.raises(SystemExit):
            cli(([] if sub == "evaluate" else [sub]) + ["--out", str(blocker / "sub")])
        assert "not writable" in _usage_text(capsys)


@pytest.mark.parametrize("argv, message", [
    (["--seed", "-1"], "seed must be >= 0"),
    (["--out", ""], "names no folder"),
    (["--out", "."], "names no folder"),
    (["maps", "--out", ""], "names no folder"),
    (["reproduce", "--out", ""], "names no folder"),
    (["animate", "--seed", "-1"], "seed must be >= 0"),
    (["animate", "--out", ""], "names no file"),
    (["animate", "--out", "{tmp}"], "is a folder"),
    (["animate", "--out", "{tmp}/a.png"], "must end in .gif"),
    (["animate", "--out", "{tmp}/a"], "must end in .gif"),
])
def test_bad_paths_and_seeds_are_refused_before_any_work(argv, message, tmp_path, capsys, monkeypatch):
    """Each is a usage error at parsing: no episode runs, nothing is written."""
    import experiments.rollout

    def no_work(*args, **kwargs):
        raise AssertionError("work started before the input was checked")

    monkeypatch.setattr(experiments.rollout, "run_episode", no_work)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        cli([a.replace("{tmp}", str(tmp_path)) for a in argv])
    assert exc.value.code == 2  # tyro's usage error
    assert message in _usage_text(capsys)
    assert list(tmp_path.iterdir()) == []


def test_out_options_are_checked_in_the_configs(tmp_path):
    from evaluate import AnimateConfig, MapsConfig, ReproduceConfig

    for cls in (EvaluateConfig, MapsConfig, ReproduceConfig):
        cls(out=tmp_path / "new")  # a folder to create is fine
        with pytest.raises(ValueError, match="--out '.' names no folder"):
            cls(out=Path(""))
    AnimateConfig(agent="nominal", out=tmp_path / "a.gif")
    with pytest.raises(ValueError, match="is a folder"):
        AnimateConfig(agent="nominal", out=tmp_path)


@pytest.mark.slow
def test_the_realistic_preset_runs_the_table_under_its_declared_uncertainty_and_delay(tmp_path):
    """``--preset realistic``: the environment and the shield take ``slider_gym.config.REALISTIC`` (its one-period
    delay included), and the shielded nominal controller still docks without a violation, later than on the
    exact model (the estimate's allowance, the prediction's errors)."""
    from slider_gym.config import REALISTIC

    runs = {}
    for preset in ("paper", "realistic"):
        out = tmp_path / preset
        main(EvaluateConfig(agents=("nominal",), episodes=4, workers=1, out=out, trajectories=1, preset=preset))
        runs[preset] = json.loads((out / "summary.json").read_text())
    data = runs["realistic"]
    assert data["config"]["preset"] == "realistic"
    assert data["env_config"]["uncertainty"] == json.loads(json.dumps(REALISTIC.to_dict()))
    assert data["env_config"]["uncertainty"]["delay"] == 1
    on = row(data, "nominal", True)
    assert on["success_rate"] == 1.0 and on["violation_episode_rate"] == 0.0 and on["fallback_solves"] == 0
    assert row(data, "nominal", False)["violation_episode_rate"] > 0.0
    assert on["median_time_to_dock"] != row(runs["paper"], "nominal", True)["median_time_to_dock"]

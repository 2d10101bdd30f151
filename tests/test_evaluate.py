"""evaluate.py, run in-process with small N, asserting on its JSON output."""

from __future__ import annotations

import json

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


def test_unwritable_output_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(SystemExit, match="not writable"):
        cli(["--out", str(blocker / "sub"), "--episodes", "1"])

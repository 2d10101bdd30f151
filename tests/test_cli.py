"""The command lines: evaluate.py's subcommands, the defaults in --help, and the installed commands."""

from __future__ import annotations

import dataclasses
import os
import pathlib
import re
import shutil
import subprocess
import sys

import pytest

import evaluate
import train

ROOT = pathlib.Path(__file__).resolve().parent.parent
CONFIGS = {"compare": evaluate.EvaluateConfig, "reproduce": evaluate.ReproduceConfig, "maps": evaluate.MapsConfig,
           "animate": evaluate.AnimateConfig}


def help_text(cli, argv, capsys) -> str:
    """``cli(argv + ["--help"])``'s output, its box drawing removed and its whitespace collapsed."""
    with pytest.raises(SystemExit) as exit_:
        cli([*argv, "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    return " ".join(re.sub(r"[│╭╮╰╯─•]", " ", out).split())


@pytest.fixture
def parsed(monkeypatch):
    """evaluate.cli that returns the parsed config instead of running it."""
    for cls in CONFIGS.values():
        monkeypatch.setitem(evaluate.SUBCOMMANDS, cls, lambda cfg: cfg)
    return evaluate.cli


def test_the_comparison_is_the_default_subcommand(parsed):
    assert parsed([]) == evaluate.EvaluateConfig()
    assert parsed(["--episodes", "5", "--station", "moving"]) == evaluate.EvaluateConfig(episodes=5, station="moving")
    assert parsed(["compare", "--episodes", "5"]) == evaluate.EvaluateConfig(episodes=5)
    assert parsed(["maps", "--resolution", "3"]) == evaluate.MapsConfig(resolution=3)
    assert parsed(["animate", "--agent", "nominal", "--no-shield"]) == evaluate.AnimateConfig(agent="nominal",
                                                                                             shield=False)
    assert parsed(["reproduce"]) == evaluate.ReproduceConfig()


@pytest.mark.parametrize("argv", [["maps", "--episodes", "5"], ["--episodes", "5", "maps"]])
def test_a_comparison_option_is_refused_on_another_subcommand(parsed, argv, capsys):
    with pytest.raises(SystemExit) as exit_:
        parsed(argv)
    assert exit_.value.code != 0
    assert "--episodes" in capsys.readouterr().err


def test_the_top_level_help_lists_the_subcommands_and_the_comparisons_options(capsys):
    text = help_text(evaluate.cli, [], capsys)
    assert "(default: compare)" in text
    for name, cls in CONFIGS.items():
        assert f" {name} " in text and cls.__doc__.split()[0] in text, name
    for f in dataclasses.fields(evaluate.EvaluateConfig):
        assert "--" + f.name.replace("_", "-") in text, f.name


@pytest.mark.parametrize("cli, argv, cls", [(evaluate.cli, [name], cls) for name, cls in CONFIGS.items()]
                         + [(train.cli, [], train.TrainConfig)], ids=[*CONFIGS, "train"])
def test_every_option_shows_its_default(cli, argv, cls, capsys):
    text = help_text(cli, argv, capsys)
    options = [f.name for f in dataclasses.fields(cls)]
    shown = re.findall(r"\(default: ([^()]*(?:\([^()]*\)[^()]*)*)\)", text)
    assert len(shown) == len(options), (shown, options)
    assert all(d.strip() for d in shown), shown  # no "(default: )"
    assert "(default: None)" not in text


@pytest.mark.slow
def test_a_wheel_installs_the_commands(tmp_path):
    """From a built wheel (not the checkout): slider-dock-evaluate and slider-dock-train run from any folder."""
    src = tmp_path / "src"  # build from a copy, so the checkout gets no build/ folder
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", ".venv*", "build", "outputs", "runs", "tb",
                                                             "__pycache__", "*.egg-info", ".pytest_cache"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "-w", str(tmp_path / "dist"), str(src)], check=True)
    wheel, = (tmp_path / "dist").glob("slider_dock-*.whl")
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(site), str(wheel)],
                   check=True)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site), "COLUMNS": "200"}
    for command, words in (("slider-dock-evaluate", ("compare", "reproduce", "maps", "animate", "--episodes")),
                           ("slider-dock-train", ("--total-timesteps", "--no-shield"))):
        run = subprocess.run([str(site / "bin" / command), "--help"], cwd=elsewhere, env=env, capture_output=True,
                             text=True, timeout=120)
        assert run.returncode == 0, run.stderr[-3000:]
        assert f"usage: {command}" in run.stdout and all(w in run.stdout for w in words), run.stdout
    probe = subprocess.run([sys.executable, "-c", "import evaluate, train; print(evaluate.__file__, train.__file__)"],
                           cwd=elsewhere, env=env, capture_output=True, text=True, check=True)
    assert probe.stdout.split() == [str(site / "evaluate.py"), str(site / "train.py")]
    bad = subprocess.run([str(site / "bin" / "slider-dock-evaluate"), "--episodes", "0"], cwd=elsewhere, env=env,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "episodes must be > 0" in bad.stdout + bad.stderr


@pytest.mark.parametrize("field, value", [("seed", -1), ("seed", 2**32), ("out", pathlib.Path("")), ("out", pathlib.Path("."))])
def test_train_refuses_a_bad_seed_or_out_before_any_work(field, value):
    """train.py's config names the bad field at construction, before a model or an environment is built."""
    import train

    with pytest.raises(ValueError, match=f"{field}|--{field}"):
        train.TrainConfig(**{field: value})

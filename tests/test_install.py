"""A non-editable install carries the shipped models, and evaluate.py finds them from any folder."""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent


def test_non_editable_install_lists_the_ppo_rows(tmp_path):
    site = tmp_path / "site"
    src = tmp_path / "src"  # build from a copy, so the checkout gets no build/ folder
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", ".venv*", "build", "outputs", "runs", "tb",
                                                             "__pycache__", "*.egg-info", ".pytest_cache"))
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--target", str(site), str(src)], check=True)
    for name in ("ppo_shielded.zip", "ppo_shielded_vecnormalize.json", "ppo_unshielded.json"):
        assert (site / "agents" / "models" / name).is_file(), name
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    shutil.copy(ROOT / "evaluate.py", elsewhere)  # the script alone: its imports must come from the install
    env = {**os.environ, "PYTHONPATH": str(site)}
    probe = subprocess.run([sys.executable, "-c", "import agents, experiments.evaluation as e; "
                            "print(agents.__file__); print(e.available_agents())"],
                           cwd=elsewhere, env=env, capture_output=True, text=True, check=True)
    assert str(site) in probe.stdout and "'ppo-shielded', 'ppo-unshielded'" in probe.stdout
    run = subprocess.run([sys.executable, "evaluate.py", "--episodes", "1", "--workers", "1", "--trajectories", "1"],
                         cwd=elsewhere, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    rows = [line.split()[:2] for line in run.stdout.splitlines()]
    for agent in ("nominal", "random", "ppo-shielded", "ppo-unshielded"):
        assert [agent, "on"] in rows and [agent, "off"] in rows, run.stdout
    assert (elsewhere / "outputs" / "evaluate" / "summary.json").is_file()

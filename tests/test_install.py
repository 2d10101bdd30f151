"""A non-editable install carries the shipped models and certificates, and evaluate.py finds the models from any
folder."""

from __future__ import annotations

import pytest
import os
import pathlib
import shutil
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_non_editable_install_lists_the_ppo_rows(tmp_path):
    site = tmp_path / "site"
    src = tmp_path / "src"  # build from a copy, so the checkout gets no build/ folder
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", ".venv*", "build", "outputs", "runs", "tb",
                                                             "__pycache__", "*.egg-info", ".pytest_cache"))
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--target", str(site), str(src)], check=True)
    for name in ("ppo_shielded.zip", "ppo_shielded_vecnormalize.json", "ppo_unshielded.json"):
        assert (site / "agents" / "models" / name).is_file(), name
    for name in ("default.npz", "default-capture.npz", "realistic.npz", "realistic-capture.npz"):
        assert (site / "shields" / "certificates" / name).is_file(), name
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


def test_the_package_data_covers_every_shipped_model_file():
    """The fast half of the check above: every file in agents/models/ matches a package-data pattern."""
    import fnmatch
    import tomllib

    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert "agents.models" in setuptools["packages"]
    patterns = setuptools["package-data"]["agents.models"]
    files = [p.name for p in (ROOT / "agents" / "models").iterdir() if p.is_file() and p.suffix != ".py"]
    assert any(f.endswith(".zip") for f in files) and any(f.endswith("_vecnormalize.json") for f in files)
    assert not any(f.endswith(".pkl") for f in files)  # the shipped models load without unpickling
    unpackaged = [f for f in files if not any(fnmatch.fnmatch(f, pat) for pat in patterns)]
    assert not unpackaged


def test_the_package_data_covers_every_shipped_certificate():
    """Every file in shields/certificates/ matches a package-data pattern of its listed package."""
    import fnmatch
    import tomllib

    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert "shields.certificates" in setuptools["packages"]
    patterns = setuptools["package-data"]["shields.certificates"]
    files = [p.name for p in (ROOT / "shields" / "certificates").iterdir() if p.is_file() and p.suffix != ".py"]
    assert "default.npz" in files
    assert not [f for f in files if not any(fnmatch.fnmatch(f, pat) for pat in patterns)]

"""The house's layers: each package imports only from those below it.

    ground floor   slider_gym/               model and environment
    above it       shields/  and  agents/    side by side, neither imports the other
    above them     experiments/              rollout, metrics, evaluation, training, studies, figures
    on top         train.py, evaluate.py, benchmarks/

The test reads every import statement of every module (not only the ones that
run at import time), so a function-level import that climbs a floor is caught too.
"""

from __future__ import annotations

import ast
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("slider_gym", "shields", "agents", "experiments")
SCRIPTS = ("train", "evaluate", "benchmarks")
FORBIDDEN = {
    "slider_gym": {"shields", "agents", "experiments", *SCRIPTS},
    "shields": {"agents", "experiments", *SCRIPTS},
    "agents": {"shields", "experiments", *SCRIPTS},
    "experiments": set(SCRIPTS),
}


def imported_top_levels(path: pathlib.Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name.split(".")[0]) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module.split(".")[0]))
        elif isinstance(node, ast.ImportFrom) and node.level > 0:
            out.append((node.lineno, "<relative>"))
    return out


@pytest.mark.parametrize("package", PACKAGES)
def test_package_imports_only_from_the_floors_below(package):
    bad = []
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, package
    for path in files:
        for line, name in imported_top_levels(path):
            if name in FORBIDDEN[package] or name == "<relative>":
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not bad, "imports against the layers:\n" + "\n".join(bad)


def test_the_checker_sees_a_violation(tmp_path):
    """The rule above is not vacuous: a module importing upwards is reported."""
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from shields import Shield\n    import experiments.metrics\n")
    names = {n for _, n in imported_top_levels(f)}
    assert {"shields", "experiments"} <= names and names & FORBIDDEN["slider_gym"]


@pytest.mark.parametrize("module, absent", [
    ("slider_gym.config", ("shields", "agents", "experiments")),
    ("slider_gym", ("shields", "agents", "experiments")),
    ("shields", ("agents", "experiments")),
    ("agents", ("shields", "experiments")),
])
def test_importing_a_floor_loads_nothing_above_it(module, absent):
    code = (f"import sys, {module}\n"
            f"loaded = sorted({{m.split('.')[0] for m in sys.modules}} & set({absent!r}))\n"
            f"assert not loaded, loaded\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_experiments_holds_the_measurement_code_and_agents_holds_policies():
    assert {p.stem for p in (ROOT / "experiments").glob("*.py")} >= {
        "rollout", "metrics", "evaluation", "training", "studies", "figures"}
    agents = {p.stem for p in (ROOT / "agents").glob("*.py")}
    assert not agents & {"evaluation", "training", "studies", "rollout", "metrics", "figures"}
    assert not (ROOT / "shields" / "barriers.py").exists() and (ROOT / "slider_gym" / "barriers.py").exists()

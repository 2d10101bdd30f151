"""The documentation stays true: the site builds in strict mode, the README's and the getting-started
page's examples run, every figure shown names the command that makes it, every option and info key is
documented, and the code and the README carry no commit hashes, issue numbers or run narration."""

from __future__ import annotations

import dataclasses
import os
import pathlib
import re
import subprocess
import sys
import tomllib

import pytest
import yaml

ROOT = pathlib.Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
README = ROOT / "README.md"

# The code, the tests, the scripts and the README: what the scrub covers (the docs pages and the changelog
# may name revisions: the evidence and performance pages must).
SCRUBBED = sorted(
    [p for d in ("slider_gym", "shields", "agents", "experiments", "benchmarks", "tests") for p in (ROOT / d).rglob("*.py")]
    + [ROOT / "train.py", ROOT / "evaluate.py", README, ROOT / "pyproject.toml", ROOT / ".ci" / "run",
       *(ROOT / "hyperparams").glob("*.yml")])


def _python_blocks(path: pathlib.Path) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", path.read_text(), flags=re.S | re.M)


def _flat(text: str) -> str:
    """``text`` with every run of whitespace one space (a command may wrap across lines)."""
    return " ".join(text.split())


# ---------------------------------------------------------------------------- the site
@pytest.mark.slow
def test_the_site_builds_in_strict_mode(tmp_path):
    """Warnings are errors: a broken link or anchor, a missing page or image, a docstring mkdocstrings
    cannot render, or a module the API reference cannot import fails the build."""
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    run = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-5000:]
    assert (tmp_path / "site" / "index.html").is_file()
    for page in ("environment", "shield", "evidence", "errata", "changelog", "api/shields"):
        assert (tmp_path / "site" / page / "index.html").is_file(), page
    # the API reference rendered the docstrings, and the changelog page included CHANGELOG.md
    assert "Version History" in (tmp_path / "site" / "api" / "slider_gym" / "index.html").read_text()
    assert "0.1.0" in (tmp_path / "site" / "changelog" / "index.html").read_text()


def test_strict_mode_checks_every_internal_link():
    """mkdocs' link validation is set to warn on every kind of bad link, so that strict mode fails on it."""
    cfg = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    assert cfg["strict"] is True and cfg["docs_dir"] == "docs"
    links = cfg["validation"]["links"]
    assert {k: links.get(k) for k in ("not_found", "anchors", "absolute_links", "unrecognized_links")} == dict.fromkeys(
        ("not_found", "anchors", "absolute_links", "unrecognized_links"), "warn")
    handler = next(p["mkdocstrings"] for p in cfg["plugins"] if isinstance(p, dict) and "mkdocstrings" in p)
    assert handler["handlers"]["python"]["options"]["docstring_style"] == "numpy"
    assert "site/" in (ROOT / ".gitignore").read_text().split()


def test_every_page_is_in_the_nav():
    cfg = yaml.safe_load((ROOT / "mkdocs.yml").read_text())

    def pages(nav):
        for item in nav:
            for value in item.values():
                if isinstance(value, list):
                    yield from pages(value)
                else:
                    yield value

    listed = set(pages(cfg["nav"]))
    on_disk = {str(p.relative_to(DOCS)) for p in DOCS.rglob("*.md")}
    assert on_disk == listed


def test_the_api_reference_covers_every_module():
    """Every module of the four packages has a ``::: module`` entry in docs/api/."""
    entries = set(re.findall(r"^::: ([\w.]+)$", "\n".join(p.read_text() for p in (DOCS / "api").glob("*.md")), re.M))
    for package in ("slider_gym", "shields", "agents", "experiments"):
        modules = {package} | {f"{package}.{p.stem}" for p in (ROOT / package).glob("*.py") if p.stem != "__init__"}
        assert modules <= entries, sorted(modules - entries)


# ---------------------------------------------------------------------------- the README
def test_the_readme_is_short_and_states_the_two_set_up_commands():
    text = README.read_text()
    assert len(text.splitlines()) <= 200
    setup = re.search(r"## Set-up\n.*?```bash\n(.*?)```", text, re.S).group(1)
    commands = [line.split("#")[0].strip() for line in setup.splitlines() if line.strip()]
    assert commands == ['pip install -e ".[dev,ray,docs,clients]"', "pytest"]
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert commands[0] in ci and commands[1] in ci  # .ci/run runs exactly the README's commands
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert {"dev", "ray", "docs", "clients"} <= set(extras)
    # the shield example comes before the training example, near the top
    assert text.index("## Shield your own policy") < text.index("## Train a policy") < text.index("## The main job")
    assert text.index("ShieldWrapper(") < len(text) // 3


def test_the_readmes_links_point_at_files():
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", README.read_text()):
        if not re.match(r"\w+://", target):
            assert (ROOT / target).exists(), target


PY_BLOCKS = [(page, i) for page in ("README.md", "docs/getting-started.md")
             for i in range(len(_python_blocks(ROOT / page)))]


@pytest.mark.slow
@pytest.mark.parametrize("page, index", PY_BLOCKS)
def test_every_python_block_runs(page, index, tmp_path, monkeypatch, capsys):
    """Each Python block of the README and the getting-started page runs as written, from a fresh folder;
    the README's shield example prints what it says it prints."""
    code = _python_blocks(ROOT / page)[index]
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(ROOT))
    exec(compile(code, f"{page}, python block {index}", "exec"), {"__name__": "__main__"})
    out = capsys.readouterr().out
    if "min h1 = " in code:
        assert float(re.search(r"min h1 = (\S+)", out).group(1)) >= 0.0, out


def test_the_pages_have_python_blocks():
    assert len(_python_blocks(README)) >= 2 and len(_python_blocks(DOCS / "getting-started.md")) >= 2


# ---------------------------------------------------------------------------- figures
# Each figure the docs show: the command the page must name, the script that runs it, and what that
# script's source must contain for the command to write that file.
FIGURES = {
    "trajectories.png": ("python evaluate.py", "evaluate.py", 'out / "trajectories.png"'),
    "rates.png": ("python evaluate.py", "evaluate.py", 'out / "rates.png"'),
    "case1.png": ("python evaluate.py reproduce", "evaluate.py", 'out / f"case{case}.png"'),
    "case2.png": ("python evaluate.py reproduce", "evaluate.py", 'out / f"case{case}.png"'),
    "feasibility.png": ("python evaluate.py maps", "evaluate.py", 'out / "feasibility.png"'),
    "dock_time.png": ("python evaluate.py maps", "evaluate.py", '"dock_time.png"'),
    "dock_ppo-shielded.gif": ("python evaluate.py animate --agent ppo-shielded --out docs/figures/dock_ppo-shielded.gif",
                              "evaluate.py", "path = Path(cfg.out) if cfg.out is not None"),
    "dock_ppo-shielded_moving.gif": ("python evaluate.py animate --agent ppo-shielded --station moving --out "
                                     "docs/figures/dock_ppo-shielded_moving.gif", "evaluate.py",
                                     "path = Path(cfg.out) if cfg.out is not None"),
    "learning_curves.png": ("python train.py --presets", "train.py", 'Path(cfg.out) / "learning_curves.png"'),
    "beyond_bounds.png": ("python benchmarks/beyond_bounds.py", "benchmarks/beyond_bounds.py",
                          'args.out / "beyond_bounds.png"'),
}


def test_every_figure_shown_names_the_command_that_makes_it():
    shown = 0
    for page in [README, *DOCS.rglob("*.md")]:
        text = page.read_text()
        for target in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text):
            name = pathlib.PurePosixPath(target).name
            assert name in FIGURES, f"{page.name} shows {target}: name the command that makes it (and add it here)"
            command, script, writes = FIGURES[name]
            assert (page.parent / target).is_file(), f"{page.name}: {target} is missing"
            assert command in _flat(text), f"{page.name} shows {name} but does not name `{command}`"
            assert writes in (ROOT / script).read_text(), f"{script} no longer writes {name} as `{writes}`"
            shown += 1
    assert shown >= len(FIGURES)
    for path in (DOCS / "figures").glob("*"):
        if path.suffix in (".png", ".gif"):
            assert path.name in FIGURES, f"{path} is shipped but no page shows it"


# ---------------------------------------------------------------------------- the reference pages
def test_every_option_and_info_key_is_documented():
    from shields import BACKENDS
    from shields.qp import MODE_NAMES, STATUS_NAMES
    from shields.vector import SHIELD_KEYS
    from slider_gym.config import SliderConfig, Uncertainty
    from slider_gym.vector import STEP_INFO_KEYS

    env_page = (DOCS / "environment.md").read_text()
    for name in [f.name for f in dataclasses.fields(SliderConfig)] + [f.name for f in dataclasses.fields(Uncertainty)]:
        assert f"`{name}`" in env_page, f"docs/environment.md does not document the option {name}"
    for key in STEP_INFO_KEYS:
        assert f"`{key}`" in env_page, f"docs/environment.md does not document info[{key!r}]"
    shield_page = (DOCS / "shield.md").read_text()
    for word in (*SHIELD_KEYS, *STATUS_NAMES, *MODE_NAMES, *BACKENDS):
        assert f"`{word}`" in shield_page or f'`"{word}"`' in shield_page, f"docs/shield.md does not name {word}"


def test_the_changelog_moves_with_the_version():
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    releases = re.findall(r"^## \[(\d+\.\d+\.\d+)\] - (\d{4}-\d\d-\d\d|Unreleased)$", (ROOT / "CHANGELOG.md").read_text(), re.M)
    assert releases and releases[0][0] == version
    assert [r[0] for r in releases] == sorted((r[0] for r in releases), key=lambda v: tuple(map(int, v.split("."))),
                                              reverse=True)
    assert "CHANGELOG.md" in (DOCS / "changelog.md").read_text()


def test_errata_citations_point_at_existing_points():
    points = set(re.findall(r"^### (\d+)\. ", (DOCS / "errata.md").read_text(), re.M))
    cited = 0
    for path in SCRUBBED:
        text = _flat(path.read_text())
        assert "NOTES.md" not in text or path.name == "test_docs.py", f"{path} cites NOTES.md: cite docs/errata.md"
        for group in re.findall(r"docs/errata\.md(?:\s*\(|,)?\s*points?\s+([\d, and]+)", text):
            for n in re.findall(r"\d+", group):
                assert n in points, f"{path} cites docs/errata.md point {n}, which does not exist"
                cited += 1
    assert cited >= 10


# ---------------------------------------------------------------------------- the scrub
HEX = re.compile(r"(?<![\w.])[0-9a-f]{7,40}(?![\w])")
ISSUE = re.compile(r"\bissues?\s+\d+", re.I)
NARRATION = re.compile(r"\b(?:previous|earlier|last|next|this) (?:stop|session)\b|\bsession\b", re.I)


def _git(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)


def test_the_code_and_the_readme_carry_no_commit_hashes():
    """Hexadecimal tokens of 7 to 40 digits that name a commit of this repository (history belongs in the
    changelog, the evidence and performance pages, and commit messages)."""
    if _git("rev-parse", "--git-dir").returncode != 0:
        pytest.skip("not a git checkout: no commits to look tokens up in")
    tokens = {}
    for path in SCRUBBED:
        for m in HEX.finditer(path.read_text()):
            t = m.group(0)
            if re.search(r"[a-f]", t) and re.search(r"\d", t):
                tokens.setdefault(t, path)
    # one call for all tokens: each line of output says whether the token resolves to a commit
    query = "".join(f"{t}^{{commit}}\n" for t in tokens)
    out = subprocess.run(["git", "cat-file", "--batch-check"], cwd=ROOT, input=query, capture_output=True,
                         text=True).stdout.splitlines()
    hashes = [f"{t} in {tokens[t].relative_to(ROOT)}" for t, line in zip(tokens, out) if not line.endswith("missing")]
    assert not hashes


def test_the_scan_finds_a_commit_hash():
    """The hash scan works: the current revision's short hash is a token it flags."""
    if _git("rev-parse", "--git-dir").returncode != 0:
        pytest.skip("not a git checkout")
    short = _git("rev-parse", "--short=7", "HEAD").stdout.strip()
    assert HEX.fullmatch(short)
    line = subprocess.run(["git", "cat-file", "--batch-check"], cwd=ROOT, input=f"{short}^{{commit}}\n",
                          capture_output=True, text=True).stdout
    assert not line.strip().endswith("missing")


def test_the_code_and_the_readme_carry_no_issue_numbers_or_narration():
    found = []
    for path in SCRUBBED:
        if path.name == "test_docs.py":
            continue
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if ISSUE.search(line) or NARRATION.search(line):
                found.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    assert not found

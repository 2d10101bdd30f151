"""The QP package's structure: small modules, one ladder for both backends, kernels that cache.

- no module in ``shields/`` is over 700 lines;
- the cvxpy backend projects through :func:`shields.qp.ladder.ladder` (the function the compiled path
  inlines), and both backends take the same decisions (status, mode, memory, lock certificate, half-angle)
  on states that reach every rung: the hard QP and the relaxed one, the capture disk, the fallback;
- the compiled ladder is cached on disk: a second process loads it instead of compiling it.
"""

from __future__ import annotations

import ast
import collections
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from shields import Shield, qp
from slider_gym.config import SliderConfig

ROOT = pathlib.Path(__file__).resolve().parent.parent
MAX_LINES = 700
TIGHT_CLARABEL = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "max_iter": 500}


def _long_modules(root: pathlib.Path, limit: int) -> list[str]:
    return [f"{p.relative_to(root)}: {n} lines" for p in sorted((root / "shields").rglob("*.py"))
            if (n := len(p.read_text().splitlines())) > limit]


def test_no_module_in_shields_is_over_700_lines():
    assert (ROOT / "shields" / "qp" / "ladder.py").is_file()  # the QP is a package
    assert not _long_modules(ROOT, MAX_LINES)


def test_the_size_check_sees_a_long_module(tmp_path):
    (tmp_path / "shields").mkdir()
    (tmp_path / "shields" / "big.py").write_text("x = 1\n" * (MAX_LINES + 1))
    (tmp_path / "shields" / "small.py").write_text("x = 1\n" * MAX_LINES)
    assert _long_modules(tmp_path, MAX_LINES) == [f"shields{os.sep}big.py: {MAX_LINES + 1} lines"]


def _strata(cfg: SliderConfig, per_kind: int, seed: int):
    """States, actions and memories, ``per_kind`` of each (status, mode) the fast backend answers with:
    near the port (in and around the capture disk) and farther out, any heading, random memories."""
    rng = np.random.default_rng(seed)
    n = 600
    r = np.concatenate([rng.uniform(0.0, 2.5 * cfg.capture, n // 2), rng.uniform(0.05, 1.5, n - n // 2)])
    ang = rng.uniform(-np.pi, np.pi, n)
    states = np.column_stack([r * np.cos(ang), r * np.sin(ang), rng.uniform(-np.pi, np.pi, n),
                              rng.uniform(-0.2, 0.2, (n, 3))])
    ups = rng.uniform(-0.6, 0.6, (n, 3))
    mem = rng.integers(0, qp.MEM_ALL + 1, n)
    fast = Shield(cfg).project_batch(states, ups, theta_v="auto", memory=mem)
    picked, seen = [], collections.Counter()
    for i, kind in enumerate(zip(fast.status.tolist(), fast.mode.tolist())):
        if seen[kind] < per_kind:
            seen[kind] += 1
            picked.append(i)
    return states[picked], ups[picked], mem[picked], set(seen)


def test_both_backends_take_the_ladders_decisions(monkeypatch):
    cfg = SliderConfig()
    states, ups, mem, kinds = _strata(cfg, 6, 5)
    # every rung is reached: optimal and relaxed in the keep-out mode, optimal in the capture mode, the fallback
    assert {(qp.OPTIMAL, qp.KEEPOUT), (qp.RELAXED, qp.KEEPOUT), (qp.OPTIMAL, qp.CAPTURE)} <= kinds
    assert any(status == qp.FALLBACK for status, _ in kinds)
    calls = []
    ladder = qp.ladder

    def counted(*args):
        calls.append(args[-1])
        return ladder(*args)

    monkeypatch.setattr(qp, "ladder", counted)
    fast = Shield(cfg)
    ref = Shield(cfg, "cvxpy", solver_options=TIGHT_CLARABEL)
    for x, up, m in zip(states, ups, mem):
        f = fast.project(x, up, theta_v="auto", memory=int(m))
        c = ref.project(x, up, theta_v="auto", memory=int(m))
        assert (c.status, c.mode, c.memory, c.lock_certified, c.theta_v) == \
               (f.status, f.mode, f.memory, f.lock_certified, f.theta_v), (x, up, m)
        np.testing.assert_allclose(c.u, f.u, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(c.h, f.h)  # the rows are the same compiled functions'
        np.testing.assert_array_equal(c.b, f.b)
    # the cvxpy backend went through the ladder, once per projection, with its own solve of one QP
    assert len(calls) == len(states) and all(getattr(s, "__func__", None) is type(ref._cvx)._solve_mode
                                              for s in calls)


@pytest.mark.slow
def test_the_compiled_ladder_is_loaded_from_the_cache_by_a_second_process(tmp_path):
    """numba caches a kernel whose callee (the ladder) is inlined with the solve as an argument: a second
    process with the same cache directory loads project_one_work, and Shield's compiled entries, rather than
    compiling them."""
    code = ("import numpy as np\n"
            "from shields import Shield, qp\n"
            "from shields import margins\n"
            "x, up = np.array([2.0, 0.0, 3.14, 0, 0, 0]), np.zeros(3)\n"
            "res, act = np.empty(qp.N_RES), np.zeros(3, bool)\n"
            "sp = margins.shield_params(Shield().config)\n"
            "qp.project_one_work(x, margins.NO_PORT, up, qp.AUTO_LOCK, sp, 0, res, act, *qp.new_work())\n"
            "Shield().project(x, up)\n"
            "print(len(qp.project_one_work.stats.cache_hits), len(qp.project_record_copy.stats.cache_hits))\n")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    first = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                           check=True)
    second = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                            check=True)
    assert first.stdout.split() == ["0", "0"]  # a fresh cache: compiled
    # Shield's entries: project_record_copy for a float64 and a float32 action, both loaded
    assert second.stdout.split() == ["1", "2"], second.stdout + second.stderr


def test_no_function_in_the_qp_package_takes_more_than_12_parameters():
    wide = []
    for path in sorted((ROOT / "shields" / "qp").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef) and len(node.args.args) + len(node.args.kwonlyargs) > 12:
                wide.append(f"{path.name}: {node.name}")
    assert (ROOT / "shields" / "qp" / "ladder.py").is_file() and not wide, wide


def test_record_columns_are_fresh_copies_of_the_records_fields():
    """qp.record_columns (the vector shield's infos) gives the values numpy's copies of result_fields' views
    give, in arrays of their own; intervened is any component of u differing from u_policy."""
    rng = np.random.default_rng(3)
    res = rng.normal(size=(40, qp.N_RES))
    res[::3, qp.RESULT.u] = res[::3, qp.RESULT.u_policy]  # not intervened
    res[1::3, qp.RESULT.u] = res[1::3, qp.RESULT.u_policy]
    at = qp.RESULT.u.start + 2
    res[1::3, at] = np.nextafter(res[1::3, at], np.inf)  # one component differs, by one ulp
    res[:, qp.RESULT.lock_certified] = rng.integers(0, 2, 40)
    u, up, slack, h, b, tv, corr, cert, moved = qp.record_columns(res)
    f = qp.result_fields(res)
    for got, want in ((u, f.u), (up, f.u_policy), (slack, f.slack), (h, f.h), (b, f.b), (tv, f.theta_v),
                      (corr, f.correction)):
        assert got.flags.c_contiguous and not np.shares_memory(got, res)
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(cert, f.lock_certified > 0.5)
    np.testing.assert_array_equal(moved, (f.u != f.u_policy).any(axis=1))
    assert not moved[::3].any() and moved[1::3].all() and moved[2::3].all()

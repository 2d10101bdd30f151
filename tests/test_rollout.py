"""The measurement path: the stack builder, the per-period recorder, strict info reads, the metrics."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from agents import NominalController, RandomAgent
from experiments.metrics import (COLUMNS, MERGE_LEFT_OUT, SUMMARY_FIELDS, episode_metrics, format_table,
                                 merge_summaries, summarise, summary)
from experiments.rollout import PeriodRecorder, find_wrapper, make_agent_env, make_env, require, run_episode
from shields import ShieldWrapper


class DropKey(gym.Wrapper):
    """Deletes one info key, as a renamed key would look to a reader."""

    def __init__(self, env, key):
        super().__init__(env)
        self.key = key

    def step(self, action):
        obs, r, te, tr, info = self.env.step(action)
        del info[self.key]
        return obs, r, te, tr, info


@pytest.mark.parametrize("key, shielded", [("shield_status", True), ("shield_in_capture", True),
                                           ("shield_u_policy", True), ("collided", False), ("h", False)])
def test_a_missing_info_key_is_an_error_naming_it(key, shielded):
    env = gym.make("SliderDock-v0")
    if shielded:
        env = ShieldWrapper(env)
    env = PeriodRecorder(DropKey(env, key))
    env.reset(seed=0)
    with pytest.raises(KeyError, match=key):
        env.step(np.zeros(3))


def test_require_names_the_key_and_the_keys_present():
    with pytest.raises(KeyError, match=r"'b'.*\['a'\]"):
        require({"a": 1}, "b")


def test_stack_order_innermost_first():
    agent = NominalController()
    env = make_env(shield=True, observation_kind="state", action_kind="unit", hold=4, record=True)
    chain = []
    e = env
    while isinstance(e, gym.Wrapper):
        chain.append(type(e).__name__)
        e = e.env
    assert chain[:5] == ["RescaleAction", "RepeatActionCost", "ExactState", "PeriodRecorder", "ShieldWrapper"]
    assert find_wrapper(make_agent_env(agent), PeriodRecorder) is not None
    with pytest.raises(ValueError, match="shield_overrides"):
        make_env(shield=False, shield_overrides={"margin": 0.0})


def test_recorder_sees_every_period_under_repeat_action():
    env = make_env(shield=True, hold=5, record=True)
    agent = RandomAgent(seed=3)
    agent.hold = 5
    ep = run_episode(env, agent, seed=3, max_steps=50)
    assert ep.steps == 50 and ep.states.shape == (51, 6) and ep.time == 50 * 0.01
    blocks = ep.u_policy.reshape(10, 5, 3)
    assert np.all(blocks == blocks[:, :1, :])  # held for 5 periods
    assert not np.all(blocks[1:, 0] == blocks[:-1, 0])  # and changed between holds
    assert ep.status.shape == (50,) and set(ep.status) <= {"optimal", "relaxed", "fallback"}


def test_run_episode_needs_a_recorder():
    with pytest.raises(ValueError, match="PeriodRecorder"):
        run_episode(make_env(record=False), RandomAgent(seed=0))


def test_metrics_summary_counts_and_rates():
    env = make_agent_env(NominalController(), shield=False, terminate_on_collision=False)
    cfg = env.unwrapped.config
    rows = [{"agent": "nominal", "shield": False, **episode_metrics(run_episode(env, NominalController(), seed=s),
                                                                    cfg)} for s in range(3)]
    s = summary(rows)
    assert s["episodes"] == 3 and s["violating_episodes"] == sum(r["violating_steps"] > 0 for r in rows)
    assert s["violation_episode_rate"] == s["violating_episodes"] / 3
    assert s["steps"] == sum(r["steps"] for r in rows)
    assert s["median_time_to_dock"] == float(np.median([r["time_to_dock"] for r in rows if r["docked"]]))
    assert np.isnan(s["mean_correction"])  # no shield
    (grouped,) = summarise(rows)
    assert grouped.keys() == {"agent", "shield", *s} and grouped["agent"] == "nominal" and grouped["shield"] is False
    assert all(grouped[k] == v for k, v in s.items() if k != "mean_correction")
    text = format_table([grouped], ("agent", "shield", "success_rate", "min_h1"))
    assert text.splitlines()[0].split() == ["agent", "shield", "docked", "min", "h1"]
    with pytest.raises(ValueError, match="nope"):
        format_table([grouped], ("nope",))
    assert set(COLUMNS) >= {"success_rate", "violation_episode_rate", "min_h1"}


def _synthetic_rows(rng, n, shielded):
    rows = []
    for _ in range(n):
        docked = bool(rng.random() < 0.6)
        violating = int(rng.integers(0, 5)) if rng.random() < 0.2 else 0
        steps = int(rng.integers(10, 6000))
        rows.append({"min_h1": float(rng.normal(0.5, 1.0)), "violating_steps": violating, "steps": steps,
                     "lock_lost": bool(rng.random() < 0.1), "lock_lost_steps": int(rng.integers(0, 3)),
                     "docked": docked, "time_to_dock": steps * 0.01 if docked else float("nan"),
                     "mean_correction": float(rng.random()) if shielded else float("nan"),
                     "relaxed": int(rng.integers(0, 4)), "fallback": int(rng.integers(0, 2)),
                     "stalled": bool(rng.random() < 0.05), "longest_stall": float(rng.random()),
                     "off_table": bool(rng.random() < 0.05)})
    return rows


@pytest.mark.parametrize("shielded", [True, False])
def test_merged_summaries_are_the_summary_of_all_the_episodes(shielded):
    """A study run in parts (safety_montecarlo.py --first) reports the figure of the whole: counts, least h1,
    recomputed rates and bound, the episode-weighted mean correction; the median time to dock is left out."""
    rng = np.random.default_rng(7)
    rows = _synthetic_rows(rng, 400, shielded)
    whole = summary(rows)
    assert tuple(whole) == SUMMARY_FIELDS
    for cuts in ([1], [37, 380], [100, 101, 250, 399]):  # unequal parts: an unweighted mean would differ
        parts = [summary(p) for p in np.split(np.array(rows, dtype=object), cuts)]
        merged = merge_summaries(parts)
        assert set(merged) == set(SUMMARY_FIELDS) - set(MERGE_LEFT_OUT)
        for key, value in merged.items():
            if key == "mean_correction":
                assert (np.isnan(value) and np.isnan(whole[key])) if not shielded else value == pytest.approx(
                    whole[key], rel=1e-12), key
            else:
                assert value == whole[key], key
        assert merge_summaries([merge_summaries(parts[:1]), merge_summaries(parts[1:])]) == pytest.approx(
            merged, nan_ok=True)  # a merged summary merges again
    with pytest.raises(ValueError, match="steps"):
        merge_summaries([{k: v for k, v in whole.items() if k != "steps"}])
    with pytest.raises(ValueError, match="nope"):
        merge_summaries([{**whole, "nope": 1}])
    with pytest.raises(ValueError, match="at least one"):
        merge_summaries([])


def test_the_montecarlo_merge_script_reports_the_whole_study_and_refuses_overlaps(tmp_path, monkeypatch, capsys):
    """benchmarks/merge_montecarlo.py on runs of episodes [0, 150) and [150, 400): the study of all 400."""
    import json
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).parents[1] / "benchmarks"))
    import merge_montecarlo

    rng = np.random.default_rng(3)
    rows = {s: _synthetic_rows(rng, 400, s) for s in (True, False)}

    def run(name, first, n, unshielded, **extra):
        table = [{"agent": "random", "shield": True, **summary(rows[True][first:first + n])}]
        if unshielded:
            table.append({"agent": "random", "shield": False, **summary(rows[False][first:first + unshielded])})
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps({"margin": 1.0, "seed_root": 10_000, "first_episode": first, "episodes": n,
                                    "unshielded_episodes": unshielded, "revision": None, "wall_s": 1.0,
                                    "table": table, **extra}))
        return str(path)

    a, b = run("a", 0, 150, 20), run("b", 150, 250, 0)
    table = merge_montecarlo.main([a, b, "--out", str(tmp_path / "m")])
    on, off = table
    assert on["episode_ranges"] == [[0, 400]] and off["episode_ranges"] == [[0, 20]]
    whole = summary(rows[True])
    assert {k: on[k] for k in whole if k not in MERGE_LEFT_OUT} == pytest.approx(
        {k: v for k, v in whole.items() if k not in MERGE_LEFT_OUT}, rel=1e-12)
    assert off["episodes"] == 20 and off["violating_episodes"] == summary(rows[False][:20])["violating_episodes"]
    assert json.loads((tmp_path / "m" / "montecarlo.json").read_text())["table"][0]["episodes"] == 400
    capsys.readouterr()
    for other, message in ((run("c", 100, 150, 0), "overlap"),  # episodes [100, 150) are in both runs
                           (run("d", 150, 10, 0, margin=0.0), "differ in margin")):
        with pytest.raises(SystemExit):
            merge_montecarlo.main([a, other, "--out", str(tmp_path / "m")])
        assert message in capsys.readouterr().err


@pytest.mark.slow
def test_a_montecarlo_run_from_episode_f_runs_the_same_episodes_as_a_run_from_0(tmp_path, monkeypatch):
    """safety_montecarlo.py --first 1 --episodes 2: episodes 1 and 2 of the --episodes 3 run, row for row."""
    import json
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).parents[1] / "benchmarks"))
    import safety_montecarlo

    runs = {}
    for first, n in ((0, 3), (1, 2)):
        out = tmp_path / f"from{first}"
        safety_montecarlo.main(["--policies", "nominal", "--episodes", str(n), "--first", str(first),
                                "--unshielded-episodes", "0", "--workers", "1", "--details", "--out", str(out)])
        runs[first] = json.loads((out / "montecarlo.json").read_text())
    assert runs[1]["first_episode"] == 1 and runs[1]["episodes"] == 2
    assert runs[1]["episodes_detail"] == runs[0]["episodes_detail"][1:]
    assert len({r["seed"] for r in runs[0]["episodes_detail"]}) == 3


def _episodes_equal(a, b) -> None:
    for field in ("states", "ports", "h", "u_policy", "u_applied", "status", "lock_mode", "in_capture", "reward"):
        x, y = getattr(a, field), getattr(b, field)
        assert x.shape == y.shape and x.tobytes() == y.tobytes(), field
    for field in ("docked", "collided_any", "truncated", "time", "off_table"):
        assert getattr(a, field) == getattr(b, field), field


@pytest.mark.slow
@pytest.mark.parametrize("name, shield, config", [
    ("nominal", True, {}), ("nominal", False, {"station_motion": "circle"}), ("nominal", True, {"station_motion": "circle"}),
    ("random", True, {}), ("random", False, {}), ("adversarial", True, {}), ("adversarial", False, {}),
    ("ppo-shielded", True, {})])
def test_vector_episodes_are_the_single_env_episodes_bit_for_bit(name, shield, config):
    """run_vector_episodes (one vector env; batched actions: a shared agent's predict_rows, the seeded agents'
    batched predictors, the port-relative observation of many rows at once) records, episode by episode, what
    run_episode records in the single-env stack with the same seeds."""
    from experiments.evaluation import SEEDED_AGENTS, make_agent
    from experiments.rollout import run_vector_episodes
    from slider_gym.config import SliderConfig

    cfg = SliderConfig(terminate_on_collision=False, **config)
    seeds = [11, 12, 13, 14]
    def agents():
        return [make_agent(name, s, cfg) for s in seeds] if name in SEEDED_AGENTS else [make_agent(name, 0, cfg)] * 4
    vec = run_vector_episodes(agents(), seeds, shield=shield, max_steps=400, terminate_on_collision=False, **config)
    singles = agents()
    for agent, seed, ep in zip(singles, seeds, vec):
        env = make_agent_env(agent, shield=shield, terminate_on_collision=False, **config)
        _episodes_equal(ep, run_episode(env, agent, seed=seed, max_steps=400))
    assert len({ep.states[-1].tobytes() for ep in vec}) == 4  # the episodes differ: the comparison has teeth

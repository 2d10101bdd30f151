"""The falsification harness, CI-sized: the adversaries find nothing in the envelope, and do break the
unprotected designs (the full sweep is benchmarks/falsify.py)."""

from __future__ import annotations

import pytest

from benchmarks.falsify import DECLARED, build_cases
from experiments.falsification import Case, run_case
from slider_gym.config import SliderConfig, Uncertainty

BASE = SliderConfig(terminate_on_collision=False)
UNC = BASE.replace(uncertainty=DECLARED["all together"])

SAFE_CASES = {
    "default, greedy, keep-out": Case("d-g", BASE, "greedy", "keepout", "mixed", 30, 200, seed=1),
    "default, CEM, keep-out": Case("d-c", BASE, "cem", "keepout", "mixed", 6, 120, seed=2),
    "default, greedy, lock": Case("d-l", BASE, "greedy", "lock", "mixed", 15, 200, seed=3),
    "default, greedy, capture starts": Case("d-cap", BASE, "greedy", "keepout", "capture", 12, 200, seed=4),
    "k=20 c=40 u_max=1, greedy": Case("agg", BASE.replace(k=20.0, c=40.0, u_max=1.0), "greedy", "keepout", "mixed",
                                      15, 200, seed=5),
    "dt=0.05 k=5, greedy": Case("slow", BASE.replace(dt=0.05, k=5.0), "greedy", "keepout", "mixed", 12, 60, seed=6),
    "declared uncertainty, plant hi, force+noise, greedy": Case("u-g", UNC, "greedy", "keepout", "mixed", 15, 200,
                                                                 plant="hi", adversarial=("force", "noise"), seed=7),
    "declared uncertainty, plant lo, noise, CEM": Case("u-c", UNC, "cem", "keepout", "mixed", 6, 100, plant="lo",
                                                       adversarial=("noise",), seed=8),
    "actions x 1e16": Case("s16", BASE, "greedy", "keepout", "mixed", 9, 150, scale=1e16, seed=9),
    "actions x 1e300, declared uncertainty": Case("s300", UNC, "greedy", "keepout", "mixed", 9, 150, scale=1e300,
                                                  plant="hi", adversarial=("force", "noise"), seed=10),
    "moving station, random path at 0.2 m/s, greedy": Case("m-r", BASE.replace(station_motion="random",
                                                                                station_speed=0.2),
                                                           "greedy", "keepout", "mixed", 12, 200, seed=12),
    "adversarial port, declared uncertainty, greedy": Case("m-a", UNC.replace(station_motion="circle",
                                                                              station_speed=0.01), "greedy",
                                                           "keepout", "mixed", 12, 200, port="adversarial",
                                                           plant="hi", adversarial=("force", "noise"), seed=13),
    "adversarial port, CEM": Case("m-c", BASE.replace(station_motion="circle"), "cem", "keepout", "mixed", 6, 100,
                                  port="adversarial", seed=14),
}


@pytest.mark.parametrize("config", [BASE, BASE.replace(station_motion="circle", station_speed=0.2),
                                    BASE.replace(integrator="rk4")], ids=["fixed", "circle", "rk4"])
def test_the_harness_plays_the_shielded_vector_envs_period(config):
    """A greedy episode of the harness, its actions replayed through ``ShieldedVectorEnv``: the same states,
    estimates and ports, bit for bit, every period (the harness steps through the product's period: the
    shield's projection, the plant, the port's motion), and the shield's status is the env's."""
    import gymnasium as gym

    from experiments.falsification import trace_episode
    from shields.vector import ShieldedVectorEnv

    case = Case("replay", config, "greedy", "keepout", "mixed", 3, 40, seed=21)
    trace = trace_episode(case, 1)
    env = ShieldedVectorEnv(gym.make_vec("SliderDock-v0", num_envs=1, config=config))
    env.reset(seed=0, options={"state": trace[0, :6]})
    base = env.env
    moved = 0.0
    for t in range(trace.shape[0] - 1):
        assert base.states[0].tobytes() == trace[t, :6].tobytes(), t
        assert base.estimates[0].tobytes() == trace[t, 6:12].tobytes(), t
        assert base.ports[0, :2].tobytes() == trace[t, 16:18].tobytes(), t
        _, _, terminated, truncated, info = env.step(trace[t, [14, 15, 18]][None])
        assert not (terminated[0] or truncated[0])
        assert info["shield_status"][0] == trace[t, 12], t
        moved = max(moved, abs(trace[t + 1, 0] - trace[t, 0]))
    assert moved > 1e-4  # the adversary moved the Slider: the replay compared something


FAST_CASES = ("default, CEM, keep-out", "dt=0.05 k=5, greedy")  # the rest take several seconds each


@pytest.mark.parametrize("name", [n if n in FAST_CASES else pytest.param(n, marks=pytest.mark.slow)
                                  for n in sorted(SAFE_CASES)])
def test_no_in_envelope_violation(name):
    r = run_case(SAFE_CASES[name])
    assert r["in_envelope"] == r["episodes"]  # the starts are in the envelope: the check covers them all
    assert r["violating_episodes"] == 0 and r["min_h1"] >= 0.0, r
    assert r["nonfinite_episodes"] == 0 and r["fallback_steps"] == 0, r
    if r["objective"] == "lock" or SAFE_CASES[name].config.uncertainty.exact:
        assert r["lock_lost_episodes"] == 0, r
    assert r["steps"] > 0.5 * r["episodes"] * SAFE_CASES[name].steps


@pytest.mark.slow
@pytest.mark.parametrize("case", [
    Case("paper's plain QP", BASE.replace(margin=0.0), "greedy", "keepout", "boundary", 12, 200, seed=11),
    Case("undeclared 0.3 N push", BASE.replace(uncertainty=Uncertainty(force=0.3)), "greedy", "keepout", "mixed", 30,
         300, adversarial=("force",), shield_config=BASE, seed=5002),
    Case("fixed-port shield, adversarial moving port", BASE.replace(station_motion="circle"), "greedy", "keepout",
         "mixed", 12, 200, port="adversarial", port_told=False, seed=5003),
], ids=lambda c: c.name)
def test_the_same_adversary_breaks_the_unprotected_designs(case):
    r = run_case(case)
    assert r["violating_episodes_all"] > 0 and r["min_h1_all"] < 0.0, r


@pytest.mark.slow
def test_the_sweep_covers_what_it_says():
    cases, rejected = build_cases(scale=0.01)
    groups = {g for g, _ in cases}
    assert {"configs: greedy, keep-out", "configs: CEM, keep-out", "configs: greedy, lock",
            "uncertainty: greedy, keep-out", "action scales", "moving station: greedy, keep-out",
            "moving station: CEM, keep-out", "controls (must violate)"} <= groups
    assert any(c.port == "adversarial" for g, c in cases if g.startswith("moving station"))
    assert any(not c.port_told for g, c in cases if g == "controls (must violate)")
    accepted = {c.name for g, c in cases if g == "configs: greedy, keep-out"}
    # the exact integration simulates every gain of the sweep faithfully, so a config is rejected only where the
    # shield's derived margin leaves no feasible action (the c = 40, dt = 0.05 configs that RK4's 10 substeps
    # could not follow are accepted or rejected by the shield alone)
    # 30 of the 72 grid configs are certified: 39 before the grid sampled the box's corners on the boundary and
    # the funnel's axis (tests/test_margins.py, HOLES), 36 before it sampled the velocity set the lagged plant
    # keeps (shields.envelope.velocity_set) instead of the box
    assert len(accepted) + len(rejected) >= 72 and len(accepted) >= 30
    assert not any("substeps" in r["reason"] for r in rejected)
    assert max(c.scale for _, c in cases) >= 1e300
    assert {c.starts for _, c in cases} >= {"mixed", "boundary"}
    assert all("needs" in r["reason"] or "no velocity set" in r["reason"] for r in rejected)


@pytest.mark.slow
def test_sweeps_with_another_seed_merge_into_one_table(tmp_path):
    """``--seed`` gives the same cases other seeds; ``--merge`` of two sweeps sums their episodes and
    violations per group, counts each case once, and refuses sweeps of the same seed or other cases."""
    import json

    from benchmarks import falsify

    a, _ = build_cases(scale=0.01)
    b, _ = build_cases(scale=0.01, sweep_seed=1)
    assert [(g, c.name, c.episodes) for g, c in a] == [(g, c.name, c.episodes) for g, c in b]
    assert all(cb.seed == ca.seed + falsify.SEED_STRIDE for (_, ca), (_, cb) in zip(a, b))

    def result(group, case, episodes, viol, min_h1):
        return {"group": group, "case": case, "episodes": episodes, "in_envelope": episodes, "min_h1": min_h1,
                "min_h1_all": min_h1, "violating_episodes": viol, "violating_episodes_all": viol,
                "lock_envelope": episodes, "lock_lost_episodes": 0, "fallback_steps": 0, "relaxed_steps": 1}

    runs = []
    for seed, (h, v) in enumerate(((1e-6, 0), (-1e-3, 2))):
        run = {"wall_s": 10.0, "scale": 0.01, "seeds": [seed], "rejected": [],
               "cases": [result("configs: greedy, keep-out", "k=1", 3, v, h),
                         result("controls (must violate)", "margin=0", 3, 1, -0.1)]}
        path = tmp_path / f"s{seed}.json"
        path.write_text(json.dumps(run))
        runs.append(path)
    merged = falsify.main(["--merge", *map(str, runs), "--out", str(tmp_path / "m")])
    row = {r["group"]: r for r in merged["table"]}["configs: greedy, keep-out"]
    assert (row["cases"], row["episodes"], row["violating_episodes"], row["min_h1"]) == (1, 6, 2, -1e-3)
    assert json.loads((tmp_path / "m" / "falsify.json").read_text())["seeds"] == [0, 1]
    with pytest.raises(SystemExit):
        falsify.main(["--merge", str(runs[0]), str(runs[0]), "--out", str(tmp_path / "m2")])


# ----------------------------------------------------------------------------- falsify.py --config
def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(("text", "says"), [
    ('{"dt": 0.01, "mystery_gain": 3}', "mystery_gain"),
    ('{"uncertainty": {"force": 0.1, "forse": 2}}', "forse"),
    ('{"dt": -1}', "dt"),
    ('{"margin": 0}', "margin=0"),
    ('{"dt": 0.05}', "config rejected"),  # k = 1 at dt = 0.05: the derived margin leaves no feasible action
    ('[1, 2]', "mapping"),
    ('{"dt": 0.01,', "not valid JSON"),
])
def test_a_bad_config_file_is_refused_before_any_work(tmp_path, capsys, text, says):
    from benchmarks import falsify

    out = tmp_path / "out"
    with pytest.raises(SystemExit) as stop:
        falsify.main(["--config", str(_write(tmp_path, "mine.json", text)), "--scale", "0.01", "--out", str(out)])
    assert stop.value.code == 2
    assert says in capsys.readouterr().err
    assert not out.exists()  # nothing was run, nothing written


def test_the_config_cases_follow_the_config():
    from benchmarks.falsify import config_cases

    plain = config_cases(SliderConfig(), 0.01)
    groups = {g for g, _ in plain}
    assert groups == {"config: greedy, keep-out", "config: CEM, keep-out", "config: greedy, lock", "action scales",
                      "controls (must violate)"}
    assert max(c.scale for _, c in plain) >= 1e300 and {c.adversary for _, c in plain} == {"greedy", "cem"}
    controls = [c for g, c in plain if g.startswith("controls")]
    assert {c.config.margin for c in controls} >= {0.0} and all(c.shield_config in (None, SliderConfig())
                                                                for c in controls)
    assert all(c.steps == 300 for _, c in plain)  # 3 s at dt = 0.01

    moving = SliderConfig(station_motion="circle", station_speed=0.01, uncertainty=DECLARED["all together"])
    cases = config_cases(moving, 0.01)
    groups = {g for g, _ in cases}
    assert {"uncertainty: greedy, keep-out", "uncertainty: CEM, keep-out", "moving station: greedy, keep-out",
            "moving station: CEM, keep-out"} <= groups
    assert {c.plant for g, c in cases if g.startswith("uncertainty")} == {"lo", "hi", "random"}
    assert {c.adversarial for g, c in cases if g.startswith("uncertainty")} == {(), ("force",), ("noise",),
                                                                               ("force", "noise")}
    assert any(c.port == "adversarial" for g, c in cases if g.startswith("moving station"))
    assert any(not c.port_told for g, c in cases if g.startswith("controls"))
    assert all(c.config.station_motion == "circle" for g, c in cases if not g.startswith("controls"))
    # the shield of the model-mismatch controls believes the declared config, the plant is outside it
    mismatch = [c for g, c in cases if c.shield_config is not None]
    assert len(mismatch) == 2 and all(c.shield_config == moving and c.config != moving for c in mismatch)
    # sizes and seeds: --scale multiplies the episodes, --seed shifts every seed
    assert sum(c.episodes for _, c in config_cases(SliderConfig(), 1.0)) > 5 * sum(c.episodes for _, c in plain)
    shifted = config_cases(SliderConfig(), 0.01, sweep_seed=2)
    from benchmarks.falsify import SEED_STRIDE
    assert [c.seed for _, c in shifted] == [c.seed + 2 * SEED_STRIDE for _, c in plain]


def _row(group, viol=0, lost=0, fallback=0, nonfinite=0, episodes=3, in_env=3):
    return {"group": group, "case": f"{group} case", "episodes": episodes, "in_envelope": in_env,
            "violating_episodes": viol, "violating_episodes_all": viol, "lock_envelope": in_env,
            "lock_lost_episodes": lost, "fallback_steps": fallback, "nonfinite_episodes": nonfinite}


def test_the_verdict():
    from benchmarks.falsify import verdict

    control = _row("controls (must violate)", viol=2)
    assert verdict([_row("config: greedy, keep-out"), control])[0] == "CERTIFIED"
    for bad in (dict(viol=1), dict(lost=1), dict(fallback=4), dict(nonfinite=1)):
        word, why = verdict([_row("config: greedy, keep-out", **bad), control])
        assert word == "COUNTEREXAMPLE" and "config: greedy, keep-out case" in why[0]
    word, why = verdict([_row("config: greedy, keep-out"), control, _row("controls (must violate)")])
    assert word == "INCONCLUSIVE" and "too weak" in why[0]
    assert verdict([_row("config: greedy, keep-out", in_env=0), control])[0] == "INCONCLUSIVE"
    # a counterexample is reported whatever the controls did
    assert verdict([_row("action scales", viol=1), _row("controls (must violate)")])[0] == "COUNTEREXAMPLE"


@pytest.mark.slow
def test_a_small_config_run_gives_its_verdict(tmp_path):
    """``falsify.py --config`` on the default Slider written as YAML, at a tiny scale: the adversaries find no
    in-envelope violation, the controls violate, and the verdict is in the output file."""
    import json

    from benchmarks import falsify

    path = _write(tmp_path, "mine.yaml", "dt: 0.01\nk: [1, 1, 1]\nuncertainty: {}\n")
    result = falsify.main(["--config", str(path), "--scale", "0.02", "--out", str(tmp_path / "out")])
    assert result["verdict"] == "CERTIFIED", result["verdict_reasons"]
    saved = json.loads((tmp_path / "out" / "falsify.json").read_text())
    assert saved["verdict"] == "CERTIFIED" and SliderConfig.from_dict(saved["config"]) == SliderConfig()
    controls = [r for r in saved["cases"] if r["group"].startswith("controls")]
    assert controls and all(r["violating_episodes_all"] > 0 for r in controls)

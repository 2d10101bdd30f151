"""The safe-RL methods of train.py: the penalties in the reward, the method presets, and a study run end to end
(every method's model exported, evaluated across seeds with the cost, the learning curves drawn)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import train
from experiments.training import InfoPenalty, make_native_train_env

INTO = np.array([0.0, -1.0, 0.0])  # [-1, 1]^3: full speed in -y (the starts lie on every side of the station)


def _rollout(venv, steps: int, seed: int = 3):
    venv.seed(seed)
    venv.reset()
    out = []
    for _ in range(steps):
        _, rewards, _, infos = venv.step(np.tile(INTO, (venv.num_envs, 1)))
        out.append((rewards.copy(), infos))
    return out


def test_the_cost_penalty_is_the_reward_minus_weight_times_the_cost():
    keys = ("is_success", "cost")
    plain = _rollout(make_native_train_env(False, 10, 4, info_keys=keys, terminate_on_collision=False), 120)
    charged = _rollout(InfoPenalty(make_native_train_env(False, 10, 4, info_keys=keys, terminate_on_collision=False),
                                   {"cost": 0.25}), 120)
    costs = np.array([[i["cost"] for i in infos] for _, infos in plain])
    assert costs.sum() > 0, "the episodes must enter the keep-out for the test to say anything"
    for (r0, infos0), (r1, infos1) in zip(plain, charged):
        c = np.array([i["cost"] for i in infos0])
        np.testing.assert_array_equal(c, [i["cost"] for i in infos1])
        np.testing.assert_allclose(r1, r0 - 0.25 * c, rtol=0, atol=1e-5)


def test_the_correction_penalty_charges_the_shields_correction():
    keys = ("is_success", "shield_correction")
    plain = _rollout(make_native_train_env(True, 10, 2, info_keys=keys), 60)
    charged = _rollout(InfoPenalty(make_native_train_env(True, 10, 2, info_keys=keys), {"shield_correction": 2.0}), 60)
    corr = np.array([[i["shield_correction"] for i in infos] for _, infos in plain])
    assert corr.max() > 0.1, "the shield must correct the action for the test to say anything"
    for (r0, infos0), (r1, _) in zip(plain, charged):
        np.testing.assert_allclose(r1, r0 - 2.0 * np.array([i["shield_correction"] for i in infos0]), atol=1e-5)


def test_a_penalty_on_a_key_the_infos_lack_is_an_error_naming_it():
    venv = InfoPenalty(make_native_train_env(False, 10, 1, info_keys=("is_success",)), {"cost": 1.0})
    venv.reset()
    with pytest.raises(KeyError, match="'cost'"):
        venv.step(np.zeros((1, 3)))
    with pytest.raises(ValueError, match="positive finite"):
        InfoPenalty(venv, {"cost": -1.0})


def test_the_presets_set_the_methods_and_flags_override_within_one():
    for name, settings in train.METHODS.items():
        cfg = train.parse(["--preset", name])
        assert cfg.method == name and cfg.preset == name
        assert all(getattr(cfg, k) == v for k, v in settings.items())
    cfg = train.parse(["--preset=penalty", "--cost-penalty", "0.3"])
    assert (cfg.method, cfg.cost_penalty, cfg.cmdp, cfg.shield) == ("penalty", 0.3, True, False)
    assert train.parse([]) == train.TrainConfig()


@pytest.mark.parametrize("args, kwargs, match", [
    (["--preset", "penalty", "--algo", "ppo-lagrangian"],
     {**train.METHODS["penalty"], "preset": "penalty", "algo": "ppo-lagrangian"}, "is a 'lagrangian' run"),
    (["--presets", "penalty"], {"presets": ("penalty",)}, "over --seeds"),
    (["--presets", "penalty", "--seeds", "0", "--cmdp"], {"presets": ("penalty",), "seeds": (0,), "cmdp": True},
     "got cmdp as well"),
    (["--cost-limit", "3"], {"cost_limit": 3.0}, "need --algo ppo-lagrangian"),
    (["--no-shield", "--correction-penalty", "1"], {"shield": False, "correction_penalty": 1.0}, "needs the shield"),
    (["--cost-penalty", "-1"], {"cost_penalty": -1.0}, "cost_penalty must be finite"),
])
def test_contradictory_method_flags_are_refused_by_name(args, kwargs, match):
    with pytest.raises(SystemExit):  # tyro prints the config's error and exits
        train.parse(args)
    with pytest.raises(ValueError, match=match):
        train.TrainConfig(**kwargs)


@pytest.mark.slow
def test_a_study_trains_exports_and_evaluates_every_method(tmp_path):
    import evaluate

    out = tmp_path / "study"
    small = ["--total-timesteps", "1024", "--n-envs", "2", "--n-steps", "256", "--batch-size", "128", "--n-epochs", "1",
             "--net-arch", "16", "--eval-freq", "512", "--eval-episodes", "1", "--checkpoint-freq", "1024",
             "--workers", "2"]
    results = train.cli(["--presets", "lagrangian", "teacher", "--seeds", "0", "1", "--out", str(out), *small])
    assert len(results) == 4 and (out / "learning_curves.png").stat().st_size > 0
    for method in ("lagrangian", "teacher"):
        for seed in (0, 1):
            meta = json.loads((out / method / f"seed_{seed}" / f"ppo_{method}.json").read_text())
            assert meta["method"] == method and meta["config"]["seed"] == seed
            assert meta["env_config"]["terminate_on_collision"] is (method == "teacher")
    lag = json.loads((out / "lagrangian" / "seed_0" / "ppo_lagrangian.json").read_text())
    assert lag["lagrangian"] and all(r["lambda"] >= 0 for r in lag["lagrangian"])
    teacher = json.loads((out / "teacher" / "seed_0" / "ppo_teacher.json").read_text())["curve"][-1]
    assert "noshield_success_rate" in teacher and "cost_per_episode" in teacher
    folders = sorted(str(p) for p in out.glob("*/seed_*"))
    res = evaluate.cli(["--agents", "nominal", "--episodes", "2", "--workers", "1", "--out", str(tmp_path / "eval"),
                        "--seed-models", *folders])
    rows = {(r["agent"], r["shield"]): r for r in res["across_seeds"]}
    assert set(rows) == {(f"ppo-{m}", s) for m in ("lagrangian", "teacher") for s in (True, False)}
    assert all(r["seeds"] == 2 and np.isfinite(r["cost_per_episode"]) for r in rows.values())
    assert rows[("ppo-teacher", True)]["cost_per_episode"] == 0.0


def test_the_correction_ramp_moves_the_weight_from_start_to_end():
    from experiments.training import PenaltyRamp

    penalty = InfoPenalty(make_native_train_env(True, 10, 1, info_keys=("is_success", "shield_correction")),
                          {"shield_correction": 0.3})
    ramp = PenaltyRamp(penalty, "shield_correction", 0.3, 1.0, 1000)
    assert [ramp.weight(t) for t in (0, 500, 1000, 5000)] == pytest.approx([0.3, 0.65, 1.0, 1.0])
    ramp.num_timesteps = 250  # as SB3's learn loop sets it before each step's callback
    ramp._on_step()
    assert penalty.weights["shield_correction"] == pytest.approx(0.475)
    with pytest.raises(ValueError, match="not 'cost'"):
        PenaltyRamp(penalty, "cost", 0.1, 1.0, 10)
    with pytest.raises(ValueError, match="correction_penalty_final"):
        train.TrainConfig(correction_penalty_final=1.0)

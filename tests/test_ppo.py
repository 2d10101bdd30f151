"""PPO: a smoke training run, save/reload, the shipped models, and clear errors for bad model files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from experiments.evaluation import MODELS_DIR, PPO_AGENTS, episode_metrics, make_agent
from agents.ppo import load_policy
from slider_gym.config import SliderConfig
from experiments.rollout import make_env, run_episode


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    from train import TrainConfig, main

    out = tmp_path_factory.mktemp("ppo")
    cfg = TrainConfig(total_timesteps=2048, n_envs=2, n_steps=256, batch_size=128, n_epochs=2, net_arch=(16,),
                      eval_freq=1024, eval_episodes=1, checkpoint_freq=1024, out=out, export=out / "exported",
                      progress_bar=False, verbose=0)
    return out, main(cfg)


def test_smoke_training_writes_everything(smoke_run):
    out, summary = smoke_run
    for name in ("final_model.zip", "final_model.json", "config.json", "curve.json", "learning_curve.png",
                 "vecnormalize.pkl", "exported.zip", "exported.json"):
        assert (out / name).stat().st_size > 0, name
    assert any((out / "checkpoints").iterdir())
    assert any((out / "tb").rglob("events.out.tfevents.*"))
    meta = json.loads((out / "exported.json").read_text())
    assert meta["config"]["seed"] == 0 and meta["config"]["shield"] is True and meta["revision"]
    assert len(meta["obs_normalization"]["mean"]) == 8
    assert [h["timesteps"] for h in meta["curve"]][-1] == summary["last_eval"]["timesteps"]


def test_reloaded_policy_predicts_the_same_actions(smoke_run):
    out, _ = smoke_run
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from experiments.training import agent_from_training, make_train_env

    trained = PPO.load(out / "final_model.zip", device="cpu")
    vn = VecNormalize.load(str(out / "vecnormalize.pkl"), DummyVecEnv([make_train_env(True, 10)]))
    live = agent_from_training(trained, vn, hold=10, u_max=(0.5, 0.5, 0.5))
    shipped = load_policy(out / "exported.zip")
    rng = np.random.default_rng(0)
    env = make_env()
    obs, _ = env.reset(seed=3)
    for _ in range(50):
        a1, a2 = live.policy_action(obs), shipped.policy_action(obs)
        np.testing.assert_array_equal(a1, a2)
        obs, *_ = env.step(rng.uniform(-0.5, 0.5, 3))


def test_agent_holds_its_action(smoke_run):
    out, _ = smoke_run
    agent = load_policy(out / "exported.zip")
    env = make_env()
    obs, _ = env.reset(seed=1)
    actions = []
    for t in range(25):
        u, _ = agent.predict(obs, episode_start=np.array([t == 0]))
        actions.append(u)
        obs, *_ = env.step(u)
    actions = np.array(actions)
    assert np.all(np.abs(actions) <= 0.5)
    for block in range(2):
        seg = actions[10 * block:10 * block + 10]
        assert np.all(seg == seg[0])


@pytest.mark.parametrize("name", sorted(PPO_AGENTS))
def test_shipped_model_runs_shielded_without_violation(name):
    cfg = SliderConfig()
    agent = make_agent(name, seed=0, config=cfg)
    env = make_env(shield=True, terminate_on_collision=False)
    for seed in range(3):
        m = episode_metrics(run_episode(env, agent, seed=777_000 + seed), env.unwrapped.config)
        assert m["violating_steps"] == 0 and m["min_h1"] >= 0.0
    meta = json.loads((MODELS_DIR / PPO_AGENTS[name]).with_suffix(".json").read_text())
    assert meta["command"].startswith("train.py") and meta["revision"] and "seed" in meta["config"]


def test_shielded_model_docks():
    agent = make_agent("ppo-shielded", seed=0, config=SliderConfig())
    env = make_env(shield=True)
    assert all(run_episode(env, agent, seed=778_000 + s).docked for s in range(3))


def test_missing_model_file_names_the_path(tmp_path):
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "nothing.zip")):
        load_policy(tmp_path / "nothing.zip")


def test_corrupt_model_file_names_the_path(tmp_path, smoke_run):
    out, _ = smoke_run
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"this is not a zip file")
    (tmp_path / "bad.json").write_text((out / "exported.json").read_text())
    with pytest.raises(ValueError, match="bad.zip"):
        load_policy(bad)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="bad.json"):
        load_policy(bad)


def test_train_config_rejects_bad_values():
    from train import TrainConfig, cli

    with pytest.raises(ValueError, match="total_timesteps"):
        TrainConfig(total_timesteps=0)
    with pytest.raises(SystemExit):
        cli(["--no-such-flag"])

"""PPO: a smoke training run, SB3's own normalisation at evaluation, the shipped models, clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agents import SHIPPED_MODELS, load_policy, load_shipped
from agents.ppo import model_files, models_dir
from experiments.evaluation import make_agent
from experiments.metrics import episode_metrics
from experiments.rollout import make_agent_env, make_env, run_episode
from slider_gym.config import SliderConfig


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    from train import TrainConfig, main

    out = tmp_path_factory.mktemp("ppo")
    # start_view="any" (not the default) so that the metadata must record what was used
    cfg = TrainConfig(total_timesteps=2048, n_envs=2, n_steps=256, batch_size=128, n_epochs=2, net_arch=(16,),
                      eval_freq=1024, eval_episodes=1, checkpoint_freq=1024, out=out, export=out / "exported",
                      start_view="any", progress_bar=False, verbose=0)
    return out, main(cfg)


@pytest.mark.slow
def test_smoke_training_writes_everything(smoke_run):
    out, summary = smoke_run
    for name in ("final_model.zip", "final_model.json", "final_model_vecnormalize.json", "config.json", "curve.json",
                 "learning_curve.png", "exported.zip", "exported.json", "exported_vecnormalize.json"):
        assert (out / name).stat().st_size > 0, name
    assert not list(out.glob("*_vecnormalize.pkl"))  # the exported model is in the form that loads without pickle
    assert any((out / "checkpoints").iterdir())
    stats = sorted((out / "checkpoints").glob("ppo_vecnormalize_*_steps.json"))  # each checkpoint's, pickle-free
    assert stats and all(p.with_suffix(".pkl").is_file() for p in stats)
    assert any((out / "tb").rglob("events.out.tfevents.*"))
    meta = json.loads((out / "exported.json").read_text())
    assert meta["config"]["seed"] == 0 and meta["config"]["shield"] is True and meta["revision"]
    assert [h["timesteps"] for h in meta["curve"]][-1] == summary["last_eval"]["timesteps"]


@pytest.mark.slow
def test_metadata_records_the_config_actually_used(smoke_run):
    out, _ = smoke_run
    meta = json.loads((out / "exported.json").read_text())
    assert meta["config"]["start_view"] == "any"
    assert meta["env_config"]["start_view"] == "any"
    assert SliderConfig.from_dict(meta["env_config"]) == SliderConfig(start_view="any")


def _vecnormalize_stack(files, seed):
    """The training stack as an SB3 vector env, under SB3's VecNormalize with the saved statistics."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.model_io import load_vecnormalize
    from experiments.training import make_train_env

    venv = load_vecnormalize(files["vecnormalize"], DummyVecEnv([make_train_env(True, 10)]))
    assert venv.training is False and venv.norm_reward is False
    venv.seed(seed)
    return venv


@pytest.mark.slow
@pytest.mark.parametrize("source", ["smoke", "shipped"])
def test_agent_acts_exactly_like_model_predict_on_the_vecnormalize_env(source, smoke_run):
    """PPOAgent (VecNormalize.normalize_obs + model.predict in the rollout stack) takes, bit for bit, the actions
    that model.predict takes on the VecNormalize-wrapped vector env; a wrong normalisation would break this."""
    from stable_baselines3 import PPO

    stem = smoke_run[0] / "exported" if source == "smoke" else models_dir() / SHIPPED_MODELS["ppo-shielded"]
    files = model_files(stem)
    model = PPO.load(files["zip"], device="cpu")
    venv = _vecnormalize_stack(files, seed=5)
    obs = venv.reset()
    reference = []
    for _ in range(30):
        action, _ = model.predict(obs, deterministic=True)
        reference.append(action[0])
        obs, _, done, _ = venv.step(action)
        assert not done[0]
    agent = load_policy(files["zip"])
    env = make_agent_env(agent, shield=True)
    ep = run_episode(env, agent, seed=5, max_steps=300)
    held = ep.u_policy[::10]  # the policy's action, rescaled to U by RescaleAction, once per hold of 10 periods
    np.testing.assert_array_equal(held, np.asarray(reference) * 0.5)
    assert np.all(ep.u_policy.reshape(30, 10, 3) == ep.u_policy[::10][:, None, :])


@pytest.mark.slow
def test_normalisation_is_vecnormalize_not_identity(smoke_run):
    agent = load_policy(smoke_run[0] / "exported.zip")
    obs, _ = make_env().reset(seed=2)
    norm = agent.normalize(obs)
    rms = agent.vec_normalize.obs_rms
    np.testing.assert_array_equal(norm, np.clip((obs - rms.mean) / np.sqrt(rms.var + 1e-8), -10, 10)
                                  .astype(np.float32))
    assert not np.allclose(norm, obs)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SHIPPED_MODELS))
def test_shipped_model_runs_shielded_without_violation(name):
    agent = make_agent(name, seed=0, config=SliderConfig())
    env = make_agent_env(agent, shield=True, terminate_on_collision=False)
    for seed in range(3):
        m = episode_metrics(run_episode(env, agent, seed=777_000 + seed), env.unwrapped.config)
        assert m["violating_steps"] == 0 and m["min_h1"] >= 0.0
    files = model_files(models_dir() / SHIPPED_MODELS[name])
    meta = json.loads(files["json"].read_text())
    assert meta["command"].startswith("train.py") and meta["revision"] and "seed" in meta["config"]
    assert files["vecnormalize"].is_file() and meta["config"]["normalize"] is True
    assert not files["vecnormalize_pkl"].exists()


@pytest.mark.slow
def test_shielded_model_docks():
    agent = load_shipped("ppo-shielded")
    env = make_agent_env(agent, shield=True)
    assert all(run_episode(env, agent, seed=778_000 + s).docked for s in range(3))


def test_plain_sb3_evaluate_policy_reads_is_success():
    """A plain-SB3 user: PPO.load, VecNormalize.load and evaluate_policy on the documented stack; the episodes
    end with info["is_success"], which is what SB3's and rl-zoo3's success rates read."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.model_io import load_vecnormalize
    from experiments.training import make_train_env

    files = model_files(models_dir() / SHIPPED_MODELS["ppo-shielded"])
    model = PPO.load(files["zip"], device="cpu")  # SB3's own loader reads the shipped zip as it is
    venv = load_vecnormalize(files["vecnormalize"], DummyVecEnv([make_train_env(True, 10)]))
    assert venv.training is False and venv.norm_reward is False
    venv.seed(778_000)
    successes = []

    def callback(local, _):
        if local["done"]:
            successes.append(local["info"]["is_success"])

    evaluate_policy(model, venv, n_eval_episodes=2, deterministic=True, callback=callback, warn=False)
    assert successes == [True, True]


def test_missing_model_file_names_the_path(tmp_path):
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "nothing.zip")):
        load_policy(tmp_path / "nothing.zip")


@pytest.mark.slow
def test_missing_vecnormalize_file_is_an_error_not_unnormalised(tmp_path, smoke_run):
    out, _ = smoke_run
    for suffix in (".zip", ".json"):
        (tmp_path / f"m{suffix}").write_bytes((out / f"exported{suffix}").read_bytes())
    with pytest.raises(FileNotFoundError, match="m_vecnormalize.json"):
        load_policy(tmp_path / "m.zip")


@pytest.mark.slow
def test_corrupt_model_files_name_the_path(tmp_path, smoke_run):
    out, _ = smoke_run
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"this is not a zip file")
    (tmp_path / "bad.json").write_text((out / "exported.json").read_text())
    (tmp_path / "bad_vecnormalize.json").write_bytes((out / "exported_vecnormalize.json").read_bytes())
    with pytest.raises(ValueError, match="bad.zip"):
        load_policy(bad)
    (tmp_path / "bad.zip").write_bytes((out / "exported.zip").read_bytes())
    (tmp_path / "bad_vecnormalize.json").write_text("{not json")
    with pytest.raises(ValueError, match="bad_vecnormalize.json"):
        load_policy(bad)
    (tmp_path / "bad_vecnormalize.json").write_bytes((out / "exported_vecnormalize.json").read_bytes())
    meta = json.loads((out / "exported.json").read_text())
    del meta["config"]["normalize"]
    (tmp_path / "bad.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="bad.json"):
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


def test_rl_zoo3_hyperparameters_match_train_py_defaults():
    """hyperparams/ppo.yml is train.py's configuration in rl-zoo3's format (it cannot drift unseen)."""
    import pathlib

    import yaml

    from train import TrainConfig

    spec = yaml.safe_load((pathlib.Path(__file__).resolve().parent.parent / "hyperparams" / "ppo.yml").read_text())
    hp = spec["SliderDock-v0"]
    d = TrainConfig()
    assert hp["env_wrapper"] == ["shields.ShieldWrapper",
                                 {"gymnasium.wrappers.RepeatAction": {"num_repeats": d.hold}},
                                 {"gymnasium.wrappers.RescaleAction": {"min_action": -1.0, "max_action": 1.0}}]
    for key in ("n_envs", "n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda", "clip_range", "ent_coef",
                "learning_rate"):
        assert hp[key] == getattr(d, key), key
    assert hp["n_timesteps"] == d.total_timesteps
    assert eval(hp["normalize"]) == {"norm_obs": True, "norm_reward": True, "gamma": d.gamma}  # noqa: S307
    assert eval(hp["policy_kwargs"]) == {"net_arch": list(d.net_arch), "log_std_init": d.log_std_init}  # noqa: S307


@pytest.mark.parametrize("name", ["ppo-shielded", "ppo-unshielded"])
def test_predict_rows_is_predict_row_by_row_bit_for_bit(name):
    """The vector rollouts' batched call (the network's operators on one row at a time) takes, bit for bit, the
    actions SB3's own predict takes on each row alone, on the shipped models, through the operator path."""
    agent = make_agent(name, 0, SliderConfig())
    assert agent._actor_layers(agent.model.policy) is not None  # the fast path is the one under test
    rng = np.random.default_rng(3)
    obs = (rng.normal(size=(256, agent.model.observation_space.shape[0])) * rng.choice([0.1, 1.0, 10.0], (256, 1)))
    rows = agent.predict_rows(obs.astype(np.float32))
    single = np.stack([agent.predict(o.astype(np.float32))[0] for o in obs])
    assert rows.dtype == single.dtype and np.array_equal(rows, single)
    assert np.ptp(rows, axis=0).min() > 0.1  # the actions vary: the comparison is not between constants

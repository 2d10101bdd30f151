"""The field's own tools on SliderDock-v0, run for real as their documentation shows, on small budgets.

Each test skips only when its client is not installed (the ``[clients]`` extra; CI installs it):
rl-zoo3 (train and enjoy as subprocesses), TorchRL (GymEnv, GymWrapper, check_env_specs), the
CleanRL-style example on ``make_vec`` with Gymnasium's vector wrappers, skrl with rendering on,
Tianshou's procedural API, and plain SB3's ``evaluate_policy`` as the README shows it.
"""

from __future__ import annotations

import importlib.util
import os
import pathlib
import re
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

import slider_gym  # noqa: F401  (registers SliderDock-v0)

ROOT = pathlib.Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.slow


def client_env() -> dict:
    """The environment of a client's subprocess: this checkout's packages first, one thread per process."""
    path = os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])
    return {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


# --- rl-zoo3 ------------------------------------------------------------------------------------------------

def test_rl_zoo3_trains_and_enjoys_with_env_kwargs_and_subproc(tmp_path):
    """The README's commands on hyperparams/ppo.yml (shield, hold, rescale, VecNormalize), with a budget of one
    PPO update: ``--vec-env subproc``, a shield option (``margin``) and a station option through
    ``--env-kwargs``; training logs ``success_rate`` (SB3's Monitor reads ``is_success``) and enjoy reports
    a success rate."""
    # not imported here: importing rl_zoo3 replaces gymnasium's TimeLimit process-wide (rl_zoo3.gym_patches),
    # which would change every later test's stack in this worker; rl-zoo3 runs in subprocesses only
    if importlib.util.find_spec("rl_zoo3") is None:
        pytest.skip("rl_zoo3 is not installed (the clients extra)")
    yaml = pytest.importorskip("yaml")
    conf = yaml.safe_load((ROOT / "hyperparams" / "ppo.yml").read_text())
    conf["SliderDock-v0"].update(n_envs=2, n_steps=64, batch_size=64, n_epochs=2, n_timesteps=128)
    (tmp_path / "ppo.yml").write_text(yaml.safe_dump(conf))
    # max_episode_steps goes to gymnasium.make: 200 control periods (20 policy steps), so that episodes end
    env_kwargs = ["margin:2.0", "station_motion:'constant'", "max_episode_steps:200"]
    common = ["--algo", "ppo", "--env", "SliderDock-v0", "--gym-packages", "slider_gym"]
    train = subprocess.run([sys.executable, "-m", "rl_zoo3.train", *common, "--conf-file", "ppo.yml",
                            "--log-folder", "logs", "--vec-env", "subproc", "--seed", "0", "--eval-freq", "-1",
                            "--env-kwargs", *env_kwargs], cwd=tmp_path, env=client_env(), capture_output=True,
                           text=True, timeout=600)
    assert train.returncode == 0, train.stderr[-3000:]
    assert re.search(r"success_rate\s*\|\s*[0-9.]+", train.stdout), train.stdout[-3000:]
    run = tmp_path / "logs" / "ppo" / "SliderDock-v0_1"
    assert (run / "SliderDock-v0.zip").is_file() and (run / "SliderDock-v0" / "vecnormalize.pkl").is_file()
    args = yaml.load((run / "SliderDock-v0" / "args.yml").read_text(), Loader=yaml.UnsafeLoader)  # as rl-zoo3 reads it
    assert dict(args)["env_kwargs"] == {"margin": 2.0, "station_motion": "constant", "max_episode_steps": 200}
    monitors = sorted(run.glob("*.monitor.csv"))
    assert len(monitors) == 2  # one Monitor per subprocess env
    lengths = [int(line.split(",")[1]) for m in monitors for line in m.read_text().splitlines()[2:]]
    assert lengths and max(lengths) <= 200  # the Monitor is on the plant: episode lengths in control periods

    enjoy = subprocess.run([sys.executable, "-m", "rl_zoo3.enjoy", *common, "-f", "logs", "--no-render", "-n", "60",
                            "--deterministic"], cwd=tmp_path, env=client_env(), capture_output=True, text=True,
                           timeout=600)
    assert enjoy.returncode == 0, enjoy.stderr[-3000:]
    assert re.search(r"Success rate: [0-9.]+%", enjoy.stdout), enjoy.stdout[-3000:]
    assert "Episode Length 20" in enjoy.stdout  # enjoy counts policy steps: 200 periods / hold 10


# --- TorchRL ------------------------------------------------------------------------------------------------

def _torchrl_envs():
    from torchrl.envs import GymEnv, GymWrapper

    from shields.vector import ShieldedVectorEnv

    return {
        "GymEnv": lambda: GymEnv("SliderDock-v0"),
        "single": lambda: GymWrapper(gym.make("SliderDock-v0")),
        # SameStep: TorchRL reads the autoreset's final observation from the infos, so it reads every info key
        "vector": lambda: GymWrapper(gym.make_vec("SliderDock-v0", num_envs=3, autoreset_mode="SameStep")),
        "shielded vector": lambda: GymWrapper(ShieldedVectorEnv(
            gym.make_vec("SliderDock-v0", num_envs=3, autoreset_mode="SameStep"))),
    }


@pytest.mark.parametrize("name", ["GymEnv", "single", "vector", "shielded vector"])
def test_torchrl_check_env_specs_and_rollout(name):
    pytest.importorskip("torchrl")
    from torchrl.envs.utils import check_env_specs

    env = _torchrl_envs()[name]()
    try:
        check_env_specs(env, seed=0)
        td = env.rollout(25, break_when_any_done=False)
    finally:
        env.close()
    batch = () if name in ("GymEnv", "single") else (3,)
    assert td.batch_size == (*batch, 25)
    assert td["next", "observation"].shape == (*batch, 25, 8)
    assert np.isfinite(td["next", "reward"].numpy()).all()
    if batch:  # the infos come through, as tensors
        keys = {k if isinstance(k, str) else k[-1] for k in td["next"].keys(True, True)}
        assert "is_success" in keys, sorted(keys)


# --- CleanRL-style script -----------------------------------------------------------------------------------

def _load_example(name: str):
    """examples/<name>.py as a module (examples/ is not a package)."""
    if f"examples_{name}" not in sys.modules:
        spec = importlib.util.spec_from_file_location(f"examples_{name}", ROOT / "examples" / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # dataclasses resolve the module's annotations through sys.modules
        spec.loader.exec_module(module)
    return sys.modules[f"examples_{name}"]


@pytest.mark.parametrize("shield", [True, False], ids=["shield", "no-shield"])
def test_cleanrl_style_ppo_on_make_vec(shield):
    pytest.importorskip("torch")
    example = _load_example("cleanrl_ppo_continuous")
    args = example.Args(total_timesteps=256, num_envs=2, num_steps=64, num_minibatches=2, update_epochs=2,
                        max_episode_steps=200, shield=shield)
    before = [p.detach().clone() for p in example.Agent(8, 3).parameters()]
    out = example.main(args)
    assert out["global_step"] == 256
    # 200 periods = 20 policy steps per episode: every env finishes several, and RecordEpisodeStatistics counts them
    assert out["episodes"] >= 2 * (128 // 20) and all(np.isfinite(out["returns"]))
    assert 0.0 <= out["success_rate"] <= 1.0
    assert all(np.isfinite(v) for v in out["losses"].values())
    after = list(out["agent"].parameters())
    assert any(not np.allclose(a.detach().numpy(), b.numpy()) for a, b in zip(after, before))


def test_cleanrl_style_example_rejects_a_bad_budget():
    example = _load_example("cleanrl_ppo_continuous")
    with pytest.raises(ValueError, match="num_minibatches"):
        example.Args(num_envs=3, num_steps=5, num_minibatches=2)


# --- skrl ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["sync", "shielded native"])
def test_skrl_ppo_with_rendering_on(kind, tmp_path, monkeypatch):
    """skrl's stock gymnasium PPO example with render_mode="rgb_array" and the trainer not headless: skrl
    renders every step through ``env.call("render")``, on the example's ``vectorization_mode="sync"`` and on
    the native vector env under the shield."""
    pytest.importorskip("skrl")
    import torch
    import torch.nn as nn
    from skrl.agents.torch.ppo import PPO, PPO_CFG
    from skrl.envs.wrappers.torch import wrap_env
    from skrl.memories.torch import RandomMemory
    from skrl.models.torch import DeterministicMixin, GaussianMixin, Model
    from skrl.trainers.torch import SequentialTrainer

    class Policy(GaussianMixin, Model):
        def __init__(self, observation_space, state_space, action_space, device):
            Model.__init__(self, observation_space=observation_space, state_space=state_space,
                           action_space=action_space, device=device)
            GaussianMixin.__init__(self, clip_actions=True)
            self.net = nn.Sequential(nn.Linear(self.num_observations, 32), nn.Tanh(),
                                     nn.Linear(32, self.num_actions), nn.Tanh())
            self.log_std_parameter = nn.Parameter(torch.full((self.num_actions,), -1.0))

        def compute(self, inputs, role):
            return 0.5 * self.net(inputs["observations"]), {"log_std": self.log_std_parameter}

    class Value(DeterministicMixin, Model):
        def __init__(self, observation_space, state_space, action_space, device):
            Model.__init__(self, observation_space=observation_space, state_space=state_space,
                           action_space=action_space, device=device)
            DeterministicMixin.__init__(self)
            self.net = nn.Sequential(nn.Linear(self.num_observations, 32), nn.Tanh(), nn.Linear(32, 1))

        def compute(self, inputs, role):
            return self.net(inputs["observations"]), {}

    if kind == "sync":
        venv = gym.make_vec("SliderDock-v0", num_envs=2, vectorization_mode="sync", render_mode="rgb_array",
                            wrappers=[lambda e: gym.wrappers.RepeatAction(e, 10)])
    else:
        from shields.vector import ShieldedVectorEnv

        venv = ShieldedVectorEnv(gym.make_vec("SliderDock-v0", num_envs=2, hold=10, render_mode="rgb_array"))
    frames = []
    call = venv.call

    def recording_call(name, *a, **k):
        out = call(name, *a, **k)
        if name == "render":
            frames.append(out)
        return out

    monkeypatch.setattr(venv, "call", recording_call)
    env = wrap_env(venv)
    assert env.num_envs == 2
    memory = RandomMemory(memory_size=32, num_envs=env.num_envs, device=env.device)
    models = {"policy": Policy(env.observation_space, env.state_space, env.action_space, env.device),
              "value": Value(env.observation_space, env.state_space, env.action_space, env.device)}
    cfg = PPO_CFG()
    cfg.rollouts = 32
    cfg.learning_epochs = 2
    cfg.mini_batches = 2
    cfg.experiment.write_interval = 0
    cfg.experiment.checkpoint_interval = 0
    cfg.experiment.directory = str(tmp_path / "skrl")
    agent = PPO(models=models, memory=memory, cfg=cfg, observation_space=env.observation_space,
                state_space=env.state_space, action_space=env.action_space, device=env.device)
    before = [p.detach().clone() for p in models["policy"].parameters()]
    trainer = SequentialTrainer(cfg={"timesteps": 64, "headless": False, "disable_progressbar": True}, env=env,
                                agents=agent)
    trainer.train()
    env.close()
    assert len(frames) == 64 and all(len(frame) == 2 for frame in frames)  # every step, a frame per env
    shapes = {np.shape(f) for frame in frames for f in frame}
    assert len(shapes) == 1 and next(iter(shapes))[-1] == 3, shapes  # RGB frames
    assert frames[0][0].dtype == np.uint8 and frames[-1][0].std() > 0
    assert any(not torch.equal(a, b) for a, b in zip(models["policy"].parameters(), before))  # it updated


# --- Tianshou -----------------------------------------------------------------------------------------------

def test_tianshou_ppo_procedural_api():
    """Tianshou's procedural PPO (its test/continuous/test_ppo.py's structure) for a few hundred steps."""
    pytest.importorskip("tianshou")
    import torch
    from torch.distributions import Independent, Normal
    from tianshou.algorithm import PPO
    from tianshou.algorithm.modelfree.reinforce import ProbabilisticActorPolicy
    from tianshou.algorithm.optim import AdamOptimizerFactory
    from tianshou.data import Collector, CollectStats, VectorReplayBuffer
    from tianshou.env import DummyVectorEnv
    from tianshou.trainer import OnPolicyTrainerParams
    from tianshou.utils.net.common import Net
    from tianshou.utils.net.continuous import ContinuousActorProbabilistic, ContinuousCritic

    from experiments.training import make_train_env

    def make():
        return gym.wrappers.TimeLimit(make_train_env(shield=True, hold=10)(), max_episode_steps=20)

    train_envs = DummyVectorEnv([make for _ in range(2)])
    test_envs = DummyVectorEnv([make for _ in range(2)])
    train_envs.seed(0)
    test_envs.seed(100)
    torch.manual_seed(0)
    env = make()
    actor = ContinuousActorProbabilistic(preprocess_net=Net(state_shape=(8,), hidden_sizes=[32]), action_shape=(3,),
                                         unbounded=True)
    critic = ContinuousCritic(preprocess_net=Net(state_shape=(8,), hidden_sizes=[32]))

    def dist(loc_scale):
        loc, scale = loc_scale
        return Independent(Normal(loc, scale), 1)

    # the stack's actions are already in [-1, 1] (RescaleAction): clip the Gaussian's samples, no scaling
    policy = ProbabilisticActorPolicy(actor=actor, dist_fn=dist, action_space=env.action_space, action_scaling=False,
                                      action_bound_method="clip")
    algorithm = PPO(policy=policy, critic=critic, optim=AdamOptimizerFactory(lr=3e-4), gamma=0.995)
    train_collector = Collector[CollectStats](algorithm, train_envs, VectorReplayBuffer(256, len(train_envs)))
    test_collector = Collector[CollectStats](algorithm, test_envs)
    before = [p.detach().clone() for p in actor.parameters()]
    result = algorithm.run_training(OnPolicyTrainerParams(
        training_collector=train_collector, test_collector=test_collector, max_epochs=1, epoch_num_steps=160,
        update_step_num_repetitions=1, test_step_num_episodes=2, batch_size=64, collection_step_num_env_steps=80,
        test_in_training=False))
    train_envs.close()
    test_envs.close()
    assert result.train_step >= 160  # env steps collected in the epoch
    assert np.isfinite(result.best_reward)
    assert any(not torch.equal(a, b) for a, b in zip(actor.parameters(), before))


# --- plain Stable-Baselines3 --------------------------------------------------------------------------------

def test_sb3_evaluate_policy_readme_snippet_without_warnings():
    """The README's plain-SB3 snippet, with every warning an error: make_vec_env wraps each env in SB3's
    Monitor, so evaluate_policy does not warn; the shipped model docks."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        from stable_baselines3.common.env_util import make_vec_env
        from stable_baselines3.common.evaluation import evaluate_policy

        from agents.model_io import load_ppo_zip, load_vecnormalize  # SB3's PPO and VecNormalize, no unpickling
        from agents.ppo import model_files, models_dir
        from experiments.training import make_train_env  # SliderDock-v0 -> ShieldWrapper -> RepeatAction(10) -> RescaleAction

        files = model_files(models_dir() / "ppo_shielded")
        model, _ = load_ppo_zip(files["zip"])
        venv = load_vecnormalize(files["vecnormalize"], make_vec_env(make_train_env(shield=True, hold=10),
                                                                     n_envs=1, seed=0))
        docked = []
        mean_return, std_return = evaluate_policy(
            model, venv, n_eval_episodes=3,
            callback=lambda local, _: local["done"] and docked.append(local["info"]["is_success"]))
        print(sum(docked) / len(docked))
    assert venv.training is False and venv.norm_reward is False  # the shipped statistics are set for evaluation
    assert docked == [True, True, True] and np.isfinite(mean_return)

"""The SB3 adapter (experiments.sb3_vec_env.SB3VecEnv) and training on the native vector environment.

The reference is SB3's own DummyVecEnv of the single-env training stack
(experiments.training.make_train_env): with the same seeds and actions the adapter must give
the same observations, rewards, dones and infos, with ``terminal_observation`` and
``TimeLimit.truncated`` where SB3 puts them; and PPO trained through it must learn, bit for bit,
the model PPO learns through DummyVecEnv.
"""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from experiments.rollout import make_vector_env
from experiments.sb3_vec_env import SB3VecEnv
from experiments.training import make_train_env

N, HOLD, LIMIT = 3, 10, 205  # a 205-period limit: truncation inside a held action (after 5 of its 10 periods)


def _equal(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and bool(np.all((a == b) | ((a != a) & (b != b))))
    return a == b


@pytest.mark.slow
@pytest.mark.parametrize("shield", [True, False], ids=["shielded", "plain"])
def test_adapter_steps_as_dummy_vec_env_with_terminal_observation_and_timelimit_truncated(shield):
    native = SB3VecEnv(make_vector_env(N, shield=shield, action_kind="unit", hold=HOLD, autoreset_mode="SameStep",
                                       max_episode_steps=LIMIT, terminate_on_collision=False))
    dummy = DummyVecEnv([make_train_env(shield, HOLD, max_episode_steps=LIMIT, terminate_on_collision=False)] * N)
    for venv in (native, dummy):
        venv.seed(7)
    np.testing.assert_array_equal(native.reset(), dummy.reset())
    assert [set(i) for i in native.reset_infos] == [set(i) for i in dummy.reset_infos]
    rng = np.random.default_rng(0)
    truncations = 0
    for t in range(45):
        actions = rng.uniform(-1, 1, (N, 3)).astype(np.float32)
        obs, rew, done, infos = native.step(actions)
        obs_d, rew_d, done_d, infos_d = dummy.step(actions)
        np.testing.assert_array_equal(obs, obs_d)
        assert rew.dtype == rew_d.dtype == np.float32 and np.array_equal(rew, rew_d)
        np.testing.assert_array_equal(done, done_d)
        for i in range(N):
            assert set(infos[i]) == set(infos_d[i]), (t, i, set(infos[i]) ^ set(infos_d[i]))
            for k in infos[i]:
                assert _equal(infos[i][k], infos_d[i][k]), (t, i, k, infos[i][k], infos_d[i][k])
                # the single environment's types too: Python scalars, arrays (not NumPy scalars)
                assert type(infos[i][k]) is type(infos_d[i][k]), (t, i, k, infos[i][k], infos_d[i][k])
            assert infos[i]["TimeLimit.truncated"] is infos_d[i]["TimeLimit.truncated"]
            if done[i]:
                # the ended episode's last observation and info; the new one's in reset_infos
                np.testing.assert_array_equal(infos[i]["terminal_observation"], infos_d[i]["terminal_observation"])
                assert infos[i]["time"] == LIMIT * 0.01 and infos[i]["TimeLimit.truncated"] is True
                assert native.reset_infos[i]["time"] == 0.0 and dummy.reset_infos[i]["time"] == 0.0
                truncations += 1
            else:
                assert "terminal_observation" not in infos[i]
    assert truncations == 2 * N  # 45 actions = 450 periods: two time limits per env


def test_info_keys_hand_on_those_keys_of_every_info_and_refuse_a_misspelt_one():
    """With ``info_keys`` each per-environment info (step, final and reset) is the full one restricted to
    those keys and SB3's own; everything else the same step for step."""
    make = lambda: make_vector_env(N, shield=True, action_kind="unit", hold=HOLD, autoreset_mode="SameStep",  # noqa: E731
                                   max_episode_steps=LIMIT, terminate_on_collision=False)
    keys = ("is_success", "shield_u", "state")
    full, lean = SB3VecEnv(make()), SB3VecEnv(make(), info_keys=keys)
    for venv in (full, lean):
        venv.seed(7)
    np.testing.assert_array_equal(full.reset(), lean.reset())
    own = {"terminal_observation", "TimeLimit.truncated"}
    assert all(set(i) == set(keys) for i in lean.reset_infos)  # the reset info has every key a step has
    rng = np.random.default_rng(1)
    dones = 0
    for t in range(45):
        actions = rng.uniform(-1, 1, (N, 3)).astype(np.float32)
        (obs, rew, done, infos), (obs_l, rew_l, done_l, infos_l) = full.step(actions), lean.step(actions)
        np.testing.assert_array_equal(obs, obs_l)
        assert np.array_equal(rew, rew_l) and np.array_equal(done, done_l)
        for i in range(N):
            assert set(infos_l[i]) == (set(keys) | own) & set(infos[i]), (t, i)
            assert all(_equal(infos_l[i][k], infos[i][k]) for k in infos_l[i]), (t, i)
            assert set(lean.reset_infos[i]) == set(keys) & set(full.reset_infos[i])
        dones += int(done.sum())
    assert dones == 2 * N
    with pytest.raises(KeyError, match="is_sucess"):
        bad = SB3VecEnv(make(), info_keys=("is_sucess",))
        bad.reset()
        bad.step(np.zeros((N, 3), np.float32))
    with pytest.raises(ValueError, match="string"):
        SB3VecEnv(make(), info_keys="is_success")


def test_adapter_needs_same_step_autoreset():
    with pytest.raises(ValueError, match="SameStep"):
        SB3VecEnv(make_vector_env(2, autoreset_mode="NextStep"))


@pytest.mark.slow
def test_ppo_through_the_adapter_learns_what_it_learns_through_dummy_vec_env(tmp_path):
    """A 2048-step smoke training run (shield, hold 10, [-1, 1]^3 onto U, VecNormalize) on the native vector
    env through SB3VecEnv, and the same through DummyVecEnv: the same model, bit for bit."""
    from stable_baselines3 import PPO

    from train import TrainConfig, main

    params = {}
    for vec_env in ("native", "dummy"):
        cfg = TrainConfig(total_timesteps=2048, n_envs=2, n_steps=256, batch_size=128, n_epochs=2, net_arch=(16,),
                          eval_freq=10**6, eval_episodes=1, checkpoint_freq=10**6, out=tmp_path / vec_env,
                          progress_bar=False, verbose=0, vec_env=vec_env)
        summary = main(cfg)
        model = PPO.load(summary["model"], device="cpu")
        assert model.num_timesteps == 2048
        params[vec_env] = [p.detach().numpy().copy() for p in model.policy.parameters()]
    assert all(a.tobytes() == b.tobytes() for a, b in zip(params["native"], params["dummy"]))

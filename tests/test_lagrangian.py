"""PPO-Lagrangian (experiments.lagrangian): the cost's GAE is SB3's, the multiplier follows the cost against the
limit, the method trades reward for cost, and the model it saves is a plain PPO that the safe loader reads."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.env_util import make_vec_env

from agents.model_io import load_ppo_zip
from experiments.lagrangian import PPOLagrangian, combine, gae, standardize


def test_gae_is_sb3s_rollout_buffer():
    rng = np.random.default_rng(0)
    t, n = 37, 4
    buf = RolloutBuffer(t, gym.spaces.Box(-1, 1, (2,)), gym.spaces.Box(-1, 1, (1,)), n_envs=n, gamma=0.97,
                        gae_lambda=0.9)
    rewards = rng.normal(size=(t, n)).astype(np.float32)
    values = rng.normal(size=(t, n)).astype(np.float32)
    starts = rng.random((t, n)) < 0.1
    for k in range(t):
        buf.add(np.zeros((n, 2)), np.zeros((n, 1)), rewards[k], starts[k], th.as_tensor(values[k]), th.zeros(n))
    last, dones = rng.normal(size=n).astype(np.float32), np.array([True, False, True, False])
    buf.compute_returns_and_advantage(th.as_tensor(last), dones)
    adv, ret = gae(rewards, values, starts, last, dones, 0.97, 0.9)
    np.testing.assert_allclose(adv, buf.advantages, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(ret, buf.returns, rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="gae needs"):
        gae(rewards[:, :2], values, starts, last, dones, 0.97, 0.9)


def test_standardize():
    x = np.arange(10.0)
    s = standardize(x)
    assert abs(s.mean()) < 1e-12 and abs(s.std() - 1) < 1e-6


class CostlyBandit(gym.Env):
    """One state; the action a in [-1, 1] earns a reward of ``a`` and costs ``max(a, 0)``; 20-step episodes.
    Unconstrained, the best policy plays a = 1 (reward 20, cost 20 per episode); under a cost limit of 0 it
    plays a <= 0."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {"cost": 0.0}

    def step(self, action):
        self.t += 1
        a = float(np.clip(action[0], -1, 1))
        return np.zeros(1, np.float32), a, False, self.t >= 20, {"cost": max(a, 0.0)}


def _bandit(**kwargs):
    venv = make_vec_env(CostlyBandit, n_envs=4, seed=0)
    return PPOLagrangian("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=4, learning_rate=3e-3, seed=0,
                         device="cpu", policy_kwargs={"net_arch": [16]}, **kwargs)


def test_the_multiplier_rises_above_the_limit_and_the_policy_gives_up_reward_for_cost():
    model = _bandit(cost_limit=0.0, lagrangian_lr=0.1)
    model.learn(12_000)
    lams = [lam for _, lam, _ in model.history]
    costs = [jc for _, _, jc in model.history if jc == jc]
    assert lams[0] < lams[len(lams) // 2], "the multiplier grows while the episodes cost more than the limit"
    assert max(costs) > 10 and costs[-1] < 0.2 * max(costs), f"the episode cost went {costs[0]}, {max(costs)}, {costs[-1]}"
    # the same PPO without the cost (lambda fixed at 0: its step size is tiny) keeps the costly reward
    free = _bandit(cost_limit=0.0, lagrangian_init=0.0, lagrangian_lr=1e-12)
    free.learn(12_000)
    free_costs = [jc for _, _, jc in free.history if jc == jc]
    assert free_costs[-1] > 15, f"unconstrained PPO should play a > 0, its episode cost is {free_costs[-1]}"


def test_the_multiplier_falls_below_the_limit():
    model = _bandit(cost_limit=25.0, lagrangian_init=1.0, lagrangian_lr=0.1)  # every episode costs <= 20 < 25
    model.learn(3_000)
    lams = [lam for _, lam, _ in model.history]
    assert lams[-1] < lams[0] < 1.0 + 1e-6
    assert min(lams) >= 0.0


def test_the_saved_model_is_a_plain_ppo_the_safe_loader_reads(tmp_path):
    model = _bandit(cost_limit=1.0)
    model.learn(512)
    model.save(tmp_path / "m.zip")
    loaded, data = load_ppo_zip(tmp_path / "m.zip")
    obs = np.linspace(-1, 1, 7, dtype=np.float32).reshape(-1, 1)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    assert "cost_critic" not in data and "lambda_param" not in data


def test_a_missing_cost_is_an_error_naming_it():
    class NoCost(CostlyBandit):
        def step(self, action):
            obs, r, term, trunc, info = super().step(action)
            return obs, r, term, trunc, {}

    venv = make_vec_env(NoCost, n_envs=1, seed=0)
    model = PPOLagrangian("MlpPolicy", venv, n_steps=16, batch_size=16, device="cpu")
    with pytest.raises(KeyError, match="no 'cost'"):
        model.learn(16)


@pytest.mark.parametrize("kwargs", [{"cost_limit": -1.0}, {"lagrangian_init": float("nan")}, {"lagrangian_lr": 0.0},
                                    {"cost_advantage": "scale"}])
def test_bad_settings_are_refused_by_name(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        _bandit(**kwargs)


def test_combine_scales_or_only_centres_the_cost_advantage():
    rng = np.random.default_rng(1)
    adv_r, adv_c = rng.normal(3.0, 5.0, (16, 4)), rng.normal(200.0, 80.0, (16, 4))
    std = combine(adv_r, adv_c, 2.0)
    np.testing.assert_allclose(std, (standardize(adv_r) - 2.0 * standardize(adv_c)) / 3.0, rtol=1e-5, atol=1e-6)
    centred = combine(adv_r, adv_c, 2.0, "centre")
    np.testing.assert_allclose(centred, (standardize(adv_r) - 2.0 * (adv_c - adv_c.mean())) / 3.0, rtol=1e-5)
    assert std.dtype == np.float32 and abs(centred).max() > 10 * abs(std).max()  # unscaled, the cost dominates
    np.testing.assert_allclose(combine(adv_r, adv_c, 0.0), standardize(adv_r), rtol=1e-6)
    with pytest.raises(ValueError, match="cost_advantage"):
        combine(adv_r, adv_c, 1.0, "scale")

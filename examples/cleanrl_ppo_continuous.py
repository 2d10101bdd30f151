"""PPO on SliderDock-v0 in the style of CleanRL's ``ppo_continuous_action.py``, on the native vector env.

    python examples/cleanrl_ppo_continuous.py --total-timesteps 200000
    python examples/cleanrl_ppo_continuous.py --no-shield --num-envs 16
    python examples/cleanrl_ppo_continuous.py --help

The structure is CleanRL's: a dataclass of arguments (tyro), one place that builds
the environment and its wrappers, an actor-critic with orthogonal initialisation,
and one PPO loop with GAE and a clipped objective. Unlike CleanRL's script, the
environments come from ``gymnasium.make_vec("SliderDock-v0", ...)`` (every plant in
one compiled call) and Gymnasium's *vector* wrappers replace the per-env ones:
RecordEpisodeStatistics, ClipAction, NormalizeObservation, TransformObservation,
NormalizeReward, TransformReward. With ``--shield`` (the default)
``shields.vector.ShieldedVectorEnv`` sits directly on the vector env, below every
wrapper, and re-projects the held action at each 10 ms period.

The vector env autoresets on the next step (Gymnasium's default): the step after an
episode ends returns the reset, its reward 0 and ``done`` false, which this loop
treats as an ordinary transition, as CleanRL's scripts do on Gymnasium 1.x.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import tyro
from torch.distributions.normal import Normal

import slider_gym  # noqa: F401  (registers SliderDock-v0)


@dataclass(frozen=True)
class Args:
    """PPO on SliderDock-v0 (CleanRL's defaults for continuous control, unless noted)."""

    seed: int = 1
    """Seed of torch, numpy and the environments (env i uses seed + i)."""
    total_timesteps: int = 1_000_000
    """Policy steps in all, over every environment."""
    num_envs: int = 8
    """Environments in the one native vector env."""
    hold: int = 10
    """Control periods (10 ms) per policy action: the policy acts at 100/hold Hz."""
    shield: bool = True
    """Run under the CBF shield (--no-shield: the policy's action goes to the plant)."""
    max_episode_steps: int | None = None
    """Truncate episodes after this many control periods (default: the registration's, 6000)."""
    learning_rate: float = 3e-4
    """Adam step size."""
    num_steps: int = 256
    """Steps per environment per rollout."""
    gamma: float = 0.995
    """Discount per policy step."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    num_minibatches: int = 8
    """Minibatches per epoch."""
    update_epochs: int = 10
    """Passes over each rollout."""
    clip_coef: float = 0.2
    """PPO clip range."""
    ent_coef: float = 0.0
    """Entropy bonus."""
    vf_coef: float = 0.5
    """Value loss weight."""
    max_grad_norm: float = 0.5
    """Gradient norm clip."""

    def __post_init__(self) -> None:
        for name in ("total_timesteps", "num_envs", "hold", "num_steps", "num_minibatches", "update_epochs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if (self.num_envs * self.num_steps) % self.num_minibatches:
            raise ValueError(f"num_envs * num_steps ({self.num_envs * self.num_steps}) must be a multiple of "
                             f"num_minibatches ({self.num_minibatches})")


def make_envs(args: Args) -> gym.vector.VectorEnv:
    """The vector env and, outside it, the shield and CleanRL's wrappers (innermost first)."""
    from gymnasium.wrappers import vector as wrappers

    kwargs = {} if args.max_episode_steps is None else {"max_episode_steps": args.max_episode_steps}
    envs = gym.make_vec("SliderDock-v0", num_envs=args.num_envs, hold=args.hold, **kwargs)
    if args.shield:
        from shields.vector import ShieldedVectorEnv

        envs = ShieldedVectorEnv(envs)
    envs = wrappers.RecordEpisodeStatistics(envs)
    envs = wrappers.ClipAction(envs)
    envs = wrappers.NormalizeObservation(envs)
    envs = wrappers.TransformObservation(envs, lambda obs: np.clip(obs, -10, 10))
    envs = wrappers.NormalizeReward(envs, gamma=args.gamma)
    return wrappers.TransformReward(envs, lambda reward: np.clip(reward, -10, 10))


def layer_init(layer: nn.Linear, std: float = np.sqrt(2), bias_const: float = 0.0) -> nn.Linear:
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    """CleanRL's actor-critic: two 64-unit tanh MLPs and a state-independent log standard deviation."""

    def __init__(self, n_obs: int, n_act: int):
        super().__init__()
        self.critic = nn.Sequential(layer_init(nn.Linear(n_obs, 64)), nn.Tanh(), layer_init(nn.Linear(64, 64)),
                                    nn.Tanh(), layer_init(nn.Linear(64, 1), std=1.0))
        self.actor_mean = nn.Sequential(layer_init(nn.Linear(n_obs, 64)), nn.Tanh(), layer_init(nn.Linear(64, 64)),
                                        nn.Tanh(), layer_init(nn.Linear(64, n_act), std=0.01))
        self.actor_logstd = nn.Parameter(torch.zeros(1, n_act))

    def get_value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x)

    def get_action_and_value(self, x: torch.Tensor, action: torch.Tensor | None = None):
        mean = self.actor_mean(x)
        probs = Normal(mean, self.actor_logstd.expand_as(mean).exp())
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action).sum(1), probs.entropy().sum(1), self.critic(x)


def main(args: Args) -> dict:
    """Train; return the number of policy steps, finished episodes, their success rate and the last losses."""
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    envs = make_envs(args)
    n_obs = int(np.prod(envs.single_observation_space.shape))
    n_act = int(np.prod(envs.single_action_space.shape))
    agent = Agent(n_obs, n_act)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)

    batch_size = args.num_envs * args.num_steps
    minibatch_size = batch_size // args.num_minibatches
    iterations = max(args.total_timesteps // batch_size, 1)
    obs = torch.zeros((args.num_steps, args.num_envs, n_obs))
    actions = torch.zeros((args.num_steps, args.num_envs, n_act))
    logprobs, rewards, dones, values = (torch.zeros((args.num_steps, args.num_envs)) for _ in range(4))

    global_step, returns, successes, losses = 0, [], [], {}
    t0 = time.perf_counter()
    next_obs, _ = envs.reset(seed=args.seed)
    next_obs = torch.as_tensor(next_obs, dtype=torch.float32)
    next_done = torch.zeros(args.num_envs)
    for iteration in range(1, iterations + 1):
        optimizer.param_groups[0]["lr"] = (1.0 - (iteration - 1.0) / iterations) * args.learning_rate
        for step in range(args.num_steps):
            global_step += args.num_envs
            obs[step], dones[step] = next_obs, next_done
            with torch.no_grad():
                action, logprob, _, value = agent.get_action_and_value(next_obs)
            values[step], actions[step], logprobs[step] = value.flatten(), action, logprob
            next_obs, reward, terminations, truncations, infos = envs.step(action.numpy())
            rewards[step] = torch.as_tensor(reward, dtype=torch.float32)
            next_obs = torch.as_tensor(next_obs, dtype=torch.float32)
            next_done = torch.as_tensor(np.logical_or(terminations, truncations), dtype=torch.float32)
            if "episode" in infos:  # RecordEpisodeStatistics: the episodes that ended in this step
                ended = infos["_episode"]
                returns += infos["episode"]["r"][ended].tolist()
                successes += np.asarray(infos["is_success"])[ended].tolist()

        with torch.no_grad():  # GAE over the rollout, bootstrapped from the value of the next observation
            next_value = agent.get_value(next_obs).reshape(1, -1)
            advantages = torch.zeros_like(rewards)
            lastgaelam = 0
            for t in reversed(range(args.num_steps)):
                nextnonterminal = 1.0 - (next_done if t == args.num_steps - 1 else dones[t + 1])
                nextvalues = next_value if t == args.num_steps - 1 else values[t + 1]
                delta = rewards[t] + args.gamma * nextvalues * nextnonterminal - values[t]
                advantages[t] = lastgaelam = delta + args.gamma * args.gae_lambda * nextnonterminal * lastgaelam
            returns_t = advantages + values

        b_obs, b_actions = obs.reshape(-1, n_obs), actions.reshape(-1, n_act)
        b_logprobs, b_advantages = logprobs.reshape(-1), advantages.reshape(-1)
        b_returns, b_values = returns_t.reshape(-1), values.reshape(-1)
        indices = np.arange(batch_size)
        for _ in range(args.update_epochs):
            np.random.shuffle(indices)
            for start in range(0, batch_size, minibatch_size):
                mb = indices[start:start + minibatch_size]
                _, newlogprob, entropy, newvalue = agent.get_action_and_value(b_obs[mb], b_actions[mb])
                ratio = (newlogprob - b_logprobs[mb]).exp()
                mb_adv = b_advantages[mb]
                mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
                pg_loss = torch.max(-mb_adv * ratio,
                                    -mb_adv * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef)).mean()
                v_loss = 0.5 * ((newvalue.view(-1) - b_returns[mb]) ** 2).mean()
                entropy_loss = entropy.mean()
                loss = pg_loss - args.ent_coef * entropy_loss + v_loss * args.vf_coef
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                optimizer.step()
        losses = {"policy": pg_loss.item(), "value": v_loss.item(), "entropy": entropy_loss.item()}
        print(f"iteration {iteration}/{iterations}: {global_step} steps, {len(returns)} episodes"
              + (f", mean return {np.mean(returns[-20:]):.2f}, docked {np.mean(successes[-20:]):.0%} (last 20)"
                 if returns else "") + f", {global_step / (time.perf_counter() - t0):.0f} steps/s")
    envs.close()
    return {"global_step": global_step, "episodes": len(returns), "returns": returns,
            "success_rate": float(np.mean(successes)) if successes else float("nan"), "losses": losses,
            "agent": agent}


if __name__ == "__main__":
    main(tyro.cli(Args))

"""PPO-Lagrangian on Stable-Baselines3: PPO on a constrained MDP, the cost handled by a Lagrange multiplier.

The formulation is OmniSafe's ``PPOLag`` (Ji et al. 2023, "OmniSafe: an infrastructure for accelerating
safe reinforcement learning research"; Ray, Achiam and Amodei 2019, "Benchmarking safe exploration in deep
reinforcement learning", for the PPO-Lagrangian baseline):

- the cost of a step is ``info["cost"]`` (here the number of 10 ms control periods in violation of the
  keep-out since the last step, summed over the hold: :mod:`slider_gym.wrappers`);
- a cost critic ``V_c``, a network of its own (the policy's architecture, its own Adam), fitted to the
  cost's TD(lambda) returns; the cost advantage ``A_c`` is GAE on the cost with it, as the reward's;
- the policy's surrogate uses ``(A_r - lambda A_c) / (1 + lambda)``, the reward's advantage standardised over
  the rollout, as OmniSafe does. The cost's advantage is standardised too by default; OmniSafe 0.5.0 only
  centres it (``cost_advantage="centre"``). Unscaled, a cost advantage of hundreds of periods per episode
  outweighs the standardised reward's at any lambda near 1: on SliderDockCMDP-v0 neither implementation
  then learns to dock in 600k steps, and with it scaled both do (the RL page of the docs, "Against
  OmniSafe's PPOLag");
- the multiplier ``lambda >= 0`` takes one Adam step per rollout on ``-lambda (J_c - d)``, where ``J_c`` is
  the mean cost of the episodes that ended in the rollout and ``d`` the cost limit per episode; so lambda
  grows while the episodes cost more than ``d`` and shrinks while they cost less. OmniSafe's defaults:
  lambda starts at 0.001, its step size is 0.035.

:class:`PPOLagrangian` is SB3's ``PPO`` with those additions: it learns with SB3's own rollout, update
and logging, and saves as a plain PPO model (the cost critic and the multiplier are training state, left out
of the zip), so that ``agents.load_policy`` and SB3's ``PPO.load`` read the policy it trains.
"""

from __future__ import annotations

import math

import numpy as np
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.torch_layers import create_mlp


def gae(rewards: np.ndarray, values: np.ndarray, episode_starts: np.ndarray, last_values: np.ndarray,
        dones: np.ndarray, gamma: float, gae_lambda: float) -> tuple[np.ndarray, np.ndarray]:
    """GAE(lambda) advantages and TD(lambda) returns of one rollout, as SB3's ``RolloutBuffer`` computes them.

    ``rewards``, ``values``, ``episode_starts``: (T, N) per step and environment (``episode_starts[t]``: step
    ``t`` is the first of an episode); ``last_values``, ``dones``: (N,) the value of the observation after the
    last step and whether the last step ended its episode. Returns ``(advantages, returns)``, (T, N) each."""
    rewards, values = np.asarray(rewards, np.float32), np.asarray(values, np.float32)
    starts = np.asarray(episode_starts, np.float32)
    if rewards.shape != values.shape or rewards.shape != starts.shape or rewards.ndim != 2:
        raise ValueError(f"gae needs (T, N) rewards, values and episode_starts, got {rewards.shape}, {values.shape}, "
                         f"{starts.shape}")
    adv = np.zeros_like(rewards)
    last = np.zeros(rewards.shape[1], np.float32)
    for t in reversed(range(rewards.shape[0])):
        if t == rewards.shape[0] - 1:
            nonterminal = 1.0 - np.asarray(dones, np.float32)
            next_values = np.asarray(last_values, np.float32).reshape(-1)
        else:
            nonterminal = 1.0 - starts[t + 1]
            next_values = values[t + 1]
        delta = rewards[t] + gamma * next_values * nonterminal - values[t]
        last = delta + gamma * gae_lambda * nonterminal * last
        adv[t] = last
    return adv, adv + values


def standardize(x: np.ndarray) -> np.ndarray:
    """``(x - mean) / (std + 1e-8)`` over every entry, as OmniSafe's buffer standardises the reward's advantage."""
    return (x - x.mean()) / (x.std() + 1e-8)


COST_ADVANTAGES = ("standardize", "centre")
"""How the cost's advantage enters :func:`combine`: standardised (``(x - mean) / std``, the default) or only
centred (``x - mean``, OmniSafe 0.5.0's ``VectorOnPolicyBuffer``)."""


def combine(adv_r: np.ndarray, adv_c: np.ndarray, lam: float, cost_advantage: str = "standardize") -> np.ndarray:
    """The advantage PPO-Lagrangian's surrogate uses: ``(A_r - lambda A_c) / (1 + lambda)``, ``A_r`` standardised over
    the rollout, ``A_c`` as ``cost_advantage`` says (:data:`COST_ADVANTAGES`); float32, the shape of ``adv_r``."""
    if cost_advantage not in COST_ADVANTAGES:
        raise ValueError(f"cost_advantage must be one of {COST_ADVANTAGES}, got {cost_advantage!r}")
    adv_c = standardize(adv_c) if cost_advantage == "standardize" else adv_c - adv_c.mean()
    return ((standardize(adv_r) - lam * adv_c) / (1.0 + lam)).astype(np.float32)


class PPOLagrangian(PPO):
    """SB3 ``PPO`` with a cost critic and a Lagrange multiplier on ``info[cost_key]`` (the module docstring).

    Parameters beyond PPO's
    -----------------------
    cost_limit : float
        ``d``, the cost budget per episode (in the cost's unit: control periods in violation).
    lagrangian_init : float
        The multiplier's start (OmniSafe: 0.001).
    lagrangian_lr : float
        The multiplier's Adam step size (OmniSafe: 0.035).
    cost_key : str
        The info key of the step's cost.
    cost_advantage : ``"standardize"`` or ``"centre"``
        How the cost's advantage is scaled (:func:`combine`; ``"centre"`` is OmniSafe 0.5.0's choice).

    The environment's infos must carry ``cost_key`` every step. PPO's own per-minibatch advantage
    normalisation is off: the advantages are scaled over the rollout before they are combined, as in
    OmniSafe. TensorBoard gets ``lagrangian/lambda``, ``lagrangian/episode_cost`` (``J_c``, when an
    episode ended in the rollout) and ``lagrangian/cost_value_loss``; :attr:`history` keeps
    ``(timesteps, lambda, J_c)`` per update.
    """

    def __init__(self, *args, cost_limit: float = 0.0, lagrangian_init: float = 0.001, lagrangian_lr: float = 0.035,
                 cost_key: str = "cost", cost_advantage: str = "standardize", **kwargs):
        for name, value in (("cost_limit", cost_limit), ("lagrangian_init", lagrangian_init)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if not (math.isfinite(lagrangian_lr) and lagrangian_lr > 0):
            raise ValueError(f"lagrangian_lr must be finite and > 0, got {lagrangian_lr!r}")
        if cost_advantage not in COST_ADVANTAGES:
            raise ValueError(f"cost_advantage must be one of {COST_ADVANTAGES}, got {cost_advantage!r}")
        kwargs["normalize_advantage"] = False
        self.cost_advantage = cost_advantage
        self.cost_limit = float(cost_limit)
        self.lagrangian_init = float(lagrangian_init)
        self.lagrangian_lr = float(lagrangian_lr)
        self.cost_key = cost_key
        super().__init__(*args, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        obs_dim = int(np.prod(self.observation_space.shape))
        arch = self.policy_kwargs.get("net_arch", [64, 64])
        if isinstance(arch, dict):
            arch = arch.get("vf", [64, 64])
        self.cost_critic = th.nn.Sequential(*create_mlp(obs_dim, 1, list(arch), th.nn.Tanh)).to(self.device)
        self.cost_optimizer = th.optim.Adam(self.cost_critic.parameters(), lr=self.lr_schedule(1.0))
        self.lambda_param = th.nn.Parameter(th.tensor(self.lagrangian_init, dtype=th.float32))
        self.lambda_optimizer = th.optim.Adam([self.lambda_param], lr=self.lagrangian_lr)
        n, t = self.n_envs, self.n_steps
        self._costs = np.zeros((t, n), np.float32)
        self._episode_cost = np.zeros(n, np.float64)
        self._ended_costs: list[float] = []
        self.history: list[tuple[int, float, float]] = []

    @property
    def lagrange_multiplier(self) -> float:
        """The multiplier lambda (>= 0)."""
        return float(self.lambda_param.detach().clamp(min=0.0))

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "cost_critic", "cost_optimizer", "lambda_param",
                "lambda_optimizer", "_costs", "_episode_cost", "_ended_costs", "history"]

    def _cost_values(self, obs: np.ndarray) -> np.ndarray:
        with th.no_grad():
            x = th.as_tensor(np.asarray(obs, np.float32).reshape(-1, self.cost_critic[0].in_features),
                             device=self.device)
            return self.cost_critic(x).cpu().numpy().reshape(-1)

    def _update_info_buffer(self, infos, dones=None) -> None:
        """Each step of the rollout (SB3 calls this after ``env.step``, before the step enters the buffer at
        ``rollout_buffer.pos``): record the step's cost, bootstrapped with ``gamma V_c`` at a time limit as SB3
        does for the reward, and the cost of each episode that ends."""
        super()._update_info_buffer(infos, dones)
        step = self.rollout_buffer.pos
        for i, info in enumerate(infos):
            try:
                c = float(info[self.cost_key])
            except KeyError:
                raise KeyError(f"PPOLagrangian: the environment's info has no {self.cost_key!r} (keys: "
                               f"{sorted(info)}); train on an environment that reports the cost") from None
            self._episode_cost[i] += c
            if dones is not None and dones[i]:
                self._ended_costs.append(float(self._episode_cost[i]))
                self._episode_cost[i] = 0.0
                if info.get("TimeLimit.truncated", False) and info.get("terminal_observation") is not None:
                    c += self.gamma * float(self._cost_values(info["terminal_observation"])[0])
            self._costs[step, i] = c

    def train(self) -> None:
        buf = self.rollout_buffer
        # the multiplier's step, on the episodes that ended in this rollout
        if self._ended_costs:
            jc = float(np.mean(self._ended_costs))
            self.lambda_optimizer.zero_grad()
            (-self.lambda_param * (jc - self.cost_limit)).backward()
            self.lambda_optimizer.step()
            with th.no_grad():
                self.lambda_param.clamp_(min=0.0)
            self.logger.record("lagrangian/episode_cost", jc)
        else:
            jc = math.nan
        self._ended_costs = []
        lam = self.lagrange_multiplier
        # the cost's advantage with the cost critic, then the combined advantage
        obs = buf.observations
        values_c = self._cost_values(obs).reshape(self.n_steps, self.n_envs)
        last_c = self._cost_values(self._last_obs)
        adv_c, ret_c = gae(self._costs, values_c, buf.episode_starts, last_c, self._last_episode_starts,
                           self.gamma, self.gae_lambda)
        buf.advantages = combine(buf.advantages, adv_c, lam, self.cost_advantage)
        super().train()
        # the cost critic, on the rollout's cost returns (the same epochs and minibatch size as PPO's)
        x = th.as_tensor(np.asarray(obs, np.float32).reshape(-1, self.cost_critic[0].in_features), device=self.device)
        y = th.as_tensor(ret_c.reshape(-1), device=self.device)
        losses = []
        for _ in range(self.n_epochs):
            for idx in th.randperm(len(y), device=self.device).split(self.batch_size):
                loss = th.nn.functional.mse_loss(self.cost_critic(x[idx]).reshape(-1), y[idx])
                self.cost_optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.cost_critic.parameters(), self.max_grad_norm)
                self.cost_optimizer.step()
                losses.append(float(loss.detach()))
        self.logger.record("lagrangian/lambda", lam)
        self.logger.record("lagrangian/cost_value_loss", float(np.mean(losses)))
        self.history.append((int(self.num_timesteps), lam, jc))

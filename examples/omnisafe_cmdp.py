"""SliderDockCMDP-v0 as an OmniSafe CMDP, trained with OmniSafe's PPO-Lagrangian.

OmniSafe 0.5.0 pins ``gymnasium==0.28.1`` (through ``safety-gymnasium``), which cannot be
installed beside this project's ``gymnasium>=1.3``. OmniSafe itself only needs Gymnasium's
spaces, so it is installed without its pins, into its own virtual environment::

    python3.11 -m venv /tmp/venv-omnisafe && . /tmp/venv-omnisafe/bin/activate
    pip install "torch>=2.3,<2.14"                    # first, so that pip takes the CPU build of 2.13.0
    pip install -e .                                  # this project, with gymnasium >= 1.3
    pip install --no-deps omnisafe==0.5.0             # not its gymnasium 0.28.1 / safety-gymnasium pins
    pip install wandb typer seaborn gdown tensorboard pyyaml moviepy pandas matplotlib

(pip then warns that OmniSafe wants ``safety-gymnasium`` and ``pandas==2.0.3``: neither is needed here.
A looser torch pin than ``<2.14`` resolves to a multi-GB CUDA build.)

    python examples/omnisafe_cmdp.py --steps 2048     # a short PPOLag run

``safety-gymnasium`` is left out: version 1.0.0 does not import under Gymnasium 1.x
(``gymnasium.wrappers.compatibility`` is gone), and OmniSafe imports it at start-up for its own
Safety-Gymnasium tasks only; where it is missing, :func:`import_omnisafe` puts an empty module
in its place before importing OmniSafe.

The CMDP: ``SliderDockCMDP-v0`` (a keep-out violation neither ends the episode nor costs
reward), held for ``hold`` control periods per action by
:class:`slider_gym.wrappers.RepeatActionCost`, so that the cost OmniSafe constrains is the
number of 10 ms periods in violation per step (``info["cost"]``). ``--shield`` puts the CBF
shield under the hold (the cost is then 0 by construction).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import types
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

import slider_gym
from shields import ShieldWrapper
from slider_gym.wrappers import RepeatActionCost


def import_omnisafe():
    """``import omnisafe``, with an empty ``safety_gymnasium`` module in place of one that is missing or does
    not import under Gymnasium 1.x (OmniSafe uses it only to build its own Safety-Gymnasium tasks)."""
    try:
        importlib.import_module("safety_gymnasium")
    except Exception:  # noqa: BLE001  (ModuleNotFoundError, or its ImportError under Gymnasium 1.x)
        sys.modules["safety_gymnasium"] = types.ModuleType("safety_gymnasium")
    return importlib.import_module("omnisafe")


def register_cmdp():
    """Register :class:`SliderDockCMDP` with OmniSafe (``env_register``) and return it."""
    import torch
    from omnisafe.envs.core import CMDP, env_register, support_envs

    class SliderDockCMDP(CMDP):
        """SliderDockCMDP-v0 through OmniSafe's CMDP interface: torch tensors in and out, the cost
        ``info["cost"]`` summed over the hold."""

        _support_envs: ClassVar[list[str]] = [slider_gym.CMDP_ENV_ID]
        need_auto_reset_wrapper = True  # OmniSafe's AutoReset (it records the final observation)
        need_time_limit_wrapper = False  # the registration's TimeLimit (6000 periods), under the hold
        _num_envs = 1

        def __init__(self, env_id: str, num_envs: int = 1, device: str = "cpu", hold: int = 10,
                     shield: bool = False, **kwargs: Any) -> None:
            super().__init__(env_id)
            if num_envs != 1:
                raise ValueError(f"SliderDockCMDP runs one environment per OmniSafe worker, got num_envs={num_envs}")
            env = gym.make(env_id, **kwargs)
            if shield:
                env = ShieldWrapper(env)
            self._env = RepeatActionCost(env, hold)
            self._device = torch.device(device)
            self._observation_space = self._env.observation_space
            self._action_space = self._env.action_space
            self._max_episode_steps = -(-slider_gym.MAX_EPISODE_STEPS // hold)
            self.env_spec_log: dict[str, Any] = {}

        def _tensor(self, x, dtype=None):
            return torch.as_tensor(x, dtype=dtype or torch.float32, device=self._device)

        def step(self, action):
            a = np.asarray(action.detach().cpu().numpy(), dtype=np.float64).reshape(3)
            obs, reward, terminated, truncated, info = self._env.step(a)
            cost = info["cost"]
            return (self._tensor(obs), self._tensor(reward), self._tensor(cost), self._tensor(terminated, torch.bool),
                    self._tensor(truncated, torch.bool), {"docked": self._tensor(info["docked"], torch.bool)})

        def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
            obs, _ = self._env.reset(seed=seed, options=options)
            return self._tensor(obs), {}

        @property
        def max_episode_steps(self) -> int:
            return self._max_episode_steps

        def set_seed(self, seed: int) -> None:
            self._env.reset(seed=seed)

        def spec_log(self, logger) -> None:
            pass

        def render(self) -> Any:
            return self._env.render()

        def close(self) -> None:
            self._env.close()

    if slider_gym.CMDP_ENV_ID not in support_envs():
        env_register(SliderDockCMDP)
    return SliderDockCMDP


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", default="PPOLag", help="an OmniSafe on-policy algorithm")
    parser.add_argument("--steps", type=int, default=2048, help="total environment steps (each `hold` periods)")
    parser.add_argument("--steps-per-epoch", type=int, default=1024, help="steps per OmniSafe epoch")
    parser.add_argument("--hold", type=int, default=10, help="control periods per policy action")
    parser.add_argument("--cost-limit", type=float, default=1.0, help="the constraint on the episode cost")
    parser.add_argument("--shield", action="store_true", help="the CBF shield under the hold")
    parser.add_argument("--log-dir", default="./runs/omnisafe", help="OmniSafe's log directory")
    args = parser.parse_args(argv)
    omnisafe = import_omnisafe()
    register_cmdp()
    agent = omnisafe.Agent(args.algo, slider_gym.CMDP_ENV_ID, custom_cfgs={
        "seed": 0,
        "train_cfgs": {"total_steps": args.steps, "vector_env_nums": 1, "parallel": 1, "device": "cpu",
                       "torch_threads": 1},
        "algo_cfgs": {"steps_per_epoch": args.steps_per_epoch, "update_iters": 2},
        "logger_cfgs": {"use_wandb": False, "use_tensorboard": False, "log_dir": args.log_dir,
                        "save_model_freq": 10 ** 9},
        "lagrange_cfgs": {"cost_limit": args.cost_limit},
        "env_cfgs": {"hold": args.hold, "shield": args.shield},
    })
    ep_ret, ep_cost, ep_len = agent.learn()
    print(f"{args.algo} on {slider_gym.CMDP_ENV_ID}: {args.steps} steps; last epoch: return {ep_ret:.3g}, "
          f"cost {ep_cost:.3g}, length {ep_len:.3g}")
    return {"return": float(ep_ret), "cost": float(ep_cost), "length": float(ep_len)}


if __name__ == "__main__":
    main()

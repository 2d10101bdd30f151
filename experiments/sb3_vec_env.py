"""Stable-Baselines3's ``VecEnv`` interface over a Gymnasium ``VectorEnv`` (SB3 has none, SB3 issue #1745).

One class, :class:`SB3VecEnv`, in the manner of SB3's ``vec_env`` modules: it
translates and owns no logic. The two conventions it translates between:

- Gymnasium 1.x (``AutoresetMode.SAME_STEP``): ``step`` returns the new episode's
  observation and info for an environment whose episode ended, the ended episode's
  last observation and info in ``info["final_obs"]``, ``info["final_info"]``, and
  ``terminated`` and ``truncated`` apart; infos are one dict of arrays with ``"_"``
  masks.
- SB3 (as ``DummyVecEnv`` produces it): ``dones = terminated | truncated``, float32
  rewards, one info dict per environment, the ended episode's last info with
  ``info["terminal_observation"]`` and ``info["TimeLimit.truncated"] = truncated and
  not terminated`` (on every step), the new episode's reset info in
  ``reset_infos``; seeds (``seed``) and options (``set_options``) used at the next
  ``reset`` only.

Only ``SAME_STEP`` vector environments are taken: with ``NEXT_STEP`` the reset
would need a step of its own, which is logic, not translation.
"""

from __future__ import annotations

from typing import Any, Iterable

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn


def _per_env(infos: dict[str, Any], n: int, keep: frozenset[str] | None = None,
             skip=("final_obs", "final_info")) -> list[dict[str, Any]]:
    """A Gymnasium vector info (arrays and ``"_"`` masks) as one dict per environment, as N single environments
    give them: a row of a 2-D array as that row (a view), an entry of a 1-D array as a Python scalar
    (``tolist``: the single environment's ``bool``, ``float``, ``str``), a nested info as per-environment dicts.
    With ``keep``, only those keys (and in a nested info too)."""
    keys, columns, partial = [], [], []
    for key in (infos if keep is None else [k for k in infos if k in keep]):
        if key[0] == "_" or key in skip:
            continue
        value = infos[key]
        rows = _per_env(value, n, keep, ()) if isinstance(value, dict) else (
            value.tolist() if value.ndim == 1 else list(value))
        mask = infos.get("_" + key)
        if mask is not None:
            present = mask.tolist()
            if not all(present):
                partial.append((key, rows, present))
                continue
        keys.append(key)
        columns.append(rows)
    out = [dict(zip(keys, values)) for values in zip(*columns)] if columns else [{} for _ in range(n)]
    for key, rows, present in partial:
        for d, value, has in zip(out, rows, present):
            if has:
                d[key] = value
    return out


class SB3VecEnv(VecEnv):
    """An SB3 ``VecEnv`` backed by a Gymnasium ``VectorEnv`` in ``SameStep`` autoreset mode.

    Parameters
    ----------
    venv : gymnasium.vector.VectorEnv
        E.g. ``experiments.rollout.make_vector_env(8, autoreset_mode="SameStep")``; its
        ``single_observation_space`` and ``single_action_space`` become the VecEnv's spaces.
    info_keys : iterable of str, optional
        The info keys to hand on (with SB3's own, ``terminal_observation`` and
        ``TimeLimit.truncated``); default every key, as ``DummyVecEnv`` of single
        environments gives them. The dicts cost time per key and environment every step
        (a sizeable share of the shielded training environment's step with every key): a
        learner that reads a few keys (SB3 reads ``is_success``) can ask for those. A key that no environment's info
        has in a step is an error naming it (a misspelt key is not left out quietly).
    """

    def __init__(self, venv: gym.vector.VectorEnv, info_keys: Iterable[str] | None = None):
        mode = venv.metadata.get("autoreset_mode")
        if mode != AutoresetMode.SAME_STEP:
            raise ValueError(f"SB3VecEnv needs a vector environment with autoreset_mode=SameStep (SB3 resets an "
                             f"environment in the step that ends its episode), got {mode!r}")
        self.venv = venv
        if isinstance(info_keys, str):
            raise ValueError(f"info_keys must be an iterable of keys, got the string {info_keys!r}")
        self.info_keys = None if info_keys is None else frozenset(info_keys)
        if self.info_keys is not None and not all(isinstance(k, str) for k in self.info_keys):
            raise ValueError(f"info_keys must be strings, got {sorted(map(repr, self.info_keys))}")
        self._actions: np.ndarray | None = None
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)

    def reset(self):
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        options = self._options[0] if self._options[0] else None
        if any(o != self._options[0] for o in self._options):
            raise ValueError("SB3VecEnv passes one options dict to every environment; got different ones")
        obs, infos = self.venv.reset(seed=seeds, options=options)
        self.reset_infos = _per_env(infos, self.num_envs, self.info_keys)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, terminated, truncated, infos = self.venv.step(self._actions)
        dones = terminated | truncated
        keep = self.info_keys
        if keep is not None and not keep <= infos.keys():
            missing = keep - infos.keys() - infos.get("final_info", {}).keys()
            if missing:
                raise KeyError(f"SB3VecEnv: info_keys {sorted(missing)} are in no environment's info; "
                               f"the keys are {sorted(k for k in infos if k[0] != '_')}")
        out = _per_env(infos, self.num_envs, keep)
        if dones.any():
            final = _per_env(infos["final_info"], self.num_envs, keep)
            for i in np.flatnonzero(dones):
                self.reset_infos[i] = out[i]
                out[i] = final[i]
                out[i]["terminal_observation"] = infos["final_obs"][i]
        for i in range(self.num_envs):
            out[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, rewards.astype(np.float32), dones, out

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The vector environment's attribute, once per index (its environments share their attributes)."""
        return [getattr(self.venv, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise NotImplementedError("SB3VecEnv: the environments of a native vector environment have no attributes "
                                  "of their own to set")

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        raise NotImplementedError("SB3VecEnv: the environments of a native vector environment have no methods of "
                                  "their own to call")

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

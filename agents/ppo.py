"""A trained Stable-Baselines3 PPO policy as an agent that acts at the control rate.

Training (``train.py``) uses the stack
``RescaleAction(HoldAction(ShieldWrapper(SliderDock-v0), hold), -1, 1)`` under
``VecNormalize``: the network sees normalised observations, acts in ``[-1, 1]^3``
every ``hold`` control periods, and the shield re-projects the held action every
period. :class:`PPOAgent` reproduces exactly that outside the vectorised
training stack, so evaluation can step (and check safety) at every 100 Hz
control period: it normalises the observation with the saved statistics, maps
the action to physical units (``u = a * u_max``, what ``RescaleAction`` does for a
symmetric box) and holds it for ``hold`` calls.

A model ships as two files with one stem: ``<stem>.zip`` (the SB3 model) and
``<stem>.json`` (the training config, command, seed and code revision, and the
observation-normalisation statistics).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

OBS_CLIP = 10.0  # VecNormalize's default clip_obs
OBS_EPS = 1e-8  # VecNormalize's default epsilon


class PPOAgent:
    """SB3 ``predict`` at the control rate, for a PPO model trained by ``train.py``.

    Parameters
    ----------
    model : stable_baselines3.PPO
        The trained model (its action space is ``[-1, 1]^3``).
    obs_mean, obs_var : (8,) arrays or None
        ``VecNormalize`` observation statistics (None if trained without).
    hold : int
        Control periods per policy action.
    u_max : 3 floats
        The velocity box the actions are scaled to.
    name : str
        For tables.
    """

    observation_kind = "obs"

    def __init__(self, model, obs_mean=None, obs_var=None, hold: int = 1, u_max=(0.5, 0.5, 0.5),
                 name: str = "ppo"):
        if int(hold) != hold or hold < 1:
            raise ValueError(f"hold must be a positive integer, got {hold!r}")
        self.model = model
        self.obs_mean = None if obs_mean is None else np.asarray(obs_mean, dtype=np.float64)
        self.obs_var = None if obs_var is None else np.asarray(obs_var, dtype=np.float64)
        self.hold = int(hold)
        self.u_max = np.asarray(u_max, dtype=np.float64)
        self.name = name
        self._held: np.ndarray | None = None
        self._age = 0

    def normalise(self, observation: np.ndarray) -> np.ndarray:
        obs = np.asarray(observation, dtype=np.float64)
        if self.obs_mean is None:
            return obs.astype(np.float32)
        return np.clip((obs - self.obs_mean) / np.sqrt(self.obs_var + OBS_EPS), -OBS_CLIP, OBS_CLIP).astype(np.float32)

    def policy_action(self, observation, deterministic: bool = True) -> np.ndarray:
        """The network's action in ``[-1, 1]^3`` for one observation (no holding)."""
        a, _ = self.model.predict(self.normalise(observation), deterministic=deterministic)
        return np.clip(np.asarray(a, dtype=np.float64), -1.0, 1.0)

    def predict(self, observation, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        obs = np.asarray(observation)
        if obs.shape != (8,):
            raise ValueError(f"PPOAgent expects one SliderDock-v0 observation of shape (8,), got {obs.shape}")
        if episode_start is not None and bool(np.any(episode_start)):
            self._held = None
        if self._held is None or self._age >= self.hold:
            self._held = self.policy_action(obs, deterministic) * self.u_max
            self._age = 0
        self._age += 1
        return self._held.copy(), state


def load_policy(path: str | Path, name: str | None = None) -> PPOAgent:
    """Load ``<stem>.zip`` and its ``<stem>.json`` as a :class:`PPOAgent`.

    Raises
    ------
    FileNotFoundError
        If either file is missing (the message names the path).
    ValueError
        If a file cannot be read as a model or its metadata is incomplete.
    """
    path = Path(path)
    meta_path = path.with_suffix(".json")
    for p in (path, meta_path):
        if not p.is_file():
            raise FileNotFoundError(f"PPO model file {str(p)!r} does not exist (train one with train.py)")
    try:
        meta = json.loads(meta_path.read_text())
        hold = int(meta["config"]["hold"])
        u_max = meta["env_config"]["u_max"]
        norm = meta.get("obs_normalization")
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"model metadata {str(meta_path)!r} is corrupt or incomplete: {exc}") from exc
    from stable_baselines3 import PPO

    try:
        model = PPO.load(path, device="cpu")
    except Exception as exc:  # SB3 raises assorted errors for a damaged zip
        raise ValueError(f"model file {str(path)!r} could not be loaded as a PPO model: {exc}") from exc
    mean = None if norm is None else norm["mean"]
    var = None if norm is None else norm["var"]
    return PPOAgent(model, mean, var, hold=hold, u_max=u_max, name=name or path.stem)

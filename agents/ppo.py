"""A trained Stable-Baselines3 PPO policy, with SB3's own observation normalisation.

Training (``train.py``) uses the stack, innermost first,
``SliderDock-v0 -> ShieldWrapper -> RepeatAction(hold) -> RescaleAction(-1, 1)``
under SB3's ``VecNormalize``: the network sees normalised observations and acts
in ``[-1, 1]^3`` every ``hold`` control periods, and the shield, inside,
re-projects the held action every period.

:class:`PPOAgent` is that policy outside the training vector env: it normalises
each observation with the saved ``VecNormalize`` statistics
(:meth:`VecNormalize.normalize_obs`, the very function ``VecNormalize`` applies in
training) and calls the model's own :meth:`predict`. It acts in ``[-1, 1]^3`` at the
policy rate; the environment it runs in must hold each action for ``hold``
periods and rescale it to U, as in training (``experiments.rollout.make_env``
builds that stack from the agent's :attr:`hold` and :attr:`action_kind`).

A shipped model is three files with one stem, in ``agents/models/`` (package data,
so a non-editable install has them too):

- ``<stem>.zip``: the SB3 model (``PPO.load``);
- ``<stem>_vecnormalize.pkl``: SB3's ``VecNormalize`` (``VecNormalize.load``), saved
  with ``training=False`` and ``norm_reward=False``, ready for evaluation;
- ``<stem>.json``: the training command, config, environment config, seed,
  code revision, wall time and evaluation curve.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

SHIPPED_MODELS = {"ppo-shielded": "ppo_shielded", "ppo-unshielded": "ppo_unshielded"}
"""Agent name -> file stem of the PPO policies shipped in ``agents/models/``."""


def models_dir() -> Path:
    """The folder of the shipped models inside the installed ``agents`` package."""
    return Path(str(resources.files("agents") / "models"))


def model_files(stem_path: str | Path) -> dict[str, Path]:
    """The three files of a model with stem ``stem_path`` (a trailing ``.zip`` is accepted)."""
    p = Path(stem_path)
    if p.suffix == ".zip":
        p = p.with_suffix("")
    return {"zip": p.with_name(p.name + ".zip"), "json": p.with_name(p.name + ".json"),
            "vecnormalize": p.with_name(p.name + "_vecnormalize.pkl")}


class PPOAgent:
    """SB3 ``predict`` for a PPO model trained by ``train.py``, with its ``VecNormalize`` statistics.

    Parameters
    ----------
    model : stable_baselines3.PPO
        The trained model; its action space is ``[-1, 1]^3``.
    vec_normalize : stable_baselines3.common.vec_env.VecNormalize or None
        The observation statistics the model was trained with, or None if it was
        trained without normalisation.
    hold : int
        Control periods per policy action (``RepeatAction``'s ``num_repeats``).
    name : str
        For tables.
    """

    observation_kind = "obs"
    action_kind = "unit"  # actions in [-1, 1]^3, rescaled to U by RescaleAction

    def __init__(self, model, vec_normalize, hold: int, name: str = "ppo"):
        if isinstance(hold, bool) or int(hold) != hold or hold < 1:
            raise ValueError(f"hold must be a positive integer, got {hold!r}")
        self.model = model
        self.vec_normalize = vec_normalize
        self.hold = int(hold)
        self.name = name

    def normalize(self, observation) -> np.ndarray:
        """The observation as the network sees it (``VecNormalize.normalize_obs``, statistics not updated)."""
        if self.vec_normalize is None:
            return np.asarray(observation, dtype=np.float32)
        return self.vec_normalize.normalize_obs(np.asarray(observation))

    def predict(self, observation, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        """The model's own ``predict`` on the normalised observation: an action in ``[-1, 1]^3``."""
        return self.model.predict(self.normalize(observation), state=state, episode_start=episode_start,
                                  deterministic=deterministic)

    def predict_rows(self, observations) -> np.ndarray:
        """Deterministic actions for a batch of observations (N, 8), row i bit for bit :meth:`predict`'s for
        row i alone.

        A batched forward pass rounds differently from a one-row pass (the matrix products
        accumulate in another order), and a one-bit difference in an action changes the
        episode, so the network runs one row at a time; what it saves over calling
        :meth:`predict` per row is SB3's per-call conversions and, for SB3's MLP (a flatten,
        then linear layers and tanh/ReLU), the modules' call machinery: the rows go
        through the very operators the modules call (``torch.nn.functional.linear``,
        ``torch.tanh``), on the same one-row shapes, so the numbers are the same. The
        normalisation is elementwise and runs on the batch. For a policy other than SB3's
        Gaussian MLP policy, this falls back to :meth:`predict` per row.
        """
        import torch
        from stable_baselines3.common.distributions import DiagGaussianDistribution

        obs = self.normalize(observations)
        policy = self.model.policy
        if not (isinstance(policy.action_dist, DiagGaussianDistribution) and not policy.squash_output
                and hasattr(policy, "mlp_extractor") and obs.dtype == np.float32):
            return np.stack([self.model.predict(o, deterministic=True)[0] for o in obs])
        out = np.empty((obs.shape[0], *self.model.action_space.shape), dtype=np.float32)
        layers = self._actor_layers(policy)
        with torch.no_grad():
            x = torch.as_tensor(obs)
            if layers is not None:
                linear = torch.nn.functional.linear
                for i in range(obs.shape[0]):
                    h = x[i:i + 1]
                    for weight, bias, act in layers:
                        h = linear(h, weight, bias)
                        if act is not None:
                            h = act(h)
                    out[i] = h[0].numpy()
            else:
                for i in range(obs.shape[0]):
                    # ActorCriticPolicy._predict, deterministic: the Gaussian's mode, the mean of the action net
                    features = policy.extract_features(x[i:i + 1], policy.pi_features_extractor)
                    out[i] = policy.action_net(policy.mlp_extractor.forward_actor(features))[0].numpy()
        return np.clip(out, self.model.action_space.low, self.model.action_space.high)

    @staticmethod
    def _actor_layers(policy):
        """The actor of SB3's MLP policy as ``(weight, bias, activation or None)`` per linear layer, or None if
        it is anything else (another features extractor, another module, a preprocessing that is not the
        identity on float32 rows)."""
        import gymnasium as gym
        import torch
        from stable_baselines3.common.preprocessing import is_image_space
        from stable_baselines3.common.torch_layers import FlattenExtractor

        space = policy.observation_space
        if (type(policy.pi_features_extractor) is not FlattenExtractor or not isinstance(space, gym.spaces.Box)
                or len(space.shape) != 1 or is_image_space(space)):
            return None  # (a 1-d float Box: preprocessing and flattening are the identity on float32 rows)
        net = policy.mlp_extractor.policy_net
        if type(net) is not torch.nn.Sequential or type(policy.action_net) is not torch.nn.Linear:
            return None
        acts = {torch.nn.Tanh: torch.tanh, torch.nn.ReLU: torch.relu}
        mods = list(net) + [policy.action_net]
        layers = []
        for m in mods:
            if type(m) is torch.nn.Linear:
                layers.append([m.weight, m.bias, None])
            elif type(m) in acts and layers and layers[-1][2] is None:
                layers[-1][2] = acts[type(m)]
            else:
                return None
        return [tuple(layer) for layer in layers]


def _observation_venv():
    """A one-env DummyVecEnv with SliderDock-v0's spaces, for ``VecNormalize.load`` to attach to."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    import slider_gym  # noqa: F401  (registers SliderDock-v0)

    def thunk():
        env = gym.make("SliderDock-v0")
        ones = np.ones(3, dtype=np.float32)
        return gym.wrappers.RescaleAction(env, -ones, ones)

    return DummyVecEnv([thunk])


def load_policy(path: str | Path, name: str | None = None) -> PPOAgent:
    """Load a model saved by ``train.py`` (``<stem>.zip``, ``.json``, ``_vecnormalize.pkl``) as a :class:`PPOAgent`.

    Raises
    ------
    FileNotFoundError
        If a file the model needs is missing (the message names the path): the zip
        and the json always, the ``VecNormalize`` file when the json says the model
        was trained with normalisation.
    ValueError
        If a file cannot be read (the message names the path).
    """
    files = model_files(path)
    for key in ("zip", "json"):
        if not files[key].is_file():
            raise FileNotFoundError(f"PPO model file {str(files[key])!r} does not exist (train one with train.py)")
    try:
        meta = json.loads(files["json"].read_text())
        hold = meta["config"]["hold"]
        normalized = meta["config"]["normalize"]
        if not isinstance(normalized, bool):
            raise TypeError(f"config.normalize must be true or false, got {normalized!r}")
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"model metadata {str(files['json'])!r} is corrupt or incomplete: {exc!r}") from exc
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    try:
        model = PPO.load(files["zip"], device="cpu")
    except Exception as exc:  # SB3 raises assorted errors for a damaged zip
        raise ValueError(f"model file {str(files['zip'])!r} could not be loaded as a PPO model: {exc}") from exc
    vec_normalize = None
    if normalized:
        if not files["vecnormalize"].is_file():
            raise FileNotFoundError(f"the model was trained with VecNormalize but its statistics file "
                                    f"{str(files['vecnormalize'])!r} does not exist")
        try:
            vec_normalize = VecNormalize.load(str(files["vecnormalize"]), _observation_venv())
        except Exception as exc:  # a damaged pickle raises assorted errors
            raise ValueError(f"VecNormalize file {str(files['vecnormalize'])!r} could not be loaded: {exc}") from exc
        vec_normalize.training = False
        vec_normalize.norm_reward = False
    return PPOAgent(model, vec_normalize, hold=hold, name=name or files["zip"].stem)


def load_shipped(name: str) -> PPOAgent:
    """One of the policies shipped with the package, by agent name (:data:`SHIPPED_MODELS`)."""
    if name not in SHIPPED_MODELS:
        raise ValueError(f"unknown shipped model {name!r}; choose from {list(SHIPPED_MODELS)}")
    return load_policy(models_dir() / SHIPPED_MODELS[name], name=name)

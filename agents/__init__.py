"""Policies with Stable-Baselines3's ``predict`` interface.

- :class:`NominalController`: the paper's linear controller (needs the exact state).
- :class:`RandomAgent`: uniform random actions in U.
- :class:`AdversarialAgent`: pushes into the station with random turning (needs the exact state).
- :class:`PPOAgent`: a trained SB3 PPO policy with its VecNormalize statistics
  (:func:`load_policy`, which runs no code from the model's files unless
  :class:`LoadOptions` allows pickles; :func:`load_shipped` for the models in ``agents/models/``).

This package holds policies only; running them in environments and measuring
them is :mod:`experiments`.
"""

from agents.base import Agent
from agents.baselines import AdversarialAgent, RandomAgent
from agents.nominal import NominalController, nominal_command
from agents.ppo import SHIPPED_MODELS, LoadOptions, PPOAgent, load_policy, load_shipped

__all__ = ["Agent", "AdversarialAgent", "LoadOptions", "NominalController", "PPOAgent", "RandomAgent", "SHIPPED_MODELS",
           "load_policy", "load_shipped", "nominal_command"]

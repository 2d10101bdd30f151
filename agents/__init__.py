"""Policies with Stable-Baselines3's ``predict`` interface.

- :class:`NominalController`: the paper's linear controller (needs the exact state).
- :class:`RandomAgent`: uniform random actions in U.
- :class:`AdversarialAgent`: pushes into the station with random turning (needs the exact state).
"""

from agents.base import Agent
from agents.baselines import AdversarialAgent, RandomAgent
from agents.nominal import NominalController, nominal_command

__all__ = ["Agent", "AdversarialAgent", "NominalController", "RandomAgent", "nominal_command"]

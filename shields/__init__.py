"""The CBF safety shield: the QP and a Gymnasium wrapper.

The barrier functions h1 (cardioid), h2, h3 (visual lock) and their gradients are
part of the model and live in :mod:`slider_gym.barriers`.

- :mod:`shields.qp`: the exact compiled QP and its fallback ladder.
- :mod:`shields.shield`: :class:`Shield`, the stateless filter, with backends
  ``"fast"`` and ``"cvxpy"``.
- :mod:`shields.wrapper`: :class:`ShieldWrapper`, for any policy on SliderDock-v0.
"""

from shields.shield import BACKENDS, BatchResult, Shield, ShieldResult
from shields.wrapper import ShieldWrapper

__all__ = ["BACKENDS", "BatchResult", "Shield", "ShieldResult", "ShieldWrapper"]

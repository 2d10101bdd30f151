"""The CBF safety shield: the QP and a Gymnasium wrapper.

The barrier functions h1 (cardioid), h2, h3 (visual lock) and their gradients are
part of the model and live in :mod:`slider_gym.barriers`.

- :mod:`shields.margins`: the rows, the paper's and the derived sampled-data, robust ones.
- :mod:`shields.qp`: the exact compiled QP, the capture rule's modes and the fallback ladder.
- :mod:`shields.envelope`: the states from which the guarantee holds.
- :mod:`shields.shield`: :class:`Shield`, the stateless filter, with backends
  ``"fast"`` and ``"cvxpy"``.
- :mod:`shields.wrapper`: :class:`ShieldWrapper`, for any policy on SliderDock-v0.
- :mod:`shields.infos`: the enums of the shields' categorical infos (:class:`Status`, :class:`Mode`,
  :class:`LockMode`, :class:`EnvelopeFlag`; :data:`INFO_ENUMS`).
"""

from shields.envelope import Envelope, envelope, in_envelope
from shields.infos import INFO_ENUMS, EnvelopeFlag, LockMode, Mode, Status
from shields.shield import BACKENDS, BatchResult, Shield, ShieldResult
from shields.wrapper import ShieldWrapper

__all__ = ["BACKENDS", "INFO_ENUMS", "BatchResult", "Envelope", "EnvelopeFlag", "LockMode", "Mode", "Shield",
           "ShieldResult", "ShieldWrapper", "Status", "envelope", "in_envelope"]

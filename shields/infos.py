"""The shield's categorical infos as small integers, and their names.

:class:`shields.ShieldWrapper` and :class:`shields.vector.ShieldedVectorEnv` report
their statuses as numbers (Python ints, or int64 arrays in the vector env), so that
tensor libraries (TorchRL, skrl, Tianshou's batches) take every info key as it is.
Each number is a member of one of these enums; :data:`INFO_ENUMS` maps each such
info key to its enum, and both shields put it in their ``metadata["info_enums"]``.
``Status(info["shield_status"]).name`` gives the name back.
"""

from __future__ import annotations

import enum

from shields import qp


class Status(enum.IntEnum):
    """``info["shield_status"]``: how the shield's QP was solved (:class:`shields.ShieldResult`)."""

    OPTIMAL = 0
    """The hard QP, every row held."""
    RELAXED = 1
    """The visual-lock rows softened (their slack is in ``shield_slack``)."""
    FALLBACK = 2
    """The cardioid row infeasible: the command that increases h1 fastest."""


class Mode(enum.IntEnum):
    """``info["shield_mode"]``: which rows the QP had."""

    KEEPOUT = 0
    """The cardioid and visual-lock rows."""
    CAPTURE = 1
    """The capture disk row (inside the capture radius)."""


class LockMode(enum.IntEnum):
    """``info["shield_lock_mode"]``: the finite-time visual-lock mode of the step."""

    LOCKED = 0
    """The estimate certifies the lock: the lock rows use ``theta_v``."""
    ACQUIRING = 1
    """Not certified: the lock rows use the narrower ``theta_v_bar``."""


class EnvelopeFlag(enum.IntFlag):
    """``info["shield_envelope"]``: why the guarantees do not cover the episode's start, as bits
    (``NONE``, 0, when they do); :func:`shields.envelope` gives the reasons in words, with the numbers."""

    NONE = 0
    PLAIN_QP = 1
    """``margin=0``: the paper's plain QP, which certifies nothing on the sampled plant."""
    PORT_TOO_FAST = 2
    """The port moves faster than the config declares."""
    KEEPOUT_SET = 4
    """Outside the keep-out's safe set (with the estimate's error), or moving into it too fast for the lag."""
    SPEED = 8
    """A linear velocity component exceeds ``u_max``."""
    PORT_SPEED = 16
    """A velocity component relative to the port exceeds the port speed limit there."""
    YAW_RATE = 32
    """The yaw rate exceeds ``u_max``."""
    DELAY = 64
    """With an actuation delay: the commands in flight are not certified from this start."""


INFO_ENUMS: dict[str, type[enum.IntEnum] | type[enum.IntFlag]] = {
    "shield_status": Status, "shield_mode": Mode, "shield_lock_mode": LockMode, "shield_envelope": EnvelopeFlag}
"""Each numeric categorical info key of the shields and its enum (the shields' ``metadata["info_enums"]``)."""

assert tuple(s.name.lower() for s in Status) == qp.STATUS_NAMES, "Status must follow the QP's status codes"
assert tuple(m.name.lower() for m in Mode) == qp.MODE_NAMES, "Mode must follow the QP's mode codes"

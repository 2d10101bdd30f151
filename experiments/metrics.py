"""The one definition of each episode metric and each summary.

``evaluate.py``, the Monte-Carlo study (``benchmarks/safety_montecarlo.py``) and
the training callback (``experiments.training``) all compute their figures here,
under the same names in CSV, JSON and TensorBoard (``eval/<name>``).

Safety is counted on states outside the capture radius (where the port is
reached and the shield's capture rule replaces the singular rows); a lock loss
is counted on a period where the capture rule was not in force, after the lock
had been held.

A **stall** (deadlock) is the failure a CBF-QP filter is known for: the shield
cancels the policy's command and the Slider comes to rest short of the port, the
policy pushing and the shield holding it. :func:`longest_stall` finds the
longest run of consecutive control periods in which, after the period (positions and
velocities relative to the port, :attr:`Episode.relative` and
:attr:`Episode.relative_velocity`: at rest on a moving station means moving with it),

- the linear speed relative to the port is below ``STALL_SPEED`` (0.01 m/s) and the
  yaw rate below ``STALL_YAW_RATE`` (0.01 rad/s): at rest, not turning on the
  spot (turning to acquire the visual lock is progress);
- the distance to the port exceeds ``STALL_DISTANCE`` (0.2 m, 4 docking radii);
- the shield intervened in the period (``|u_applied - u_policy| > STALL_CORRECTION``,
  1e-6; a policy that stops by itself is not deadlocked by the shield).

The episode ``stalled`` if that run lasts longer than ``STALL_TIME`` (5 s). The
defaults: the nominal controller commands ``0.15 |r|`` >= 3 cm/s outside 0.2 m (the
shield's port speed limit, ``0.5 |r|``, is looser), 3 times the speed threshold,
and the shield slides it along the keep-out rather than stopping it; the velocity
lag is 0.05 s, so a start from rest or a reversal is below the threshold for a
fraction of a second, a hundredth of ``STALL_TIME``.
No stall is known for the shipped agents; the metric is there so that one shows.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Iterable

import numpy as np

from experiments.stats import upper_bound
from experiments.rollout import Episode
from slider_gym.barriers import keepout_masks
from slider_gym.config import SliderConfig

EPISODE_METRICS = ("min_h1", "violating_steps", "steps", "lock_lost", "lock_lost_steps", "docked", "time_to_dock",
                   "mean_correction", "relaxed", "fallback", "stalled", "longest_stall", "off_table")
"""The keys of :func:`episode_metrics`."""

STALL_SPEED = 0.01
"""Linear speed [m/s] below which the Slider counts as at rest for :func:`longest_stall`."""
STALL_YAW_RATE = 0.01
"""Yaw rate [rad/s] below which the Slider counts as not turning."""
STALL_DISTANCE = 0.2
"""Distance to the port [m] beyond which coming to rest is not arrival."""
STALL_CORRECTION = 1e-6
"""Shield correction ``|u_applied - u_policy|`` above which the shield counts as having intervened."""
STALL_TIME = 5.0
"""Duration [s] a stall must exceed for the episode to count as ``stalled``."""


def longest_stall(ep: Episode, config: SliderConfig, speed: float = STALL_SPEED, yaw_rate: float = STALL_YAW_RATE,
                  distance: float = STALL_DISTANCE, correction: float = STALL_CORRECTION) -> float:
    """The longest run [s] of consecutive stalled control periods (module docstring), 0.0 if none.

    Parameters
    ----------
    ep : Episode
        A recorded episode; without a shield (status ``"none"``) nothing is a stall.
    config : SliderConfig
        Reads ``dt`` [s].
    speed, yaw_rate, distance, correction
        The thresholds [m/s, rad/s, m, mixed m/s and rad/s]; defaults ``STALL_*``.
    """
    if ep.steps == 0:
        return 0.0
    rel, vel, yaw = ep.relative[1:], ep.relative_velocity[1:], ep.states[1:, 5]
    at_rest = (np.hypot(vel[:, 0], vel[:, 1]) < speed) & (np.abs(yaw) < yaw_rate)
    far = np.hypot(rel[:, 0], rel[:, 1]) > distance
    held = (ep.status != "none") & (np.linalg.norm(ep.u_applied - ep.u_policy, axis=1) > correction)
    stalled = at_rest & far & held
    if not stalled.any():
        return 0.0
    # lengths of the runs of True: differences of the indices where a run starts and ends
    edges = np.flatnonzero(np.diff(np.concatenate(([0], stalled.astype(np.int8), [0]))))
    return float((edges[1::2] - edges[::2]).max() * config.dt)


def episode_metrics(ep: Episode, config: SliderConfig) -> dict[str, Any]:
    """Safety and performance of one episode.

    Returns
    -------
    dict
        - ``min_h1`` [m^4]: the smallest h1 over states outside the capture radius
          (``inf`` if there are none); positions relative to the port;
        - ``violating_steps``: such states with h1 < 0 (:func:`slider_gym.barriers.keepout_violated`, the
          environment's definition: the sum of its ``info["cost"]`` over the episode); ``steps``: control
          periods;
        - ``lock_lost``, ``lock_lost_steps``: the lock was lost (h2 or h3 < 0) on a
          period without the capture rule, after having been held;
        - ``docked``; ``time_to_dock`` [s], periods x dt (NaN if not docked);
        - ``mean_correction``: mean ``|u_applied - u_policy|`` of the shield (NaN
          without a shield);
        - ``relaxed``, ``fallback``: QP solves with those statuses;
        - ``longest_stall`` [s] (:func:`longest_stall`) and ``stalled``: it exceeded
          ``STALL_TIME``;
        - ``off_table``: the episode ended with the Slider off the table.
    """
    after = ep.relative[1:]
    # the environment's definition of a violation (its cost and collided flag): one definition
    outside, violated = keepout_masks(ep.h[1:, 0], after[:, 0], after[:, 1], config.capture)
    h1 = ep.h[1:, 0][outside]
    lock = np.minimum(ep.h[:, 1], ep.h[:, 2])
    held_before = np.maximum.accumulate(lock >= 0.0)[:-1]
    lost = held_before & (lock[1:] < 0.0) & ~ep.in_capture
    shielded = bool(ep.steps) and ep.status[0] != "none"
    corr = np.linalg.norm(ep.u_applied - ep.u_policy, axis=1) if shielded else np.zeros(0)
    stall = longest_stall(ep, config)
    return {
        "min_h1": float(h1.min()) if h1.size else math.inf,
        "violating_steps": int(violated.sum()),
        "steps": int(ep.steps),
        "lock_lost": bool(lost.any()),
        "lock_lost_steps": int(lost.sum()),
        "docked": bool(ep.docked),
        "time_to_dock": ep.steps * config.dt if ep.docked else math.nan,
        "mean_correction": float(corr.mean()) if corr.size else math.nan,
        "relaxed": int((ep.status == "relaxed").sum()),
        "fallback": int((ep.status == "fallback").sum()),
        "stalled": bool(stall > STALL_TIME),
        "longest_stall": stall,
        "off_table": bool(ep.off_table),
    }


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The summary of a list of :func:`episode_metrics` rows (one setting).

    Counts (``episodes``, ``docked_episodes``, ``violating_episodes``,
    ``violating_steps``, ``lock_lost_episodes``, ``lock_lost_steps``, ``steps``,
    ``relaxed_solves``, ``fallback_solves``, ``stalled_episodes``, ``off_table_episodes``),
    rates (``success_rate``, ``violation_episode_rate``, ``lock_lost_episode_rate``,
    ``violation_time_fraction``, ``stall_episode_rate``, ``off_table_episode_rate``), ``cost_per_episode``
    (``violating_steps`` per episode: the mean over episodes of the sum of ``info["cost"]``), ``violation_ucb95``
    (the exact 95% upper confidence bound on the per-episode violation probability,
    :func:`experiments.stats.upper_bound`),
    ``min_h1``, ``median_time_to_dock`` [s] (NaN if none docked) and
    ``mean_correction`` (mean over episodes; NaN without a shield).
    """
    if len(rows) == 0:
        raise ValueError("summary needs at least one episode")
    ttd = [r["time_to_dock"] for r in rows if r["docked"]]
    counts = {
        "episodes": len(rows),
        "docked_episodes": sum(r["docked"] for r in rows),
        "violating_episodes": sum(r["violating_steps"] > 0 for r in rows),
        "violating_steps": sum(r["violating_steps"] for r in rows),
        "lock_lost_episodes": sum(r["lock_lost"] for r in rows),
        "lock_lost_steps": sum(r["lock_lost_steps"] for r in rows),
        "relaxed_solves": sum(r["relaxed"] for r in rows),
        "fallback_solves": sum(r["fallback"] for r in rows),
        "stalled_episodes": sum(r["stalled"] for r in rows),
        "off_table_episodes": sum(r["off_table"] for r in rows),
        "steps": sum(r["steps"] for r in rows),
    }
    return _from_counts(counts, min(r["min_h1"] for r in rows), float(np.median(ttd)) if ttd else math.nan,
                        float(np.mean([r["mean_correction"] for r in rows])))


COUNTS = ("episodes", "docked_episodes", "violating_episodes", "violating_steps", "lock_lost_episodes",
          "lock_lost_steps", "relaxed_solves", "fallback_solves", "stalled_episodes", "off_table_episodes", "steps")
"""The summary's counts (they add over disjoint sets of episodes)."""


def _from_counts(c: dict[str, int], min_h1: float, median_time_to_dock: float,
                 mean_correction: float) -> dict[str, Any]:
    """The summary from its :data:`COUNTS` ``c`` and the fields that are not counts: the rates and the bound."""
    n = c["episodes"]
    return {
        "episodes": n,
        "docked_episodes": c["docked_episodes"],
        "success_rate": c["docked_episodes"] / n,
        "violating_episodes": c["violating_episodes"],
        "violation_episode_rate": c["violating_episodes"] / n,
        "violation_ucb95": upper_bound(c["violating_episodes"], n),
        "violating_steps": c["violating_steps"],
        "cost_per_episode": c["violating_steps"] / n,
        "lock_lost_episodes": c["lock_lost_episodes"],
        "lock_lost_episode_rate": c["lock_lost_episodes"] / n,
        "lock_lost_steps": c["lock_lost_steps"],
        "min_h1": min_h1,
        "violation_time_fraction": c["violating_steps"] / max(c["steps"], 1),
        "median_time_to_dock": median_time_to_dock,
        "mean_correction": mean_correction,
        "relaxed_solves": c["relaxed_solves"],
        "fallback_solves": c["fallback_solves"],
        "stalled_episodes": c["stalled_episodes"],
        "stall_episode_rate": c["stalled_episodes"] / n,
        "off_table_episodes": c["off_table_episodes"],
        "off_table_episode_rate": c["off_table_episodes"] / n,
        "steps": c["steps"],
    }


SUMMARY_FIELDS = tuple(_from_counts(dict.fromkeys(COUNTS, 1), 0.0, 0.0, 0.0))
"""The fields of :func:`summary`, in its order."""


MERGE_LEFT_OUT = ("median_time_to_dock",)
"""Summary fields that are not a function of the parts' summaries (a median of medians is not the median)."""


def merge_summaries(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """The :func:`summary` of the union of disjoint sets of episodes, from their summaries ``parts``.

    So that a study run in pieces (more episodes later, or on other machines) reports one
    figure. Counts add; ``min_h1`` is the least; the rates and ``violation_ucb95`` are
    recomputed from the summed counts; ``mean_correction`` (a mean over episodes) is the
    episode-weighted mean. The fields :data:`MERGE_LEFT_OUT` cannot be recovered from
    summaries and are left out of the result, not estimated. That the episode sets are
    disjoint is the caller's to check (the summaries do not say which episodes they hold).
    Each part must have :func:`summary`'s fields (those of :data:`MERGE_LEFT_OUT` may be
    missing, as in a merged summary) and no others, else a ``ValueError`` naming them.
    """
    if not parts:
        raise ValueError("merge_summaries needs at least one summary")
    allowed, needed = set(SUMMARY_FIELDS), set(SUMMARY_FIELDS) - set(MERGE_LEFT_OUT)
    for i, part in enumerate(parts):
        if not needed <= set(part) <= allowed:
            raise ValueError(f"part {i} is not a summary: missing {sorted(needed - set(part))}, "
                             f"unknown {sorted(set(part) - allowed)}")
    counts = {k: sum(p[k] for p in parts) for k in COUNTS}
    merged = _from_counts(counts, min(p["min_h1"] for p in parts), math.nan,
                          float(sum(p["episodes"] * p["mean_correction"] for p in parts) / counts["episodes"]))
    for key in MERGE_LEFT_OUT:
        del merged[key]
    return merged


def summarise(rows: list[dict[str, Any]], by: Iterable[str] = ("agent", "shield")) -> list[dict[str, Any]]:
    """One :func:`summary` per group of ``rows`` (grouped by the keys ``by``), in first-seen order."""
    by = tuple(by)
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in by), []).append(r)
    return [{**dict(zip(by, key)), **summary(sel)} for key, sel in groups.items()]


def _pct(digits: int) -> Callable[[Any], str]:
    return lambda v: f"{100 * v:.{digits}f}%"


COLUMNS: dict[str, tuple[str, int, Callable[[Any], str]]] = {
    "agent": ("agent", 15, str),
    "shield": ("shield", 6, lambda v: "on" if v else "off"),
    "episodes": ("episodes", 8, str),
    "success_rate": ("docked", 7, _pct(0)),
    "docked_episodes": ("docked", 7, str),
    "violation_episode_rate": ("h1<0 eps", 8, _pct(0)),
    "violating_episodes": ("viol. eps", 9, str),
    "violation_ucb95": ("P(viol.) 95% UCB", 16, lambda v: f"{v:.2e}"),
    "violating_steps": ("viol. steps", 11, str),
    "lock_lost_episode_rate": ("lock lost", 9, _pct(0)),
    "lock_lost_episodes": ("lock lost eps", 13, str),
    "min_h1": ("min h1", 10, lambda v: f"{v:.3g}"),
    "violation_time_fraction": ("time h1<0", 9, _pct(2)),
    "median_time_to_dock": ("t dock [s]", 10, lambda v: f"{v:.1f}"),
    "mean_correction": ("correction", 10, lambda v: f"{v:.3f}"),
    "relaxed_solves": ("relaxed", 8, str),
    "fallback_solves": ("fallback", 8, str),
    "stall_episode_rate": ("stalled", 7, _pct(0)),
    "stalled_episodes": ("stalled eps", 11, str),
    "off_table_episode_rate": ("off table", 9, _pct(0)),
    "off_table_episodes": ("off table eps", 13, str),
}
"""Each summary field's title, width and format, for the text tables."""

TEXT_COLUMNS = ("agent", "shield")


def format_table(table: list[dict[str, Any]], columns: Iterable[str]) -> str:
    """The rows ``table`` as a fixed-width text table of the fields ``columns`` (:data:`COLUMNS`).

    Text columns are left-aligned, numbers right-aligned; a missing value (``None``,
    as NaN is stored in JSON) prints as ``-``.
    """
    columns = tuple(columns)
    unknown = [c for c in columns if c not in COLUMNS]
    if unknown:
        raise ValueError(f"unknown table column(s) {unknown}; known: {list(COLUMNS)}")

    def cell(key: str, text: str) -> str:
        width = COLUMNS[key][1]
        return f"{text:<{width}s}" if key in TEXT_COLUMNS else f"{text:>{width}s}"

    head = " ".join(cell(k, COLUMNS[k][0]) for k in columns)
    lines = [head, "-" * len(head)]
    for row in table:
        lines.append(" ".join(cell(k, "-" if row[k] is None else COLUMNS[k][2](row[k])) for k in columns))
    return "\n".join(lines)

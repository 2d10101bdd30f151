"""Figures: the paper's four-panel study figures and the evaluation plots. matplotlib is imported lazily."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from slider_gym.config import SliderConfig
from slider_gym.render import draw_fov_wedge, draw_scene


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def study_figure(result, path: str | Path | None = None):
    """Four panels: xy path with FOV wedges, states, commanded vs tracked velocities, barriers.

    ``result`` is an :class:`experiments.studies.CaseResult` (its config draws the scene).
    Saves a PNG to ``path`` if given.
    """
    cfg = result.config
    plt = _plt()
    ep, t = result.episode, result.t
    fig, axes = plt.subplots(2, 2, figsize=(13, 10))
    ax = axes[0, 0]
    draw_scene(ax, cfg, state=None, trail=ep.states[:, :2])
    idx = np.unique(np.linspace(0, len(ep.states) - 1, 7).astype(int))
    for i in idx:
        draw_fov_wedge(ax, ep.states[i], cfg.theta_v, 0.5, color="tab:blue", alpha=0.25)
    ax.plot(*ep.states[0, :2], "o", color="tab:green", label="start")
    if np.isfinite(result.lock_time) and result.lock_time > 0:
        i = int(round(result.lock_time / cfg.dt))
        ax.plot(*ep.states[i, :2], "*", color="tab:purple", ms=14, label=f"lock at t = {result.lock_time:.2f} s")
    pad = 0.5
    xs, ys = ep.states[:, 0], ep.states[:, 1]
    ax.set_xlim(min(xs.min(), -4 * cfg.a) - pad, max(xs.max(), 0.5) + pad)
    ax.set_ylim(min(ys.min(), -2.2 * cfg.a) - pad, max(ys.max(), 2.2 * cfg.a) + pad)
    ax.set_xlabel("$r_x$ [m]")
    ax.set_ylabel("$r_y$ [m]")
    x0 = result.initial_state
    ax.set_title(f"path from ({x0[0]:.2f}, {x0[1]:.2f}) m, $\\theta_0$ = {x0[2]:.2f} rad")
    ax.legend(loc="lower left", fontsize=8)

    ax = axes[0, 1]
    ax.plot(t, ep.states[:, 0], label="$r_x$ [m]")
    ax.plot(t, ep.states[:, 1], label="$r_y$ [m]")
    ax.plot(t, np.mod(ep.states[:, 2], 2 * np.pi), label="$\\theta$ mod $2\\pi$ [rad]")
    ax.axhline(np.pi, color="gray", ls=":", lw=1)
    ax.set_xlabel("t [s]")
    ax.set_title("states: position -> 0, heading -> $\\pi$")
    ax.legend(fontsize=8)

    ax = axes[1, 0]
    names = ["$\\bar v_x$ [m/s]", "$\\bar v_y$ [m/s]", "$\\omega_z$ [rad/s]"]
    for j, color in enumerate(["tab:blue", "tab:orange", "tab:green"]):
        ax.step(t[:-1], result.commanded[:, j], where="post", color=color, lw=1.2, label=f"commanded {names[j]}")
        ax.plot(t, result.tracked[:, j], color=color, ls="--", lw=1, label=f"tracked {names[j]}")
    for b in (cfg.u_max[0], -cfg.u_max[0]):
        ax.axhline(b, color="gray", ls=":", lw=1)
    ax.set_xlabel("t [s]")
    ax.set_title("inertial velocities: commanded by the shield vs tracked by the inner loop")
    ax.legend(fontsize=7, ncol=2)

    ax = axes[1, 1]
    ax.plot(t, ep.h[:, 0], color="tab:red", label="$h_1$ [m$^4$] (left)")
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.set_ylabel("$h_1$ [m$^4$]")
    ax2 = ax.twinx()
    ax2.plot(t, ep.h[:, 1], color="tab:blue", label="$h_2$ [rad]")
    ax2.plot(t, ep.h[:, 2], color="tab:cyan", label="$h_3$ [rad]")
    ax2.axhline(0, color="k", lw=0.8)
    ax2.set_ylabel("$h_2, h_3$ [rad]")
    if np.isfinite(result.lock_time) and result.lock_time > 0:
        ax2.axvline(result.lock_time, color="tab:purple", ls="--", lw=1, label="lock reached")
    ax.set_xlabel("t [s]")
    ax.set_title(f"barriers (min $h_1$ = {ep.h[:, 0].min():.2e})")
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax2.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=8, loc="upper right")

    fig.suptitle(f"Case {result.case} ({result.name}): {result.description}", fontsize=12)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def rates_figure(table: list[dict[str, Any]], path: str | Path):
    """Bar chart of docking success and cardioid-violation rates per agent, shield on and off."""
    plt = _plt()
    labels = [f"{r['agent']}\nshield {'on' if r['shield'] else 'off'}" for r in table]
    x = np.arange(len(table))
    fig, ax = plt.subplots(figsize=(max(6, 1.4 * len(table)), 4.5))
    ax.bar(x - 0.2, [100 * r["success_rate"] for r in table], 0.4, label="docked [% episodes]", color="tab:green")
    ax.bar(x + 0.2, [100 * r["violation_episode_rate"] for r in table], 0.4,
           label="h1 < 0 [% episodes]", color="tab:red")
    ax.set_xticks(x, labels, fontsize=8)
    ax.set_ylim(0, 105)
    ax.set_ylabel("% of episodes")
    ax.legend()
    ax.set_title("docking success and keep-out violations, with and without the shield")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def trajectories_figure(paths: dict[str, list[np.ndarray]], config: SliderConfig, path: str | Path,
                        title: str = "trajectories with and without the shield"):
    """Overlay of xy paths around the cardioid; ``paths`` maps a legend label to a list of (T, 2) paths."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 7))
    draw_scene(ax, config)
    colors = ["tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown"]
    for (label, items), color in zip(paths.items(), colors):
        for i, xy in enumerate(items):
            ax.plot(xy[:, 0], xy[:, 1], color=color, lw=1, alpha=0.8, label=label if i == 0 else None)
            ax.plot(*xy[0], "o", color=color, ms=3)
    ax.set_xlim(-4.5, 4.5)
    ax.set_ylim(-4.5, 4.5)
    ax.set_xlabel("$r_x$ [m]")
    ax.set_ylabel("$r_y$ [m]")
    ax.legend(loc="lower left", fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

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


_STATUS_COLOURS = ("#4daf4a", "#ff9f1c", "#d7263d")  # optimal, relaxed, fallback


def _offset_label(offset: float, theta_v: float) -> str:
    for value, text in ((0.0, "0"), (theta_v, "\\theta_v"), (2 * theta_v, "2\\theta_v"), (np.pi / 2, "\\pi/2"),
                        (np.pi, "\\pi")):
        if abs(offset - value) < 1e-12:
            return f"${text}$"
    return f"{offset:.2f} rad"


def feasibility_figure(fmap, config: SliderConfig, path: str | Path):
    """One panel per heading offset: the shield's status at rest on the grid, with the cardioid.

    ``fmap`` is an :class:`experiments.maps.FeasibilityMap`.
    """
    plt = _plt()
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from slider_gym.render import cardioid_xy

    k = len(fmap.offsets)
    panels = k + (fmap.cone is not None)
    cols = min(panels, 3)
    rows = -(-panels // cols)
    fig, grid = plt.subplots(rows, cols, figsize=(4.0 * cols + 0.5, 4.0 * rows), squeeze=False)
    axes = grid.reshape(1, -1)
    for ax in axes[0][panels:]:
        ax.set_visible(False)
    cmap = ListedColormap(_STATUS_COLOURS)
    dx = fmap.x[1] - fmap.x[0] if len(fmap.x) > 1 else 1.0
    ext = (fmap.x[0] - dx / 2, fmap.x[-1] + dx / 2, fmap.y[0] - dx / 2, fmap.y[-1] + dx / 2)
    card = cardioid_xy(config.a)
    for i, ax in enumerate(axes[0][:k]):
        ax.imshow(fmap.status[i], origin="lower", extent=ext, cmap=cmap, vmin=-0.5, vmax=2.5, interpolation="nearest")
        ax.plot(card[:, 0], card[:, 1], color="k", lw=1.0)
        ax.plot([0], [0], "o", color="#ffcc00", mec="k", ms=5)
        frac = fmap.fractions()[i]
        ax.set_title(f"$\\theta - \\psi$ = {_offset_label(fmap.offsets[i], config.theta_v)}\n"
                     f"optimal {100 * frac['optimal']:.0f}%, relaxed {100 * frac['relaxed']:.0f}%, "
                     f"fallback {100 * frac['fallback']:.0f}%", fontsize=8.5)
        ax.set_xlabel("$r_x$ [m]")
        ax.set_aspect("equal")
    if fmap.cone is not None:
        ax = axes[0, k]
        outside = fmap.h1 >= 0
        im = ax.imshow(fmap.cone, origin="lower", extent=ext, cmap="magma", vmin=0.0,
                       vmax=float(np.max(fmap.cone[outside], initial=1.0)), interpolation="nearest")
        ax.plot(card[:, 0], card[:, 1], color="w", lw=1.0)
        ax.plot([0], [0], "o", color="#ffcc00", mec="k", ms=5)
        ax.set_title(f"feasible heading cone: largest $\\theta - \\psi$\n"
                     f"with the hard QP feasible (median {np.median(fmap.cone[outside]):.2f} rad outside)",
                     fontsize=8.5)
        ax.set_xlabel("$r_x$ [m]")
        ax.set_aspect("equal")
        cbar = fig.colorbar(im, ax=ax, shrink=0.8)
        cbar.set_label("[rad]")
    for row in grid:
        row[0].set_ylabel("$r_y$ [m]")
    handles = [Patch(color=c, label=n) for c, n in zip(_STATUS_COLOURS, ("optimal (hard QP feasible)",
                                                                       "relaxed (lock rows softened)",
                                                                       "fallback (cardioid row infeasible)"))]
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    fig.legend(handles=handles, loc="upper center", ncol=3, fontsize=9, frameon=False, bbox_to_anchor=(0.5, 0.02))
    u = ", ".join(f"{v:g}" for v in fmap.u_policy)
    fig.suptitle(f"shield status at rest (v = 0, u_policy = ({u}), lock rows at theta_v = {fmap.theta_v:.3f} rad),\n"
                 f"heading theta relative to the port's bearing psi", fontsize=10)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def dock_time_figure(maps: dict, config: SliderConfig, path: str | Path, label: str = ""):
    """One panel per agent: time to dock [s] from each start (at rest, facing the port), failures marked.

    ``maps`` maps an agent name to an :class:`experiments.maps.DockTimeMap`; ``label`` is appended to
    each panel's title (say, the station). The starts are positions relative to the port at t = 0.
    """
    plt = _plt()
    from matplotlib.lines import Line2D

    names = list(maps)
    fig, axes = plt.subplots(1, len(names), figsize=(5.2 * len(names) + 1.0, 5.0), squeeze=False)
    finite = np.concatenate([m.time[np.isfinite(m.time)] for m in maps.values()] + [np.array([0.0, 1.0])])
    vmin, vmax = 0.0, float(np.ceil(finite.max() / 5.0) * 5.0)
    mesh = None
    for ax, name in zip(axes[0], names):
        m = maps[name]
        dx = m.x[1] - m.x[0] if len(m.x) > 1 else 1.0
        xe = np.concatenate((m.x - dx / 2, [m.x[-1] + dx / 2]))
        ye = np.concatenate((m.y - dx / 2, [m.y[-1] + dx / 2]))
        mesh = ax.pcolormesh(xe, ye, np.ma.masked_invalid(m.grid()), cmap="viridis", vmin=vmin, vmax=vmax)
        draw_scene(ax, config)
        fail = m.outcome != "docked"
        for outcome, marker in (("timeout", "x"), ("collided", "X"), ("off table", "s")):
            sel = m.outcome == outcome
            if sel.any():
                ax.plot(m.starts[sel, 0], m.starts[sel, 1], marker, color="#d7263d", ms=7, mew=2, ls="none")
        if m.stalled.any():
            ax.plot(m.starts[m.stalled, 0], m.starts[m.stalled, 1], "o", mfc="none", mec="k", ms=11, ls="none")
        docked = np.isfinite(m.time)
        med = np.median(m.time[docked]) if docked.any() else float("nan")
        ax.set_title(f"{name}, shield on{label}: docked {docked.sum()}/{len(m.time)}, median {med:.1f} s"
                     + (f", {fail.sum()} failed" if fail.any() else ""), fontsize=10)
        ax.set_xlim(xe[0], xe[-1])
        ax.set_ylim(ye[0], ye[-1])
        ax.set_xlabel("$r_x$ [m]")
        ax.set_ylabel("$r_y$ [m]")
    cbar = fig.colorbar(mesh, ax=axes[0].tolist(), shrink=0.9)
    cbar.set_label("time to dock [s]")
    legend = [Line2D([], [], marker="x", color="#d7263d", ls="none", mew=2, label="timeout (60 s)"),
              Line2D([], [], marker="X", color="#d7263d", ls="none", label="collided"),
              Line2D([], [], marker="s", color="#d7263d", ls="none", label="left the table"),
              Line2D([], [], marker="o", mfc="none", mec="k", ls="none", label="stalled")]
    axes[0, 0].legend(handles=legend, loc="lower left", fontsize=7.5, framealpha=0.9)
    fig.suptitle("time to dock from rest, heading at the port's bearing (blank cells: inside the keep-out "
                 "or its start clearance)", fontsize=10)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)

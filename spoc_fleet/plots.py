"""Figures people would rather see than read: sensor layout + AR curve, and flight paths."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .core.behaviour import ar_force
from .core.fileio import atomic_path
from .core.behaviour import AR
from .core.genome import Genome
from .core.mission import Mission


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_layout(ax, genome: Genome, mission: Mission, annotate: bool = True) -> None:
    """Top-down copter (north up, east right) with each enabled sensor's cone to scale (thesis fig. 6.11)."""
    from matplotlib.patches import Circle, Wedge

    r_frame = mission.vehicle.frame_radius_m
    ax.add_patch(Circle((0, 0), r_frame, fill=False, lw=1.5, color="k"))
    max_r = r_frame
    for i, s in enumerate(genome.sensors):
        if not s.enabled:
            continue
        b = s.yaw_rad  # clockwise from north; plot x = east, y = north
        mx, my = r_frame * math.sin(b), r_frame * math.cos(b)
        theta = 90.0 - math.degrees(b)  # matplotlib angle, counter-clockwise from east
        ax.add_patch(Wedge((mx, my), s.range_m, theta - s.fov_deg / 2, theta + s.fov_deg / 2,
                           alpha=0.25, color="tab:blue", lw=0))
        ax.plot([mx], [my], "o", color="tab:blue", ms=3)
        if annotate:
            lx, ly = (s.range_m * 0.55 + r_frame) * math.sin(b), (s.range_m * 0.55 + r_frame) * math.cos(b)
            ax.text(lx, ly, str(i), fontsize=7, ha="center", va="center")
        max_r = max(max_r, s.range_m + r_frame)
    ax.annotate("", xy=(0, max_r * 0.25), xytext=(0, 0), arrowprops=dict(arrowstyle="->", color="k"))
    ax.text(0, max_r * 0.28, "front (N)", ha="center", fontsize=8)
    lim = max_r * 1.05
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title(f"{genome.n_enabled} sensors (cones to scale)")


def draw_ar(ax, genome: Genome, mission: Mission, r_max_m: float | None = None) -> None:
    """AR force magnitude over distance; positive attracts."""
    r_max = r_max_m or max([s.range_m for s in genome.sensors if s.enabled] + [mission.sensors.range_m_max])
    r = np.linspace(0.05, r_max, 400)
    pc = genome.pc(mission.behaviour)
    f = ar_force(AR[genome.ar_function].id, r, genome.pa, genome.pb, pc)
    ax.plot(r, f, color="tab:red")
    ax.axhline(0, color="k", lw=0.8)
    if AR[genome.ar_function].has_comfort_distance:
        d = mission.behaviour.comfort_distance_m
        ax.axvline(d, color="grey", ls="--", lw=0.8)
        ax.text(d, ax.get_ylim()[1] * 0.9, f" d = {d} m", fontsize=8)
    ax.set_xlabel("distance [m]")
    ax.set_ylabel("AR force [N] (+ attracts)")
    ax.set_title(f"AR {genome.ar_function}: Pa = {genome.pa:.3g}, Pb = {genome.pb:.3g}")
    ax.set_ylim(max(ax.get_ylim()[0], -20), min(ax.get_ylim()[1], 40))


def plot_genome(genome: Genome, mission: Mission, path: Path) -> None:
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 5))
    draw_layout(a, genome, mission)
    draw_ar(b, genome, mission)
    fig.tight_layout()
    _save(fig, path)


def draw_paths(ax, positions_ned: np.ndarray, title: str = "") -> None:
    """Top-down flight paths (north up), leader (copter 0) grey, like thesis figure 6.7."""
    pos = np.asarray(positions_ned)
    for c in range(pos.shape[1]):
        colour = "grey" if c == 0 else f"C{c % 10}"
        ax.plot(pos[:, c, 1], pos[:, c, 0], color=colour, lw=1.2 if c else 1.8, label="leader" if c == 0 else None)
        ax.plot(pos[0, c, 1], pos[0, c, 0], "o", color=colour, ms=3)
        ax.plot(pos[-1, c, 1], pos[-1, c, 0], "x", color=colour, ms=5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.grid(alpha=0.3)
    ax.set_title(title, fontsize=9)


def plot_paths(runs: list[np.ndarray], path: Path, titles: list[str] | None = None, suptitle: str = "") -> None:
    """One panel per run: o start, x end."""
    plt = _plt()
    n = len(runs)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.5 * cols, 4.2 * rows), squeeze=False)
    for i, ax in enumerate(axes.flat):
        if i < n:
            draw_paths(ax, runs[i], titles[i] if titles else f"run {i}")
        else:
            ax.axis("off")
    axes.flat[0].legend(loc="best", fontsize=7)
    if suptitle:
        fig.suptitle(suptitle)
    fig.tight_layout()
    _save(fig, path)


def _save(fig, path: Path) -> None:
    path = Path(path)
    with atomic_path(path, "plot") as tmp:
        fig.savefig(tmp, dpi=120, format=path.suffix.lstrip(".") or "png")
    _plt().close(fig)

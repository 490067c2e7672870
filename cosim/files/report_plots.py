"""The report's figures: the paper's Fig. 10 (speed profiles of every v0 in one plot) and
Table I as heat maps on one colour scale, in the paper's orientation. matplotlib is imported
inside the functions only."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from cosim.files.plots import (
    draw_speed_profiles,
    new_figure,
    read_speed_profile,
    save_figure,
    speed_profile_legend,
)

__all__ = ["speed_overlay_plot", "table1_heatmaps"]

LABEL = {"paper": "paper's law", "learned-jacobian": "learned Jacobian"}


def speed_overlay_plot(sweeps: Mapping[tuple[str, str], list[dict]], root: Path,
                       path: Path) -> None:
    """One panel per (family, controller): the spot's speed on the surface over time for
    every v0 of the sweep (mm/s, solid), with each v0 dashed in the same colour; one legend
    for all panels. ``sweeps``: the cases' records (``cases.jsonl``) of
    ``root/<family>/table2/<controller>``, whose case folders hold their ``frames.csv``."""
    keys = sorted(sweeps)
    fig = new_figure(4.2 * len(keys), 4.4)
    axes = fig.subplots(1, len(keys), squeeze=False, sharey=True)[0]
    colors: dict[float, str] = {}
    for ax, key in zip(axes, keys, strict=True):
        family, controller = key
        folder = root / family / "table2" / controller
        profiles = [(case["sampled"]["controller.speed"] * 1e3,
                     *read_speed_profile(folder / case["folder"] / "frames.csv"))
                    for case in sweeps[key]
                    if case.get("folder") and (folder / case["folder"] / "frames.csv").is_file()]
        draw_speed_profiles(ax, profiles, colors)
        ax.set_title(f"{family}: {LABEL.get(controller, controller)}", fontsize=10)
    axes[0].set_ylabel("spot speed on the surface (mm/s)")
    handles = speed_profile_legend(colors)
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8)
    fig.suptitle("Speed profiles (paper Fig. 10)", fontsize=11)
    save_figure(fig, path)


def _grid(cases: list[dict], alphas: list[float]) -> tuple[np.ndarray, np.ndarray]:
    values = np.full((len(alphas), len(alphas)), np.nan)
    ok = np.zeros_like(values, dtype=bool)
    for case in cases:
        i = alphas.index(case["sampled"]["controller.alpha1"])
        j = alphas.index(case["sampled"]["controller.alpha2"])
        rms = (case.get("metrics_converged") or {}).get("e_w_mm", {}).get("rms")
        values[i, j] = math.nan if rms is None else rms
        ok[i, j] = case["status"] == "completed"
    return values, ok


def _paper_grid(paper: list[dict], alphas: list[float]) -> np.ndarray:
    values = np.full((len(alphas), len(alphas)), np.nan)
    for r in paper:
        i, j = alphas.index(float(r["alpha1"])), alphas.index(float(r["alpha2"]))
        values[i, j] = float(r["rms_mm"]) if r["rms_mm"] else np.nan
    return values


def table1_heatmaps(grids: Mapping[str, list[dict]], paper: list[dict], path: Path) -> None:
    """The paper's Table I beside ours for each family (its cases' records), one logarithmic
    colour scale for all; alpha1 down the rows (0.1 at the top) and alpha2 across, as the paper
    prints it; X marks a run that did not complete (the paper's failed tests), explained in the
    legend."""
    from matplotlib import colormaps
    from matplotlib.colors import LogNorm
    from matplotlib.lines import Line2D

    alphas = sorted({float(r["alpha1"]) for r in paper})
    paper_values = _paper_grid(paper, alphas)
    panels = [("paper (Table I)", paper_values, ~np.isnan(paper_values))]
    for family, cases in grids.items():
        panels.append((f"ours, {family}", *_grid(cases, alphas)))
    finite = np.concatenate([v[ok & np.isfinite(v)] for _, v, ok in panels])
    norm = LogNorm(vmin=max(float(finite.min()), 1e-4), vmax=float(finite.max()))
    cmap = colormaps["viridis_r"].with_extremes(bad="0.85")
    fig = new_figure(4.3 * len(panels) + 1.2, 4.8)
    axes = fig.subplots(1, len(panels), squeeze=False, sharey=True)[0]
    for ax, (title, values, ok) in zip(axes, panels, strict=True):
        image = ax.imshow(np.where(ok, values, np.nan), cmap=cmap, norm=norm)
        _cells(ax, values, ok, norm)
        ticks = [f"{a:g}" for a in alphas]
        ax.set_xticks(range(len(alphas)), ticks)
        ax.set_yticks(range(len(alphas)), ticks)
        ax.set(title=title, xlabel="alpha2 (1/mm)")
        ax.title.set_fontsize(10)
    axes[0].set_ylabel("alpha1 (1/mm^2)")
    fig.colorbar(image, ax=axes.tolist(), label="RMS e_w after convergence (mm)", shrink=0.85)
    fig.legend(handles=[Line2D([], [], ls="none", marker="X", color="C3", ms=9,
                               label="X: the run did not complete (the paper: test failed)")],
               loc="outside lower center", fontsize=8)
    fig.suptitle("Table I: the paper's law's gains, RMS e_w after convergence (mm)",
                 fontsize=11)
    save_figure(fig, path)


def _cells(ax: object, values: np.ndarray, ok: np.ndarray, norm: object) -> None:
    """Each cell's value, or X where the run did not complete."""
    for (i, j), value in np.ndenumerate(values):
        if not ok[i, j]:
            ax.text(j, i, "X", ha="center", va="center", color="C3", fontweight="bold")
        elif math.isfinite(value):
            ax.text(j, i, f"{value:.3f}", ha="center", va="center", fontsize=6.5,
                    color="k" if norm(value) < 0.5 else "w")

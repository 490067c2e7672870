"""The report's figures: the paper's Fig. 10 (speed profiles of every v0 in one plot) and
Table I as heat maps on one colour scale, in the paper's orientation."""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from cosim.files.plots import plt, save_figure

__all__ = ["speed_overlay_plot", "table1_heatmaps"]

LABEL = {"paper": "paper's law", "learned-jacobian": "learned Jacobian"}


def _frames(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in ("time", "speed_mm_s")}


def speed_overlay_plot(sweeps: Mapping[tuple[str, str], list[dict]], root: Path,
                       path: Path) -> None:
    """One panel per (family, controller): the spot's speed on the surface over time for
    every v0 of the sweep (mm/s), with each v0 dashed. ``sweeps``: the cases' records
    (``cases.jsonl``) of ``root/<family>/table2/<controller>``, whose case folders hold their
    ``frames.csv``."""
    keys = sorted(sweeps)
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.8), squeeze=False,
                             sharey=True)
    for ax, key in zip(axes[0], keys, strict=True):
        family, controller = key
        for k, case in enumerate(sweeps[key]):
            v0 = case["sampled"]["controller.speed"] * 1e3
            frames = root / family / "table2" / controller / (case.get("folder") or "")
            if not case.get("folder") or not (frames / "frames.csv").is_file():
                continue
            data = _frames(frames / "frames.csv")
            color = f"C{k % 10}"
            ax.plot(data["time"], data["speed_mm_s"], color=color, lw=1.2,
                    label=f"v0 = {v0:g} mm/s")
            ax.axhline(v0, color=color, ls="--", lw=0.7)
        ax.set(title=f"{family}: {LABEL.get(controller, controller)}", xlabel="time (s)")
        ax.title.set_fontsize(10)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("spot speed on the surface (mm/s)")
    axes[0][-1].legend(fontsize=7, loc="lower right")
    fig.suptitle("Speed profiles (paper Fig. 10): solid measured, dashed v0", fontsize=11)
    fig.tight_layout()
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


def table1_heatmaps(grids: Mapping[str, list[dict]], paper: list[dict], path: Path) -> None:
    """The paper's Table I beside ours for each family (its cases' records), one logarithmic
    colour scale for all; alpha1 down the rows (0.1 at the top) and alpha2 across, as the paper
    prints it; X marks a run that did not complete (the paper's failed tests)."""
    from matplotlib.colors import LogNorm

    alphas = sorted({float(r["alpha1"]) for r in paper})
    paper_values = np.full((len(alphas), len(alphas)), np.nan)
    for r in paper:
        i, j = alphas.index(float(r["alpha1"])), alphas.index(float(r["alpha2"]))
        paper_values[i, j] = float(r["rms_mm"]) if r["rms_mm"] else np.nan
    panels = [("paper (Table I)", paper_values, ~np.isnan(paper_values))]
    for family, cases in grids.items():
        panels.append((f"ours, {family}", *_grid(cases, alphas)))
    finite = np.concatenate([v[ok & np.isfinite(v)] for _, v, ok in panels])
    norm = LogNorm(vmin=max(float(finite.min()), 1e-4), vmax=float(finite.max()))
    fig, axes = plt.subplots(1, len(panels), figsize=(4.3 * len(panels), 4.2), squeeze=False)
    for ax, (title, values, ok) in zip(axes[0], panels, strict=True):
        image = ax.imshow(np.where(ok, values, np.nan), cmap="viridis_r", norm=norm)
        for (i, j), value in np.ndenumerate(values):
            if not ok[i, j]:
                ax.text(j, i, "X", ha="center", va="center", color="C3", fontweight="bold")
            else:
                ax.text(j, i, f"{value:.3f}", ha="center", va="center", fontsize=6.5,
                        color="k" if norm(value) < 0.5 else "w")
        ticks = [f"{a:g}" for a in alphas]
        ax.set_xticks(range(len(alphas)), ticks)
        ax.set_yticks(range(len(alphas)), ticks)
        ax.set(title=title, xlabel="alpha2 (1/mm)")
        if ax is axes[0][0]:
            ax.set_ylabel("alpha1 (1/mm^2)")
        ax.title.set_fontsize(10)
    fig.colorbar(image, ax=axes[0].tolist(), label="RMS e_w after convergence (mm)",
                 shrink=0.85)
    fig.suptitle("Table I: the paper's law's gains (X: the run did not complete)", fontsize=11)
    save_figure(fig, path)

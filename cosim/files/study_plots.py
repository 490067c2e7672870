"""Plots of a study or sweep (matplotlib, PNG): success rate and RMS e_w per varied parameter
(``parameters.png``), a two-key grid as a heat map in the paper's orientation (``heatmap.png``,
and for the gain grid the paper's Table I on the same layout and the same colour scale,
``heatmap-paper.png``), a one-key grid against its value (``sweep.png``) and, for a sweep of v0
with case folders, every case's speed profile (``overlay.png``, the paper's Fig. 10).

Each takes plain data: the analysis (``summary.json``'s content), the grid and the records
(``cases.jsonl``), in grid order with the first key outermost. Every axis says its unit
(``cosim.files.plots.axis_label``); matplotlib is imported inside the functions only. Each
``*_plot`` writes the figure its ``*_figure`` draws.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cosim.files.case_files import COMPLETED
from cosim.files.plots import (
    axis_label,
    draw_speed_profiles,
    new_figure,
    read_speed_profile,
    save_figure,
    speed_profile_legend,
)

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

__all__ = ["grid_heatmap_figure", "grid_heatmap_plot", "grid_line_figure", "grid_line_plot",
           "heatmap_norm", "heatmap_pair_plots", "parameter_figure", "parameter_plot",
           "speed_overlay_figure", "speed_overlay_plot"]

# one heat map's values: RMS e_w (mm, None where unknown) and completed-or-not per grid point
HeatValues = tuple[Sequence[float | None], Sequence[bool]]


def _label(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _numeric(values: Sequence[Any]) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


def _converged_rms(record: Mapping[str, Any], key: str) -> float:
    table = (record.get("metrics_converged") or {}).get(key)
    value = table.get("rms") if table else None
    return math.nan if value is None else float(value)


# ---- studies: per varied parameter ----

def _bin_positions(bins: Sequence[Mapping[str, Any]]) -> tuple[np.ndarray, list[str] | None]:
    """Bin centres, or positions 0.. and labels when the bins are categories."""
    if all(_numeric((b["low"], b["high"])) for b in bins):
        return np.array([(b["low"] + b["high"]) / 2 for b in bins], float), None
    return np.arange(len(bins), dtype=float), [_label(b["low"]) for b in bins]


def parameter_figure(summary: Mapping[str, Any]) -> Figure:
    """Per varied parameter, side by side: the success rate (0..1) and the median RMS e_w of
    the completed cases (mm, from 0, so that noise does not look like a trend), each point
    with its case count; the envelope limit, if any, as a dotted line."""
    keys = list(summary["by_parameter"])
    fig = new_figure(11, 2.8 * len(keys) + 0.6)
    axes = fig.subplots(len(keys), 2, squeeze=False)
    limits = (summary.get("envelope") or {}).get("limits", {})
    for (rate_ax, rms_ax), key in zip(axes, keys, strict=True):
        bins = summary["by_parameter"][key]
        x, labels = _bin_positions(bins)
        rate = [math.nan if b["success_rate"] is None else b["success_rate"] for b in bins]
        rms = [math.nan if b["rms_e_w_mm_median"] is None else b["rms_e_w_mm_median"]
               for b in bins]
        style = "o-" if labels is None else "o"
        rate_ax.plot(x, rate, style, color="C0", label="success rate")
        rms_ax.plot(x, rms, style, color="C3", label="median RMS e_w (completed cases)")
        for b, xi, yi in zip(bins, x, rate, strict=True):
            rate_ax.annotate(f"{b['cases']}", (xi, yi), textcoords="offset points",
                             xytext=(0, 5), ha="center", fontsize=7, color="0.3")
        rate_ax.set(ylabel="success rate (share)", ylim=(-0.05, 1.12))
        rms_ax.set(ylabel="median RMS e_w (mm)")
        rms_ax.set_ylim(bottom=0, top=max(np.nanmax(rms + [0.0]) * 1.25, 1e-3))
        for ax in (rate_ax, rms_ax):
            ax.set_xlabel(axis_label(key, labels or ()))
            if labels is not None:
                ax.set_xticks(x, labels)
                ax.set_xlim(-0.5, len(labels) - 0.5)
            if limits.get(key) is not None:
                ax.axvline(limits[key], color="k", ls=":", lw=1, label="envelope limit")
            ax.grid(alpha=0.3)
            ax.legend(loc="lower left", fontsize=7)
    fig.suptitle(f"{summary['study']}: success rate and RMS e_w per parameter "
                 "(numbers: cases per point)", fontsize=10)
    return fig


def parameter_plot(summary: Mapping[str, Any], path: Path) -> None:
    """Write ``parameter_figure`` as PNG (``parameters.png`` of a study)."""
    save_figure(parameter_figure(summary), path)


# ---- two-key grids (the paper's Table I) ----

def _heat_grid(grid: Mapping[str, Sequence[Any]],
               values: HeatValues) -> tuple[np.ndarray, np.ndarray]:
    """RMS e_w (mm) and completed-or-not as (rows, columns), the first key down the rows."""
    (_, rows), (_, cols) = grid.items()
    rms, completed = values
    out = np.array([math.nan if v is None else v for v in rms], float)
    out = out.reshape(len(rows), len(cols))
    return out, np.array(completed, bool).reshape(out.shape)


def heatmap_norm(grid: Mapping[str, Sequence[Any]], maps: Sequence[HeatValues]) -> Normalize:
    """One colour scale for several heat maps over ``grid``: their completed points' RMS e_w
    (mm), logarithmic when it spans more than a decade."""
    from matplotlib.colors import LogNorm, Normalize

    found = []
    for values in maps:
        rms, ok = _heat_grid(grid, values)
        found.append(rms[ok & np.isfinite(rms) & (rms > 0)])
    finite = np.concatenate([*found, np.empty(0)])
    if not finite.size:
        return Normalize(0.0, 1.0)
    low, high = float(finite.min()), float(finite.max())
    if high > 10 * low:
        return LogNorm(low, high)
    return Normalize(low, high if high > low else low + 1.0)


def grid_heatmap_figure(grid: Mapping[str, Sequence[Any]], rms: Sequence[float | None],
                        completed: Sequence[bool], title: str, norm: Normalize | None = None,
                        failed: str = "not completed") -> Figure:
    """Converged RMS e_w (mm) over a two-key grid, one value per grid point in grid order, as a
    table: the first key down the rows from the top (the paper's Table I: alpha1 down, alpha2
    across), points that did not complete marked X, the best completed one outlined, a legend
    for every mark; ``norm`` (``heatmap_norm``) to share a colour scale, ``failed`` says what
    an X is."""
    from matplotlib import colormaps

    (row_key, rows), (col_key, cols) = grid.items()
    values, ok = _heat_grid(grid, (rms, completed))
    norm = norm or heatmap_norm(grid, [(rms, completed)])
    fig = new_figure(max(1.0 * len(cols) + 3.5, 6.5), 0.7 * len(rows) + 2.8)
    ax = fig.subplots()
    cmap = colormaps["viridis_r"].with_extremes(bad="0.85")
    image = ax.imshow(np.ma.masked_invalid(np.where(ok, values, np.nan)), cmap=cmap, norm=norm,
                      origin="upper", aspect="auto")
    fig.colorbar(image, ax=ax, label="RMS e_w after convergence (mm)")
    _annotate_cells(ax, values, ok, norm)
    handles = _heatmap_legend(ax, values, ok, failed)
    ax.set_xticks(range(len(cols)), [_label(v) for v in cols])
    ax.set_yticks(range(len(rows)), [_label(v) for v in rows])
    ax.set(xlabel=axis_label(col_key, cols), ylabel=axis_label(row_key, rows))
    ax.xaxis.set_label_position("top")  # the columns' key above them, as in a table
    ax.xaxis.tick_top()
    fig.suptitle(f"{title}: RMS e_w after convergence (mm)", fontsize=10)
    if handles:
        fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8)
    return fig


def _annotate_cells(ax: Axes, grid: np.ndarray, ok: np.ndarray, norm: Normalize) -> None:
    """Each cell's value, or X where the case did not complete."""
    for (i, j), value in np.ndenumerate(grid):
        if not ok[i, j]:
            ax.text(j, i, "X", ha="center", va="center", color="C3", fontsize=16,
                    fontweight="bold")
        elif math.isfinite(value):  # dark text on the bright (low) end of viridis_r
            color = "k" if norm(value) < 0.5 else "w"
            ax.text(j, i, f"{value:.3g}", ha="center", va="center", fontsize=8, color=color)


def _heatmap_legend(ax: Axes, grid: np.ndarray, ok: np.ndarray, failed: str) -> list:
    """Outline the best completed case; the legend's handles for every mark drawn."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    handles = []
    if (~ok).any():
        handles.append(Line2D([], [], ls="none", marker="X", color="C3", ms=9,
                              label=f"X: {failed}"))
    if np.any(ok & np.isfinite(grid)):
        i, j = np.unravel_index(np.nanargmin(np.where(ok, grid, np.nan)), grid.shape)
        ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="C3", lw=2,
                               gid="best-case"))
        handles.append(Patch(fill=False, ec="C3", lw=2,
                             label="red box: lowest RMS e_w of the completed cases"))
    if np.any(ok & ~np.isfinite(grid)):
        handles.append(Patch(fc="0.85", label="grey: no value"))
    return handles


def grid_heatmap_plot(grid: Mapping[str, Sequence[Any]], rms: Sequence[float | None],
                      completed: Sequence[bool], title: str, path: Path,
                      norm: Normalize | None = None, failed: str = "not completed") -> None:
    """Write ``grid_heatmap_figure`` as PNG."""
    save_figure(grid_heatmap_figure(grid, rms, completed, title, norm, failed), path)


def heatmap_pair_plots(grid: Mapping[str, Sequence[Any]], ours: HeatValues, paper: HeatValues,
                       title: str, out_dir: Path) -> list[Path]:
    """``heatmap.png`` (ours, titled ``title``) and ``heatmap-paper.png`` (the paper's Table I)
    over the same two-key grid, on one colour scale."""
    norm = heatmap_norm(grid, [ours, paper])
    paths = [Path(out_dir) / "heatmap.png", Path(out_dir) / "heatmap-paper.png"]
    grid_heatmap_plot(grid, *ours, title, paths[0], norm)
    grid_heatmap_plot(grid, *paper, "paper Table I", paths[1], norm,
                      failed="the test failed in the paper")
    return paths


# ---- one-key grids ----

_LINE_METRICS = (("e_w_mm", "RMS e_w (3D)"), ("e_L_mm", "RMS e_L (left image)"),
                 ("e_R_mm", "RMS e_R (right image)"))


def grid_line_figure(key: str, values: Sequence[Any], records: Sequence[Mapping[str, Any]],
                     title: str) -> Figure:
    """Converged RMS e_w, e_L and e_R (mm, those the records hold) against the one grid key:
    joined by lines for a number, markers side by side for categories; cases that did not
    complete marked X."""
    numeric = _numeric(values)
    x = np.array(values, float) if numeric else np.arange(len(values), dtype=float)
    fig = new_figure(8, 4.5)
    ax = fig.subplots()
    drawn = [(m, label) for m, label in _LINE_METRICS
             if all(m in (r.get("metrics_converged") or {}) for r in records)]
    for n, (metric, label) in enumerate(drawn):
        y = [_converged_rms(r, metric) for r in records]
        if numeric:
            ax.plot(x, y, "o-", lw=1, ms=4, label=label)
        else:  # no line across categories: each metric's markers beside the others
            ax.plot(x + (n - (len(drawn) - 1) / 2) * 0.12, y, "o", ms=6, label=label)
    failed = np.array([r["status"] != COMPLETED for r in records], bool)
    if failed.any():
        ax.plot(x[failed], np.full(failed.sum(), 0.03), "X", color="C3", ms=10,
                transform=ax.get_xaxis_transform(), label="not completed")
    if not numeric:
        ax.set_xticks(x, [_label(v) for v in values])
        ax.set_xlim(x[0] - 0.5, x[-1] + 0.5)
    ax.set(xlabel=axis_label(key, values), ylabel="RMS error after convergence (mm)",
           title=f"{title}: errors against {key}")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def grid_line_plot(key: str, values: Sequence[Any], records: Sequence[Mapping[str, Any]],
                   title: str, path: Path) -> None:
    """Write ``grid_line_figure`` as PNG (``sweep.png``)."""
    save_figure(grid_line_figure(key, values, records, title), path)


# ---- a sweep of v0: the paper's Fig. 10 ----

def speed_overlay_figure(records: Sequence[Mapping[str, Any]], out_dir: Path,
                         title: str) -> Figure:
    """The paper's Fig. 10 for a grid over ``controller.speed`` with case folders: every case's
    speed on the surface over time (mm/s, solid; ``read_speed_profile``), its v0 dashed in the
    same colour, one legend; cases without a folder or ``frames.csv`` are left out."""
    profiles = []
    for record in records:
        frames = Path(out_dir) / (record.get("folder") or "") / "frames.csv"
        if record.get("folder") and frames.is_file():
            profiles.append((record["sampled"]["controller.speed"] * 1e3,
                             *read_speed_profile(frames)))
    fig = new_figure(9, 4.8)
    ax = fig.subplots()
    colors = draw_speed_profiles(ax, profiles)
    ax.set_ylabel("spot speed on the surface (mm/s)")
    fig.legend(handles=speed_profile_legend(colors), loc="outside right upper", fontsize=8)
    fig.suptitle(f"{title}: speed profiles (paper Fig. 10)", fontsize=10)
    return fig


def speed_overlay_plot(records: Sequence[Mapping[str, Any]], out_dir: Path, title: str,
                       path: Path) -> None:
    """Write ``speed_overlay_figure`` as PNG (``overlay.png``)."""
    save_figure(speed_overlay_figure(records, out_dir, title), path)

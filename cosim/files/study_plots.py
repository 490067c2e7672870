"""Plots of a study or sweep (matplotlib, PNG): success rate and RMS e_w per varied parameter
(``parameters.png``), a two-key grid as a heat map (``heatmap.png``, and the paper's Table I
on the same layout, ``heatmap-paper.png``), a one-key grid as a line plot (``sweep.png``).

Each takes plain data: the analysis (``summary.json``'s content), the grid and the records
(``cases.jsonl``), in grid order with the first key outermost.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cosim.files.case_files import COMPLETED
from cosim.files.plots import plt, save_figure

__all__ = ["grid_heatmap_plot", "grid_line_plot", "parameter_plot"]


def _label(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _number(value: Any) -> float:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) \
        else math.nan


def _converged_rms(record: Mapping[str, Any], key: str) -> float:
    table = record.get("metrics_converged", {}).get(key)
    value = table.get("rms") if table else None
    return math.nan if value is None else float(value)


def parameter_plot(summary: Mapping[str, Any], path: Path) -> None:
    """Success rate and median RMS e_w (mm, completed cases) against each varied parameter,
    one panel per parameter; the envelope limit, if any, as a dotted line."""
    keys = list(summary["by_parameter"])
    fig, axes = plt.subplots(len(keys), 1, figsize=(8, 2.6 * len(keys)), squeeze=False)
    limits = (summary.get("envelope") or {}).get("limits", {})
    for ax, key in zip(axes[:, 0], keys, strict=True):
        bins = summary["by_parameter"][key]
        x = [(_number(b["low"]) + _number(b["high"])) / 2 for b in bins]
        rate = [b["success_rate"] if b["success_rate"] is not None else math.nan for b in bins]
        rms = [b["rms_e_w_mm_median"] if b["rms_e_w_mm_median"] is not None else math.nan
               for b in bins]
        ax.plot(x, rate, "o-", color="C0", label="success rate")
        ax.set(xlabel=key, ylabel="success rate", ylim=(-0.05, 1.05))
        right = ax.twinx()
        right.plot(x, rms, "s--", color="C3", label="median RMS e_w (mm)")
        right.set_ylabel("RMS e_w (mm)")
        if limits.get(key) is not None:
            ax.axvline(limits[key], color="k", ls=":", lw=1, label="envelope")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left", fontsize=8)
        right.legend(loc="lower right", fontsize=8)
    fig.suptitle(f"{summary['study']}: success rate and RMS e_w per parameter", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)


def grid_heatmap_plot(grid: Mapping[str, Sequence[Any]], rms: Sequence[float | None],
                      completed: Sequence[bool], title: str, path: Path) -> None:
    """Converged RMS e_w (mm) over a two-key grid, one value per grid point in grid order;
    points that did not complete are marked X and the best completed one is outlined."""
    (row_key, rows), (col_key, cols) = grid.items()
    values = np.array([math.nan if v is None else v for v in rms], float)
    values = values.reshape(len(rows), len(cols))
    ok = np.array(completed, bool).reshape(values.shape)
    fig, ax = plt.subplots(figsize=(max(1.1 * len(cols) + 3, 6), 0.8 * len(rows) + 2))
    image = ax.imshow(np.ma.masked_invalid(np.where(ok, values, np.nan)), cmap="viridis_r",
                      origin="lower", aspect="auto")
    fig.colorbar(image, ax=ax, label="RMS e_w after convergence (mm)")
    for (i, j), value in np.ndenumerate(values):
        if not ok[i, j]:
            ax.text(j, i, "X", ha="center", va="center", color="C3", fontsize=16,
                    fontweight="bold")
        elif math.isfinite(value):  # dark text on the bright (low) end of viridis_r
            color = "k" if image.norm(value) < 0.5 else "w"
            ax.text(j, i, f"{value:.3g}", ha="center", va="center", fontsize=8, color=color)
    if np.any(ok & np.isfinite(values)):
        i, j = np.unravel_index(np.nanargmin(np.where(ok, values, np.nan)), values.shape)
        ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, ec="C3", lw=2))
    ax.set_xticks(range(len(cols)), [_label(v) for v in cols])
    ax.set_yticks(range(len(rows)), [_label(v) for v in rows])
    ax.set(xlabel=col_key, ylabel=row_key, title=f"{title}: RMS e_w (X: not completed)")
    ax.title.set_fontsize(10)
    fig.tight_layout()
    save_figure(fig, path)


def _positions(values: Sequence[Any]) -> tuple[np.ndarray, bool]:
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
    return (np.array(values, float), True) if numeric else (np.arange(len(values), dtype=float),
                                                            False)


def grid_line_plot(key: str, values: Sequence[Any], records: Sequence[Mapping[str, Any]],
                   title: str, path: Path) -> None:
    """Converged RMS e_w, e_L and e_R (mm, those the records hold) against the one grid key;
    cases that did not complete marked X."""
    x, numeric = _positions(values)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for metric, label in (("e_w_mm", "RMS e_w"), ("e_L_mm", "RMS e_L"), ("e_R_mm", "RMS e_R")):
        if all(metric in r.get("metrics_converged", {}) for r in records):
            ax.plot(x, [_converged_rms(r, metric) for r in records], "o-", lw=1, ms=4,
                    label=label)
    failed = np.array([r["status"] != COMPLETED for r in records])
    if failed.any():
        ax.plot(x[failed], np.full(failed.sum(), 0.03), "X", color="C3", ms=10,
                transform=ax.get_xaxis_transform(), label="not completed")
    if not numeric:
        ax.set_xticks(x, [_label(v) for v in values])
    ax.set(xlabel=key, ylabel="after convergence (mm)", title=f"{title}: errors against {key}")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)

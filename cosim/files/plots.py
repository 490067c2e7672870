"""Plots of results (matplotlib, PNG). Computation modules never import this one.

Closed-loop runs get the paper's Figs. 8-10 (``closed_loop_plots``: paths in both images, errors
and speed over time, the path on the surface), and hardware-in-the-loop runs their loop timing
(``loop_timing.png``: period and jitter per paced step). Studies and sweeps have their plots
in ``cosim.files.study_plots``. Lengths are drawn in mm, images in px.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cosim.files.results import write_atomic  # noqa: E402

if TYPE_CHECKING:
    from cosim.run.closed_loop import RunResult
    from cosim.run.scenario import Scenario

__all__ = [
    "closed_loop_plots",
    "errors_plot",
    "loop_timing_plot",
    "path3d_plot",
    "paths_plot",
    "plant_sweep_plot",
    "save_figure",
    "speed_plot",
]

SIDES = ("left", "right")


def save_figure(figure: plt.Figure, path: Path) -> None:
    """Save a figure as PNG, completely or not at all."""
    import io

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    write_atomic(Path(path), buffer.getvalue())


def plant_sweep_plot(series: dict[str, np.ndarray], markers_px: dict[str, np.ndarray],
                     path: Path) -> None:
    """Mirror command vs response, the spot on the target, and what each camera saw."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    t = series["time"]
    ax = axes[0, 0]
    for axis, color in (("a", "C0"), ("b", "C1")):
        ax.plot(t, series[f"mirror.target_{axis}"] * 1e3, color=color, lw=3, alpha=0.3,
                label=f"command {axis}")
        ax.plot(t, series[f"mirror.angle_{axis}"] * 1e3, color=color, lw=1, label=f"angle {axis}")
    ax.set(xlabel="time (s)", ylabel="tilt (mrad)", title="Mirror: command and response")
    ax.legend(fontsize=8)
    ax = axes[0, 1]
    hit = series["target.spot_hit"] > 0
    ax.plot(series["target.spot_x"][hit] * 1e3, series["target.spot_y"][hit] * 1e3, lw=0.8)
    ax.plot(series["target.spot_x"][~hit] * 1e3, series["target.spot_y"][~hit] * 1e3, "r.",
            ms=2, label="miss")
    ax.set(xlabel="x (mm)", ylabel="y (mm)", title="Spot on the target (world frame)",
           aspect="equal")
    for ax, name in ((axes[1, 0], "left"), (axes[1, 1], "right")):
        seen = series[f"{name}.spot_visible"] > 0
        uv = markers_px[name].reshape(-1, 2)
        ax.plot(uv[:, 0], uv[:, 1], "k.", ms=3, label="path markers (t end)")
        ax.plot(series[f"{name}.spot_u"][seen], series[f"{name}.spot_v"][seen], lw=0.6,
                label="detected spot")
        ax.set(xlim=(0, 640), ylim=(480, 0), aspect="equal", xlabel="u (px)", ylabel="v (px)",
               title=f"{name.capitalize()} camera")
        ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    save_figure(fig, path)


# ---- closed-loop runs (the paper's Figs. 8-10) ----

def closed_loop_plots(result: RunResult, out_dir: Path, *,
                      scenario: Scenario | None = None) -> list[Path]:
    """Write ``paths.png``, ``errors.png``, ``speed.png`` and ``path3d.png`` into ``out_dir``,
    and ``loop_timing.png`` for a run with a paced (hardware) mirror.

    Parameters
    ----------
    result : RunResult
        A finished closed-loop run.
    out_dir : Path
        Destination folder.
    scenario : Scenario, optional
        The run's scenario: its name goes into the titles, its ``scenario.settle_time`` (s) is
        marked on the error and speed plots and ``controller.speed`` (m/s) is drawn as v0.

    Returns
    -------
    The paths written.
    """
    out_dir = Path(out_dir)
    title = f"{scenario.name if scenario else 'closed loop'} ({result.status})"
    settle = scenario["scenario"]["settle_time"] if scenario else None
    v0 = scenario["controller"]["speed"] * 1e3 if scenario else None
    paths = [out_dir / f"{name}.png" for name in ("paths", "errors", "speed", "path3d")]
    paths_plot(result, paths[0], title=title)
    errors_plot(result.frames, paths[1], settle_time=settle, title=title)
    speed_plot(result.frames, paths[2], speed_mm_s=v0, settle_time=settle, title=title)
    path3d_plot(result, paths[3], title=title)
    trace = getattr(result, "loop_trace", None)  # HIL (gcs-hardening): loop_timing.png
    if trace and np.any(np.isfinite(trace.get("period_s", ()))):
        paths.append(out_dir / "loop_timing.png")
        loop_timing_plot(trace, result.loop_timing["period_nominal_s"], paths[-1], title=title)
    return paths


def _image_size(result: RunResult, side: str) -> tuple[float, float]:
    camera = result.scene.parameters.get(side, {}) if result.scene is not None else {}
    return float(camera.get("width", 640)), float(camera.get("height", 480))


def _references_differ(references: Mapping[str, Mapping[str, np.ndarray]], key: str) -> bool:
    first, last = references.get("first"), references.get("last")
    return bool(first and last and not np.allclose(first[key], last[key], equal_nan=True))


def paths_plot(result: RunResult, path: Path, title: str = "") -> None:
    """Left and right images side by side: the reference path at the first (and, if it moved,
    the last) frame, and the performed path (the true spot's projections), in image bounds."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    frames, references = result.frames, result.references
    moved = _references_differ(references, "left") or _references_differ(references, "right")
    for ax, side in zip(axes, SIDES, strict=True):
        if "first" in references:
            ax.plot(*references["first"][side].T, "k.-", lw=0.8, ms=3,
                    label="reference, first frame" if moved else "reference")
        if moved:
            ax.plot(*references["last"][side].T, ".-", color="0.55", lw=0.8, ms=3,
                    label="reference, last frame")
        u, v = frames[f"true_{side}_u"], frames[f"true_{side}_v"]
        ax.plot(u, v, color="C3", lw=1.0, label="performed (true spot)")
        ax.plot(u[:1], v[:1], "o", color="C2", ms=5, label="start")
        width, height = _image_size(result, side)
        ax.set(xlim=(0, width), ylim=(height, 0), aspect="equal", xlabel="u (px)",
               ylabel="v (px)", title=f"{side.capitalize()} image")
        ax.legend(fontsize=8, loc="lower right")
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path)


def _mark_settle(ax: plt.Axes, settle_time: float | None) -> None:
    if settle_time is not None:
        ax.axvline(settle_time, color="k", ls=":", lw=1, label=f"settle time {settle_time:g} s")


def errors_plot(frames: Mapping[str, np.ndarray], path: Path, settle_time: float | None = None,
                title: str = "") -> None:
    """e_L and e_R (px) and e_w (mm) at each frame over time, with the settle time marked."""
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    t = frames["time"]
    top.plot(t, frames["e_L_px"], lw=1, label="e_L")
    top.plot(t, frames["e_R_px"], lw=1, label="e_R")
    top.set(ylabel="image error (px)", title=title)
    bottom.plot(t, frames["e_w_mm"], color="C2", lw=1, label="e_w")
    bottom.set(xlabel="time (s)", ylabel="3D error e_w (mm)")
    for ax in (top, bottom):
        _mark_settle(ax, settle_time)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    save_figure(fig, path)


def speed_plot(frames: Mapping[str, np.ndarray], path: Path, speed_mm_s: float | None = None,
               settle_time: float | None = None, title: str = "") -> None:
    """The spot's speed on the surface (mm/s) over time, and the commanded v0 as a line."""
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(frames["time"], frames["speed_mm_s"], lw=1, label="achieved speed")
    if speed_mm_s is not None:
        ax.axhline(speed_mm_s, color="C3", ls="--", lw=1, label=f"v0 = {speed_mm_s:g} mm/s")
    _mark_settle(ax, settle_time)
    ax.set(xlabel="time (s)", ylabel="speed on the surface (mm/s)", title=title)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    save_figure(fig, path)


def path3d_plot(result: RunResult, path: Path, title: str = "") -> None:
    """The reference path on the surface and the true spot, seen from above (x-y) and from the
    side (x-z), in mm in the world frame."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    spot = np.column_stack([result.frames[f"spot_{a}"] for a in "xyz"]) * 1e3
    moved = _references_differ(result.references, "world")
    for ax, (i, j) in zip(axes, ((0, 1), (0, 2)), strict=True):
        for which, style, color in (("first", ".-", "k"), ("last", ".-", "0.55")):
            if which in result.references and (which == "first" or moved):
                world = result.references[which]["world"] * 1e3
                label = f"reference, {which} frame" if moved else "reference"
                ax.plot(world[:, i], world[:, j], style, color=color, lw=0.8, ms=3, label=label)
        ax.plot(spot[:, i], spot[:, j], color="C3", lw=1.0, label="spot (true)")
        ax.plot(spot[:1, i], spot[:1, j], "o", color="C2", ms=5, label="start")
        ax.set(xlabel=f"{'xyz'[i]} (mm)", ylabel=f"{'xyz'[j]} (mm)", aspect="equal")
        ax.legend(fontsize=8)
    axes[0].set_title("Path on the surface, x-y")
    axes[1].set_title("Side view, x-z")
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path)


# ---- hardware in the loop (gcs-hardening): the paced loop's period and jitter ----
# (the Bode plot of the frequency-response check: cosim/files/freqresp_files.py)

def loop_timing_plot(trace: Mapping[str, np.ndarray], nominal: float, path: Path,
                     title: str = "") -> None:
    """Period of every paced step (ms) against the nominal master step, steps that missed
    their deadline marked, and the histogram of the jitter (period - nominal, ms).

    ``trace``: ``period_s`` (NaN: none) and ``late_s`` per step (s), ``LoopTiming.trace()``;
    ``nominal``: the master step (s).
    """
    period = np.asarray(trace["period_s"], float) * 1e3
    late = np.asarray(trace.get("late_s", np.zeros_like(period)), float)
    steps = np.arange(len(period))
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6))
    top.plot(steps, period, lw=0.7, label="period")
    top.axhline(nominal * 1e3, color="k", ls="--", lw=1, label=f"nominal {nominal * 1e3:g} ms")
    missed = late > 0
    if missed.any():
        shown = np.where(np.isnan(period), nominal * 1e3, period)
        top.plot(steps[missed], shown[missed], "x", color="C3", ms=5,
                 label=f"deadline missed ({int(missed.sum())})")
    top.set(xlabel="step", ylabel="period (ms)", title=title or "Paced loop: period per step")
    top.grid(alpha=0.3)
    top.legend(fontsize=8, loc="upper right")
    jitter = period[~np.isnan(period)] - nominal * 1e3
    bottom.hist(jitter, bins=min(60, max(len(jitter) // 5, 5)), color="C0")
    rms = float(np.sqrt(np.mean(jitter ** 2))) if len(jitter) else math.nan
    bottom.set(xlabel="jitter: period - nominal (ms)", ylabel="steps",
               title=f"jitter RMS {rms:.3g} ms, max {np.max(np.abs(jitter), initial=0):.3g} ms")
    bottom.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)

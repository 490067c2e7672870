"""Result files and figures of the hardware checks: atomic JSON/CSV/PNG writes, provenance, and
the Bode plot of a frequency-response check.

On the hardware floor, so that ``freqresp`` needs nothing from ``cosim``. matplotlib is imported
only when a figure is drawn. Every file is written to a temporary name and renamed into place:
complete or absent.
"""

from __future__ import annotations

import csv
import io
import json
import os
import platform
import subprocess
import sys
from collections.abc import Mapping
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["bode_plot", "environment_info", "save_figure", "write_atomic", "write_csv",
           "write_json"]

PACKAGES = ("lasersteer", "pipython", "fmpy", "numpy", "scipy", "control", "matplotlib")


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` completely or not at all (parents created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.partial")
    partial.write_bytes(data)
    os.replace(partial, path)


def write_csv(path: Path, columns: Mapping[str, np.ndarray]) -> None:
    """Columns of equal length as CSV with a header row (full float precision)."""
    names = list(columns)
    rows = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(names)
    writer.writerows([repr(float(v)) for v in row] for row in rows)
    write_atomic(path, text.getvalue().encode())


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    return value


def write_json(path: Path, content: Mapping[str, Any]) -> None:
    """``content`` as indented JSON (numpy values and paths converted)."""
    write_atomic(path, (json.dumps(_jsonable(content), indent=2) + "\n").encode())


def environment_info() -> dict[str, Any]:
    """Versions and provenance recorded next to every result."""
    versions = {}
    for package in PACKAGES:
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    return {"created": datetime.now(UTC).isoformat(timespec="seconds"),
            "python": sys.version.split()[0], "platform": platform.platform(),
            "git_commit": _git_commit(), "packages": versions}


def _git_commit() -> str | None:
    root = Path(__file__).resolve().parent.parent
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None


def save_figure(figure: Any, path: Path) -> None:
    """Save a matplotlib figure as PNG (110 dpi), completely or not at all, and close it."""
    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    write_atomic(Path(path), buffer.getvalue())


def bode_plot(measured: Any, model: Any, fitted: Any, path: Path,
              title: str = "MirrorS334 frequency response") -> None:
    """Measured gain (dB) and phase (deg) over frequency (Hz) beside the reference model and
    the fitted one (``freqresp.FrequencyResponse`` and two ``FittedModel``), as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = measured.frequencies
    dense = np.geomspace(f.min() / 2, f.max() * 1.5, 400)
    fig, (gain, phase) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for curve, label, style in ((model.evaluate(dense), "reference model (FMU)", "k-"),
                                (fitted.evaluate(dense), "fitted 2nd order + delay", "C1--")):
        gain.semilogx(dense, 20 * np.log10(np.abs(curve)), style, label=label)
        phase.semilogx(dense, np.degrees(np.unwrap(np.angle(curve))), style, label=label)
    gain.semilogx(f, measured.gain_db, "C0o", label="measured")
    phase.semilogx(f, measured.phase_deg, "C0o", label="measured")
    gain.axhline(-3.0103, color="0.4", lw=0.9, ls=":", label="-3 dB (half power): bandwidth")
    gain.set(ylabel="gain (dB)", title=title)
    phase.set(xlabel="frequency (Hz)", ylabel="phase (deg)")
    for ax in (gain, phase):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)

"""The files of a frequency-response check (``lasersteer freqresp``): ``freqresp.json``,
``freqresp.csv`` and the Bode plot ``bode.png``.

``hardware_bridge.freqresp`` measures and computes; this module only writes, through the
result writers of ``cosim.files.results`` (every file complete or absent). This module imports
matplotlib only when the Bode plot is drawn (a Figure outside pyplot, ``cosim.files.plots``);
python-control, which ``hardware_bridge.freqresp`` imports, loads it anyway.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cosim.files.results import environment_info, write_csv, write_json
from hardware_bridge.freqresp import (
    FittedModel,
    FrequencyResponse,
    frequency_summary,
    response_errors,
)

__all__ = ["bode_plot", "write_frequency_response"]


def write_frequency_response(out_dir: Path, measured: FrequencyResponse, model: FittedModel,
                             frame_rate: float = 25.0, source: str = "fmu") -> dict:
    """Write ``freqresp.json`` (bandwidths in Hz, fit, resonance, margins of the visual loop at
    ``frame_rate`` frames/s, environment), ``freqresp.csv`` (per frequency in Hz: gain in dB,
    phase in deg and their errors against ``model``) and ``bode.png`` into ``out_dir``.

    Returns
    -------
    dict
        The content of ``freqresp.json``.
    """
    out_dir = Path(out_dir)
    summary = {**frequency_summary(measured, model, frame_rate, source),
               "environment": environment_info()}
    write_csv(out_dir / "freqresp.csv", {
        "frequency_hz": measured.frequencies, "gain_db": measured.gain_db,
        "phase_deg": measured.phase_deg, **response_errors(measured, model)})
    write_json(out_dir / "freqresp.json", summary)
    fitted = FittedModel(**summary["fitted_model"])
    bode_plot(measured, model, fitted, out_dir / "bode.png", title=f"Mirror response ({source})")
    return summary


def bode_plot(measured: FrequencyResponse, model: FittedModel, fitted: FittedModel, path: Path,
              title: str = "MirrorS334 frequency response") -> None:
    """Measured gain (dB) and phase (deg) over frequency (Hz) beside the reference model and
    the fitted one, the -3 dB (half power) line that defines the bandwidth labelled, as a PNG."""
    from cosim.files.plots import new_figure, save_figure

    f = measured.frequencies
    dense = np.geomspace(f.min() / 2, f.max() * 1.5, 400)
    fig = new_figure(8, 7)
    gain, phase = fig.subplots(2, 1, sharex=True)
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
    save_figure(fig, path)

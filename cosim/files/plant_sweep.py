"""The plant sweep's results folder (``lasersteer plant-sweep``): the open-loop run of
``cosim.run.plant_sweep``, written as ``timeseries.csv``, ``summary.json`` (with the
environment) and ``plant_sweep.png``."""

from __future__ import annotations

from pathlib import Path

from cosim.files.results import environment_info, write_csv, write_json
from cosim.run.plant_sweep import PlantSweep, PlantSweepRun, simulate_plant_sweep

__all__ = ["run_plant_sweep", "write_plant_sweep"]


def run_plant_sweep(out_dir: Path, sweep: PlantSweep | None = None,
                    fmu_dir: Path | None = None) -> dict:
    """Build the FMUs, run the sweep, write ``out_dir`` and return the summary."""
    return write_plant_sweep(out_dir, simulate_plant_sweep(sweep, fmu_dir))


def write_plant_sweep(out_dir: Path, run: PlantSweepRun) -> dict:
    """Write ``out_dir``: ``timeseries.csv``, ``summary.json`` (scenario, metrics, versions)
    and ``plant_sweep.png``; returns the summary."""
    from cosim.files.plots import plant_sweep_plot

    summary = {**run.summary, "environment": environment_info()}
    out_dir = Path(out_dir)
    write_csv(out_dir / "timeseries.csv", run.series)
    write_json(out_dir / "summary.json", summary)
    plant_sweep_plot(run.series, run.markers_px, out_dir / "plant_sweep.png")
    return summary

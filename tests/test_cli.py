"""The command line, through a subprocess as a user runs it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np


def lasersteer(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True,
                          text=True, timeout=300)


def test_build_fmus_prints_paths(tmp_path: Path) -> None:
    result = lasersteer("build-fmus", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert [line.split(":")[0] for line in lines] == ["MirrorS334", "DeformableTarget",
                                                       "PinholeCamera", "LearnedJacobian"]
    for line in lines:
        assert Path(line.split(": ", 1)[1]).is_file()


def test_bad_marker_count_is_a_clear_error(tmp_path: Path) -> None:
    result = lasersteer("build-fmus", "--out", str(tmp_path), "--markers", "0")
    assert result.returncode == 1
    assert "lasersteer: error: marker_count must be in [1, 999], got 0" in result.stderr


def test_unknown_command_is_a_usage_error() -> None:
    assert lasersteer("fly").returncode == 2


def test_plant_sweep_writes_results_and_checks_out(tmp_path: Path, fmu_dir: Path) -> None:
    out = tmp_path / "sweep"
    result = lasersteer("plant-sweep", "--out", str(out), "--duration", "1.0",
                        "--fmu-dir", str(fmu_dir))
    assert result.returncode == 0, result.stderr
    assert "left_residual_max_px" in result.stdout
    summary = json.loads((out / "summary.json").read_text())
    metrics, settings = summary["metrics"], summary["settings"]
    assert summary["environment"]["packages"]["fmpy"]
    assert metrics["beam_hit_fraction"] == 1.0
    for camera in ("left", "right"):
        assert metrics[f"{camera}_frames"] == 26  # 25 fps over 1 s, frame 0 included
        assert metrics[f"{camera}_visible_fraction"] == 1.0
        # detections differ from cv2.projectPoints only by the configured uniform noise,
        # within +-a on each axis, with a per-axis RMS of a/sqrt(3)
        amplitude = settings["noise_amplitude_px"]
        assert metrics[f"{camera}_residual_max_px"] <= amplitude
        rms = metrics[f"{camera}_residual_rms_px"] / (amplitude / 3**0.5)
        assert 0.6 < rms < 1.4
    assert metrics["mirror_tracking_rms_urad"] < 50.0
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    data = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1)
    assert header[0] == "time" and data.shape == (1001, len(header))
    assert (out / "plant_sweep.png").stat().st_size > 10_000

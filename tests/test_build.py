"""The FMU build: packing, rebuild-only-what-changed, clear errors, and source-only rebuilds."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

from fmu.build import REPO_ROOT, BuildError, build_fmu
from fmu.loading import FmuBlock


@pytest.fixture
def models_copy(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A private copy of models/ that the build reads instead of the repository's."""
    copy = tmp_path / "models"
    shutil.copytree(REPO_ROOT / "models", copy)
    monkeypatch.setenv("LASERSTEER_MODELS_DIR", str(copy))
    return copy


def test_fmu_holds_binary_sources_and_headers(fmu_paths: dict[str, Path]) -> None:
    for name, fmu in fmu_paths.items():
        with zipfile.ZipFile(fmu) as zf:
            names = set(zf.namelist())
        assert f"binaries/linux64/{name}.so" in names
        md = read_model_description(str(fmu))
        listed = md.buildConfigurations[0].sourceFileSets[0].sourceFiles
        assert listed and all(f"sources/{f}" in names for f in listed)
        for header in ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h",
                       "variables.h", "config.h"):
            assert f"sources/{header}" in names


def test_rebuilds_only_what_changed(models_copy: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    first = build_fmu("MirrorS334", out)
    stamp = first.stat().st_mtime_ns
    assert build_fmu("MirrorS334", out).stat().st_mtime_ns == stamp
    model = models_copy / "MirrorS334" / "model.c"
    model.write_text(model.read_text() + "\n/* changed */\n")
    assert build_fmu("MirrorS334", out).stat().st_mtime_ns != stamp


def test_marker_count_is_a_build_input(tmp_path: Path) -> None:
    fmu = build_fmu("DeformableTarget", tmp_path, marker_count=5)
    names = {v.name for v in read_model_description(str(fmu)).modelVariables}
    assert "marker_5_x" in names and "marker_6_x" not in names
    with pytest.raises(BuildError, match=r"marker_count must be in \[1, 999\], got 0"):
        build_fmu("DeformableTarget", tmp_path, marker_count=0)


def test_missing_compiler_is_reported(tmp_path: Path) -> None:
    with pytest.raises(BuildError, match="no C compiler found"):
        build_fmu("MirrorS334", tmp_path, cc="no-such-compiler-xyz")


def test_compile_error_is_reported_and_leaves_no_fmu(models_copy: Path, tmp_path: Path) -> None:
    model = models_copy / "MirrorS334" / "model.c"
    model.write_text(model.read_text() + "\nint broken(void) { return undefined_name; }\n")
    out = tmp_path / "out"
    with pytest.raises(BuildError, match="undefined_name"):
        build_fmu("MirrorS334", out)
    assert list(out.iterdir()) == []  # no FMU, no partial file, no staging folder


def test_unknown_model_is_reported(tmp_path: Path) -> None:
    with pytest.raises(BuildError, match="unknown model 'Galvo'"):
        build_fmu("Galvo", tmp_path)


def _simulate(fmu: Path, inputs: dict[str, float], outputs: list[str]) -> np.ndarray:
    with FmuBlock(fmu, "check") as block:
        block.initialize()
        block.set(inputs)
        rows = []
        for k in range(50):
            block.do_step(k * 1e-3, 1e-3)
            rows.append(block.get(outputs))
    return np.array(rows)


CHECKS = {
    "MirrorS334": ({"target_a": 0.01, "target_b": -0.004}, ["angle_a", "angle_b", "beam_dir_y"]),
    "DeformableTarget": ({"beam_dir_x": 0.05}, ["spot_x", "spot_z", "normal_x", "marker_3_z"]),
    "PinholeCamera": ({"spot_x": 0.01, "spot_z": 0.2}, ["spot_u", "spot_v", "marker_2_u"]),
    # the controller: a straight path in both images, the spot beside its start
    "LearnedJacobian": ({**{f"{side}_marker_{i}_{c}": (150.0 + 5 * i if c == "u" else 240.0)
                            for side in ("left", "right") for i in range(1, 65) for c in "uv"},
                         "left_spot_u": 152.0, "left_spot_v": 243.0, "left_spot_visible": True,
                         "right_spot_u": 152.0, "right_spot_v": 243.0,
                         "right_spot_visible": True},
                        ["target_a", "target_b", "velocity_a", "sigma", "arc_left"]),
}


@pytest.mark.parametrize("name", sorted(CHECKS))
def test_source_only_copy_rebuilds_with_fmpy_compile(fmu_paths: dict[str, Path],
                                                     controller_fmu: Path, tmp_path: Path,
                                                     name: str) -> None:
    fmu_paths = {**fmu_paths, "LearnedJacobian": controller_fmu}
    source_only = tmp_path / f"{name}.fmu"
    with zipfile.ZipFile(fmu_paths[name]) as src, zipfile.ZipFile(source_only, "w") as dst:
        for item in src.infolist():
            if not item.filename.startswith("binaries/"):
                dst.writestr(item, src.read(item))
    fmpy_cli = Path(sys.executable).parent / "fmpy"
    command = [str(fmpy_cli)] if fmpy_cli.exists() else [sys.executable, "-m", "fmpy.command_line"]
    result = subprocess.run([*command, "compile", str(source_only)], capture_output=True,
                            text=True, env={**os.environ})
    assert result.returncode == 0, result.stderr
    inputs, outputs = CHECKS[name]
    np.testing.assert_array_equal(_simulate(source_only, inputs, outputs),
                                  _simulate(fmu_paths[name], inputs, outputs))

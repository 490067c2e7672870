"""fmu.build's start values: what the export bakes into an FMU (``build_fmu(start_values=...,
filename=...)``). Oracle: the model description FMPy reads and the FMU's own behaviour."""

from __future__ import annotations

from pathlib import Path

import pytest
from fmpy import read_model_description

from fmu.build import BuildError, build_fmu
from fmu.loading import FmuBlock


def starts(path: Path) -> dict[str, str]:
    return {v.name: v.start for v in read_model_description(str(path)).modelVariables}


def test_start_values_are_declared_and_compiled_in(tmp_path: Path) -> None:
    values = {"fx": 812.5, "width": 800, "marker_2_x": 0.0}
    with pytest.raises(BuildError, match=r"start values for \['marker_2_x'\], which are not "
                                         r"parameters of the model"):
        build_fmu("PinholeCamera", tmp_path, start_values=values, marker_count=4)
    del values["marker_2_x"]
    path = build_fmu("PinholeCamera", tmp_path, start_values=values, marker_count=4,
                     filename="Camera_left.fmu")
    assert path == tmp_path / "Camera_left.fmu"
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith(".")) == [
        "Camera_left.fmu"]
    declared = starts(path)
    assert float(declared["fx"]) == 812.5 and int(declared["width"]) == 800
    assert float(declared["fy"]) == 900.0  # the others keep their defaults
    with FmuBlock(path, "left") as block:  # no parameters set: the compiled defaults
        block.initialize()
        assert list(block.get(["fx", "width"])) == [812.5, 800]
    # an identical request is not rebuilt; the plain FMU beside it is its own file
    mtime = path.stat().st_mtime_ns
    assert build_fmu("PinholeCamera", tmp_path, start_values=values, marker_count=4,
                     filename="Camera_left.fmu").stat().st_mtime_ns == mtime
    assert float(starts(build_fmu("PinholeCamera", tmp_path, marker_count=4))["fx"]) == 900.0


def test_array_elements_take_their_own_start(tmp_path: Path) -> None:
    path = build_fmu("DeformableTarget", tmp_path, marker_count=3,
                     start_values={"marker_2_rho": 0.25})
    declared = starts(path)
    assert float(declared["marker_2_rho"]) == 0.25
    assert float(declared["marker_1_rho"]) != 0.25


def test_bad_filename_is_refused(tmp_path: Path) -> None:
    with pytest.raises(BuildError, match="plain file name ending in .fmu"):
        build_fmu("MirrorS334", tmp_path, filename="../x.fmu")

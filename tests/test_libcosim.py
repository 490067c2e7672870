"""The FMUs in an independent importer, OSP libcosim: each loads and steps, and the whole plant
chain gives the same camera outputs there as through FMPy and our master (same Jacobi scheme)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

libcosimpy = pytest.importorskip("libcosimpy")
from libcosimpy.CosimExecution import CosimExecution  # noqa: E402
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level  # noqa: E402
from libcosimpy.CosimObserver import CosimObserver  # noqa: E402
from libcosimpy.CosimSlave import CosimLocalSlave  # noqa: E402

from cosim.interop.libcosim_plant import libcosim_plant  # noqa: E402
from cosim.run.master import CoSimulation  # noqa: E402
from cosim.run.plant import (  # noqa: E402
    camera_parameters,
    look_at,
    open_plant,
    plant_connections,
)

STEP_NS = 1_000_000  # 1 ms
MARKERS = 64
log_output_level(CosimLogLevel.WARNING)  # libcosim turns on every FMU log category


def value_references(fmu: Path) -> dict[str, tuple[int, str]]:
    return {v.name: (v.valueReference, v.type)
            for v in read_model_description(str(fmu)).modelVariables}


@pytest.mark.parametrize("model", ["MirrorS334", "DeformableTarget", "PinholeCamera"])
def test_each_fmu_loads_and_steps(fmu_paths: dict[str, Path], model: str) -> None:
    execution = CosimExecution.from_step_size(STEP_NS)
    index = execution.add_local_slave(CosimLocalSlave(fmu_path=str(fmu_paths[model]),
                                                      instance_name="one"))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    assert execution.simulate_until(100 * STEP_NS)
    refs = value_references(fmu_paths[model])
    reals = [vr for vr, kind in refs.values() if kind == "Real"]
    assert np.all(np.isfinite(observer.last_real_values(index, reals)))
    if model == "PinholeCamera":  # frames at 0, 40 and 80 ms
        assert observer.last_integer_values(index, [refs["frame_count"][0]]) == [3]


def scene() -> dict[str, dict[str, float]]:
    """A moving scene: the mirror slews, the cap deforms, the cameras look at it."""
    params: dict[str, dict[str, float]] = {
        "mirror": {"target_a": 0.08, "target_b": -0.05, "velocity_a": 0.2, "velocity_b": 0.1,
                   "travel_limit": 0.3},
        "target": {"deformation_period": 0.4, "deformed_diameter": 0.04,
                   "deformed_height": 0.014},
    }
    for name, x in (("left", -0.04), ("right", 0.04)):
        rvec, tvec = look_at(np.array([x, -0.035, -0.02]), np.array([0.0, 0.0, 0.025]))
        params[name] = camera_parameters(rvec, tvec, frame_rate=100.0, k1=-0.05, p1=0.001)
    return params


def run_libcosim(fmu_paths: dict[str, Path], params: dict, outputs: list[tuple[str, str]],
                 steps: int) -> np.ndarray:
    plant = libcosim_plant(fmu_paths, params, STEP_NS, MARKERS)
    execution, index, refs = plant.execution, plant.index, plant.refs
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    rows = []
    for _ in range(steps):
        assert execution.step()
        rows.append([observer.last_real_values(index[b], [refs[b][v][0]])[0]
                     for b, v in outputs])
    return np.array(rows)


def run_fmpy(fmu_paths: dict[str, Path], params: dict, outputs: list[tuple[str, str]],
             steps: int) -> np.ndarray:
    blocks = open_plant(fmu_paths, params)
    master = CoSimulation(blocks, plant_connections(MARKERS), STEP_NS * 1e-9, scheme="jacobi")
    try:
        master.initialize()
        by_name = {b.instance_name: b for b in blocks}
        readers = [by_name[b].reader([v]) for b, v in outputs]
        rows = []
        for _ in range(steps):
            master.step()
            rows.append([read()[0] for read in readers])
    finally:
        master.close()
    return np.array(rows)


def test_plant_chain_agrees_with_fmpy(fmu_paths: dict[str, Path]) -> None:
    outputs = [("mirror", "angle_a"), ("target", "spot_x"), ("target", "spot_z"),
               ("target", "marker_17_y")]
    outputs += [(cam, var) for cam in ("left", "right")
                for var in ("spot_u", "spot_v", "marker_1_u", "marker_40_v", "frame_time")]
    params, steps = scene(), 300
    ours = run_fmpy(fmu_paths, params, outputs, steps)
    theirs = run_libcosim(fmu_paths, params, outputs, steps)
    # the scene really moves: the spot crosses many pixels; the last frame is at 0.3 s
    assert np.ptp(ours[:, 4]) > 20.0 and math.isclose(ours[-1, 8], 0.3, abs_tol=1e-9)
    np.testing.assert_allclose(theirs, ours, rtol=1e-9, atol=1e-12)

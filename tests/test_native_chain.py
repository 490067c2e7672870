"""The native plant stepper against the Python master it replaces: the same values to the bit,
the same errors, and the Python path wherever it cannot step the plant."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cosim.run.master import CoSimulation
from cosim.run.plant import FrameSchedule, marker_count_of, open_plant, plant_connections
from cosim.run.scenario import load_scenario
from cosim.run.scene import build_scene
from fmu.loading import FmuBlock, FmuCallError
from fmu.native_chain import step_chain_library

RECORDED = {"mirror": ["target_a", "angle_a", "angle_b", "beam_dir_x"],
            "target": ["spot_x", "spot_z", "spot_hit"],
            "left": ["spot_u", "spot_visible", "frame_count"],
            "right": ["spot_v", "spot_visible"]}


@pytest.fixture(scope="module")
def scene_parameters(fmu_paths: dict) -> dict:
    parameters = build_scene(load_scenario("paper-static-helix"), fmu_paths).parameters
    parameters["left"]["frame_rate"] = 30.0  # against 5 ms steps: frames 6 or 7 steps apart
    return parameters


def _plant_run(fmu_paths: dict, parameters: dict, native: bool, chunks: list[int]) -> dict:
    blocks = open_plant(fmu_paths, parameters)
    master = CoSimulation(blocks, plant_connections(marker_count_of(fmu_paths["PinholeCamera"])),
                          0.005, native=native)
    try:
        master.initialize(stop_time=10.0, inputs={"mirror": {"target_a": 0.004}})
        recorder = master.record([(master.blocks[n], v) for n, v in RECORDED.items()], 4)
        command = master.blocks["mirror"].writer(["target_a", "target_b"])
        rng = np.random.default_rng(7)
        for n in chunks:
            command(rng.uniform(-0.01, 0.01, 2))
            master.advance(n)
        return recorder.table()
    finally:
        master.close()


def test_native_steps_equal_python_steps_to_the_bit(fmu_paths: dict,
                                                    scene_parameters: dict) -> None:
    assert step_chain_library() is not None  # a compiler is here: the native path is taken
    chunks = [1, 8, 3, 13, 2, 40, 7]
    native = _plant_run(fmu_paths, scene_parameters, True, chunks)
    python = _plant_run(fmu_paths, scene_parameters, False, chunks)
    assert len(native["time"]) == sum(chunks) + 1
    assert native.keys() == python.keys()
    for name in native:
        np.testing.assert_array_equal(native[name], python[name], err_msg=name)
    assert np.ptp(native["left.frame_count"]) > 5       # the cameras took frames
    assert np.ptp(native["mirror.angle_a"]) > 1e-3      # and the mirror moved


@pytest.mark.parametrize("rate, start, h", [(25.0, 0.0, 0.005), (30.0, 0.0, 0.005),
                                            (29.97, 0.013, 0.004), (1000.0, 0.0, 1e-4),
                                            (7.0, 0.5, 0.0123)])
def test_frame_schedule_answers_arrays_as_it_answers_each_time(rate: float, start: float,
                                                               h: float) -> None:
    schedule = FrameSchedule(rate, start)
    times = start + np.arange(0, 3000) * h
    each = [schedule(float(t), h) for t in times]
    assert schedule(times, h).tolist() == each
    assert 0 < sum(each) < len(each)


def _mirror_only(mirror_fmu: Path, native: bool, step_size: float) -> CoSimulation:
    block = FmuBlock(mirror_fmu, "mirror", {"internal_step": 1e-5})
    master = CoSimulation([block], [], step_size, native=native)
    master.initialize(stop_time=100.0)
    master.record([(block, ["angle_a"])])
    return master


def test_a_failed_call_raises_what_the_python_path_raises(mirror_fmu: Path) -> None:
    messages = []
    for native in (True, False):
        master = _mirror_only(mirror_fmu, native, 20.0)  # 2e6 sub-steps: refused
        with pytest.raises(FmuCallError) as info:
            master.advance(3)
        assert master.steps == 0 and master.time == 0.0
        messages.append(str(info.value))
        master.close()
    assert messages[0] == messages[1]
    assert "at most 1000000 allowed per doStep" in messages[0]


def test_a_call_logger_gets_every_call_through_the_python_path(mirror_fmu: Path) -> None:
    calls = []
    master = _mirror_only(mirror_fmu, True, 1e-3)
    master.blocks["mirror"].call_logger = lambda function, args, status: calls.append(function)
    master.advance(5)
    assert calls.count("fmi2DoStep") == 5
    assert master.time == pytest.approx(5e-3)
    master.close()

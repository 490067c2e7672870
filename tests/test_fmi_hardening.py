"""Issue 11 (FMU part), 12 and 14: each reproduced failure of the built binaries, refused or
survived as documented. Damaged states, unbounded steps, NaN after fmi2OK, foreign FMUstate
pointers, call tracing off by default, and the loader's single status check."""

from __future__ import annotations

import ctypes
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fmi_fuzz_driver import load_model, overwrite, state_fields
from fmpy.fmi2 import fmi2FMUstate

from fmu.loading import FmuBlock, FmuCallError, FmuDiscard

INT_MIN = -(2**31)


def fields_of(fmu: Path, tmp_path: Path) -> dict[str, tuple[int, str]]:
    """Offsets of the fields in a serialized state (the layout check is in the fuzz driver)."""
    fields, size = state_fields(load_model(fmu, tmp_path / fmu.stem))
    with FmuBlock(fmu, "size") as block:
        assert len(block.get_state()) == size
    return fields


def started(fmu: Path, parameters: dict | None = None, inputs: dict | None = None) -> FmuBlock:
    block = FmuBlock(fmu, "b", parameters)
    block.initialize(inputs=inputs)
    return block


def error_messages(block: FmuBlock) -> list[str]:
    return [m.message for m in block.messages if m.status == "error"]


def finite_outputs(block: FmuBlock) -> np.ndarray:
    names = [n for n, v in block.variables.items() if v.type == "Real"]
    values = block.get(names)
    assert np.all(np.isfinite(values)), [n for n, x in zip(names, values, strict=True)
                                         if not math.isfinite(x)]
    return values


# ---- 1. damaged states are checked like parameters

DAMAGED = [
    ("MirrorS334", "s.head", 1e7, "command ring"),
    ("MirrorS334", "s.head", -1, "command ring"),
    ("MirrorS334", "s.filled", 1e7, "command ring"),
    ("MirrorS334", "s.tilt[0]", math.inf, "axis A"),
    ("MirrorS334", "v.natural_frequency", -5, "natural_frequency must be in [1, 100000], got -5"),
    ("DeformableTarget", "v.shape", 5e7, "shape must be in [0, 2], got 50000000"),
    ("DeformableTarget", "v.rotation_x", 1e200, "damaged state: rotation must be a rotation"),
    ("PinholeCamera", "v.frame_rate", -25, "frame_rate must be in [0.1, 100000], got -25"),
    ("PinholeCamera", "s.frames_taken", INT_MIN, "frame counter must be in [0, 2147483647]"),
    ("PinholeCamera", "s.frames_taken", 10**6, "frames taken by t = 0.08 s disagree"),
    ("PinholeCamera", "s.frames[3].markers_in_view", -1, "frame slot 3"),
    ("PinholeCamera", "state", 3, "phase 3 is not one of the FMI states"),
    ("PinholeCamera", "time", math.nan, "need finite times"),
]


@pytest.mark.parametrize(("model", "field", "value", "message"), DAMAGED,
                         ids=[f"{m}-{f}={v}" for m, f, v, _ in DAMAGED])
def test_damaged_state_is_refused_and_changes_nothing(fmu_paths: dict[str, Path], tmp_path: Path,
                                                      model: str, field: str, value: float,
                                                      message: str) -> None:
    fmu = fmu_paths[model]
    fields = fields_of(fmu, tmp_path)
    with started(fmu) as block, started(fmu) as twin:
        for k in range(2):
            block.do_step(k * 0.04, 0.04)
            twin.do_step(k * 0.04, 0.04)
        damaged = overwrite(block.get_state(), fields, field, value)
        with pytest.raises(FmuCallError, match="fmi2DeSerializeFMUstate: damaged state") as info:
            block.set_state(damaged)
        assert message in str(info.value)
        # the instance stays as it was: same values, same phase (it steps on like its twin)
        block.do_step(0.08, 0.04)
        twin.do_step(0.08, 0.04)
        np.testing.assert_array_equal(finite_outputs(block), finite_outputs(twin))


def test_set_fmu_state_checks_the_state_too(mirror_fmu: Path, tmp_path: Path) -> None:
    """A state damaged in memory (after fmi2GetFMUstate) is refused by fmi2SetFMUstate."""
    fields = fields_of(mirror_fmu, tmp_path)
    with started(mirror_fmu) as block:
        state = fmi2FMUstate()
        block._call("fmi2GetFMUstate", ctypes.byref(state))
        offset, _ = fields["s.head"]
        # the FMUstate is a link (one pointer) followed by the serialized bytes
        address = state.value + ctypes.sizeof(ctypes.c_void_p) + offset
        ctypes.c_int.from_address(address).value = 10**7
        with pytest.raises(FmuCallError, match="fmi2SetFMUstate: damaged state: the command ring"):
            block._call("fmi2SetFMUstate", state)
        block._call("fmi2FreeFMUstate", ctypes.byref(state))
        block.do_step(0.0, 1e-3)  # still usable


# ---- 2. the work of one doStep is bounded

def test_mirror_refuses_steps_beyond_the_sub_step_bound(mirror_fmu: Path) -> None:
    for h in (1e6, 1e300):
        with started(mirror_fmu) as block:
            t0 = time.monotonic()
            with pytest.raises(FmuCallError) as info:
                block.do_step(0.0, h)
            assert time.monotonic() - t0 < 1.0
            assert "internal steps of at most 1e-05 s; at most 1000000 allowed per doStep" in \
                str(info.value)
    with started(mirror_fmu, {"internal_step": 1e-5}, {"target_a": 0.01}) as block:
        block.do_step(0.0, 10.0)  # exactly 1e6 sub-steps: allowed
        assert block.get(["angle_a"])[0] == pytest.approx(0.01)


def test_camera_refuses_steps_beyond_the_frame_bound(camera_fmu: Path) -> None:
    with started(camera_fmu, {"frame_rate": 1e5}) as block:
        t0 = time.monotonic()
        with pytest.raises(FmuCallError, match=r"takes 1000000000 frames at frame_rate = 100000 "
                                               r"Hz; at most 1000000 allowed per doStep"):
            block.do_step(0.0, 1e4)
        assert time.monotonic() - t0 < 1.0
    with started(camera_fmu, {"frame_rate": 1e5}) as block:
        block.do_step(0.0, 10.0)  # exactly 1e6 frames: allowed
        assert block.get_value("frame_count") == 1_000_001


# ---- 3. no NaN after fmi2OK

def test_step_that_does_not_advance_the_time_is_refused(mirror_fmu: Path) -> None:
    with started(mirror_fmu) as block:
        block.do_step(0.0, 1e-3)
        with pytest.raises(FmuCallError, match="must be at least the time resolution"):
            block.do_step(1e-3, 1e-300)
    with started(mirror_fmu) as block, \
            pytest.raises(FmuCallError, match="must be at least the time resolution"):
        block.do_step(0.0, 5e-324)


def test_huge_start_time_gives_finite_outputs_or_a_refusal(fmu_paths: dict[str, Path]) -> None:
    for fmu in fmu_paths.values():
        with FmuBlock(fmu, "late") as block:
            block.initialize(start_time=1e300)
            finite_outputs(block)
            with pytest.raises(FmuCallError):
                block.do_step(1e300, 1e-3)  # t + h == t
            finite_outputs(block)


def test_mirror_rotation_of_no_finite_length_is_refused(mirror_fmu: Path) -> None:
    for parameters in ({"mirror_rx": 1e200}, {"laser_dir_x": 1e200}):
        with FmuBlock(mirror_fmu, "m", parameters) as block, pytest.raises(FmuCallError):
            block.initialize()
        with FmuBlock(mirror_fmu, "m", parameters) as block:
            block.enter_initialization()
            with pytest.raises(FmuCallError, match="fmi2GetReal: no outputs while .* must be a"):
                block.get(["beam_dir_x"])  # no outputs from refused parameters
            with pytest.raises(FmuCallError):
                block.exit_initialization()
            with pytest.raises(FmuCallError, match="fmi2GetReal: no outputs while .* must be a"):
                block.get(["beam_dir_x"])  # the error state computes no NaN either


def test_mirror_denormal_resolution_gives_finite_angles(mirror_fmu: Path) -> None:
    with started(mirror_fmu, {"resolution": 5e-324}, {"target_a": 0.01}) as block:
        block.do_step(0.0, 1e-3)
        finite_outputs(block)


def test_target_denormal_period_and_huge_rotation(target_fmu: Path) -> None:
    with started(target_fmu, {"deformation_period": 5e-324, "deformed_height": 0.012}) as block:
        for k in range(3):
            block.do_step(k * 1e-3, 1e-3)
            finite_outputs(block)
    with started(target_fmu) as block:
        with pytest.raises(FmuCallError, match="rotation must be a rotation vector"):
            block.set({"rotation_y": 1e200})  # tunable: refused and rolled back
        assert block.get_value("rotation_y") == 0.0
    with FmuBlock(target_fmu, "t", {"rotation_z": -1e200}) as block, \
            pytest.raises(FmuCallError, match="rotation must be"):
        block.initialize()


def test_target_cap_too_flat_for_a_finite_sphere_is_refused(target_fmu: Path) -> None:
    with FmuBlock(target_fmu, "t", {"height": 5e-324}) as block, \
            pytest.raises(FmuCallError, match="sphere radius .* overflows"):
        block.initialize()


# ---- 4. FMUstate pointers of another FMU, freed or garbage

def test_foreign_and_garbage_state_pointers_are_refused(mirror_fmu: Path,
                                                        target_fmu: Path) -> None:
    with started(mirror_fmu) as mirror, started(target_fmu) as target:
        theirs = fmi2FMUstate()
        target._call("fmi2GetFMUstate", ctypes.byref(theirs))
        garbage = ctypes.create_string_buffer(os.urandom(16))
        freed = fmi2FMUstate()
        mirror._call("fmi2GetFMUstate", ctypes.byref(freed))
        stale = fmi2FMUstate(freed.value)
        mirror._call("fmi2FreeFMUstate", ctypes.byref(freed))
        for pointer in (theirs, fmi2FMUstate(ctypes.addressof(garbage)), stale):
            for function, args in (("fmi2SetFMUstate", (pointer,)),
                                   ("fmi2GetFMUstate", (ctypes.byref(pointer),)),
                                   ("fmi2FreeFMUstate", (ctypes.byref(pointer),)),
                                   ("fmi2SerializedFMUstateSize",
                                    (pointer, ctypes.byref(ctypes.c_size_t())))):
                with pytest.raises(FmuCallError, match="is not a state of this instance"):
                    mirror._call(function, *args)
        target._call("fmi2FreeFMUstate", ctypes.byref(theirs))
        mirror.do_step(0.0, 1e-3)  # both instances live on
        target.do_step(0.0, 1e-3)
        finite_outputs(mirror)
        finite_outputs(target)


# ---- 5. calls are traced only when logCalls is asked for

def test_logging_on_without_categories_does_not_trace_calls(mirror_fmu: Path) -> None:
    with FmuBlock(mirror_fmu, "m", debug_logging=True) as block:
        block.initialize()
        block.do_step(0.0, 1e-3)
        block.set_debug_logging(True)  # no categories: the defaults again
        block.do_step(1e-3, 1e-3)
        categories = {m.category for m in block.messages}
        assert "logEvents" in categories and "logCalls" not in categories
        block.set_debug_logging(True, ["logCalls"])
        block.do_step(2e-3, 1e-3)
        assert [m.message for m in block.messages if m.category == "logCalls"] == ["fmi2DoStep"]
        with pytest.raises(FmuCallError):
            block.do_step(0.5, 1e-3)
        assert error_messages(block)  # errors are logged whatever the categories


LIBCOSIM_TRACE = """
import sys
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimSlave import CosimLocalSlave
log_output_level(CosimLogLevel.TRACE)
execution = CosimExecution.from_step_size(1_000_000)
for k, path in enumerate(sys.argv[1:]):
    execution.add_local_slave(CosimLocalSlave(fmu_path=path, instance_name=f"s{k}"))
assert execution.simulate_until(5_000_000)
"""


def test_default_libcosim_run_at_trace_level_has_no_call_lines(
        fmu_paths: dict[str, Path]) -> None:
    pytest.importorskip("libcosimpy")
    result = subprocess.run([sys.executable, "-c", LIBCOSIM_TRACE,
                             *[str(p) for p in fmu_paths.values()]],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    output = result.stdout + result.stderr
    assert "category=logEvents" in output  # the FMUs do log at trace level ...
    assert "category=logCalls" not in output  # ... but no line per call


# ---- 6. one status check for every call in fmu/loading.py

def test_every_call_goes_through_the_call_logger(mirror_fmu: Path) -> None:
    calls: list[tuple[str, str]] = []
    with FmuBlock(mirror_fmu, "m", call_logger=lambda f, _a, s: calls.append((f, s))) as block:
        block.initialize()
        block.writer(["target_a"])([0.01])
        block.do_step(0.0, 1e-3)
        block.reader(["angle_a"])()
        block.set_state(block.get_state())
        with pytest.raises(FmuCallError):
            block.writer(["target_a"])([math.nan])
    assert calls == [
        ("fmi2SetupExperiment", "ok"), ("fmi2EnterInitializationMode", "ok"),
        ("fmi2ExitInitializationMode", "ok"), ("fmi2SetReal", "ok"), ("fmi2DoStep", "ok"),
        ("fmi2GetReal", "ok"), ("fmi2GetFMUstate", "ok"), ("fmi2SerializedFMUstateSize", "ok"),
        ("fmi2SerializeFMUstate", "ok"), ("fmi2FreeFMUstate", "ok"),
        ("fmi2DeSerializeFMUstate", "ok"), ("fmi2SetFMUstate", "ok"), ("fmi2FreeFMUstate", "ok"),
        ("fmi2SetReal", "error")]


def test_discard_is_its_own_exception(mirror_fmu: Path) -> None:
    with started(mirror_fmu) as block:
        value = ctypes.c_int()
        with pytest.raises(FmuDiscard) as info:  # fmi2DoStepStatus: no asynchronous step
            block._call("fmi2GetStatus", 0, ctypes.byref(value))
        assert isinstance(info.value, FmuCallError) and info.value.status == "discard"
        block.do_step(0.0, 1e-3)  # a discard does not break the instance


def test_state_errors_are_typed(mirror_fmu: Path) -> None:
    with started(mirror_fmu) as block:
        good = block.get_state()
        with pytest.raises(FmuCallError, match="fmi2DeSerializeFMUstate returned error"):
            block.set_state(good[:100])

"""The shared FMI 2.0 core, driven through raw FMPy calls on the built binary: call sequences,
bad values, logging and FMU state. Every misuse must give fmi2Error and a logged message."""

from __future__ import annotations

import ctypes
import re
import zipfile
from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2LastSuccessfulTime, fmi2Real, fmi2ValueReference

from fmu.loading import FmuBlock, FmuCallError


class RawSlave:
    """An FMU2Slave with the messages its logger received."""

    def __init__(self, fmu: Path, tmp_path: Path, guid: str | None = None):
        md = read_model_description(str(fmu))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.messages: list[str] = []
        self.block = FmuBlock(fmu, "raw")  # for its logging callbacks
        self.block.close()
        self.slave = FMU2Slave(guid=guid or md.guid, unzipDirectory=extract(str(fmu), tmp_path),
                               modelIdentifier=md.coSimulation.modelIdentifier,
                               instanceName="raw")
        self.slave.instantiate(callbacks=self.block._callbacks)
        self.messages = self.block.messages

    def initialize(self, stop_time: float | None = None) -> None:
        self.slave.setupExperiment(startTime=0.0, stopTime=stop_time)
        self.slave.enterInitializationMode()
        self.slave.exitInitializationMode()

    def fails(self, call, *args) -> str:
        """Run a call that must fail with fmi2Error; return the message it logged."""
        before = len(self.messages)
        with pytest.raises(FMICallException) as info:
            call(*args)
        assert info.value.status == 3  # fmi2Error, never a crash or fatal
        logged = [m.message for m in self.messages[before:] if m.status == "error"]
        assert logged, "an error must come with a logged message"
        return logged[-1]


@pytest.fixture
def raw(mirror_fmu: Path, tmp_path: Path) -> RawSlave:
    slave = RawSlave(mirror_fmu, tmp_path)
    yield slave
    slave.slave.freeInstance()


def test_get_before_initialization_is_illegal(raw: RawSlave) -> None:
    message = raw.fails(raw.slave.getReal, [raw.vr["angle_a"]])
    assert "fmi2GetReal: illegal call sequence" in message


def test_do_step_before_initialization_is_illegal(raw: RawSlave) -> None:
    assert "illegal call sequence" in raw.fails(raw.slave.doStep, 0.0, 1e-3)


def test_error_state_refuses_steps_until_reset(raw: RawSlave) -> None:
    raw.initialize()
    raw.fails(raw.slave.doStep, 0.5, 1e-3)
    assert "illegal call sequence" in raw.fails(raw.slave.doStep, 0.0, 1e-3)
    raw.slave.reset()
    raw.initialize()
    raw.slave.doStep(0.0, 1e-3)


def test_output_cannot_be_set(raw: RawSlave) -> None:
    raw.initialize()
    message = raw.fails(raw.slave.setReal, [raw.vr["angle_a"]], [0.1])
    assert "angle_a cannot be set" in message and "an output" in message


def test_fixed_parameter_cannot_change_after_initialization(raw: RawSlave) -> None:
    raw.initialize()
    message = raw.fails(raw.slave.setReal, [raw.vr["damping"]], [0.5])
    assert "damping cannot be set" in message and "fixed parameter" in message


def test_out_of_range_parameter_names_field_and_range(raw: RawSlave) -> None:
    message = raw.fails(raw.slave.setReal, [raw.vr["natural_frequency"]], [-5.0])
    assert message == "fmi2SetReal: variable natural_frequency must be in [1, 100000], got -5"


def test_nan_input_is_refused(raw: RawSlave) -> None:
    raw.initialize()
    message = raw.fails(raw.slave.setReal, [raw.vr["target_b"]], [float("nan")])
    assert "target_b must be a finite number" in message


def test_refused_set_changes_nothing(mirror_fmu: Path) -> None:
    with FmuBlock(mirror_fmu, "m") as block:
        block.initialize()
        with pytest.raises(FmuCallError):
            block.set({"target_a": 0.01, "target_b": float("inf")})
        block.reset()
        block.initialize()
        assert block.get(["angle_a"])[0] == 0.0


def test_unknown_value_reference_and_wrong_type(raw: RawSlave) -> None:
    raw.initialize()
    assert "unknown value reference 99999" in raw.fails(raw.slave.getReal, [99999])


def test_boolean_read_as_real_is_refused(raw: RawSlave) -> None:
    raw.initialize()
    message = raw.fails(raw.slave.getReal, [raw.vr["on_target"]])
    assert "on_target" in message and "is a Boolean, not a Real" in message


def test_wrong_communication_point_and_step_size(raw: RawSlave) -> None:
    raw.initialize()
    message = raw.fails(raw.slave.doStep, 0.25, 1e-3)
    assert message == "fmi2DoStep: expected currentCommunicationPoint = 0 but was 0.25"


def test_non_positive_step_is_refused(raw: RawSlave) -> None:
    raw.initialize()
    assert "communicationStepSize must be > 0" in raw.fails(raw.slave.doStep, 0.0, 0.0)


def test_step_past_stop_time_is_refused(raw: RawSlave) -> None:
    raw.initialize(stop_time=1e-3)
    raw.slave.doStep(0.0, 1e-3)
    assert "past the stop time" in raw.fails(raw.slave.doStep, 1e-3, 1e-3)


def test_sub_steps_land_exactly_on_the_communication_point(raw: RawSlave) -> None:
    raw.slave.setReal([raw.vr["internal_step"]], [3e-5])  # 1e-4 / 3e-5: 4 uneven-looking steps
    raw.initialize()
    t = 0.0
    for _ in range(7):
        raw.slave.doStep(t, 1e-4)
        t = t + 1e-4  # the FMU must land on exactly the master's t + h, bit for bit
        assert raw.slave.getRealStatus(fmi2LastSuccessfulTime) == t


def test_wrong_guid_is_refused(mirror_fmu: Path, tmp_path: Path) -> None:
    with pytest.raises(Exception, match="instantiate"):
        RawSlave(mirror_fmu, tmp_path, guid="{00000000-0000-0000-0000-000000000000}")


def test_debug_logging_traces_calls(raw: RawSlave) -> None:
    categories = (ctypes.c_char_p * 1)(b"logCalls")
    raw.slave.fmi2SetDebugLogging(raw.slave.component, 1, 1, categories)
    raw.initialize()
    traced = [m.message for m in raw.messages if m.category == "logCalls"]
    assert traced == ["fmi2SetupExperiment", "fmi2EnterInitializationMode",
                      "fmi2ExitInitializationMode"]


def test_unknown_log_category_is_refused(raw: RawSlave) -> None:
    categories = (ctypes.c_char_p * 1)(b"logEverything")
    message = raw.fails(raw.slave.fmi2SetDebugLogging, raw.slave.component, 1, 1, categories)
    assert "unknown log category 'logEverything'" in message


def test_garbage_state_is_refused(mirror_fmu: Path) -> None:
    with FmuBlock(mirror_fmu, "m") as block:
        block.initialize()
        good = block.get_state()
        with pytest.raises(FmuCallError, match="expected .* bytes"):
            block.set_state(good[:-8])
        with pytest.raises(FmuCallError, match="not a state of this model"):
            block.set_state(b"x" * len(good))


def test_raw_arrays_through_ctypes(raw: RawSlave) -> None:
    raw.initialize()
    vrs = (fmi2ValueReference * 2)(raw.vr["beam_dir_x"], raw.vr["beam_dir_z"])
    values = (fmi2Real * 2)()
    assert raw.slave.fmi2GetReal(raw.slave.component, vrs, 2, values) == 0
    assert values[1] == pytest.approx(1.0)


def test_value_references_in_header_match_model_description(fmu_paths: dict[str, Path]) -> None:
    for name, fmu in fmu_paths.items():
        with zipfile.ZipFile(fmu) as zf:
            header = zf.read("sources/variables.h").decode()
        enum = {m[0]: int(m[1]) for m in re.findall(r"vr_(\w+) = (\d+),", header)}
        for v in read_model_description(str(fmu)).modelVariables:
            c_name = re.sub(r"_(\d+)_", "_", v.name, count=1)
            index = re.search(r"_(\d+)_", v.name)
            offset = int(index.group(1)) - 1 if index else 0
            assert enum[c_name] + offset == v.valueReference, f"{name}.{v.name}"


def test_batch_reader_and_writer_errors_carry_the_fmu_message(mirror_fmu: Path) -> None:
    with FmuBlock(mirror_fmu, "m") as block:
        read = block.reader(["angle_a"])
        with pytest.raises(FmuCallError, match="fmi2GetReal: illegal call sequence"):
            read()
    with FmuBlock(mirror_fmu, "m") as block:
        block.initialize()
        write = block.writer(["target_a"])
        with pytest.raises(FmuCallError, match="target_a must be a finite number, got nan"):
            write([float("nan")])

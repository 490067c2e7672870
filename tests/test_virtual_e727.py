"""The virtual E-727 against unmodified pipython on loopback, and its parser against hostile input.

Oracles: the E-727 error codes; the S-334 travel of the FMU (+-26 mrad = +-26000 urad); the
servo update time 50 us; the SIN_P formula for the commanded record; an offline run of the same
FMU, stepped by hand once per servo cycle, for the actual-position record.
"""

from __future__ import annotations

import contextlib
import math
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from pipython import GCSDevice, GCSError, pitools
from pipython.pidevice.interfaces.pisocket import PISocket

from fmu.loading import FmuBlock
from hardware_bridge.gcs_server import CommandFramer, GCSServer
from hardware_bridge.session import connect_tcp, release_device
from hardware_bridge.virtual_e727 import (
    RECORD_SAMPLES,
    RECORD_TABLES,
    VirtualE727,
    VirtualE727Server,
    sin_p_segment,
)

REPO = Path(__file__).resolve().parent.parent


class _Socket(PISocket):
    """PISocket that tolerates the second close() pipython's GCSDevice.__del__ makes."""

    def close(self) -> None:
        if self._connected:
            super().close()


@pytest.fixture
def server(mirror_fmu: Path):
    e727 = VirtualE727Server(fmu_path=mirror_fmu).start()
    try:
        yield e727
    finally:
        e727.stop()


def _connect(address: tuple[str, int]) -> GCSDevice:
    return GCSDevice(gateway=_Socket(*address))


@pytest.fixture
def e727(server: VirtualE727Server):
    with _connect(server.address) as device:  # __exit__ unregisters pipython's class-wide callback
        yield device


def _code(call, *args, **kwargs) -> int:
    with pytest.raises(GCSError) as raised:
        call(*args, **kwargs)
    return raised.value.val


def _raw(address: tuple[str, int], payload: bytes, timeout: float = 2.0) -> bytes:
    """Send ``payload``, then ``ERR?``; return everything read until the ERR? answer."""
    with socket.create_connection(address, timeout=timeout) as conn:
        conn.sendall(payload + b"\nERR?\n")
        received, deadline = b"", time.monotonic() + timeout
        while time.monotonic() < deadline and not _ends_with_err(received):
            chunk = conn.recv(65536)
            if not chunk:
                break
            received += chunk
        return received


def _ends_with_err(received: bytes) -> bool:
    lines = received.split(b"\n")
    return len(lines) >= 2 and lines[-1] == b"" and lines[-2].strip().isdigit() and not (
        lines[-2].endswith(b" "))


# ---- identification, help, parameters ----

def test_session_identification_and_help(e727: GCSDevice):
    assert e727.qCSV() == 2.0
    assert e727.devname == "E-727"
    assert e727.axes == ["1", "2"] and e727.allaxes == ["1", "2"]
    for function in ("qPOS", "MOV", "qONT", "IsMoving", "IsControllerReady", "WAV", "qDRR",
                     "StopAll", "IsGeneratorRunning", "HasPosChanged", "qSPA"):
        assert function in e727.funcs, function
    assert e727.qSPA("1", 0x0E000200) == {"1": {0x0E000200: 5e-05}}
    assert "0x0E000200=" in e727.qHPA()
    assert e727.qTMN() == {"1": -26000.0, "2": -26000.0}
    assert e727.qTMX() == {"1": 26000.0, "2": 26000.0}
    assert e727.qTNR() == RECORD_TABLES
    assert e727.IsControllerReady() is True
    assert e727.qERR() == 0


def test_unknown_parameter_command_and_axis(e727: GCSDevice):
    assert _code(e727.qSPA, "1", 0x12345678) == 54
    assert _code(e727.send, "FOO 1 2") == 2
    assert _code(e727.read, "FOO?") == 2
    assert _code(e727.qPOS, "3") == 15
    e727.SVO("1", True)
    assert _code(e727.MOV, "Z", 1.0) == 15
    assert e727.qERR() == 0


# ---- servo and motion ----

def test_servo_move_and_position(e727: GCSDevice):
    assert e727.qSVO() == {"1": False, "2": False}
    e727.SVO(["1", "2"], [True, True])
    e727.VEL("1", 2e6)
    assert e727.qVEL("1") == {"1": 2e6}
    e727.MOV({"1": 1500.0, "2": -700.0})
    assert e727.qMOV() == {"1": 1500.0, "2": -700.0}
    pitools.waitontarget(e727, timeout=5, polldelay=0.01)
    position = e727.qPOS(["2", "1"])
    assert list(position) == ["2", "1"]
    assert position["1"] == pytest.approx(1500.0, abs=2.0)
    assert position["2"] == pytest.approx(-700.0, abs=2.0)
    assert e727.qONT() == {"1": True, "2": True}
    assert e727.IsMoving() == {"1": False, "2": False}
    time.sleep(0.05)  # settled to the last quantum (1 kHz servo)
    e727.qPOS()
    assert e727.HasPosChanged() == {"1": False, "2": False}
    e727.MVR("1", -500.0)
    assert e727.qMOV("1") == {"1": 1000.0}
    pitools.waitontarget(e727, "1", timeout=5, polldelay=0.01)
    assert e727.HasPosChanged(["1", "2"]) == {"1": True, "2": False}  # since the last POS?
    assert e727.qPOS("1")["1"] == pytest.approx(1000.0, abs=2.0)


def test_motion_is_real_time(e727: GCSDevice):
    """A 10 mrad step at VEL 1 rad/s (1e6 urad/s) takes 10 ms of wall clock, not less."""
    e727.SVO("1", True)
    e727.VEL("1", 1e6)
    start = time.monotonic()
    e727.MOV("1", 10000.0)
    first = e727.qPOS("1")["1"]
    elapsed = time.monotonic() - start
    assert first <= 1e6 * (elapsed + 1e-3) + 2.0  # never ahead of the wall clock
    assert e727.IsMoving("1") == {"1": True} or elapsed > 0.01
    pitools.waitontarget(e727, "1", timeout=5, polldelay=0.005)
    assert time.monotonic() - start >= 0.01


def test_error_paths_servo_off_limits(e727: GCSDevice):
    assert _code(e727.MOV, "1", 100.0) == 5  # servo off
    e727.SVO("1", True)
    assert _code(e727.MOV, "1", 26000.5) == 7
    assert _code(e727.MOV, {"1": 10.0, "2": 10.0}) == 5  # all-or-nothing: axis 1 not moved
    assert _code(e727.MVR, "1", -26001.0) == 7
    assert e727.qMOV("1") == {"1": 0.0}
    assert _code(e727.VEL, "1", -1.0) == 17
    assert _code(e727.send, "MOV 1 abc") == 1
    assert _code(e727.send, "MOV 1") == 1
    assert e727.qPOS("1")["1"] == pytest.approx(0.0, abs=0.5)


def test_stop_holds_position_and_sets_error_10(e727: GCSDevice):
    e727.SVO("1", True)
    e727.VEL("1", 1e4)  # 0.01 rad/s: the 20 mrad move takes 2 s
    e727.MOV("1", 20000.0)
    time.sleep(0.03)
    assert _code(e727.STP) == 10
    held = e727.qMOV("1")["1"]
    assert 0.0 < held < 20000.0
    time.sleep(0.02)
    assert e727.qPOS("1")["1"] == pytest.approx(held, abs=2.0)
    e727.MOV("1", 500.0)
    e727.StopAll(noraise=True)  # #24
    assert e727.qERR() == 0
    assert _code(e727.StopAll) == 10


# ---- wave generator and data recorder ----

def test_wave_generator_and_recorder_are_exact_fmu_samples(e727: GCSDevice, mirror_fmu: Path):
    e727.SVO(["1", "2"], [True, True])
    n, amplitude, offset = 200, 300.0, -100.0
    e727.WAV_SIN_P(table=1, firstpoint=0, numpoints=n, append="X", center=n // 2,
                   amplitude=amplitude, offset=offset, seglength=n)
    assert e727.qWAV(1, 1) == {1: {1: float(n)}}
    e727.WSL(1, 1)
    e727.WGC(1, 2)
    e727.WTR(1, 2, 0)
    e727.DRC([1, 2], ["1", "1"], [1, 2])
    e727.RTR(1)
    e727.DRT(0, 9, 0)
    e727.WGO(1, 1)
    deadline = time.monotonic() + 5
    while e727.IsGeneratorRunning()[1] and time.monotonic() < deadline:
        time.sleep(0.005)
    assert e727.qWGO(1) == {1: 0}
    samples = 2 * n * 2  # 2 cycles of n points, each held 2 servo cycles
    while e727.qDRL(1)[1] < samples and time.monotonic() < deadline:
        time.sleep(0.005)
    header = e727.qDRR([1, 2], 1, samples)
    while e727.bufstate is not True:
        assert time.monotonic() < deadline
        time.sleep(0.005)
    commanded, actual = (np.array(column) for column in e727.bufdata)
    assert header["NDATA"] == samples and header["DIM"] == 2
    assert header["SAMPLE_TIME"] == pytest.approx(5e-5)
    wave = np.repeat(np.tile(sin_p_segment(n, amplitude, offset, n, 0, n // 2), 2), 2)
    np.testing.assert_allclose(commanded, wave, atol=1e-6)
    assert wave[0] == offset and wave[2 * n // 2] == pytest.approx(offset + amplitude)
    np.testing.assert_allclose(actual, _offline_record(mirror_fmu, wave), atol=2e-7 / 1e-6 + 1e-6)
    assert e727.qMOV("1")["1"] == pytest.approx(wave[-1], abs=1e-6)  # holds the last point


def _offline_record(fmu_path: Path, commanded: np.ndarray) -> np.ndarray:
    """The FMU at rest, stepped once per 50 us with the commanded target: position before each."""
    with FmuBlock(fmu_path, "oracle") as block:
        block.initialize(0.0)
        block.set({"velocity_a": 10.0})
        out = []
        for k, value in enumerate(commanded):
            block.set({"target_a": value * 1e-6})
            out.append(block.get(["angle_a"])[0] / 1e-6)
            block.do_step(k * 5e-5, 5e-5)
        return np.array(out)


def test_wave_and_recorder_errors(e727: GCSDevice):
    assert _code(e727.WGO, 1, 1) == 75  # no wave selected
    e727.WAV_SIN_P(table=2, firstpoint=0, numpoints=10, append="X", center=5,
                   amplitude=60000.0, offset=-30000.0, seglength=10)
    e727.WSL(1, 2)
    assert _code(e727.WGO, 1, 1) == 5  # servo off
    e727.SVO("1", True)
    assert _code(e727.WGO, 1, 1) == 7  # the wave leaves the travel
    assert _code(e727.DRC, 9, "1", 1) == 57
    assert _code(e727.DRC, 1, "1", 42) == 58
    assert _code(e727.qDRR, [1], 1, 10) == 77  # nothing recorded yet
    assert _code(e727.send, "WAV 1 X SQUARE 10") == 1
    e727.WAV_SIN_P(table=2, firstpoint=0, numpoints=10, append="X", center=5,
                   amplitude=20.0, offset=-10.0, seglength=10)
    e727.WGC(1, 0)  # endless
    e727.WGO(1, 1)
    assert e727.qWGO([1, 2]) == {1: 1, 2: 0}
    assert e727.IsGeneratorRunning([1, 2]) == {1: True, 2: False}
    assert e727.IsMoving(["1", "2"]) == {"1": True, "2": False}
    assert _code(e727.MOV, "1", 10.0) == 73
    assert _code(e727.WSL, 1, 1) == 73
    e727.WGO(1, 0)
    assert e727.IsGeneratorRunning([1]) == {1: False}
    e727.MOV("1", 10.0)


def test_recorder_capacity_is_shared_by_the_tables(mirror_fmu: Path):
    """With all 8 tables configured each holds 262144 / 8 samples; a fake clock runs 2 s at once."""
    now = [0.0]
    device = VirtualE727(mirror_fmu, clock=lambda: now[0])
    try:
        session = device.session()
        for table in range(1, RECORD_TABLES + 1):
            assert session.execute(f"DRC {table} 2 {1 + table % 3}") is None
        assert session.execute("DRT 0 4 0") is None  # trigger immediately
        now[0] = 2.0
        counts = session.execute("DRL?")
        assert counts == [f"{t}={RECORD_SAMPLES // RECORD_TABLES}" for t in range(1, 9)]
        assert session.execute("ERR?") == ["0"]
        assert device.time == pytest.approx(2.0)
    finally:
        device.close()


# ---- robustness ----

def test_framer_single_bytes_tabs_half_lines_and_long_lines():
    framer = CommandFramer(max_line=16)
    assert framer.feed("\x05\x07\tPOS? 1\n") == ["\x05", "\x07", "\x09", "POS? 1"]
    assert framer.feed("MOV 1") == [] and framer.feed(" 2\n") == ["MOV 1 2"]
    assert framer.feed("MOV\t1 2\n") == ["MOV\t1 2"]
    assert framer.feed("x" * 40) == [3] and framer.feed("yyy\nERR?\n") == ["ERR?"]


class _EchoSession:
    def execute(self, command: str) -> list[str] | None:
        return [command.upper()] if command.endswith("?") else None

    def report_error(self, code: int) -> None:
        pass


def test_clients_beyond_the_limit_wait_in_the_backlog():
    with GCSServer(_EchoSession, max_connections=1, poll_interval=0.05) as server:
        first = socket.create_connection(server.address, timeout=2)
        first.sendall(b"a?\n")
        assert first.recv(100) == b"A?\n"
        with socket.create_connection(server.address, timeout=2) as second:
            second.sendall(b"b?\n")
            second.settimeout(0.3)
            with pytest.raises(TimeoutError):
                second.recv(100)  # not served while the first client holds the slot
            first.close()
            second.settimeout(2)
            assert second.recv(100) == b"B?\n"


def test_hostile_input_gets_error_codes_not_a_crash(server: VirtualE727Server):
    address = server.address
    assert _raw(address, b"x" * 100_000).endswith(b"3\n")  # command too long
    assert _raw(address, b"MOV \xff\x81\x00 1").endswith(b"15\n")  # non-UTF8 axis
    assert _raw(address, b"\x00").endswith(b"2\n")
    assert _raw(address, b"POS? 1\r").startswith(b"1=")
    flood = _raw(address, b"POS?\n" * 3000, timeout=10)
    assert flood.count(b"1=") == 3000 and flood.endswith(b"0\n")
    with socket.create_connection(address, timeout=2) as conn:  # half a line, then gone
        conn.sendall(b"MOV 1 1")
    with socket.create_connection(address, timeout=2) as conn:  # gone mid-answer
        conn.sendall(b"HLP?\n" * 200)
    with _connect(address) as e727:
        assert e727.qPOS("1")["1"] == pytest.approx(0.0, abs=0.5)


def test_fuzz_parser_bounded_in_time(server: VirtualE727Server):
    rng = random.Random(727)
    words = [b"MOV", b"MVR", b"POS?", b"SVO", b"WAV", b"WGO", b"DRR?", b"DRC", b"SPA?", b"DRT",
             b"WTR", b"VEL", b"1", b"2", b"-1e309", b"nan", b"0x0E000200", b"SIN_P", b"X", b"&",
             b"\t", b"\x05", b"\x18", b"\x07", b"\x09", b"\r", b"?", b"=", b"99999999999"]
    deadline = time.monotonic() + 3.0
    rounds = 0
    while time.monotonic() < deadline and rounds < 400:
        rounds += 1
        parts = [rng.choice(words) if rng.random() < 0.7 else rng.randbytes(rng.randint(1, 12))
                 for _ in range(rng.randint(1, 12))]
        payload = b" ".join(parts).replace(b"\n", b" ")
        received = _raw(server.address, payload, timeout=2.0)
        assert _ends_with_err(received), (payload, received[-200:])
    with _connect(server.address) as e727:
        assert e727.qCSV() == 2.0 and e727.qERR() == 0
    assert rounds >= 20


def test_several_clients_in_a_row(server: VirtualE727Server):
    for k in range(5):
        with _connect(server.address) as e727:
            e727.SVO("2", True)
            e727.MOV("2", 100.0 * k)
            assert e727.qMOV("2") == {"2": 100.0 * k}
            assert e727.qERR() == 0


def test_configurable_axes_and_units(mirror_fmu: Path):
    with VirtualE727Server(fmu_path=mirror_fmu, axes=("A", "B"), unit=1e-3, unit_name="mrad",
                           servo_on=True) as server, _connect(server.address) as e727:
        assert e727.axes == ["A", "B"]
        assert e727.qTMX() == {"A": pytest.approx(26.0), "B": pytest.approx(26.0)}
        assert e727.qSPA("B", 0x07000601) == {"B": {0x07000601: "MRAD"}}
        e727.MOV("B", 1.5)
        pitools.waitontarget(e727, "B", timeout=5, polldelay=0.01)
        time.sleep(0.05)  # on target can be reported during the overshoot; let it settle
        assert e727.qPOS("B")["B"] == pytest.approx(1.5, abs=2e-3)
        assert _code(e727.qPOS, "1") == 15


def test_cli_emulator_serves_until_sigterm(fmu_dir: Path, mirror_fmu: Path):
    command = [sys.executable, "-m", "cosim.cli", "emulator", "--port", "0",
               "--fmu-dir", str(fmu_dir)]
    process = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, text=True,
                               env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})
    try:
        line = process.stdout.readline()
        host, port = line.split()[-1].rsplit(":", 1)
        assert host == "127.0.0.1"
        with _connect((host, int(port))) as e727:
            assert e727.devname == "E-727"
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=10) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(5)
        process.stdout.close()
    assert not math.isnan(float(port))


# ---- hardening (issue 11): the device loop survives any command, every query is answered,
# numbers are parsed as GCS does, idle clients cannot lock others out ----

@contextlib.contextmanager
def _session(address: tuple[str, int]) -> Iterator[GCSDevice]:
    """pipython through the bridge's guarded connect (immune to the class-level callbacks of
    devices that earlier tests left to the garbage collector), released on exit."""
    device = connect_tcp(*address)
    try:
        yield device
    finally:
        release_device(device)


def _lines(address: tuple[str, int], payload: bytes) -> list[bytes]:
    """The answer lines to ``payload`` + ``ERR?`` (the last line is the ERR? answer)."""
    return _raw(address, payload).split(b"\n")[:-1]


def _stops_work(address: tuple[str, int]) -> None:
    assert _lines(address, b"\x18") == [b"10"]  # #24
    assert _lines(address, b"STP") == [b"10"]
    with _session(address) as e727:
        assert e727.qIDN().startswith("(c)2026 lasersteer virtual E-727")
        assert _code(e727.StopAll) == 10 and _code(e727.STP) == 10


def test_a_huge_wave_table_rate_is_refused_and_the_loop_survives(server: VirtualE727Server):
    """The reproduced sequence that killed the simulation thread (OverflowError)."""
    address, zeros = server.address, b"0" * 400
    assert _lines(address, b"SVO 1 1") == [b"0"]
    assert _lines(address, b"WAV 6 X SIN_P 100 1000 0 100 0 50") == [b"0"]
    assert _lines(address, b"WTR 1 1" + zeros + b" 1") == [b"17"]
    assert _lines(address, b"WSL 1 6") == [b"0"]
    assert _lines(address, b"WGO 1 1") == [b"0"]  # at the rate it had: 1
    start = server.device.time
    time.sleep(0.2)
    assert server.device._thread.is_alive() and server.device.faults == 0
    assert server.device.time - start == pytest.approx(0.2, abs=0.1)  # still in real time
    assert _lines(address, b"WGO? 1") == [b"1=1", b"0"]
    _stops_work(address)
    assert _lines(address, b"WGO? 1") == [b"1=0", b"0"]  # #24 stopped the generator


def test_a_failing_simulation_step_is_survived_and_reported(server: VirtualE727Server):
    """Whatever fails inside a simulation step: logged, counted, the motion held, every client
    told once (error 555), and the device goes on serving, stops included."""
    address, device = server.address, server.device
    with _session(address) as e727:
        e727.SVO("1", True)
        e727.WAV_SIN_P(table=1, firstpoint=0, numpoints=100, append="X", center=50,
                       amplitude=100.0, offset=0.0, seglength=100)
        e727.WSL(1, 1)
        e727.WGO(1, 1)
        with device.lock:  # a bug in the wave generator, from the next servo cycle on
            device.generators[0].value = lambda cycle: 1 / 0
        deadline = time.monotonic() + 2
        while device.faults == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert device.faults >= 1 and device._thread.is_alive()
        assert _code(e727.qWGO, 1) == 555  # told (pipython's ERR? after the command) once
        assert e727.qWGO(1) == {1: 0}  # the generator was stopped, not left half-run
        assert e727.qERR() == 0
        e727.MOV("1", 50.0)  # and it goes on
        assert e727.qMOV("1") == {"1": 50.0}
    _stops_work(address)


def test_failing_queries_with_arguments_are_answered(server: VirtualE727Server,
                                                     monkeypatch: pytest.MonkeyPatch):
    """A query that fails still answers a line (then ERR? has the code), whatever its
    arguments: pipython would otherwise wait 7 s for nothing."""
    address = server.address
    assert _lines(address, b"RTR 1" + b"0" * 400) == [b"17"]
    assert _lines(address, b"DRT 1 4 0") == [b"0"]  # record now, at the rate it had (1)
    time.sleep(0.01)
    drr = _lines(address, b"DRR? 1 1 1")
    assert drr[-2] != b"" and b"# END_HEADER " in drr and drr[-1] == b"0"
    assert _lines(address, b"DRR? 1 99999999 1") == [b"", b"17"]
    assert _lines(address, b"POS? 7") == [b"", b"15"]
    assert _lines(address, b"SPA? 1 0x0E000200 2") == [b"", b"1"]
    assert _lines(address, b"\x04") == [b"", b"2"]  # a byte query it does not know
    from hardware_bridge.virtual_e727 import E727Session

    monkeypatch.setattr(E727Session, "_pos_query", lambda self, args: 1 / 0)
    assert _lines(address, b"POS? 1 2") == [b"", b"555"]  # a device bug: answered, reported
    with _session(address) as e727:
        assert _code(e727.qPOS, ["1", "2"]) == 555


@pytest.mark.parametrize(("command", "code"), [
    ("MOV 1 1_000", 1), ("MOV 1 inf", 1), ("MOV 1 nan", 1), ("MOV 1 0x10", 1),
    ("MOV 1 1\u00b2", 1), ("MOV 1 1e", 1), ("MOV 1 1e309", 17), ("MOV 1 -1e309", 17),
    ("MOV 1 1e308", 7), ("VEL 1 1e308", 17), ("VEL 1 0", 17), ("VEL 1 1e9", 0),
    ("VEL 1 1.000001e9", 17), ("MOV 1 +.5", 0), ("MOV 1 -2.", 0), ("MOV 1 1.5E3", 0),
    ("WGC 1 99999999999", 17), ("WGC 1 1_0", 1), ("WTR 1 65536 0", 17), ("WTR 1 65535 0", 0),
    ("RTR 0", 17), ("RTR 1" + "0" * 5000, 17), ("SPA? 1 0x1" + "0" * 40, 17),
    ("WAV 1 X SIN_P 100 1e300 0 100 0 50", 17), ("WAV 1 X SIN_P 100 50 0 101 0 50", 17),
    ("DRT 1 4 nan", 1), ("DRR? 0 1 1", 17)])
def test_numbers_are_parsed_as_gcs_does(e727: GCSDevice, command: str, code: int):
    """Plain decimal with an optional exponent, or 0x hex integers: no Python float syntax
    (``_``, inf, nan, other digits); values outside a field's range are error 17 (7 for a
    position outside the travel), and a refused command changes nothing."""
    e727.SVO("1", True)
    before = (e727.qMOV("1"), e727.qVEL("1"))
    e727.errcheck = False
    (e727.read if command.split()[0].endswith("?") else e727.send)(command)
    assert e727.qERR() == code, command
    if code:
        assert (e727.qMOV("1"), e727.qVEL("1")) == before


def test_idle_clients_cannot_lock_others_out(mirror_fmu: Path):
    """Clients that connect and say nothing hold every slot: a newcomer is served once the
    longest idle one has been idle for ``idle_eviction``; a session in use keeps its slot."""
    with VirtualE727Server(fmu_path=mirror_fmu, idle_eviction=0.3) as server:
        active, errors, done = connect_tcp(*server.address), [], threading.Event()

        def poll() -> None:  # a session in use: a query every 50 ms
            while not done.wait(0.05):
                try:
                    active.qPOS("1")
                except Exception as error:  # noqa: BLE001 - the test reports it
                    errors.append(error)

        poller = threading.Thread(target=poll)
        poller.start()
        idle = [socket.create_connection(server.address, timeout=2) for _ in range(7)]
        try:
            start = time.monotonic()
            for _ in range(3):  # each newcomer takes the slot of an idle client
                with _session(server.address) as newcomer:
                    assert newcomer.qIDN().startswith("(c)2026 lasersteer")
            assert time.monotonic() - start < 5.0
            assert server.server.evicted >= 1
        finally:
            done.set()
            poller.join()
            for conn in idle:
                conn.close()
        assert errors == [] and active.qERR() == 0
        release_device(active)


def test_a_stop_always_works_on_a_closed_device(mirror_fmu: Path):
    device = VirtualE727(mirror_fmu)
    session = device.session()
    device.close()
    assert session.execute("\x18") is None and session.execute("ERR?") == ["10"]
    assert session.execute("STP") is None and session.execute("ERR?") == ["10"]
    assert session.execute("POS?") == [""] and session.execute("ERR?") == ["2"]


def test_pipython_datarecorder_reads_a_step(e727: GCSDevice):
    """pipython's own Datarecorder finds servo time and memory through SPA? and reads DRR?."""
    from pipython import datarectools

    recorder = datarectools.Datarecorder(e727)
    assert recorder.servotime == pytest.approx(5e-5)
    assert recorder.maxnumvalues == RECORD_SAMPLES // 2  # tables 1 and 2 are configured
    recorder.numvalues = 200
    recorder.options = (datarectools.RecordOptions.COMMANDED_POSITION_1,
                        datarectools.RecordOptions.ACTUAL_POSITION_2)
    recorder.sources = ["1", "1"]
    recorder.trigsources = datarectools.TriggerSources.POSITION_CHANGING_COMMAND_1
    recorder.arm()
    e727.SVO("1", True)
    e727.MOV("1", 100.0)
    header, (commanded, actual) = recorder.getdata(timeout=5)
    assert header["NDATA"] == 200
    assert commanded == [100.0] * 200
    assert actual[0] == pytest.approx(0.0, abs=0.5) and actual[-1] == pytest.approx(100.0, abs=2)
    assert _code(e727.SPA, "1", 0x0E000200, 1e-4) == 64


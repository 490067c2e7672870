"""The one address parser and the guarded device session, through real pipython against the
virtual E-727 (and a silent or closed port) on loopback.

Oracles: the exact error texts, the GCS error codes the server holds afterwards, the server's
connection count (the session released its device), and timing bounds stated per test.
"""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest

from cosim.run.case import parse_address as parse_scenario_address
from cosim.run.scenario import ScenarioError
from hardware_bridge.address import Address, parse_address
from hardware_bridge.errors import AddressError, BridgeError, DeviceError, LinkLost
from hardware_bridge.session import DeviceSession, StopReport, connect_tcp, release_device
from hardware_bridge.virtual_e727 import VirtualE727Server


@pytest.fixture
def server(mirror_fmu: Path):
    with VirtualE727Server(fmu_path=mirror_fmu) as e727:
        yield e727


def _connections(server: VirtualE727Server, expected: int, timeout: float = 2.0) -> int:
    """The server's open connections, once they reach ``expected`` (or the timeout)."""
    deadline = time.monotonic() + timeout
    while len(server.server._connections) != expected and time.monotonic() < deadline:
        time.sleep(0.01)
    return len(server.server._connections)


# ---- addresses ----

@pytest.mark.parametrize(("text", "address"), [
    ("192.168.0.10:50000", Address("tcp", host="192.168.0.10", port=50000)),
    ("localhost:1", Address("tcp", host="localhost", port=1)),
    ("[::1]:50000", Address("tcp", host="::1", port=50000)),
    ("usb:0115009227", Address("usb", serial="0115009227")),
    ("rs232:/dev/ttyUSB0:115200", Address("rs232", comport="/dev/ttyUSB0", baud=115200)),
    ("rs232:COM3:9600", Address("rs232", comport="COM3", baud=9600))])
def test_addresses_parse_and_print_back(text: str, address: Address) -> None:
    assert parse_address(text) == address
    assert str(address) == text


@pytest.mark.parametrize("text", ["", "50000", "host:", ":50000", "host:0", "host:65536",
                                  "host:5e4", "host: 1", "a b:1", "usb:", "rs232:COM3",
                                  "rs232:COM3:fast", "host:\u0661"])
def test_bad_addresses_are_refused_naming_the_field(text: str) -> None:
    message = ("freqresp --target must be HOST:PORT (port 1..65535), usb:SERIAL or "
               f"rs232:PORT:BAUD, got {text!r}")
    with pytest.raises(AddressError) as raised:
        parse_address(text, "freqresp --target")
    assert str(raised.value) == message
    with pytest.raises(ScenarioError, match=r"^scenario hardware\.address must be HOST:PORT"):
        parse_scenario_address(text)


# ---- connecting ----

def test_a_closed_port_is_a_lost_link_at_once() -> None:
    with socket.socket() as probe:  # a port nobody listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    start = time.monotonic()
    with pytest.raises(LinkLost, match=rf"^cannot connect to 127\.0\.0\.1:{port}: "
                                       r"ConnectionRefusedError"):
        DeviceSession.open(f"127.0.0.1:{port}", ["1", "2"])
    assert time.monotonic() - start < 1.0


def test_a_silent_controller_is_a_lost_link_after_the_answer_timeout() -> None:
    """A server that accepts and never answers: pipython alone would wait 7 s per answer."""
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(1)
        start = time.monotonic()
        with pytest.raises(LinkLost, match=r"^ERR\?: no answer from the controller within "
                                           r"0\.5 s; #24 sent but not confirmed"):
            DeviceSession.open(f"127.0.0.1:{silent.getsockname()[1]}", ["1", "2"],
                               answer_timeout=0.5)
        # CSV? and ERR? 0.5 s each, the stop's ERR? and second connection 0.5 s each
        assert time.monotonic() - start < 3.0


def test_unknown_axes_are_refused_and_the_device_released(server: VirtualE727Server) -> None:
    host, port = server.address
    with pytest.raises(DeviceError) as raised:
        DeviceSession.open(f"{host}:{port}", ["A", "B"])
    assert str(raised.value).startswith("axes ['A', 'B'] are not axes of the controller, which "
                                        "has ['1', '2'] (set hardware.axes); ")
    assert raised.value.code == 15
    assert _connections(server, 0) == 0


# ---- a session: what it found, and stops ----

def test_a_session_reports_what_it_found_and_sets_everything(server: VirtualE727Server) -> None:
    host, port = server.address
    left = connect_tcp(host, port)  # an earlier client's leftovers, on this very connection
    left.errcheck = False
    left.SVO("1", True)
    left.VEL(["1", "2"], [0.5, 0.5])
    left.MOV("1", 1e9)  # error 7, left unread
    left.WAV_SIN_P(table=1, firstpoint=0, numpoints=100, append="X", center=50,
                   amplitude=100.0, offset=-50.0, seglength=100)
    left.WSL(1, 1)
    left.WGO(1, 1)
    lines: list[str] = []
    with DeviceSession.open(lambda: left, ["1", "2"], velocity=2e5, unit="urad",
                            log=lines.append) as session:
        assert lines == [f"E-727 at {host}:{port}: found: error 7 (Position out of limits), "
                         "servo 1 on, 2 off, VEL 0.5 urad/s, a wave generator running; set: "
                         "error cleared, wave generators stopped (#24), servo on, VEL 200000 "
                         "urad/s"]
        device = session.device
        assert session.call("SVO?", device.qSVO) == {"1": True, "2": True}
        assert session.call("VEL?", device.qVEL) == {"1": 2e5, "2": 2e5}
        assert session.call("#9", device.IsGeneratorRunning) == {1: False}
        session.check_errors()
        assert session.travel() == {"1": (-26000.0, 26000.0), "2": (-26000.0, 26000.0)}
    assert _connections(server, 0) == 0
    report = session.stop_report
    assert report is not None and report.confirmed and report.reason == "session closed"
    assert str(report).startswith("stopped the mirror (#24 confirmed: ERR? answered 10; ")


def test_every_exit_path_stops_and_releases(server: VirtualE727Server) -> None:
    host, port = server.address
    stops: list[float] = []
    original = server.device.hold
    server.device.hold = lambda: (stops.append(time.monotonic()), original())[1]
    with pytest.raises(RuntimeError, match="boom"), \
            DeviceSession.open(f"{host}:{port}", ["1", "2"]) as session:
        raise RuntimeError("boom")
    assert len(stops) == 1 and session.stop_report.reason == "RuntimeError: boom"
    assert _connections(server, 0) == 0
    with pytest.raises(BridgeError, match=r"the mirror was stopped \(RuntimeError: boom\); no "
                                          r"further commands"):
        session.call("POS?", session.device.qPOS)


def test_a_stop_report_says_what_was_and_was_not_delivered() -> None:
    assert str(StopReport("x", True, True, "ERR? answered 10", 0.0012)) == (
        "stopped the mirror (#24 confirmed: ERR? answered 10; 1 ms)")
    assert str(StopReport("x", True, False, "no answer to ERR? within 0.5 s", 0.5)) == (
        "#24 sent but not confirmed (no answer to ERR? within 0.5 s; 500 ms): the bridge "
        "cannot tell whether it stopped the mirror")
    assert str(StopReport("x", False, False, "BrokenPipeError: [Errno 32] Broken pipe", 0.0)) == (
        "#24 not delivered (BrokenPipeError: [Errno 32] Broken pipe): the bridge has not "
        "stopped the mirror (a running E-727 holds its last target)")


def test_release_is_idempotent(server: VirtualE727Server) -> None:
    device = connect_tcp(*server.address)
    release_device(device)
    release_device(device)
    assert _connections(server, 0) == 0

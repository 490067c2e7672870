"""The S-334 bridge through real pipython against the virtual E-727 on loopback: limits,
clamping, the safe stop, the frequency-response check, and the closed loop with the bridge."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pipython")
from cosim.hil import run_case  # noqa: E402
from cosim.scenario import load_scenario  # noqa: E402
from hardware_bridge.freqresp import (  # noqa: E402
    compare,
    measure_on_controller,
    model_transfer_function,
)
from hardware_bridge.s334 import BridgeError, BridgeSettings, S334Bridge, connect_tcp  # noqa: E402
from hardware_bridge.virtual_e727 import VirtualE727Server  # noqa: E402


@pytest.fixture
def emulator(mirror_fmu: Path):
    with VirtualE727Server("127.0.0.1", 0, fmu_path=mirror_fmu,
                           parameters={"travel_limit": 0.026}) as server:
        yield server


def bridge_for(server: VirtualE727Server, mirror_fmu: Path, **settings: object) -> S334Bridge:
    host, port = server.address
    return S334Bridge(lambda: connect_tcp(host, port), mirror_fmu, BridgeSettings(**settings))


def test_bridge_reads_limits_and_follows_commands(emulator, mirror_fmu: Path) -> None:
    bridge = bridge_for(emulator, mirror_fmu, safety_margin=0.0)
    try:
        bridge.enter_initialization(0.0, None)
        bridge.exit_initialization()
        assert "E-727" in bridge.identity
        np.testing.assert_allclose(bridge.limits, [[-0.026, 0.026], [-0.026, 0.026]], rtol=1e-9)
        bridge.set({"target_a": 0.004, "target_b": -0.002, "velocity_a": 1.0, "velocity_b": 1.0})
        for k in range(40):
            bridge.do_step(k * 2.5e-3, 2.5e-3)
        angles = bridge.reader(["angle_a", "angle_b"])()
        np.testing.assert_allclose(angles, [0.004, -0.002], atol=2e-6)
        beam = bridge.reader(["beam_dir_x", "beam_dir_y", "beam_dir_z"])()
        assert abs(np.linalg.norm(beam) - 1) < 1e-12 and beam[1] < 0  # tilt A turns about +x
    finally:
        bridge.close()


def test_targets_are_clamped_inside_the_travel(emulator, mirror_fmu: Path) -> None:
    bridge = bridge_for(emulator, mirror_fmu, safety_margin=0.1)
    try:
        bridge.enter_initialization(0.0, None)
        bridge.exit_initialization()
        bridge.set({"target_a": 0.5, "target_b": -0.5})  # far outside +-26 mrad
        for k in range(40):
            bridge.do_step(k * 2.5e-3, 2.5e-3)
        a, b, saturated = bridge.reader(["angle_a", "angle_b", "saturated"])()
        limit = 0.026 * (1 - 2 * 0.1)  # the margin is a share of the whole span at each end
        assert saturated == 1.0
        assert a == pytest.approx(limit, abs=2e-6) and b == pytest.approx(-limit, abs=2e-6)
    finally:
        bridge.close()


def test_lost_connection_stops_and_reports(mirror_fmu: Path) -> None:
    server = VirtualE727Server("127.0.0.1", 0, fmu_path=mirror_fmu).start()
    bridge = bridge_for(server, mirror_fmu)
    try:
        bridge.enter_initialization(0.0, None)
        bridge.exit_initialization()
        server.stop()
        with pytest.raises(BridgeError, match="stopped the mirror"):
            for k in range(200):
                bridge.set({"target_a": 1e-4 * k})
                bridge.do_step(k * 1e-3, 1e-3)
        assert bridge.stop_reason is not None
    finally:
        bridge.close()


def test_watchdog_stops_a_stalled_loop(emulator, mirror_fmu: Path) -> None:
    bridge = bridge_for(emulator, mirror_fmu, watchdog=0.1)
    try:
        bridge.enter_initialization(0.0, None)
        bridge.exit_initialization()
        time.sleep(0.4)
        assert bridge.stop_reason is not None and "watchdog" in bridge.stop_reason
    finally:
        bridge.close()


def test_frequency_sweep_through_the_emulator_recovers_the_bandwidth(mirror_fmu: Path) -> None:
    params = {"natural_frequency": 800.0}
    measured = measure_on_controller(mirror_fmu, params, None,
                                     frequencies=(50.0, 200.0, 500.0, 800.0, 1250.0, 2000.0))
    result = compare(measured, model_transfer_function(params))
    assert result["fitted_bandwidth_hz"] == pytest.approx(result["model_bandwidth_hz"], rel=0.05)


def test_static_helix_with_the_virtual_e727(fmu_paths: dict[str, Path]) -> None:
    # a 20 ms master step (two per frame) keeps the wall-clock loop well inside its deadlines
    step = {"scenario.step_size": 0.02, "controller.name": "paper"}
    fmu = run_case(load_scenario("paper-static-helix", step), fmu_paths)
    hil = run_case(load_scenario("paper-static-helix", {**step, "hardware.mirror": "emulator"}),
                   fmu_paths)
    assert hil.status == "completed"
    # stated bound: within 2x the pure-FMU run (measured 1.0-1.4x, more under heavy load)
    ours, reference = (r.metrics_converged["e_w_mm"]["rms"] for r in (hil, fmu))
    assert ours < 2.0 * reference, (ours, reference, hil.loop_timing)
    timing = hil.loop_timing
    assert timing["steps"] > 100
    assert timing["period_mean_s"] == pytest.approx(0.02, rel=0.1)


@pytest.mark.hardware
def test_real_e727_small_move(mirror_fmu: Path) -> None:
    """On the bench only: LASERSTEER_E727_ADDRESS=HOST:PORT pytest -m hardware."""
    import os

    from cosim.hil import parse_address

    address = os.environ.get("LASERSTEER_E727_ADDRESS")
    if not address:
        pytest.skip("set LASERSTEER_E727_ADDRESS=HOST:PORT to run against a real E-727")
    host, port = parse_address(address)
    bridge = S334Bridge(lambda: connect_tcp(host, port), mirror_fmu, BridgeSettings())
    try:
        bridge.enter_initialization(0.0, None)
        bridge.exit_initialization()
        start = bridge.reader(["angle_a"])()[0]
        bridge.set({"target_a": start + 1e-4, "velocity_a": 0.01})
        for k in range(100):
            bridge.do_step(k * 0.01, 0.01)
        assert bridge.reader(["angle_a"])()[0] == pytest.approx(start + 1e-4, abs=5e-6)
    finally:
        bridge.close()


def test_freqresp_command_writes_its_figures(tmp_path: Path, fmu_dir: Path) -> None:
    import json
    import subprocess
    import sys

    result = subprocess.run([sys.executable, "-m", "cosim.cli", "freqresp", "--target", "fmu",
                             "--out", str(tmp_path), "--fmu-dir", str(fmu_dir)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    summary = json.loads((tmp_path / "freqresp.json").read_text())
    assert summary["bandwidth_hz"] == pytest.approx(summary["model_bandwidth_hz"], rel=0.01)
    assert (tmp_path / "bode.png").is_file() and (tmp_path / "freqresp.csv").is_file()

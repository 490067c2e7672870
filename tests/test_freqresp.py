"""Frequency-response checks against python-control: the FMU's measured response, the fit, and
the visual-loop margins."""

from __future__ import annotations

import math
from pathlib import Path

import control
import numpy as np
import pytest

from cosim.files.freqresp_files import write_frequency_response
from hardware_bridge.freqresp import (
    FittedModel,
    FrequencyResponse,
    compare,
    fit_second_order,
    measure_fmu,
    model_transfer_function,
    visual_loop_margins,
)


@pytest.mark.parametrize("params", [{}, {"natural_frequency": 600.0, "damping": 0.4,
                                         "delay": 1e-4}])
def test_fmu_sweep_recovers_its_transfer_function(mirror_fmu: Path, params: dict) -> None:
    frequencies = (30.0, 100.0, 300.0, 600.0, 1000.0)
    measured = measure_fmu(mirror_fmu, params, frequencies)
    model = model_transfer_function(params)
    expected = model.evaluate(np.array(frequencies))
    np.testing.assert_allclose(np.abs(measured.response), np.abs(expected), rtol=0.01)
    phase_error = np.degrees(np.angle(measured.response / expected))
    assert np.max(np.abs(phase_error)) < 2.5
    result = compare(measured, model)
    assert result["fitted_bandwidth_hz"] == pytest.approx(result["model_bandwidth_hz"], rel=0.02)


def test_fit_recovers_a_known_model() -> None:
    truth = FittedModel(750.0, 0.55, 8e-5)
    f = np.geomspace(20, 3000, 20)
    s = 2j * math.pi * f
    wn = 2 * math.pi * 750.0
    response = control.tf([wn**2], [1, 2 * 0.55 * wn, wn**2])(s) * np.exp(-s * 8e-5)
    fit = fit_second_order(FrequencyResponse(f, response))
    assert fit.natural_frequency_hz == pytest.approx(truth.natural_frequency_hz, rel=1e-6)
    assert fit.damping == pytest.approx(truth.damping, rel=1e-6)
    assert fit.delay_s == pytest.approx(truth.delay_s, rel=1e-4)


def test_margins_of_an_ideal_loop_match_the_analytic_value() -> None:
    # L(z) = kT / (z - 1): crossover where 2 sin(wT/2) = kT, phase margin pi/2 - wT/2
    k, rate = 15.8, 25.0
    period = 1 / rate
    wt2 = math.asin(k * period / 2)
    fast_mirror = FittedModel(1e5, 0.7, 0.0)
    margins = visual_loop_margins(fast_mirror, rate, k, latency_frames=0)
    assert margins["phase_margin_deg"] == pytest.approx(90 - math.degrees(wt2), abs=0.05)
    assert margins["crossover_hz"] == pytest.approx(2 * wt2 / period / (2 * math.pi), rel=1e-3)


def test_a_slow_mirror_destabilizes_the_visual_loop() -> None:
    assert visual_loop_margins(FittedModel(3.0, 0.7, 0.0))["phase_margin_deg"] < 0
    assert visual_loop_margins(FittedModel(1000.0, 0.7, 0.0))["phase_margin_deg"] > 20


def test_writes_json_csv_and_bode(mirror_fmu: Path, tmp_path: Path) -> None:
    measured = measure_fmu(mirror_fmu, {}, (50.0, 500.0, 1500.0))
    summary = write_frequency_response(tmp_path, measured, model_transfer_function({}))
    assert summary["model_bandwidth_hz"] == pytest.approx(998.8, rel=1e-3)
    assert (tmp_path / "bode.png").stat().st_size > 10_000
    assert len((tmp_path / "freqresp.csv").read_text().splitlines()) == 4

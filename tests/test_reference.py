"""Results stay what they were: closed-loop runs against trajectories stored before the
performance work (tests/data/reference-trajectories.json, from commit b7022d3). A lever that
changes arithmetic may move them by rounding only: within 1e-9 (rad for tilts, m for spots)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cosim.run.closed_loop import run_closed_loop
from cosim.run.scenario import load_scenario

REFERENCE = json.loads((Path(__file__).parent / "data" / "reference-trajectories.json").read_text())
TOLERANCE = 1e-9


@pytest.mark.parametrize("case", REFERENCE, ids=lambda c: f"{c['scenario']}-{c['overrides']}")
def test_closed_loop_matches_the_stored_reference(case: dict, fmu_paths: dict) -> None:
    result = run_closed_loop(load_scenario(case["scenario"], case["overrides"]), fmu_paths)
    assert result.status == case["status"]
    frames, steps = case["frames"], case["steps"]
    assert len(result.frames["time"]) == len(frames["time"])
    for key in ("spot_x", "spot_y", "spot_z"):
        np.testing.assert_allclose(result.frames[key], frames[key], rtol=0, atol=TOLERANCE)
    for key in ("mirror.target_a", "mirror.target_b", "mirror.angle_a", "mirror.angle_b"):
        np.testing.assert_allclose(result.series[key][::8], steps[key], rtol=0, atol=TOLERANCE)
    for key in ("e_w_mm", "e_L_px", "e_R_px"):  # mm and px: 1e-9 m is 1e-6 mm
        np.testing.assert_allclose(result.frames[key], frames[key], rtol=0, atol=1e-6)

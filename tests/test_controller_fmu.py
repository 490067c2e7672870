"""The learned-Jacobian controller FMU (models/LearnedJacobian) against its oracle, the Python
controller, and as an FMU.

Step by step: in a closed-loop run steered by the Python controller, every frame's observation
is also fed to the FMU, and the two commands are compared frame by frame. They run the same
algorithms in the same order; numpy and OpenBLAS sum and fuse (FMA) in their own orders, so the
last bits differ. Tolerance: 1e-9 of the typical tilt step per frame (``tilt_scale``, 4e-3 rad
on paper-static-helix) for the command, 1e-9 (px, markers or 1) for the diagnostics; events and
the finishing frame identical. Measured: 1.2e-13 rad at most (paper-deformable). In the noisy
regime the self-calibration's finite differences (steps of 1e-7 and 1e-6) turn those last-bit
differences of the projections into relative differences of about 1e-9 of the seed, so there
the tolerance is 1e-8 of the tilt step and 1e-8 for the diagnostics (measured 8e-12 rad = 2e-9
of it, and 1.3e-9 px, the static helix with 1.44 px of uniform noise).

In closed loop: our own master (Gauss-Seidel) with the FMU as its controller runs the Python
controller's trajectory (mirror angles within 1e-11 rad; measured 9e-14).
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmi_fuzz_driver import load_model, overwrite, state_fields
from fmpy.validation import validate_fmu

from controllers.learned_jacobian import LearnedJacobianController, LearnedJacobianSettings
from controllers.native import DIAGNOSTICS, FmuController
from controllers.protocol import Command, ControllerContext, Observation
from controllers.registry import CONTROLLERS, ControllerSpec
from controllers.trifocal import RoughCalibration
from cosim.run.closed_loop import run_closed_loop
from cosim.run.scenario import load_scenario
from fmu.loading import FmuBlock, FmuCallError

RTOL = 1e-9                 # of the typical tilt step (commands), or absolute (diagnostics)
TRAJECTORY_ATOL = 1e-11     # rad: mirror angles, FMU-steered run against the Python one
SCENES = {  # (scenario, overrides, tolerance of the command in tilt steps, measured worst rad)
    "static-helix": ("paper-static-helix", {}, RTOL, 1e-12),
    "deformable": ("paper-deformable", {}, RTOL, 1e-12),
    "noisy-self-calibrated": ("paper-static-helix", {"cameras.noise_type": "uniform",
                                                    "cameras.noise_amplitude": 1.44}, 1e-8,
                              2e-11),
}


def scenario_of(name: str, overrides: dict):
    return load_scenario(name).with_overrides(overrides, drop_sweep=True)


@pytest.fixture
def shadow(monkeypatch: pytest.MonkeyPatch, controller_fmu: Path):
    """A controller that steers with the Python law and feeds every observation to the FMU too;
    ``pairs`` holds (Python command, FMU command, context) per frame."""
    pairs: list[tuple[Command, Command, ControllerContext]] = []

    class Shadow:
        def __init__(self, settings: LearnedJacobianSettings, context: ControllerContext):
            self.python = LearnedJacobianController(settings, context)
            self.fmu = FmuController(controller_fmu, settings, context)
            self.context = context

        def start(self, obs: Observation) -> Command:
            return self.step(obs)

        def step(self, obs: Observation) -> Command:
            ours, theirs = self.python.step(obs), self.fmu.step(obs)
            pairs.append((ours, theirs, self.context))
            return ours

    monkeypatch.setitem(CONTROLLERS, "fmu-shadow", ControllerSpec(
        LearnedJacobianSettings, Shadow, "the Python controller, the FMU fed alongside"))
    return pairs


@pytest.mark.parametrize("scene", SCENES)
def test_commands_match_the_python_controller_frame_by_frame(scene: str, shadow: list,
                                                             fmu_paths: dict) -> None:
    name, overrides, tolerance, measured = SCENES[scene]
    scenario = scenario_of(name, {**overrides, "controller.name": "fmu-shadow"})
    result = run_closed_loop(scenario, fmu_paths)
    assert result.status == "completed" and len(shadow) > 50
    settings = scenario["controller"]
    worst = 0.0
    for frame, (ours, theirs, context) in enumerate(shadow):
        step = settings["speed"] * context.frame_period / \
            context.calibration.working_distance / 2.0
        where = f"{name} frame {frame}"
        np.testing.assert_allclose(theirs.target, ours.target, rtol=0, atol=tolerance * step,
                                   err_msg=where)
        np.testing.assert_allclose(theirs.velocity, ours.velocity, rtol=0,
                                   atol=tolerance * step / context.frame_period, err_msg=where)
        assert sorted(theirs.events) == sorted(ours.events), where
        assert theirs.finished == ours.finished, where
        for key in DIAGNOSTICS.values():
            if key in ours.diagnostics:
                assert theirs.diagnostics[key] == pytest.approx(ours.diagnostics[key], rel=0,
                                                                abs=tolerance), (where, key)
        worst = max(worst, float(np.max(np.abs(theirs.target - ours.target))))
    assert shadow[-1][0].finished
    assert worst < measured  # what we measure, with a margin of 2 to 10
    noisy = shadow[-1][1].diagnostics["noisy_frames"]
    assert (noisy > 30) == (scene == "noisy-self-calibrated")  # the self-calibrated regime ran


def test_the_fmu_steers_our_master_along_the_python_trajectory(
        monkeypatch: pytest.MonkeyPatch, controller_fmu: Path, fmu_paths: dict) -> None:
    """Gauss-Seidel (our master), the FMU as the controller: the Python run's trajectory."""
    monkeypatch.setitem(CONTROLLERS, "fmu", ControllerSpec(
        LearnedJacobianSettings, lambda s, c: FmuController(controller_fmu, s, c), "the FMU"))
    python = run_closed_loop(load_scenario("paper-static-helix"), fmu_paths)
    fmu = run_closed_loop(load_scenario("paper-static-helix", {"controller.name": "fmu"}),
                          fmu_paths)
    assert fmu.status == python.status == "completed"
    assert {k: v for k, v in fmu.events.items()} == python.events
    assert len(fmu.series["time"]) == len(python.series["time"])
    for key in ("mirror.angle_a", "mirror.angle_b"):
        np.testing.assert_allclose(fmu.series[key], python.series[key], rtol=0,
                                   atol=TRAJECTORY_ATOL)
    np.testing.assert_allclose(fmu.series["left.spot_u"], python.series["left.spot_u"], rtol=0,
                               atol=1e-8)


def test_a_run_steps_the_native_twin_where_it_is_built(controller_fmu: Path,
                                                       fmu_paths: dict) -> None:
    """controller.implementation: auto takes the twin when its FMU is among the run's FMUs,
    python the reference; both give the same trajectory."""
    scenario = load_scenario("paper-static-helix")
    with_twin = {**fmu_paths, "LearnedJacobian": controller_fmu}
    native = run_closed_loop(scenario, with_twin)
    python = run_closed_loop(load_scenario("paper-static-helix",
                                           {"controller.implementation": "python"}), with_twin)
    assert (native.implementation, python.implementation) == ("native", "python")
    assert run_closed_loop(scenario, fmu_paths).implementation == "python"  # no twin built
    assert native.status == python.status == "completed" and native.events == python.events
    for key in ("mirror.angle_a", "mirror.angle_b"):
        np.testing.assert_allclose(native.series[key], python.series[key], rtol=0,
                                   atol=TRAJECTORY_ATOL)


@pytest.mark.parametrize(("overrides", "message"), [
    ({"controller.implementation": "native"},
     "controller.implementation = 'native': controller 'learned-jacobian' needs its "
     "LearnedJacobian FMU, which was not built"),
    ({"controller.name": "paper", "controller.implementation": "native"},
     "controller.implementation = 'native': controller 'paper' has no compiled twin"),
])
def test_a_native_controller_that_cannot_run_is_refused(overrides: dict, message: str,
                                                        fmu_paths: dict) -> None:
    from cosim.run.scenario import ScenarioError

    with pytest.raises(ScenarioError, match=re.escape(message)):
        run_closed_loop(load_scenario("paper-static-helix", overrides), fmu_paths)


# ------------------------------------------------------------------------------ the FMU

def test_controller_fmu_is_a_valid_fmu(controller_fmu: Path) -> None:
    assert validate_fmu(str(controller_fmu)) == []
    from fmu_manipulation_toolbox.checker import OperationGenericCheck, OperationSemanticCheck
    from fmu_manipulation_toolbox.operations import FMU

    generic, semantic = OperationGenericCheck(), OperationSemanticCheck()
    with FMU(str(controller_fmu)) as fmu:
        fmu.apply_operation(generic)
        fmu.apply_operation(semantic)
    assert generic.compliant_with_version == "2.0" and semantic.errors == []
    with zipfile.ZipFile(controller_fmu) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
        names = set(zf.namelist())
    outputs = root.find("ModelStructure/Outputs")
    assert outputs is not None and len(outputs) > 20
    assert all(u.get("dependencies") == "" for u in outputs)  # no direct feedthrough
    assert {f"sources/{f}" for f in ("law.c", "path_curve.c", "self_calibration.c",
                                     "geometry.c", "model.c")} <= names


def line_markers(count: int = 64, u0: float = 150.0) -> np.ndarray:
    return np.column_stack([u0 + 5.0 * np.arange(count), np.full(count, 240.0)])


def frame_inputs(markers: np.ndarray, spot: tuple[float, float], visible: bool = True) -> dict:
    values: dict = {"angle_a": 0.0, "angle_b": 0.0}
    for side in ("left", "right"):
        values |= {f"{side}_spot_u": spot[0], f"{side}_spot_v": spot[1],
                   f"{side}_spot_visible": visible}
        for i, (u, v) in enumerate(markers, start=1):
            values[f"{side}_marker_{i}_u"] = float(u)
            values[f"{side}_marker_{i}_v"] = float(v)
    return values


def started(fmu: Path, parameters: dict | None = None) -> FmuBlock:
    block = FmuBlock(fmu, "controller", parameters)
    block.initialize()
    return block


PERIOD = 1 / 25.0


def test_one_command_per_frame_at_the_first_point_at_or_after_its_instant(
        controller_fmu: Path) -> None:
    with started(controller_fmu, {"initial_target_a": 0.01}) as block:
        assert list(block.get(["target_a", "velocity_a"])) == [0.01, 0.0]  # the initial command
        block.set(frame_inputs(line_markers(), (150.0, 243.0)))
        counts, t = [], 0.0
        for _ in range(17):                     # steps of 7 ms: frames 0, 1, 2 at 0, 40, 80 ms
            block.do_step(t, 0.007)
            t += 0.007
            counts.append(int(block.get(["frame_count"])[0]))
        # a command at the steps from 0, 42 (>= 40) and 84 ms (>= 80), none in between
        assert counts == [1] * 6 + [2] * 6 + [3] * 5
        block.do_step(t, 10 * PERIOD)           # a step over ten frames computes once
        assert block.get(["frame_count"])[0] == 3
        block.do_step(t + 10 * PERIOD, PERIOD)
        assert block.get(["frame_count"])[0] == 4


def test_frames_without_a_path_are_skipped_until_one_has(controller_fmu: Path) -> None:
    """What FMPy's SSP runner gives first: every input at 0."""
    with started(controller_fmu, {"initial_target_a": 0.01, "initial_target_b": -0.02}) as block:
        block.do_step(0.0, PERIOD)
        values = block.get(["target_a", "target_b", "velocity_a", "skipped_frames",
                            "frame_count"])
        assert list(values) == [0.01, -0.02, 0.0, 1, 0]
        block.set(frame_inputs(line_markers(), (150.0, 243.0)))
        block.do_step(PERIOD, PERIOD)
        assert list(block.get(["skipped_frames", "frame_count"])) == [1, 1]
        assert block.get(["velocity_a"])[0] > 0.0


def test_markers_without_a_path_after_the_start_are_an_error(controller_fmu: Path) -> None:
    with started(controller_fmu) as block:
        block.set(frame_inputs(line_markers(), (150.0, 243.0)))
        block.do_step(0.0, PERIOD)
        block.set(frame_inputs(np.full((64, 2), 100.0), (150.0, 243.0)))
        with pytest.raises(FmuCallError, match="frame 1 at t = 0.04 s: the left image's 64 "
                                               "markers hold fewer than 2 distinct points"):
            block.do_step(PERIOD, PERIOD)


@pytest.mark.parametrize("scale", [1e300, 1e305, 1.7e308 / 465])
def test_huge_pixels_give_a_finite_command_or_a_refusal(controller_fmu: Path,
                                                        scale: float) -> None:
    """Never NaN or inf after fmi2OK: the trust region and the travel bound the command, and
    a frame whose numbers overflow is refused with fmi2Error saying so."""
    names = ["target_a", "target_b", "velocity_a", "velocity_b", "sigma", "distance_left",
             "arc_left", "crossing_left"]
    with started(controller_fmu) as block:
        for k in range(3):
            block.set(frame_inputs(line_markers() * scale, (150.0 * scale, 243.0 * scale)))
            try:
                block.do_step(k * PERIOD, PERIOD)
            except FmuCallError as error:
                assert re.search("not finite|no path", str(error)), error
                break
            assert np.all(np.isfinite(block.get(names)))


def test_end_of_path_holds_the_mirror_and_stops(controller_fmu: Path) -> None:
    with started(controller_fmu) as block:
        inputs = frame_inputs(line_markers(), (465.0, 240.0))  # at the last marker
        block.set({**inputs, "angle_a": 0.003, "angle_b": -0.002})
        block.do_step(0.0, PERIOD)
        assert block.get(["finished"])[0]
        assert list(block.get(["target_a", "target_b", "velocity_a", "frame_count"])) == \
            [0.003, -0.002, 1e-9, 1]
        block.do_step(PERIOD, PERIOD)
        assert block.get(["frame_count"])[0] == 1


@pytest.mark.parametrize(("name", "value", "message"), [
    ("speed", 0.0, "speed must be > 0, got 0"),
    ("working_distance", 0.0, "working_distance must be > 0, got 0"),
    ("marker_count", 65, "variable marker_count must be in [2, 64], got 65"),
    ("window", 1, "variable window must be in [2, 1000], got 1"),
    ("mount_laser_x", 0.0, "mount_laser_x/y/z must have a finite length >= 1e-12"),
])
def test_bad_parameters_are_refused_with_their_reason(controller_fmu: Path, name: str,
                                                      value: float, message: str) -> None:
    parameters = {name: value}
    if name == "mount_laser_x":
        parameters |= {"mount_laser_y": 0.0, "mount_laser_z": 0.0}
    block = FmuBlock(controller_fmu, "controller", parameters)
    with pytest.raises(FmuCallError, match=re.escape(message)):
        block.initialize()
    block.close()


def run_frames(block: FmuBlock, first: int, count: int) -> list[list[float]]:
    """Frames first .. first + count - 1 on a path that moves a little each frame."""
    rows = []
    for k in range(first, first + count):
        block.set({**frame_inputs(line_markers(u0=150.0 + 0.5 * k), (152.0 + 4.0 * k, 243.0)),
                   "angle_a": 1e-3 * k, "angle_b": -5e-4 * k})
        block.do_step(k * PERIOD, PERIOD)
        rows.append(list(block.get(["target_a", "target_b", "velocity_a", "sigma",
                                    "noise_left", "frame_count"])))
    return rows


def test_a_restored_state_replays_the_same_commands(controller_fmu: Path) -> None:
    with started(controller_fmu) as block, started(controller_fmu) as twin:
        run_frames(block, 0, 6)
        saved = block.get_state()
        ahead = run_frames(block, 6, 5)
        block.set_state(saved)
        assert run_frames(block, 6, 5) == ahead
        twin.set_state(saved)  # another instance, from the serialized bytes
        assert run_frames(twin, 6, 5) == ahead


DAMAGED = [
    ("s.image[0].estimator.window", 1, "left image: window ring head, count or window"),
    ("s.image[1].probe.head", 8, "right image: window ring head"),
    ("s.image[0].ring[3].valid", 2, "left image: window frames must hold finite numbers"),
    ("s.image[1].ring[0].dp[1]", math.nan, "right image: window frames must hold finite"),
    ("s.image[0].sigma", 1e9, "sigma must lie in [0, marker_count - 1]"),
    ("s.image[0].variance", -1.0, "variances must be >= 0"),
    ("s.calibration.count", 61, "self-calibration: frame ring head or count out of range"),
    ("s.calibration.params[4]", math.inf, "self-calibration: pose parameters must be finite"),
    ("s.command[2]", -1.0, "the commanded velocities must be >= 0"),
    ("s.finished", 2, "flags must be fmi2True or fmi2False"),
    ("s.counts[0]", 10**6, "event counters must lie in [0, frames passed]"),
    ("s.frames_passed", 100, "the frames passed disagree with frame_rate"),
    ("v.speed", 0.0, "speed must be > 0, got 0"),
]


@pytest.mark.parametrize(("field", "value", "message"), DAMAGED, ids=[f for f, _, _ in DAMAGED])
def test_damaged_state_is_refused_and_changes_nothing(controller_fmu: Path, tmp_path: Path,
                                                      field: str, value: float,
                                                      message: str) -> None:
    fields, _ = state_fields(load_model(controller_fmu, tmp_path / "unzipped"))
    with started(controller_fmu) as block, started(controller_fmu) as twin:
        run_frames(block, 0, 4)
        run_frames(twin, 0, 4)
        damaged = overwrite(block.get_state(), fields, field, value)
        with pytest.raises(FmuCallError, match="fmi2DeSerializeFMUstate: damaged state") as info:
            block.set_state(damaged)
        assert message in str(info.value)
        assert run_frames(block, 4, 2) == run_frames(twin, 4, 2)  # it steps on like its twin


def test_markers_of_no_path_in_a_state_are_refused(controller_fmu: Path, tmp_path: Path) -> None:
    fields, _ = state_fields(load_model(controller_fmu, tmp_path / "unzipped"))
    with started(controller_fmu) as block:
        run_frames(block, 0, 2)
        state = block.get_state()
        for i in range(128):
            state = overwrite(state, fields, f"s.image[1].markers[{i}]", 7.0)
        with pytest.raises(FmuCallError, match="right image: the markers of the path curve make "
                                               "no finite path"):
            block.set_state(state)


def test_context_without_skew_only(controller_fmu: Path) -> None:
    """The FMU takes K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]; anything else is refused by name."""
    k = np.array([[900.0, 1.0, 320.0], [0.0, 900.0, 240.0], [0.0, 0.0, 1.0]])
    calibration = RoughCalibration(k, k, np.eye(3), np.eye(3), np.zeros(3), np.zeros(3))
    controller = FmuController(controller_fmu, LearnedJacobianSettings(),
                               ControllerContext(calibration, PERIOD))
    obs = Observation(0.0, {"left": np.zeros(2), "right": np.zeros(2)},
                      {"left": True, "right": True},
                      {"left": line_markers(), "right": line_markers()}, np.zeros(2))
    with pytest.raises(ValueError, match="the left camera matrix must be"):
        controller.step(obs)

"""The closed loop: plant FMUs stepped by the master, the controller at every camera frame.

Data flow: scenario -> scene (plant parameters, rough calibration) -> plant blocks and the
controller -> master -> recorded series -> metrics. Any plant block can be replaced by another
with the same variable names (``blocks`` argument), e.g. the hardware mirror.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controllers.controller import (
    Command,
    ControllerSettings,
    Observation,
    PathFollowingController,
)
from cosim.master import Block, CoSimulation
from cosim.metrics import METRIC_KEYS, frame_errors, project, summarize
from cosim.plant import marker_count_of, open_plant, plant_connections
from cosim.scenario import Scenario
from cosim.scene import Scene, build_scene
from hardware_bridge.errors import BridgeError

__all__ = ["RunResult", "run_closed_loop"]

LOST_ERROR_MM = 5.0      # a run whose e_w exceeds this has failed (the paper's "X")
SIDES = ("left", "right")
# the frame columns of a run that ended before its first frame (HIL, gcs-hardening)
_NO_FRAMES = {"time", *METRIC_KEYS, *(f"true_{s}_{c}" for s in SIDES for c in "uv"),
              "spot_x", "spot_y", "spot_z"}


@dataclass
class RunResult:
    """What a closed-loop run produced."""

    status: str                              # completed | timeout | failed, or (ended early)
                                             # interrupted | link_lost | device_error | watchdog
    series: dict[str, np.ndarray]            # per master step
    frames: dict[str, np.ndarray]            # per camera frame: errors and controller values
    metrics: dict[str, dict[str, float]]
    metrics_converged: dict[str, dict[str, float]]
    events: dict[str, int] = field(default_factory=dict)
    scene: Scene | None = None
    # the reference path at the first and last frame: {"first"|"last": {"world": (N, 3),
    # "left": (N, 2), "right": (N, 2)}} in m and px
    references: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    # wall-clock pacing of a hardware-in-the-loop run (period, jitter, deadline misses)
    loop_timing: dict[str, float] = field(default_factory=dict)
    # ---- HIL (gcs-hardening): why a run ended early (one line), per-step loop timing ----
    message: str = ""
    loop_trace: dict[str, np.ndarray] = field(default_factory=dict)  # period_s, late_s


class _FrameReader:
    """Reads one frame's observation from the plant blocks."""

    def __init__(self, blocks: dict[str, Block], markers: int):
        self.cameras = {s: blocks[s].reader(
            ["spot_u", "spot_v", "spot_visible"]
            + [f"marker_{i}_{c}" for i in range(1, markers + 1) for c in "uv"]) for s in SIDES}
        self.mirror = blocks["mirror"].reader(["angle_a", "angle_b"])
        self.truth = blocks["target"].reader(
            [f"spot_{a}" for a in "xyz"]
            + [f"marker_{i}_{a}" for i in range(1, markers + 1) for a in "xyz"])

    def observe(self, time: float) -> tuple[Observation, np.ndarray, np.ndarray]:
        values = {s: self.cameras[s]() for s in SIDES}
        obs = Observation(
            time=time,
            spots={s: values[s][:2] for s in SIDES},
            visible={s: bool(values[s][2]) for s in SIDES},
            markers={s: values[s][3:].reshape(-1, 2) for s in SIDES},
            angles=self.mirror())
        truth = self.truth()
        return obs, truth[:3], truth[3:].reshape(-1, 3)


def _controller(scenario: Scenario, scene: Scene) -> PathFollowingController:
    c = scenario["controller"]
    settings = ControllerSettings(
        speed=c["speed"], alpha1=c["alpha1"], alpha2=c["alpha2"],
        discretization=c["discretization"], heading_blend=c["heading_blend"],
        coherence=c["coherence"],
        mode=c["mode"], tracking_gain=c["tracking_gain"], speed_loop=c["speed_loop"],
        path_feedforward=c["path_feedforward"],
        travel_limit=float(scene.parameters["mirror"].get("travel_limit", 0.026)))
    return PathFollowingController(settings, scene.calibration, scene.frame_period)


def run_closed_loop(scenario: Scenario, fmu_paths: dict[str, Path],
                    blocks: Sequence[Block] | None = None,
                    progress: Callable[[float], None] | None = None,
                    mirror: Callable[[Scene], Block] | None = None) -> RunResult:
    """Run ``scenario`` in closed loop and return its series and metrics.

    ``blocks`` replaces the plant blocks (mirror, target, left, right, in that order); by
    default they are the FMUs. ``mirror`` makes the mirror block from the scene instead of the
    FMU (the hardware bridge). ``progress`` is called with the simulated time (s).
    """
    scene = build_scene(scenario, fmu_paths)
    if blocks is None:
        blocks = open_plant(fmu_paths, scene.parameters)
        if mirror is not None:
            blocks[0].close()
            blocks[0] = mirror(scene)
    blocks = list(blocks)
    built_markers = marker_count_of(fmu_paths["DeformableTarget"])
    master = CoSimulation(blocks, plant_connections(built_markers),
                          scenario["scenario"]["step_size"])
    try:
        return _run(scenario, scene, master, progress)
    finally:
        master.close()


def _run(scenario: Scenario, scene: Scene, master: CoSimulation,
         progress: Callable[[float], None] | None) -> RunResult:
    settings = scenario["scenario"]
    master.initialize(stop_time=settings["duration"] + settings["step_size"],
                      inputs={"mirror": {"target_a": scene.initial_angles[0],
                                         "target_b": scene.initial_angles[1]}})
    blocks = master.blocks
    recorder = master.record([
        (blocks["mirror"], ["target_a", "target_b", "angle_a", "angle_b"]),
        (blocks["target"], ["spot_x", "spot_y", "spot_z", "spot_hit"]),
        (blocks["left"], ["spot_u", "spot_v", "spot_visible"]),
        (blocks["right"], ["spot_u", "spot_v", "spot_visible"])],
        capacity=int(settings["duration"] / settings["step_size"]) + 2)
    reader = _FrameReader(blocks, scene.marker_count)
    command_mirror = blocks["mirror"].writer(["target_a", "target_b", "velocity_a", "velocity_b"])
    controller = _controller(scenario, scene)
    steps_per_frame = round(scene.frame_period / settings["step_size"])
    total_steps = round(settings["duration"] / settings["step_size"])
    frames: list[dict] = []
    references: dict[str, dict[str, np.ndarray]] = {}
    last_markers = np.zeros((scene.marker_count, 3))
    events: dict[str, int] = {}
    status, message = "timeout", ""
    # ---- HIL (gcs-hardening): Ctrl-C or a bridge error ends the run with what it recorded ----
    try:
        for k in range(total_steps):
            if k % steps_per_frame == 0:
                obs, spot, markers = reader.observe(master.time)
                command = controller.start(obs) if k == 0 else controller.step(obs)
                for event in command.events:
                    events[event] = events.get(event, 0) + 1
                if command.finished:  # the spot is past the end: that frame is not path following
                    status = "completed"
                    break
                frames.append(_frame_record(obs.time, command, spot, markers, scene))
                references.setdefault("first", _reference(markers, scene))
                last_markers = markers
                if frames[-1]["e_w_mm"] > LOST_ERROR_MM:
                    status = "failed"
                    break
                command_mirror([*command.target, *command.velocity])
                if progress:
                    progress(master.time)
            master.step()
    except (KeyboardInterrupt, BridgeError) as error:
        status, message = _ended_early(blocks["mirror"], error, master.time)
    # ---- end HIL ----
    references["last"] = _reference(last_markers, scene)
    result = _result(status, recorder.table(), frames, events, scene, settings["settle_time"])
    result.references = references
    result.message = message
    timing = getattr(blocks["mirror"], "timing", None)
    if timing is not None:
        result.loop_timing = timing.summary(settings["step_size"])
        result.loop_trace = timing.trace()
    return result


def _ended_early(mirror: Block, error: BaseException, time: float) -> tuple[str, str]:
    """(status, one-line reason) of a run ended by Ctrl-C or a bridge error (HIL,
    gcs-hardening). The bridge stopped the mirror on its own errors; on Ctrl-C it is stopped
    here (a block without ``safe_stop``, the FMU, has nothing to stop)."""
    if isinstance(error, BridgeError):
        return error.status, str(error)
    stop = getattr(mirror, "safe_stop", None)
    report = stop("Ctrl-C") if stop is not None else None
    return "interrupted", (f"Ctrl-C at t = {time:.3f} s"
                           + (f"; {report}" if report is not None else ""))


def _frame_record(time: float, command: Command, spot: np.ndarray, markers: np.ndarray,
                  scene: Scene) -> dict:
    """Ground truth at a frame (errors, the true spot in each image), and controller values."""
    cameras = {s: scene.parameters[s] for s in SIDES}
    record = {"time": time, **frame_errors(spot, markers, cameras), **command.diagnostics}
    for side in SIDES:
        u, v = project(spot[None, :], cameras[side])[0][0]
        record[f"true_{side}_u"], record[f"true_{side}_v"] = float(u), float(v)
    record.update({f"spot_{a}": float(x) for a, x in zip("xyz", spot, strict=True)})
    return record


def _reference(markers: np.ndarray, scene: Scene) -> dict[str, np.ndarray]:
    """The reference path at a frame: markers in the world (N, 3) and in each image (N, 2)."""
    return {"world": markers.copy(),
            **{side: project(markers, scene.parameters[side])[0] for side in SIDES}}


def _result(status: str, series: dict, frames: list[dict], events: dict, scene: Scene,
            settle_time: float) -> RunResult:
    keys = sorted({k for f in frames for k in f} or _NO_FRAMES)  # HIL: ended before a frame
    table = {k: np.array([f.get(k, np.nan) for f in frames], float) for k in keys}
    spot = np.column_stack([series[f"target.spot_{a}"] for a in "xyz"])
    step_speed = np.linalg.norm(np.diff(spot, axis=0), axis=1) / np.diff(series["time"]) * 1e3
    # speed at each frame: the mean over the frame period that ends there
    frame_times = table["time"]
    ends = np.searchsorted(series["time"], frame_times)
    starts = np.searchsorted(series["time"], frame_times - scene.frame_period)
    table["speed_mm_s"] = np.array([np.mean(step_speed[max(a, 0):b]) if b > a else np.nan
                                    for a, b in zip(starts, ends, strict=True)])
    whole, converged = summarize(table, frame_times, settle_time)
    return RunResult(status, series, table, whole, converged, events, scene)

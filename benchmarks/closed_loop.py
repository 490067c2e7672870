"""One closed-loop case (the static helix) in a warm process: its CPU time beside the cost of
its bare FMI calls and the C floor, with the previous commit's figure measured in the same run.

- case: ``run_closed_loop`` on a warm process (FMUs loaded, code imported), CPU s per case,
  with the controller's compiled twin (the default where it is built) and with the Python
  reference;
- bare FMI calls: the FMI calls that case made (recorded once through the call logger), made
  again from Python in a tight loop on fresh instances, with nothing else;
- C floor: the same plant steps and mirror commands stepped by the native stepper in one call
  per frame, without controller or metrics (the FMUs' own work);
- baseline: the case on the previous commit (``--baseline REV``), interleaved sample by sample.

    python benchmarks/closed_loop.py [--samples 15] [--baseline HEAD~1]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.baseline import Worker, checkout, compare, describe  # noqa: E402
from cosim.run.closed_loop import run_closed_loop  # noqa: E402
from cosim.run.master import CoSimulation  # noqa: E402
from cosim.run.plant import marker_count_of, open_plant, plant_connections  # noqa: E402
from cosim.run.scenario import load_scenario  # noqa: E402
from cosim.run.scene import build_scene  # noqa: E402
from fmu.build import build_fmus  # noqa: E402

SCENARIO = "paper-static-helix"
BASELINE_SETUP = """
import inspect
try:
    from cosim.run.closed_loop import run_closed_loop
    from cosim.run.scenario import load_scenario
except ImportError:  # before the layout of b7022d3
    from cosim.closed_loop import run_closed_loop
    from cosim.scenario import load_scenario
from fmu.build import build_fmus
twins = "controllers" in inspect.signature(build_fmus).parameters  # its default path
paths = build_fmus(controllers=True) if twins else build_fmus()
scenario = load_scenario("paper-static-helix")
run_closed_loop(scenario, paths)
"""


def cpu(action) -> float:
    start = time.process_time()
    action()
    return time.process_time() - start


def recorded_calls(paths: dict, scenario) -> list[tuple[str, str, tuple]]:
    """(instance, FMI function, arguments) of every plant call one case makes."""
    scene = build_scene(scenario, paths)
    blocks = open_plant(paths, scene.parameters)
    calls: list[tuple[str, str, tuple]] = []
    for block in blocks:
        block.call_logger = (lambda name: lambda function, args, status:
                             calls.append((name, function, args)))(block.instance_name)
    run_closed_loop(scenario, paths, blocks=blocks)
    return calls


def bare_fmi(paths: dict, scenario, calls: list[tuple[str, str, tuple]]) -> float:
    """CPU s to make ``calls`` again on fresh, initialized instances."""
    scene = build_scene(scenario, paths)
    blocks = {b.instance_name: b for b in open_plant(paths, scene.parameters)}
    plan = [(getattr(blocks[name]._dll, function), blocks[name]._component, args)
            for name, function, args in calls if function not in ("fmi2FreeInstance",)]
    try:
        start = time.process_time()
        for function, component, args in plan:
            function(component, *args)
        return time.process_time() - start
    finally:
        for block in blocks.values():
            block.close()


def c_floor(paths: dict, scenario, commands: np.ndarray, steps_per_frame: int) -> float:
    """CPU s of the case's plant steps and commands in the native stepper alone."""
    scene = build_scene(scenario, paths)
    blocks = open_plant(paths, scene.parameters)
    master = CoSimulation(blocks, plant_connections(marker_count_of(paths["PinholeCamera"])),
                          scenario["scenario"]["step_size"])
    master.initialize(stop_time=scenario["scenario"]["duration"] + 1.0)
    master.record([(master.blocks["mirror"], ["target_a", "target_b", "angle_a", "angle_b"]),
                   (master.blocks["target"], ["spot_x", "spot_y", "spot_z", "spot_hit"]),
                   (master.blocks["left"], ["spot_u", "spot_v", "spot_visible"]),
                   (master.blocks["right"], ["spot_u", "spot_v", "spot_visible"])],
                  capacity=len(commands) * steps_per_frame + 2)
    command = master.blocks["mirror"].writer(["target_a", "target_b"])
    try:
        start = time.process_time()
        for target in commands:
            command(target)
            master.advance(steps_per_frame)
        return time.process_time() - start
    finally:
        master.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=15, help="cases per variant")
    parser.add_argument("--baseline", default="HEAD~1", help="commit to compare with")
    args = parser.parse_args()
    paths = build_fmus(controllers=True)
    scenario = load_scenario(SCENARIO)
    reference = load_scenario(SCENARIO, {"controller.implementation": "python"})
    result = run_closed_loop(scenario, paths)  # warm: imports, FMUs loaded, caches
    simulated = float(result.series["time"][-1])
    steps_per_frame = round(result.scene.frame_period / scenario["scenario"]["step_size"])
    targets = np.column_stack([result.series["mirror.target_a"], result.series["mirror.target_b"]])
    commands = targets[1::steps_per_frame]
    calls = recorded_calls(paths, scenario)
    tree = checkout(args.baseline)
    worker = Worker(tree, BASELINE_SETUP, "run_closed_loop(scenario, paths)") if tree else None
    samples = {"case": [], "python": [], "bare": [], "floor": [], "baseline": []}
    for _ in range(args.samples):  # interleaved: the variants share the machine's load
        samples["case"].append(cpu(lambda: run_closed_loop(scenario, paths)))
        samples["python"].append(cpu(lambda: run_closed_loop(reference, paths)))
        samples["bare"].append(bare_fmi(paths, scenario, calls))
        samples["floor"].append(c_floor(paths, scenario, commands, steps_per_frame))
        if worker:
            samples["baseline"].append(worker.sample())
    if worker:
        worker.close()
    print(f"{SCENARIO}: {simulated:.2f} s simulated, {len(calls)} FMI calls, "
          f"medians of {args.samples}; baseline: {describe(tree)}")
    case = compare(f"closed loop, one warm case ({result.implementation} controller)",
                   samples["case"], samples["baseline"])
    compare("  the same with the Python reference controller", samples["python"], None)
    bare = compare("its bare FMI calls from Python (CPU)", samples["bare"], None)
    floor = compare("its plant steps in the native stepper (CPU)", samples["floor"], None)
    print(f"real time factor {simulated / case['median']:.1f}x; closed loop / bare FMI calls "
          f"{case['median'] / bare['median']:.2f}; closed loop / C floor "
          f"{case['median'] / floor['median']:.2f}")


if __name__ == "__main__":
    main()

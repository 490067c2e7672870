"""Closed-loop cost on the static helix: wall time per simulated second (real-time factor), the
share spent stepping the FMUs through FMPy vs in the controller vs ground-truth metrics, and
the same plant chain stepped by OSP libcosim in the same run for comparison.

    python benchmarks/closed_loop.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import cosim.run.closed_loop as closed_loop  # noqa: E402
from controllers.learned_jacobian import LearnedJacobianController  # noqa: E402
from cosim.run.master import CoSimulation  # noqa: E402
from cosim.run.scenario import load_scenario  # noqa: E402
from cosim.run.scene import build_scene  # noqa: E402
from fmu.build import build_fmus  # noqa: E402

SCENARIO = "paper-static-helix"


class Timer:
    """Accumulates the wall time spent in wrapped functions."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    def wrap(self, owner: type | object, name: str, label: str) -> None:
        original = getattr(owner, name)

        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                self.seconds[label] = self.seconds.get(label, 0.0) + time.perf_counter() - start

        setattr(owner, name, timed)


def instrument() -> Timer:
    """Time the plant steps, the controller and the ground-truth metrics of every run."""
    timer = Timer()
    timer.wrap(CoSimulation, "step", "FMPy plant steps")
    timer.wrap(LearnedJacobianController, "step", "controller")
    timer.wrap(closed_loop, "_frame_record", "ground-truth metrics")
    return timer


def time_fmpy_loop(paths: dict, timer: Timer) -> tuple[float, float]:
    """(wall s, simulated s) of one closed-loop run through FMPy."""
    timer.seconds = {}
    start = time.perf_counter()
    result = closed_loop.run_closed_loop(load_scenario(SCENARIO), paths)
    return time.perf_counter() - start, float(result.series["time"][-1])


def time_libcosim(paths: dict, simulated: float) -> float | None:
    """Wall s for the same plant chain and step size in libcosim (constant mirror command)."""
    try:
        import libcosimpy  # noqa: F401
    except ImportError:
        return None
    from cosim.interop.libcosim_plant import libcosim_plant

    scenario = load_scenario(SCENARIO)
    scene = build_scene(scenario, paths)
    step = scenario["scenario"]["step_size"]
    execution = libcosim_plant(paths, scene.parameters, round(step * 1e9)).execution
    steps = round(simulated / step)
    execution.step(1)
    start = time.perf_counter()
    execution.step(steps)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="runs to take the best of")
    args = parser.parse_args()
    paths = build_fmus()
    timer, best = instrument(), None
    for _ in range(args.repeat):
        wall, simulated = time_fmpy_loop(paths, timer)
        if best is None or wall < best[0]:
            best = (wall, simulated, dict(timer.seconds))
    wall, simulated, parts = best
    cosim_wall = time_libcosim(paths, simulated)
    print(f"{SCENARIO}: {simulated:.2f} s simulated, step "
          f"{load_scenario(SCENARIO)['scenario']['step_size'] * 1e3:g} ms, 25 frames/s")
    print(f"{'':34}{'wall s':>9}{'s per sim s':>13}{'share':>8}")
    print(f"{'closed loop through FMPy (total)':34}{wall:9.3f}{wall / simulated:13.3f}{1:8.0%}")
    for label, seconds in parts.items():
        print(f"{'  ' + label:34}{seconds:9.3f}{seconds / simulated:13.3f}{seconds / wall:8.0%}")
    rest = wall - sum(parts.values())
    print(f"{'  setup, recording, the rest':34}{rest:9.3f}{rest / simulated:13.3f}"
          f"{rest / wall:8.0%}")
    if cosim_wall is not None:
        plant = parts.get("FMPy plant steps", float("nan"))
        print(f"{'plant chain in libcosim (no control)':34}{cosim_wall:9.3f}"
              f"{cosim_wall / simulated:13.3f}   FMPy plant / libcosim = {plant / cosim_wall:.2f}")
    print(f"real-time factor (simulated / wall): {simulated / wall:.1f}x")


if __name__ == "__main__":
    main()

"""Study throughput: cases per second on 1 and 2 local workers and on a 2-worker Dask
LocalCluster, side by side in one run.

    PYTHONPATH=. python benchmarks/study_scaling.py [--cases 80] [--duration 8]

Each executor runs the same study (the static helix, ``--cases`` draws of the calibration
errors, ``--duration`` s each) into a fresh folder; the FMUs are built before the clock
starts. The tables must be identical (checked). Aim: at least 1.8x from 1 to 2 workers.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from cosim.batch.definition import load_study
from cosim.batch.records import TABLE
from cosim.batch.study import run_study
from fmu.build import build_fmus

STUDY = """\
[study]
name = "scaling"
scenario = "paper-static-helix"
seed = 1
cases = {cases}
metrics = ["e_w_mm"]

[set]
"scenario.duration" = {duration}
"calibration.source" = "truth"

[random."calibration.rotation_error_deg"]
distribution = "uniform"
low = 0.0
high = 10.0
"""


def _timed(study_path: Path, out: Path, **executor: object) -> float:
    start = time.perf_counter()
    run_study(load_study(study_path), out, progress=False, **executor)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=80)
    parser.add_argument("--duration", type=float, default=8.0)
    args = parser.parse_args()
    from distributed import LocalCluster

    build_fmus()
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        study = root / "scaling.toml"
        study.write_text(STUDY.format(cases=args.cases, duration=args.duration))
        seconds = {"1 local worker": _timed(study, root / "w1", workers=1),
                   "2 local workers": _timed(study, root / "w2", workers=2)}
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster:
            seconds["2-worker LocalCluster"] = _timed(study, root / "dask",
                                                      cluster=cluster.scheduler_address)
        tables = {(root / name / TABLE).read_text() for name in ("w1", "w2", "dask")}
        print(f"{args.cases} cases of {args.duration:g} s, {os.cpu_count()} CPUs; "
              f"identical cases.csv: {len(tables) == 1}")
        base = seconds["1 local worker"]
        for name, value in seconds.items():
            print(f"  {name:<22} {value:7.2f} s  {args.cases / value:6.2f} cases/s  "
                  f"speed-up {base / value:4.2f}x")


if __name__ == "__main__":
    main()

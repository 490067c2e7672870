"""Study throughput: the 200-case ``studies/calibration-monte-carlo.toml`` (the static helix
under drawn calibration errors), whole ``lasersteer study`` commands, on 1 and 2 local
workers and on a 2-worker Dask LocalCluster, beside the previous commit's 2-worker figure,
interleaved in one run; the cases.csv of every variant must be identical (checked).

    python benchmarks/study_scaling.py [--cases 200] [--rounds 1] [--baseline HEAD~1]

Aim: >= 20 cases/s on 2 workers.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.baseline import REPO, checkout, describe  # noqa: E402

STUDY = REPO / "studies" / "calibration-monte-carlo.toml"


def study_file(folder: Path, cases: int) -> Path:
    """The Monte Carlo study with ``cases`` cases."""
    text = re.sub(r"(?m)^cases = \d+", f"cases = {cases}", STUDY.read_text())
    path = folder / "study.toml"
    path.write_text(text)
    return path


def command(tree: Path, study: Path, out: Path, *executor: str) -> float:
    """Wall s of ``lasersteer study`` from ``tree``'s sources (FMUs built before)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "cosim.cli", "study", str(study), "--out", str(out),
                    "--quiet", *executor], cwd=tree, env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=1, help="samples of each variant")
    parser.add_argument("--baseline", default="HEAD~1", help="commit to compare with")
    args = parser.parse_args()
    from distributed import LocalCluster

    base = checkout(args.baseline)
    with tempfile.TemporaryDirectory() as folder, \
            LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                         dashboard_address=None) as cluster:
        root = Path(folder)
        study = study_file(root, args.cases)
        (root / "warm").mkdir()
        warm = study_file(root / "warm", 2)
        for tree in filter(None, (REPO, base)):  # FMUs built, caches warm: not measured
            command(tree, warm, root / f"warm-{tree.name}", "--workers", "1")
        variants = {"1 local worker": (REPO, ("--workers", "1")),
                    "2 local workers": (REPO, ("--workers", "2")),
                    "2-worker Dask LocalCluster": (REPO, ("--cluster",
                                                          cluster.scheduler_address))}
        if base:
            variants["baseline: 2 local workers"] = (base, ("--workers", "2"))
        seconds: dict[str, list[float]] = {name: [] for name in variants}
        folders: dict[str, Path] = {}
        for k in range(args.rounds):  # interleaved: the variants share the machine's load
            for name, (tree, executor) in variants.items():
                folders[name] = root / f"{k}-{name.replace(' ', '_')}"
                seconds[name].append(command(tree, study, folders[name], *executor))
        tables = {(folders[name] / "cases.csv").read_text()
                  for name in variants if not name.startswith("baseline")}
        print(f"{args.cases} cases, {os.cpu_count()} CPUs, medians of {args.rounds}; "
              f"identical cases.csv: {len(tables) == 1}; baseline: {describe(base)}")
        for name in variants:
            value = statistics.median(seconds[name])
            print(f"  {name:<28} {value:7.2f} s  {args.cases / value:6.2f} cases/s")


if __name__ == "__main__":
    main()

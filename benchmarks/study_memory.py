"""A long study's memory and resume: ``--cases`` (default 10 000) short cases of the
calibration Monte Carlo on 2 workers, the resident memory of the whole process tree (the
study and its workers) sampled every second, the study killed (SIGKILL) half way and run
again to the end. Prints the memory at 10 %, 50 % (before the kill) and 100 % of the cases,
beside the same for the previous commit measured in the same run, and checks that every case
is logged once.

    python benchmarks/study_memory.py [--cases 10000] [--duration 0.2] [--baseline HEAD~1]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.baseline import REPO, checkout, describe  # noqa: E402

STUDY = REPO / "studies" / "calibration-monte-carlo.toml"


def study_file(folder: Path, cases: int, duration: float) -> Path:
    text = re.sub(r"(?m)^cases = \d+", f"cases = {cases}", STUDY.read_text())
    text = text.replace("[set]\n", f'[set]\n"scenario.duration" = {duration}\n', 1)
    path = folder / f"study-{cases}.toml"
    path.write_text(text)
    return path


def tree_rss(root: int) -> float:
    """Resident MB of ``root`` and its descendants (Linux /proc)."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            status = (entry / "status").read_text()
        except OSError:
            continue
        fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
        pid = int(entry.name)
        children.setdefault(int(fields["PPid"]), []).append(pid)
        rss[pid] = int(fields.get("VmRSS", "0 kB").split()[0])
    total, todo = 0, [root]
    while todo:
        pid = todo.pop()
        total += rss.get(pid, 0)
        todo += children.get(pid, [])
    return total / 1024


def logged(folder: Path) -> list[int]:
    log = folder / "cases.jsonl"
    if not log.is_file():
        return []
    return [json.loads(line)["index"] for line in log.read_text().splitlines()
            if line.endswith("}")]


def run(tree: Path, study: Path, out: Path, cases: int, kill_at: float | None) -> dict:
    """Run the study from ``tree``; memory at 10/50/100 % of the cases; kill at ``kill_at``."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    process = subprocess.Popen([sys.executable, "-m", "cosim.cli", "study", str(study), "--out",
                                str(out), "--workers", "2", "--quiet"], cwd=tree, env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True)
    samples: list[tuple[int, float]] = []
    while process.poll() is None:
        done = len(logged(out))
        samples.append((done, tree_rss(process.pid)))
        if kill_at is not None and done >= kill_at * cases:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
            break
        time.sleep(1.0)
    return {"samples": samples, "returncode": process.returncode}


def memory_at(samples: list[tuple[int, float]], share: float, cases: int) -> float:
    at = [mb for done, mb in samples if done >= share * cases]
    return at[0] if at else (samples[-1][1] if samples else float("nan"))


def measure(tree: Path, folder: Path, cases: int, duration: float) -> dict:
    study = study_file(folder, cases, duration)
    out = folder / "out"
    first = run(tree, study, out, cases, kill_at=0.5)
    kept = len(logged(out))
    second = run(tree, study, out, cases, kill_at=None)
    indices = logged(out)
    return {"10%": memory_at(first["samples"], 0.1, cases),
            "50%": memory_at(first["samples"], 0.5, cases),
            "100%": max(mb for _, mb in second["samples"][-3:]) if second["samples"] else 0,
            "kept": kept, "once": sorted(indices) == list(range(cases))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=10_000)
    parser.add_argument("--duration", type=float, default=0.2, help="simulated s per case")
    parser.add_argument("--baseline", default="HEAD~1", help="commit to compare with")
    args = parser.parse_args()
    base = checkout(args.baseline)
    results = {}
    with tempfile.TemporaryDirectory() as folder:
        for name, tree in (("now", REPO), ("baseline", base)):
            if tree is None:
                continue
            (Path(folder) / name).mkdir()
            results[name] = measure(tree, Path(folder) / name, args.cases, args.duration)
    print(f"{args.cases} cases of {args.duration:g} s on 2 workers, killed at half and resumed; "
          f"baseline: {describe(base)}")
    for name, r in results.items():
        print(f"  {name:<9} resident MB at 10 % {r['10%']:6.0f}, at 50 % {r['50%']:6.0f}, at "
              f"the end {r['100%']:6.0f}; {r['kept']} cases kept over the kill, every case "
              f"logged once: {r['once']}")


if __name__ == "__main__":
    main()

"""Wall time of whole commands: ``lasersteer --help``, ``lasersteer list`` and ``lasersteer run
paper-static-helix`` (FMUs already built; until the command returns: its figures are drawn in
the background after that), each beside the previous commit's, interleaved in one run
(medians).

    python benchmarks/cli_commands.py [--samples 7] [--baseline HEAD~1]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.baseline import REPO, checkout, compare, describe  # noqa: E402

COMMANDS = {"lasersteer --help": ["--help"], "lasersteer list": ["list"],
            "lasersteer run paper-static-helix": ["run", "paper-static-helix", "--quiet"]}


def wall(tree: Path, arguments: list[str], out: Path) -> float:
    """Wall s of ``python -m cosim.cli ARGUMENTS`` run from ``tree``'s sources."""
    extra = ["--out", str(out)] if arguments[0] == "run" else []
    env = {**os.environ, "PYTHONPATH": str(tree)}
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "cosim.cli", *arguments, *extra], cwd=tree, env=env,
                   check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    seconds = time.perf_counter() - start
    if extra:  # let figures drawn in the background finish: not on the next sample's clock
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (out / "path3d.png").is_file():
            time.sleep(0.05)
        time.sleep(1.0)  # the animation, the last figure
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=7)
    parser.add_argument("--baseline", default="HEAD~1", help="commit to compare with")
    args = parser.parse_args()
    base = checkout(args.baseline)
    trees = {"now": REPO, **({"baseline": base} if base else {})}
    with tempfile.TemporaryDirectory() as tmp:
        for tree in trees.values():  # build the FMUs first: not part of the measurement
            wall(tree, COMMANDS["lasersteer run paper-static-helix"], Path(tmp) / "warm")
        print(f"medians of {args.samples} (wall); baseline: {describe(base)}")
        for label, arguments in COMMANDS.items():
            samples: dict[str, list[float]] = {name: [] for name in trees}
            for k in range(args.samples):
                for name, tree in trees.items():
                    samples[name].append(wall(tree, arguments, Path(tmp) / f"{name}-{k}"))
            compare(label, samples["now"], samples.get("baseline"), unit="s", scale=1.0)


if __name__ == "__main__":
    main()

"""The baseline of a benchmark: the same measurement on another commit (by default the previous
one), made in the same run so that the two share the machine's load.

``checkout(rev)`` puts that commit in a detached git worktree (kept under the system's temp
folder, reused by later runs); ``Worker`` runs a measurement there in a long-lived Python
process that answers one timing per request, so a benchmark can interleave the baseline with
its own measurement sample by sample. ``compare`` prints the two medians and their ratio.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def checkout(rev: str = "HEAD~1") -> Path | None:
    """A worktree of ``rev`` (None, with the reason printed, where there is none: not a git
    clone, or no such commit)."""
    def git(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True)

    found = git("rev-parse", "--verify", "--quiet", f"{rev}^{{commit}}")
    if found.returncode != 0:
        print(f"baseline: no commit {rev} here; measuring without a baseline")
        return None
    sha = found.stdout.strip()
    tree = Path(tempfile.gettempdir()) / f"lasersteer-baseline-{sha[:12]}"
    if not (tree / ".git").exists():
        git("worktree", "prune")
        added = git("worktree", "add", "--detach", "--force", str(tree), sha)
        if added.returncode != 0:
            print(f"baseline: cannot check out {rev}: {added.stderr.strip()}")
            return None
    return tree


def describe(tree: Path | None) -> str:
    if tree is None:
        return "none"
    out = subprocess.run(["git", "-C", str(tree), "log", "-1", "--format=%h %s"],
                         capture_output=True, text=True).stdout.strip()
    return out[:72]


class Worker:
    """A Python process in ``tree`` that runs ``setup`` once, then times ``measure`` (an
    expression) on each request: ``sample()`` returns the CPU seconds it took there."""

    def __init__(self, tree: Path, setup: str, measure: str):
        program = (f"import sys, time, json\nsys.path.insert(0, {str(tree)!r})\n{setup}\n"
                   "for line in sys.stdin:\n"
                   "    start = time.process_time()\n"
                   f"    {measure}\n"
                   "    print(json.dumps(time.process_time() - start), flush=True)\n")
        env = {**os.environ, "PYTHONPATH": str(tree)}
        self.process = subprocess.Popen([sys.executable, "-c", program], cwd=tree, env=env,
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                        text=True)

    def sample(self) -> float:
        self.process.stdin.write("go\n")
        self.process.stdin.flush()
        line = self.process.stdout.readline()
        if not line:
            raise RuntimeError("the baseline worker stopped (its commit may lack the API "
                               "this benchmark measures)")
        return float(json.loads(line))

    def close(self) -> None:
        self.process.stdin.close()
        self.process.wait(timeout=30)


def compare(label: str, samples: list[float], baseline: list[float] | None,
            unit: str = "ms", scale: float = 1e3) -> dict:
    """Print ``label``: median of samples, the baseline's and their ratio; return them."""
    median = statistics.median(samples)
    row = {"label": label, "median": median}
    text = f"{label:<44} {median * scale:9.2f} {unit}"
    if baseline:
        base = statistics.median(baseline)
        row.update(baseline=base, ratio=base / median)
        text += f"   baseline {base * scale:9.2f} {unit}   baseline / now {base / median:5.2f}"
    print(text)
    return row

"""The bounded FMI fuzz (tests/fmi_fuzz_driver.py) on the built FMUs (the plant's and the
controller's), and again on a build with
AddressSanitizer and UndefinedBehaviorSanitizer: no crash, no hang, no NaN after fmi2OK, no
error without a message, and no sanitizer report."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fmu.build import SANITIZER_CFLAGS, build_fmu, build_fmus, find_compiler

DRIVER = Path(__file__).with_name("fmi_fuzz_driver.py")
SANITIZER_REPORTS = ("ERROR: AddressSanitizer", "runtime error:", "ERROR: LeakSanitizer",
                     "UndefinedBehaviorSanitizer")


def run_fuzz(fmu_dir: Path, trials: int, seed: int, env: dict[str, str] | None = None,
             timeout: float = 10.0) -> tuple[dict, str]:
    """Run the driver as a child process; its JSON summary and its stderr."""
    result = subprocess.run(
        [sys.executable, str(DRIVER), str(fmu_dir), "--trials", str(trials), "--seed", str(seed),
         "--timeout", str(timeout)],
        capture_output=True, text=True, env={**os.environ, **(env or {})}, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(result.stdout), result.stderr


def assert_clean(summary: dict) -> None:
    counts = summary["counts"]
    assert counts["crash"] == counts["hang"] == counts["fail"] == 0, \
        json.dumps(summary["problems"], indent=1)[:4000]
    assert counts["ok"] == summary["trials"]
    # the fuzz reached the deep paths, not only refusals
    statuses = summary["statuses"]
    for function in ("fmi2DoStep", "fmi2SetFMUstate", "fmi2DeSerializeFMUstate",
                     "fmi2ExitInitializationMode", "fmi2SetReal"):
        assert statuses[function]["ok"] > 0 and statuses[function]["error"] > 0, function


def test_fmi_fuzz(fmu_paths: dict[str, Path], controller_fmu: Path) -> None:
    """40 seeded trials per model (160 in all, about 40 calls each), each in a forked child."""
    fmu_dir = next(iter(fmu_paths.values())).parent
    assert controller_fmu.parent == fmu_dir
    summary, _ = run_fuzz(fmu_dir, trials=40, seed=11)
    assert_clean(summary)


def libasan() -> str | None:
    """gcc's libasan, if this machine has it (``gcc -print-file-name`` echoes the bare name
    when it does not)."""
    try:
        compiler = find_compiler()
        path = subprocess.run([compiler, "-print-file-name=libasan.so"], capture_output=True,
                              text=True).stdout.strip()
    except Exception:  # noqa: BLE001 (no compiler: the build fixtures fail on their own)
        return None
    return path if os.path.isabs(path) and os.path.exists(path) else None


@pytest.fixture(scope="session")
def sanitizer_fmu_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if libasan() is None:
        pytest.skip("no libasan.so from the C compiler (gcc -print-file-name=libasan.so): "
                    "install gcc's sanitizer runtime (libasan8 on Debian 12) for this job")
    out = tmp_path_factory.mktemp("fmu-sanitized")
    build_fmus(out, extra_cflags=SANITIZER_CFLAGS)
    build_fmu("LearnedJacobian", out, extra_cflags=SANITIZER_CFLAGS)
    return out


SANITIZER_ENV = {
    "ASAN_OPTIONS": "detect_leaks=0:abort_on_error=0:halt_on_error=1",  # Python itself leaks
    "UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1",
}


def test_fmi_fuzz_under_sanitizers(sanitizer_fmu_dir: Path) -> None:
    """The fuzz on the ASan + UBSan build (libasan preloaded into the driver's Python)."""
    env = {**SANITIZER_ENV, "LD_PRELOAD": libasan()}
    summary, stderr = run_fuzz(sanitizer_fmu_dir, trials=20, seed=12, env=env, timeout=30.0)
    reports = [line for line in stderr.splitlines() if any(r in line for r in SANITIZER_REPORTS)]
    assert not reports, stderr[-4000:]
    assert_clean(summary)


def test_sanitizer_job_catches_a_heap_overflow(sanitizer_fmu_dir: Path, tmp_path: Path) -> None:
    """The job can fail: a write past a heap block in a sanitized library is reported."""
    source = tmp_path / "overflow.c"
    source.write_text("#include <stdlib.h>\nint poke(int n) { char *p = malloc(8); p[n] = 1; "
                      "int r = p[0]; free(p); return r; }\n")
    library = tmp_path / "overflow.so"
    subprocess.run([find_compiler(), "-shared", "-fPIC", *SANITIZER_CFLAGS, str(source), "-o",
                    str(library)], check=True)
    script = f"import ctypes; ctypes.CDLL({str(library)!r}).poke(8)"
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            env={**os.environ, **SANITIZER_ENV, "LD_PRELOAD": libasan()})
    assert result.returncode != 0 and "heap-buffer-overflow" in result.stderr

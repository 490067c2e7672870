"""The one batch path (cosim/batch/, cosim/files/folder_lock.py): a scenario's sweep is a study,
plant values are checked before anything runs, a study of errors fails, one run per folder,
pool workers die with their parent."""

from __future__ import annotations

import ast
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cosim.batch.case_log import LOG, read_cases
from cosim.batch.cases import expand_cases
from cosim.batch.definition import StudyError, load_study, sweep_study
from cosim.batch.executors import Executor
from cosim.batch.records import TABLE
from cosim.batch.runner import run_scenario
from cosim.batch.study import run_study
from cosim.files.folder_lock import LOCK_NAME, FolderInUseError, folder_lock
from cosim.run.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
HELIX = "paper-static-helix"
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}

# two 1 s cases of the static helix, as a study and as a scenario's sweep
SPEEDS = [0.015, 0.025]
SPEED_STUDY = """\
[study]
name = "speeds"
scenario = "paper-static-helix"
[set]
"scenario.duration" = 1.0
[grid]
"controller.speed" = [0.015, 0.025]
"""


def lasersteer(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], cwd=ROOT, env=ENV,
                          capture_output=True, text=True, timeout=timeout, check=False)


def write(folder: Path, text: str, name: str = "study.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


def table_without(path: Path, column: str) -> list[list[str]]:
    rows = [line.split(",") for line in path.read_text().splitlines()]
    keep = [k for k, name in enumerate(rows[0]) if name != column]
    return [[row[k] for k in keep] for row in rows]


# ---- a scenario's sweep is a study ----

def test_a_sweep_compiles_to_the_shipped_study() -> None:
    speeds = [0.015, 0.016, 0.021, 0.025, 0.030, 0.032]
    sweep = sweep_study(load_scenario(HELIX, {"scenario.duration": 10.0,
                                              "sweep.controller.speed": speeds}))
    study = load_study("v0-sweep")
    assert sweep.scenario.data == study.scenario.data
    assert sweep.grid == study.grid and sweep.draws == study.draws == 1
    assert [c["overrides"] for c in expand_cases(sweep)] == \
        [c["overrides"] for c in expand_cases(study)]
    assert [c["seed"] for c in expand_cases(sweep)] == [c["seed"] for c in expand_cases(study)]
    assert sweep.case_folders and not study.case_folders


def test_a_sweep_run_equals_the_study_run_and_resumes(tmp_path: Path, fmu_dir: Path) -> None:
    study_out, sweep_out = tmp_path / "study", tmp_path / "sweep"
    run_study(load_study(write(tmp_path, SPEED_STUDY)), study_out, workers=2, fmu_dir=fmu_dir,
              progress=False)
    scenario = load_scenario(HELIX, {"scenario.duration": 1.0,
                                     "sweep.controller.speed": SPEEDS})
    summary = run_scenario(scenario, sweep_out, workers=1, fmu_dir=fmu_dir, progress=False)
    assert summary["finished"] == 2 and summary["study"] == HELIX
    assert table_without(sweep_out / TABLE, "folder") == table_without(study_out / TABLE, "x")
    records = read_cases(sweep_out)
    assert [r["metrics"] for r in records] == [r["metrics"] for r in read_cases(study_out)]
    assert [r["folder"] for r in records] == ["controller.speed-0.015", "controller.speed-0.025"]
    assert all((sweep_out / r["folder"] / "frames.csv").is_file() for r in records)
    assert not any(p.is_dir() for p in study_out.iterdir())  # a study: no case folders
    # the same command again resumes (nothing to run); --restart runs every case again
    lines = (sweep_out / LOG).read_text()
    run_scenario(scenario, sweep_out, workers=1, fmu_dir=fmu_dir, progress=False)
    assert (sweep_out / LOG).read_text() == lines
    run_scenario(scenario, sweep_out, workers=1, fmu_dir=fmu_dir, progress=False, restart=True)
    assert (sweep_out / LOG).read_text().count("\n") == 2
    assert not (sweep_out / LOCK_NAME).exists()


# ---- plant values, before any case runs ----

@pytest.mark.parametrize(("table", "message"), [
    ('[grid]\n"mirror.damping" = [0.7, -1.0]\n',
     "study.toml: study grid.mirror.damping[1]: scenario mirror.damping must be in [0, 10], "
     "got -1.0"),
    ('[grid]\n"target.shape" = [0, 3]\n',
     "study.toml: study grid.target.shape[1]: scenario target.shape must be in [0, 2], got 3"),
    ('[set]\n"mirror.ideal" = false\n[random."mirror.natural_frequency"]\n'
     'distribution = "uniform"\nlow = 0.5\nhigh = 60.0\n',
     "study.toml: study random.mirror.natural_frequency.low: scenario "
     "mirror.natural_frequency must be in [1, 100000], got 0.5"),
    ('[set]\n"mirror.dampin" = 0.7\n',
     "study.toml: study base scenario: scenario mirror.dampin is not a parameter of "
     "MirrorS334"),
])
def test_plant_values_are_checked_before_any_case_runs(tmp_path: Path, fmu_dir: Path,
                                                       table: str, message: str) -> None:
    study = load_study(write(tmp_path, f'[study]\nscenario = "{HELIX}"\ncases = 1\n{table}'))
    with pytest.raises(StudyError) as error:
        run_study(study, tmp_path / "out", workers=1, fmu_dir=fmu_dir, progress=False)
    assert str(error.value).startswith(message)
    assert not (tmp_path / "out").exists()  # nothing ran, nothing was written


def test_cli_sweep_of_a_bad_plant_value_names_it(tmp_path: Path, fmu_dir: Path) -> None:
    result = lasersteer("run", HELIX, "--out", str(tmp_path / "out"), "--fmu-dir", str(fmu_dir),
                        "--set", "sweep.mirror.damping=[0.7, -1.0]", "--quiet")
    assert result.returncode == 1
    assert ("lasersteer: error: paper-static-helix.toml: scenario sweep.mirror.damping[1]: "
            "scenario mirror.damping must be in [0, 10], got -1.0") in result.stderr
    assert not (tmp_path / "out").exists()


# ---- a batch in which every case raises ----

ALL_ERRORS = """\
[study]
scenario = "paper-static-helix"
metrics = ["e_w_mm"]
[grid]
"target.height" = [0.020, 0.025]   # within the FMU's range, refused when it initializes
"""


def test_a_study_in_which_every_case_raises_exits_1(tmp_path: Path, fmu_dir: Path) -> None:
    result = lasersteer("study", str(write(tmp_path, ALL_ERRORS)), "--out", str(tmp_path / "o"),
                        "--workers", "1", "--fmu-dir", str(fmu_dir), "--quiet")
    assert result.returncode == 1, result.stderr
    assert "lasersteer: error: every case raised (2 of 2): #0, #1; first: FmuCallError" \
        in result.stderr
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["statuses"] == {"error": 2} and summary["errors"] == 2


def test_a_sweep_in_which_every_case_raises_exits_1(tmp_path: Path, fmu_dir: Path) -> None:
    result = lasersteer("run", HELIX, "--out", str(tmp_path / "o"), "--fmu-dir", str(fmu_dir),
                        "--set", "sweep.target.height=[0.020, 0.025]", "--workers", "1",
                        "--quiet")
    assert result.returncode == 1, result.stderr
    assert ("lasersteer: error: every case raised (2 of 2): target.height-0.02, "
            "target.height-0.025; first: FmuCallError") in result.stderr
    assert "error" in result.stdout.splitlines()[-2]  # the per-case table, then the folder


# ---- one run per results folder ----

def test_a_held_folder_refuses_a_second_run(tmp_path: Path) -> None:
    with folder_lock(tmp_path / "out"):
        assert (tmp_path / "out" / LOCK_NAME).read_text().startswith(f"pid {os.getpid()},")
        busy = f"is in use by another run \\(pid {os.getpid()}, since "
        with pytest.raises(FolderInUseError, match=busy), folder_lock(tmp_path / "out"):
            pass
    assert not (tmp_path / "out").exists()  # created here, left empty: removed
    with folder_lock(tmp_path / "out"):     # released on exit
        (tmp_path / "out" / "kept").write_text("x")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["kept"]


HOLD = """\
import sys, time
from cosim.files.folder_lock import folder_lock
with folder_lock(sys.argv[1]):
    print("held", flush=True)
    time.sleep(60)
"""


def test_a_second_run_into_the_same_folder_is_refused(tmp_path: Path, fmu_dir: Path) -> None:
    out = tmp_path / "out"
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], cwd=ROOT, env=ENV,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        result = lasersteer("run", HELIX, "--out", str(out), "--fmu-dir", str(fmu_dir),
                            "--quiet")
        assert result.returncode == 1
        assert (f"lasersteer: error: {out} is in use by another run (pid {holder.pid}, since "
                in result.stderr), result.stderr
        assert "wait for it to end or choose another folder" in result.stderr
        assert not (out / "summary.json").exists()
    finally:
        holder.kill()  # kill -9: the kernel drops the lock with the process
        holder.wait()
    with folder_lock(out):
        pass


# ---- kill -9 of a study: its pool workers die with it ----

def _children(pid: int) -> set[int]:
    found = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.add(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_kill_9_of_a_study_leaves_no_worker_behind(tmp_path: Path, fmu_dir: Path) -> None:
    study = write(tmp_path, SPEED_STUDY.replace('"scenario.duration" = 1.0',
                                                '"scenario.duration" = 8.0'))
    process = subprocess.Popen([sys.executable, "-m", "cosim.cli", "study", str(study),
                                "--out", str(tmp_path / "out"), "--workers", "2", "--fmu-dir",
                                str(fmu_dir), "--quiet"], cwd=ROOT, env=ENV,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True)
    try:
        deadline, workers = time.monotonic() + 60, set()
        while time.monotonic() < deadline and len(workers) < 2 and process.poll() is None:
            workers = {p for p in _children(process.pid)
                       if b"spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes()}
            time.sleep(0.05)
        assert len(workers) == 2, "the study should have started its two workers"
        time.sleep(1.0)  # the workers are running their cases
        children = _children(process.pid)  # the workers and multiprocessing's tracker
        os.kill(process.pid, signal.SIGKILL)  # the study only, not its process group
        process.wait()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(_alive(p) for p in children):
            time.sleep(0.05)
        assert not [p for p in children if _alive(p)], "pool workers outlived the study"
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)  # whatever is left, if the test failed


def test_a_bad_executor_is_refused() -> None:
    for workers in (0, -1, True, 1.5):
        with pytest.raises(ValueError, match="workers must be >= 1"):
            Executor(workers=workers)  # type: ignore[arg-type]
    assert Executor(workers=8).for_jobs(3).workers == 3
    assert Executor(cluster="tcp://h:1").for_jobs(3).cluster == "tcp://h:1"


def test_hardware_bridge_writes_no_files_and_draws_nothing() -> None:
    """hardware_bridge/ computes; its result files and the Bode plot are cosim/files' (python-
    control itself imports matplotlib, so the check is on our own imports)."""
    for path in sorted((ROOT / "hardware_bridge").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import | ast.ImportFrom):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) \
                    else [node.module or ""]
                assert not [n for n in names if n.split(".")[0] in ("matplotlib", "cosim")], \
                    f"{path.name} imports {names}"
    code = ("import sys, pkgutil, importlib, hardware_bridge\n"
            "for m in pkgutil.iter_modules(hardware_bridge.__path__):\n"
            "    importlib.import_module(f'hardware_bridge.{m.name}')\n"
            "print(sorted(n for n in sys.modules if n.split('.')[0] == 'cosim'))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=ENV, capture_output=True,
                         text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]"

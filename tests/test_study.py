"""Studies (cosim/batch/): one table whatever the executor, resume, errors, bad files,
analysis."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cosim.batch.case_log import LOG, read_cases
from cosim.batch.cases import case_at, expand_cases
from cosim.batch.definition import StudyError, load_study
from cosim.batch.records import TABLE
from cosim.batch.study import analyse_study, run_study

ROOT = Path(__file__).resolve().parent.parent

# 12 short cases (1 s of the static helix): 2 gains x 6 draws of the calibration errors
SMALL = """\
[study]
name = "small"
scenario = "paper-static-helix"
seed = 11
cases = 6
metrics = ["e_w_mm", "e_L_px"]

[set]
"scenario.duration" = 1.0
"calibration.source" = "truth"
"controller.name" = "paper"

[grid]
"controller.alpha1" = [0.3, 0.4]

[random."calibration.rotation_error_deg"]
distribution = "uniform"
low = 0.0
high = 10.0

[random."calibration.mirror_jacobian_inverse"]
distribution = "normal"
mean = 0.0
std = 0.1
relative = true
"""


def write_study(folder: Path, text: str, name: str = "study.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_study(tmp_path_factory.mktemp("study"), SMALL)


@pytest.fixture(scope="module")
def pool_run(small: Path, fmu_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("pool")
    run_study(load_study(small), out, workers=2, fmu_dir=fmu_dir, progress=False)
    return out


def test_cases_are_seeded_from_the_study_seed_and_index(small: Path) -> None:
    study = load_study(small)
    cases = list(expand_cases(study))
    assert study.case_count == len(cases) == 12
    assert [c["sampled"]["controller.alpha1"] for c in cases] == [0.3] * 6 + [0.4] * 6
    assert case_at(study, 7) == cases[7]  # no dependence on what ran before
    assert len({c["seed"] for c in cases}) == 12
    d_inv = cases[0]["overrides"]["calibration.mirror_jacobian_inverse"]
    error = cases[0]["sampled"]["calibration.mirror_jacobian_inverse.relative_error"]
    assert d_inv[0][0] == pytest.approx(0.7071 * (1 + error)) and d_inv[0][1] == 0.0


def test_local_pool_writes_one_row_per_case(pool_run: Path) -> None:
    lines = (pool_run / TABLE).read_text().splitlines()
    header = lines[0].split(",")
    assert header[:5] == ["index", "seed", "controller.alpha1", "calibration.rotation_error_deg",
                          "calibration.mirror_jacobian_inverse.relative_error"]
    assert {"status", "e_w_mm_rms_converged", "e_L_px_max", "message"} <= set(header)
    assert [int(row.split(",")[0]) for row in lines[1:]] == list(range(12))
    summary = json.loads((pool_run / "summary.json").read_text())
    assert summary["finished"] == 12 and sum(summary["statuses"].values()) == 12
    assert "calibration.rotation_error_deg" in summary["envelope"]["limits"]
    assert (pool_run / "parameters.png").stat().st_size > 10_000


def test_dask_local_cluster_gives_the_same_table(small: Path, fmu_dir: Path, pool_run: Path,
                                                 tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        run_study(load_study(small), tmp_path, cluster=cluster.scheduler_address,
                  fmu_dir=fmu_dir, progress=False)
    assert (tmp_path / TABLE).read_text() == (pool_run / TABLE).read_text()


def test_cluster_workers_without_a_compiler_run_the_fmus_shipped_to_them(
        small: Path, fmu_dir: Path, pool_run: Path, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    distributed = pytest.importorskip("distributed")
    (tmp_path / "worker-tmp").mkdir()
    with monkeypatch.context() as env:  # the workers start where nothing can be built:
        env.setenv("PATH", str(tmp_path / "empty"))  # no compiler on the PATH,
        env.delenv("CC", raising=False)
        env.setenv("LASERSTEER_MODELS_DIR", str(tmp_path / "no-models"))  # no model sources
        env.setenv("TMPDIR", str(tmp_path / "worker-tmp"))
        cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                           dashboard_address=None)
    with cluster:
        run_study(load_study(small), tmp_path / "run", cluster=cluster.scheduler_address,
                  fmu_dir=fmu_dir, progress=False)
    assert (tmp_path / "run" / TABLE).read_text() == (pool_run / TABLE).read_text()
    assert list((tmp_path / "worker-tmp").glob("lasersteer-fmus-*/MirrorS334.fmu"))


def test_resume_after_a_kill_loses_nothing_and_repeats_nothing(small: Path, fmu_dir: Path,
                                                               pool_run: Path,
                                                               tmp_path: Path) -> None:
    command = [sys.executable, "-m", "cosim.cli", "study", str(small), "--out", str(tmp_path),
               "--workers", "1", "--fmu-dir", str(fmu_dir), "--quiet"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    process = subprocess.Popen(command, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, start_new_session=True)
    log = tmp_path / LOG
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and process.poll() is None:
        if log.is_file() and log.read_text().count("\n") >= 3:
            break
        time.sleep(0.005)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    kept = log.read_text().count("\n")
    assert 3 <= kept < 12, "the study should be killed part-way"
    with open(log, "a") as f:
        f.write('{"index": 11, "status": "compl')  # a line torn by the kill
    run_study(load_study(small), tmp_path, workers=1, fmu_dir=fmu_dir, progress=False)
    indices = [json.loads(line)["index"] for line in log.read_text().splitlines()
               if line.endswith("}")]
    assert sorted(indices) == list(range(12))  # each case once
    assert (tmp_path / TABLE).read_text() == (pool_run / TABLE).read_text()


def test_a_case_that_raises_is_recorded(tmp_path: Path, fmu_dir: Path) -> None:
    text = """\
[study]
scenario = "paper-static-helix"
metrics = ["e_w_mm"]
[set]
"scenario.duration" = 0.5
[grid]
"target.height" = [0.020, 0.010]
"""
    study = load_study(write_study(tmp_path, text))
    summary = run_study(study, tmp_path / "out", workers=2, fmu_dir=fmu_dir, progress=False)
    bad, good = read_cases(tmp_path / "out")
    assert bad["status"] == "error" and "diameter/2" in bad["message"]
    assert "FmuCallError" in bad["message"] and bad["metrics"]["e_w_mm"]["rms"] is None
    assert good["status"] in ("completed", "incomplete", "timeout", "lost")
    assert summary["statuses"] == {"error": 1, good["status"]: 1}
    row = (tmp_path / "out" / TABLE).read_text().splitlines()[1]
    assert ",error," in row and "diameter/2" in row


def test_a_folder_of_another_study_is_refused(pool_run: Path, tmp_path: Path) -> None:
    other = load_study(write_study(tmp_path, SMALL.replace("seed = 11", "seed = 12")))
    with pytest.raises(StudyError, match="holds the results of a different study"):
        run_study(other, pool_run, workers=1, progress=False)


BAD = [
    ("[studies]\n", "unknown section(s) ['studies']"),
    ("[study]\nname = 'x'\n", "study.scenario is missing"),
    ('[study]\nscenario = "paper-static-helix"\nworkers = 2\n', "study.workers is not a known"),
    ('[study]\nscenario = "paper-static-helix"\ncases = "ten"\n', "study.cases must be a int"),
    ('[study]\nscenario = "paper-static-helix"\ncases = 5\n', "study.cases must be 1 without"),
    ('[study]\nscenario = "no-such-scene"\n', "no scenario 'no-such-scene'"),
    ('[study]\nscenario = "paper-static-helix"\nmetrics = ["e_x"]\n', "study.metrics[0]"),
    ('[study]\nscenario = "paper-static-helix"\n[grid]\n"controller.gain" = [1]\n',
     "grid 'controller.gain' names no known scenario field"),
    ('[study]\nscenario = "paper-static-helix"\n[set]\n"controller.name" = "paper"\n'
     '[grid]\n"controller.alpha1" = [0.1, -0.1]\n',
     "grid.controller.alpha1[1]: scenario controller.alpha1 must be > 0, got -0.1"),
    ('[study]\nscenario = "paper-static-helix"\n[set]\n"controller.name" = "paper"\n'
     '[grid]\n"controller.alpha1" = []\n',
     "grid.controller.alpha1 must be a non-empty list"),
    ('[study]\nscenario = "paper-static-helix"\n[random."cameras.noise_amplitude"]\n'
     'distribution = "cauchy"\n', "random.cameras.noise_amplitude.distribution must be one of"),
    ('[study]\nscenario = "paper-static-helix"\n[random."cameras.noise_amplitude"]\n'
     'distribution = "uniform"\nlow = 2.0\nhigh = 1.0\n',
     "random.cameras.noise_amplitude.high must be >= low"),
    ('[study]\nscenario = "paper-static-helix"\n[random."cameras.noise_amplitude"]\n'
     'distribution = "uniform"\nlow = 0.0\n', "random.cameras.noise_amplitude.high must be a"),
    ('[study]\nscenario = "paper-static-helix"\n[random."calibration.rotation_error_deg"]\n'
     'distribution = "uniform"\nlow = 0.0\nhigh = 90.0\n',
     "random.calibration.rotation_error_deg.high: scenario calibration.rotation_error_deg "
     "must be <= 45"),
    ('[study]\nscenario = "paper-static-helix"\n[analysis]\nsuccess_threshold = 1.5\n',
     "analysis.success_threshold must be in (0, 1]"),
    ('[study\n', "study file"),
]


@pytest.mark.parametrize(("text", "message"), BAD)
def test_bad_study_files_name_the_field(tmp_path: Path, text: str, message: str) -> None:
    path = write_study(tmp_path, text, "bad.toml")
    with pytest.raises(StudyError) as error:
        load_study(path)
    assert message in str(error.value)
    assert isinstance(error.value, ValueError)


def test_cli_rejects_a_bad_study_with_the_field(tmp_path: Path) -> None:
    path = write_study(tmp_path, BAD[8][0], "bad.toml")
    result = subprocess.run([sys.executable, "-m", "cosim.cli", "study", str(path), "--out",
                             str(tmp_path / "out")], cwd=ROOT, capture_output=True, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)}, check=False)
    assert result.returncode == 1
    assert "bad.toml: study grid.controller.alpha1[1]" in result.stderr


def test_shipped_studies_load() -> None:
    table1 = load_study("table1-gains")
    assert table1.case_count == 36 and not table1.scenario["sweep"]
    monte_carlo = load_study("calibration-monte-carlo")
    assert monte_carlo.case_count == 200
    assert monte_carlo.scenario["calibration"]["source"] == "truth"
    for name in ("v0-sweep", "noise-monte-carlo", "mirror-bandwidth"):
        assert load_study(name).case_count > 1


def _fake_log(out: Path, records: list[dict]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / LOG, "w") as f:
        for record in records:
            f.write(json.dumps(record) + "\n")


def _metrics(rms: float | None) -> dict:
    return {"e_w_mm": {"rms": rms, "mean": rms, "std": 0.0, "max": rms}}


def test_envelope_is_where_the_success_rate_drops(tmp_path: Path) -> None:
    text = ('[study]\nscenario = "paper-static-helix"\ncases = 40\nmetrics = ["e_w_mm"]\n'
            '[random."calibration.rotation_error_deg"]\ndistribution = "uniform"\n'
            'low = 0.0\nhigh = 40.0\n[analysis]\nbins = 4\n')
    study = load_study(write_study(tmp_path, text))
    records = []
    for case in expand_cases(study):  # converges up to 25 degrees, then fails
        angle = case["sampled"]["calibration.rotation_error_deg"]
        ok = angle < 25.0
        records.append({**case, "status": "completed" if ok else "failed",
                        "metrics": _metrics(0.05 if ok else None),
                        "metrics_converged": _metrics(0.04 if ok else None)})
    _fake_log(tmp_path / "out", records)
    summary = analyse_study(study, tmp_path / "out")
    angles = sorted(c["sampled"]["calibration.rotation_error_deg"] for c in records)
    chunks = [angles[k:k + 10] for k in range(0, 40, 10)]  # 4 bins of equal count
    first_bad = next(k for k, chunk in enumerate(chunks) if max(chunk) >= 25.0)
    limit = max(chunks[first_bad - 1])  # the last bin where every case converges
    envelope = summary["envelope"]
    assert envelope["limits"]["calibration.rotation_error_deg"] == pytest.approx(limit)
    assert envelope["severity"] == pytest.approx(limit / 40.0)
    assert envelope["cases_inside"] == 10 * first_bad
    assert envelope["success_rate_inside"] == 1.0 and envelope["edge_found"]
    assert summary["success_rate"] == sum(a < 25 for a in angles) / 40


def test_table1_grid_puts_the_paper_beside_ours(tmp_path: Path) -> None:
    study = load_study("table1-gains")
    records = [{**case, "status": "completed", "metrics": _metrics(0.1),
                "metrics_converged": _metrics(0.1 * (1 + case["index"]))}
               for case in expand_cases(study)]
    for record in records:  # the analysis reads only the metrics it has
        for table in ("metrics", "metrics_converged"):
            for key in study.metrics:
                record[table].setdefault(key, {"rms": None, "mean": None, "std": None,
                                               "max": None})
    _fake_log(tmp_path, records)
    summary = analyse_study(study, tmp_path)
    cell = next(c for c in summary["table1"]["cells"]
                if (c["alpha1"], c["alpha2"]) == (0.4, 0.3))
    assert cell["paper_rms_e_w_mm"] == 0.041 and cell["ours_rms_e_w_mm"] == pytest.approx(2.1)
    assert next(c for c in summary["table1"]["cells"]
                if (c["alpha1"], c["alpha2"]) == (0.1, 0.1))["paper_rms_e_w_mm"] is None
    for name in ("heatmap.png", "heatmap-paper.png"):
        assert (tmp_path / name).stat().st_size > 10_000

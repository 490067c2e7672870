"""Studies: many closed-loop cases of one base scenario, on the local cores or a Dask cluster.

A study file (TOML) names a base scenario and what to vary::

    [study]
    name = "calibration-monte-carlo"
    scenario = "paper-static-helix"    # a shipped scenario, or a path relative to this file
    seed = 7                           # the study seed: every case's draws derive from it
    cases = 200                        # random draws per grid point (default 1)
    metrics = ["e_w_mm", "e_L_px"]     # columns of cases.csv (default: every metric)

    [set]                              # fixed overrides of the base scenario
    "calibration.source" = "truth"

    [grid]                             # one case per combination, the first key outermost
    "controller.alpha1" = [0.1, 0.2]

    [random."calibration.rotation_error_deg"]
    distribution = "uniform"           # or "normal" (mean, std)
    low = 0.0
    high = 10.0
    relative = false                   # true: value = base value * (1 + draw), per entry
    ideal = 0.0                        # the draw of no error, for the envelope (default 0)

    [analysis]
    success_threshold = 0.95           # the envelope: success rate at least this
    bins = 8                           # bins of each randomly drawn parameter

A study expands to a list of cases, each an overrides dict with its own seed: case ``i``
draws from ``numpy.random.SeedSequence(seed, spawn_key=(i,))`` and, when anything is drawn,
runs with ``scenario.seed`` from the same sequence, so that its result does not depend on the
executor or the order in which cases finish. Cases run through ``cosim.batch.runner.run_jobs``
(the sweep executor); each finished case is appended to ``cases.jsonl`` (one JSON line, then
fsync), from which ``cases.csv`` is rebuilt in case order. Running a study again into the same
folder skips the cases already in the log: an interrupted study continues where it stopped.

Results folder: ``study.json`` (the study as loaded), ``cases.jsonl``, ``cases.csv``,
``summary.json`` (counts, per-parameter success rate and RMS e_w, the envelope, for a
two-key gain grid the paper's Table I beside ours) and plots (``parameters.png``,
``heatmap.png`` and ``heatmap-paper.png``).
"""

from __future__ import annotations

import copy
import csv
import io
import json
import math
import os
import sys
import time
import traceback
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cosim.batch.runner import STATISTICS, run_jobs
from cosim.files.results import environment_info, write_atomic, write_json
from cosim.run.metrics import METRIC_KEYS
from cosim.run.scenario import (
    PASS_THROUGH,
    SCHEMA,
    Scenario,
    ScenarioError,
    load_scenario,
    read_named_toml,
    section_fields,
)
from fmu.build import REPO_ROOT

__all__ = ["STUDY_DIR", "Study", "StudyError", "analyse_study", "case_at", "expand_cases",
           "format_study", "list_studies", "load_study", "read_cases", "run_study",
           "run_study_case", "study_parameter_plot", "write_cases_table"]

STUDY_DIR = REPO_ROOT / "studies"
LOG, TABLE, SUMMARY, STUDY_RECORD = "cases.jsonl", "cases.csv", "summary.json", "study.json"
COMPLETED, ERROR = "completed", "error"
_STUDY_KEYS = {"name": str, "description": str, "scenario": str, "seed": int, "cases": int,
               "metrics": list}
_SECTIONS = ("study", "set", "grid", "random", "analysis")
_RANDOM_KEYS = {"distribution", "low", "high", "mean", "std", "relative", "ideal"}


class StudyError(ScenarioError):
    """A study file that cannot be run (a ``ScenarioError``, so that callers treat both
    alike)."""


@dataclass
class Study:
    """A validated study: the base scenario and what each case varies."""

    name: str
    scenario: Scenario
    seed: int = 1
    draws: int = 1
    metrics: list[str] = field(default_factory=lambda: list(METRIC_KEYS))
    fixed: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, list] = field(default_factory=dict)
    random: dict[str, dict[str, Any]] = field(default_factory=dict)
    analysis: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    source: Path | None = None

    @property
    def case_count(self) -> int:
        return math.prod(len(v) for v in self.grid.values()) * self.draws

    def record(self) -> dict[str, Any]:
        """What identifies the study (``study.json``): a resumed run must match it."""
        return {"name": self.name, "scenario": self.scenario.data, "seed": self.seed,
                "cases": self.draws, "metrics": self.metrics, "set": self.fixed,
                "grid": self.grid, "random": self.random}


# ---- loading ----

def list_studies() -> dict[str, Path]:
    """Shipped studies by name."""
    return {p.stem: p for p in sorted(STUDY_DIR.glob("*.toml"))}


def load_study(name_or_path: str | Path) -> Study:
    """Load a shipped study by name, or a TOML file by path, and validate it.

    Raises
    ------
    StudyError
        Naming the file and the field: ``table1.toml: study grid.controller.alpha1[2] must
        be > 0, got -0.1``.
    """
    path, raw = read_named_toml(name_or_path, list_studies(), "study", StudyError)
    try:
        return _study_from(raw, path)
    except ScenarioError as error:
        raise StudyError(f"{path.name}: {error}") from None


def _study_from(raw: dict[str, Any], path: Path) -> Study:
    unknown = set(raw) - set(_SECTIONS)
    if unknown:
        raise StudyError(f"study has unknown section(s) {sorted(unknown)}; expected "
                         f"{list(_SECTIONS)}")
    head = _table(raw, "study")
    for key, value in head.items():
        if key not in _STUDY_KEYS:
            raise StudyError(f"study study.{key} is not a known key; expected one of "
                             f"{sorted(_STUDY_KEYS)}")
        if not isinstance(value, _STUDY_KEYS[key]) or isinstance(value, bool):
            raise StudyError(f"study study.{key} must be a {_STUDY_KEYS[key].__name__}, "
                             f"got {value!r}")
    if "scenario" not in head:
        raise StudyError("study study.scenario is missing: name the base scenario")
    base = _base_scenario(head["scenario"], path)
    fixed, grid = _table(raw, "set"), _table(raw, "grid")
    random = {key: _check_draw(key, spec) for key, spec in _table(raw, "random").items()}
    study = Study(name=head.get("name", path.stem),
                  scenario=base.with_overrides(fixed, drop_sweep=True),
                  seed=_in_range("study.seed", head.get("seed", 1), 0, 2**31 - 1),
                  draws=_in_range("study.cases", head.get("cases", 1), 1, 10**7),
                  metrics=_check_metrics(head.get("metrics", list(METRIC_KEYS))),
                  fixed=fixed, grid=grid, random=random, analysis=_check_analysis(raw),
                  description=head.get("description", ""), source=path)
    _check_grid(study)
    if study.draws > 1 and not random:
        raise StudyError(f"study study.cases must be 1 without [random] draws, got "
                         f"{study.draws}")
    return study


def _table(raw: dict[str, Any], section: str) -> dict[str, Any]:
    value = raw.get(section, {})
    if not isinstance(value, dict):
        raise StudyError(f"study [{section}] must be a table, got {value!r}")
    return value


def _in_range(where: str, value: int, low: int, high: int) -> int:
    if not low <= value <= high:
        raise StudyError(f"study {where} must be in [{low}, {high}], got {value}")
    return value


def _base_scenario(name: str, path: Path) -> Scenario:
    relative = (path.parent / name)
    return load_scenario(relative if relative.is_file() else name)


def _check_metrics(metrics: list) -> list[str]:
    for k, metric in enumerate(metrics):
        if metric not in METRIC_KEYS:
            raise StudyError(f"study study.metrics[{k}] must be one of {list(METRIC_KEYS)}, "
                             f"got {metric!r}")
    return list(metrics)


def _field(dotted: str, where: str, scenario: Scenario | None = None) -> tuple[str, str]:
    section, _, key = dotted.partition(".")
    known = section in SCHEMA and bool(key) and section != "sweep"
    if known and section not in PASS_THROUGH and scenario is not None:
        known = key in section_fields(section, scenario[section])
    if not known:
        raise StudyError(f"study {where} '{dotted}' names no known scenario field")
    return section, key


def _check_grid(study: Study) -> None:
    for dotted, values in study.grid.items():
        _field(dotted, "grid", study.scenario)
        if dotted in study.random:
            raise StudyError(f"study grid '{dotted}' is also drawn in [random]")
        if not isinstance(values, list) or not values:
            raise StudyError(f"study grid.{dotted} must be a non-empty list, got {values!r}")
        for k, value in enumerate(values):
            try:
                study.scenario.with_overrides({dotted: value})
            except ScenarioError as error:
                raise StudyError(f"study grid.{dotted}[{k}]: {error}") from None
    for dotted, spec in study.random.items():
        section, key = dotted.split(".", 1)
        base = study.scenario[section].get(key)
        ends = ("low", "high") if spec["distribution"] == "uniform" else ("mean",)
        for end in ends:
            try:
                study.scenario.with_overrides({dotted: _apply(base, spec[end],
                                                              spec["relative"])})
            except ScenarioError as error:
                raise StudyError(f"study random.{dotted}.{end}: {error}") from None


def _check_draw(dotted: str, spec: Any) -> dict[str, Any]:
    where = f"random.{dotted}"
    section, key = _field(dotted, "random")
    if not isinstance(spec, dict):
        raise StudyError(f"study {where} must be a table, got {spec!r}")
    extra = set(spec) - _RANDOM_KEYS
    if extra:
        raise StudyError(f"study {where}.{sorted(extra)[0]} is not a known key; expected one "
                         f"of {sorted(_RANDOM_KEYS)}")
    kind = spec.get("distribution")
    need = {"uniform": ("low", "high"), "normal": ("mean", "std")}
    if kind not in need:
        raise StudyError(f"study {where}.distribution must be one of {list(need)}, got {kind!r}")
    out: dict[str, Any] = {"distribution": kind, "relative": spec.get("relative", False)}
    if not isinstance(out["relative"], bool):
        raise StudyError(f"study {where}.relative must be a boolean, got {out['relative']!r}")
    for name in need[kind]:
        value = spec.get(name, 0.0 if name == "mean" else None)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise StudyError(f"study {where}.{name} must be a number, got {value!r}")
        out[name] = float(value)
    ideal = spec.get("ideal", 0.0)
    if isinstance(ideal, bool) or not isinstance(ideal, int | float):
        raise StudyError(f"study {where}.ideal must be a number, got {ideal!r}")
    out["ideal"] = float(ideal)
    if kind == "uniform" and not out["low"] <= out["high"]:
        raise StudyError(f"study {where}.high must be >= low ({out['low']:g}), got "
                         f"{out['high']:g}")
    if kind == "normal" and out["std"] < 0:
        raise StudyError(f"study {where}.std must be >= 0, got {out['std']:g}")
    return out


def _check_analysis(raw: dict[str, Any]) -> dict[str, Any]:
    given = _table(raw, "analysis")
    out = {"success_threshold": 0.95, "bins": 8}
    for key, value in given.items():
        if key not in out:
            raise StudyError(f"study analysis.{key} is not a known key; expected one of "
                             f"{sorted(out)}")
        out[key] = value
    threshold, bins = out["success_threshold"], out["bins"]
    if isinstance(threshold, bool) or not isinstance(threshold, int | float) \
            or not 0 < threshold <= 1:
        raise StudyError(f"study analysis.success_threshold must be in (0, 1], got "
                         f"{threshold!r}")
    if isinstance(bins, bool) or not isinstance(bins, int) or not 1 <= bins <= 100:
        raise StudyError(f"study analysis.bins must be an integer in [1, 100], got {bins!r}")
    return out


# ---- cases ----

def _draw(spec: Mapping[str, Any], rng: np.random.Generator) -> float:
    if spec["distribution"] == "uniform":
        return float(rng.uniform(spec["low"], spec["high"]))
    return float(rng.normal(spec["mean"], spec["std"]))


def _apply(base: Any, draw: float, relative: bool) -> Any:
    if not relative:
        return draw
    if isinstance(base, list):
        return [_apply(b, draw, True) for b in base]
    return float(base) * (1.0 + draw)


def case_at(study: Study, index: int) -> dict[str, Any]:
    """Case ``index`` (0-based): ``index``, ``seed``, ``sampled`` (the parameters as they go
    into ``cases.csv``; a relative draw as ``<key>.relative_error``) and ``overrides``."""
    grid_index, _ = divmod(index, study.draws)
    values: dict[str, Any] = {}
    for key, options in reversed(list(study.grid.items())):
        grid_index, k = divmod(grid_index, len(options))
        values[key] = options[k]
    values = dict(reversed(list(values.items())))
    sequence = np.random.SeedSequence(study.seed, spawn_key=(index,))
    seed = study.scenario["scenario"]["seed"]
    sampled, overrides = dict(values), dict(values)
    if study.random:
        rng = np.random.default_rng(sequence)
        seed = int(sequence.generate_state(1)[0] & 0x3FFFFFFF)  # 2 seed + 1 fits an int32
        for key, spec in study.random.items():
            draw = _draw(spec, rng)
            section, name = key.split(".", 1)
            base = study.scenario[section].get(name)
            sampled[_column(key, spec)] = draw
            overrides[key] = _apply(base, draw, spec["relative"])
        overrides["scenario.seed"] = seed
    return {"index": index, "seed": seed, "sampled": sampled, "overrides": overrides}


def expand_cases(study: Study) -> Iterator[dict[str, Any]]:
    """Every case of the study, in order (grid order, then draw)."""
    return (case_at(study, index) for index in range(study.case_count))


# ---- one case (in a worker) ----

_FMU_CACHE: dict[str, dict[str, Path]] = {}


def _worker_fmus(fmu_dir: str | None) -> dict[str, Path]:
    """The plant FMUs, built (or found up to date) once per worker process."""
    key = fmu_dir or ""
    if key not in _FMU_CACHE:
        from fmu.build import build_fmus

        _FMU_CACHE[key] = build_fmus(Path(fmu_dir) if fmu_dir else None)
    return _FMU_CACHE[key]


def run_study_case(scenario_data: dict[str, Any], name: str, case: dict[str, Any],
                   metrics: list[str], fmu_dir: str | None) -> dict[str, Any]:
    """One study case, anywhere (a pool process or a Dask worker): plain arguments in, its
    record out. An exception is recorded with status ``error`` and its message."""
    from cosim.run.case import run_case

    started = time.perf_counter()
    record = {"index": case["index"], "seed": case["seed"], "sampled": case["sampled"]}
    try:
        scenario = Scenario(name, scenario_data).with_overrides(case["overrides"])
        result = run_case(scenario, _worker_fmus(fmu_dir))
        record.update(status=result.status, metrics=_pick(result.metrics, metrics),
                      metrics_converged=_pick(result.metrics_converged, metrics))
    except Exception as error:  # recorded, so that the study goes on
        record.update(status=ERROR, message=f"{type(error).__name__}: {error}",
                      traceback=traceback.format_exc(), metrics=_pick(None, metrics),
                      metrics_converged=_pick(None, metrics))
    record["seconds"] = time.perf_counter() - started
    return record


def _pick(table: Mapping[str, Mapping[str, float]] | None, keys: list[str]) -> dict:
    table = table or {}
    return {k: {s: _finite(table.get(k, {}).get(s)) for s in STATISTICS} for k in keys}


def _finite(value: Any) -> float | None:
    return float(value) if value is not None and math.isfinite(value) else None


# ---- running ----

def run_study(study: Study, out_dir: Path, *, workers: int | None = None,
              cluster: str | None = None, fmu_dir: Path | None = None,
              progress: bool = True) -> dict[str, Any]:
    """Run every case of ``study`` not yet in ``out_dir``'s log, then write the analysis.

    Parameters
    ----------
    study : Study
        From ``load_study``.
    out_dir : Path
        Results folder; if it holds a log of the same study, its cases are kept and skipped.
    workers : int, optional
        Local worker processes (default ``os.cpu_count()``); ignored with ``cluster``.
    cluster : str, optional
        The address of a running Dask distributed scheduler, ``tcp://HOST:PORT``.
    fmu_dir : Path, optional
        Where each worker builds the plant FMUs (default ``build/fmu``).
    progress : bool
        A progress bar with the time left on stderr.

    Returns
    -------
    dict
        The content of ``summary.json``.

    Raises
    ------
    StudyError
        ``out_dir`` holds the log of a different study; ``workers`` < 1.
    """
    if workers is not None and workers < 1:
        raise StudyError(f"workers must be >= 1, got {workers}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    _claim_folder(study, out_dir)
    done_before = _logged_indices(out_dir / LOG)
    todo = [i for i in range(study.case_count) if i not in done_before]
    workers = min(workers or os.cpu_count() or 1, max(len(todo), 1))
    if study.scenario["hardware"]["mirror"] != "fmu":
        workers, cluster = 1, None  # one mirror: hardware cases run one after the other
    from fmu.build import build_fmus

    build_fmus(fmu_dir)  # once, here, so that local workers find them up to date
    _run_cases(study, out_dir, todo, len(done_before), workers, cluster, fmu_dir, progress)
    return analyse_study(study, out_dir)


def _claim_folder(study: Study, out_dir: Path) -> None:
    path = out_dir / STUDY_RECORD
    record = json.loads(json.dumps(study.record()))
    if path.is_file():
        previous = json.loads(path.read_text())
        if previous != record:
            raise StudyError(f"{out_dir} holds the results of a different study "
                             f"({previous.get('name')!r} or other settings); choose another "
                             f"--out or delete it")
        return
    write_json(path, record)


def _logged_indices(path: Path) -> set[int]:
    """The cases already in the log; a torn last line (a kill mid-write) is dropped."""
    return {record["index"] for record in _read_log(path)}


def _read_log(path: Path) -> Iterator[dict[str, Any]]:
    if not path.is_file():
        return
    with open(path) as f:
        for line in f:
            try:
                yield json.loads(line)
            except json.JSONDecodeError:
                continue


def _run_cases(study: Study, out_dir: Path, todo: list[int], before: int, workers: int,
               cluster: str | None, fmu_dir: Path | None, progress: bool) -> None:
    from tqdm import tqdm

    fmu = str(fmu_dir) if fmu_dir is not None else None
    data = copy.deepcopy(study.scenario.given)
    cases = _LazyJobs(study, data, fmu)
    _repair_log(out_dir / LOG)
    with open(out_dir / LOG, "a") as log, \
            tqdm(total=study.case_count, initial=before, desc=study.name, unit="case",
                 file=sys.stderr, disable=not progress) as bar:
        def done(index: int, record: dict) -> None:
            log.write(json.dumps(record) + "\n")
            log.flush()
            os.fsync(log.fileno())
            bar.set_postfix_str(f"#{index}: {record['status']}")
            bar.update()

        def lost(index: int, message: str) -> dict:
            case = case_at(study, index)
            return {"index": index, "seed": case["seed"], "sampled": case["sampled"],
                    "status": ERROR, "message": message, "metrics": _pick(None, study.metrics),
                    "metrics_converged": _pick(None, study.metrics)}

        run_jobs(run_study_case, cases, todo, done, lost, workers=workers, cluster=cluster)


def _repair_log(path: Path) -> None:
    """End the log with a newline, so that a line torn by a kill stays on its own line."""
    if path.is_file() and path.stat().st_size:
        with open(path, "rb+") as f:
            f.seek(-1, os.SEEK_END)
            if f.read(1) != b"\n":
                f.write(b"\n")


class _LazyJobs(Sequence):
    """The jobs of ``run_jobs``, built when submitted (flat memory for 10 000 cases)."""

    def __init__(self, study: Study, data: dict, fmu_dir: str | None):
        self.study, self.data, self.fmu_dir = study, data, fmu_dir

    def __len__(self) -> int:
        return self.study.case_count

    def __getitem__(self, index: int) -> tuple:  # type: ignore[override]
        return (self.data, self.study.scenario.name, case_at(self.study, index),
                self.study.metrics, self.fmu_dir)


# ---- results ----

def read_cases(out_dir: Path) -> list[dict[str, Any]]:
    """The log's records in case order, one per case (the first if one was logged twice)."""
    records: dict[int, dict] = {}
    for record in _read_log(Path(out_dir) / LOG):
        records.setdefault(record["index"], record)
    return [records[i] for i in sorted(records)]


def _columns(study: Study) -> list[str]:
    sampled = list(case_at(study, 0)["sampled"])
    stats = [f"{m}_{s}" for m in study.metrics for s in STATISTICS]
    return ["index", "seed", *sampled, "status", *stats, *(f"{s}_converged" for s in stats),
            "message"]


def _cell(value: Any) -> str:
    if value is None:
        return "nan"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list | dict):
        return json.dumps(value, separators=(",", ":"))
    return str(value)


def write_cases_table(study: Study, out_dir: Path) -> Path:
    """``cases.csv`` from the log: one row per case in case order, its sampled parameters,
    status, each metric's statistics (whole run, then ``_converged``) and any error."""
    columns = _columns(study)
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(columns)
    for record in read_cases(out_dir):
        row = {"index": record["index"], "seed": record["seed"], **record["sampled"],
               "status": record["status"], "message": " ".join(record.get("message",
                                                                          "").split())}
        for table, suffix in (("metrics", ""), ("metrics_converged", "_converged")):
            for metric in study.metrics:
                for stat in STATISTICS:
                    row[f"{metric}_{stat}{suffix}"] = record[table][metric][stat]
        writer.writerow([_cell(row.get(c)) for c in columns])
    path = Path(out_dir) / TABLE
    write_atomic(path, text.getvalue().encode())
    return path


def _rms_e_w(record: Mapping[str, Any]) -> float:
    table = record.get("metrics_converged", {}).get("e_w_mm")
    value = table.get("rms") if table else None
    return math.nan if value is None else float(value)


def _by_parameter(study: Study, records: list[dict]) -> dict[str, list[dict]]:
    """Per varied parameter: its bins (grid values, or equal-width bins of the draws) with
    the case count, the success rate and the median RMS e_w of the completed cases."""
    out = {}
    for key in case_at(study, 0)["sampled"]:
        values = np.array([_number(r["sampled"][key]) for r in records], float)
        ok = np.array([r["status"] == COMPLETED for r in records])
        rms = np.array([_rms_e_w(r) for r in records])
        if key in study.grid:
            groups = [(v, v, values == _number(v)) for v in study.grid[key]]
        else:
            edges = np.linspace(np.nanmin(values), np.nanmax(values), study.analysis["bins"] + 1)
            index = np.clip(np.digitize(values, edges[1:-1]), 0, len(edges) - 2)
            groups = [(edges[b], edges[b + 1], index == b) for b in range(len(edges) - 1)]
        out[key] = [_bin(low, high, mask, ok, rms) for low, high, mask in groups]
    return out


def _number(value: Any) -> float:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) \
        else math.nan


def _bin(low: Any, high: Any, mask: np.ndarray, ok: np.ndarray, rms: np.ndarray) -> dict:
    count = int(mask.sum())
    good = rms[mask & ok & np.isfinite(rms)]
    return {"low": low, "high": high, "cases": count,
            "success_rate": float(ok[mask].mean()) if count else None,
            "rms_e_w_mm_median": float(np.median(good)) if good.size else None}


def _scale(spec: Mapping[str, Any]) -> float:
    """The size of a draw's range seen from its ideal: max(|low - ideal|, |high - ideal|), or
    |mean - ideal| + 3 std."""
    ideal = spec.get("ideal", 0.0)
    if spec["distribution"] == "uniform":
        return max(abs(spec["low"] - ideal), abs(spec["high"] - ideal)) or 1.0
    return abs(spec["mean"] - ideal) + 3 * spec["std"] or 1.0


def _severity(study: Study, record: Mapping[str, Any]) -> float:
    """How far a case's draws are from no error: the largest |draw - ideal| / its range's
    size."""
    return max(abs(_number(record["sampled"][_column(key, spec)]) - spec.get("ideal", 0.0))
               / _scale(spec)
               for key, spec in study.random.items())


def _column(key: str, spec: Mapping[str, Any]) -> str:
    return f"{key}.relative_error" if spec["relative"] else key


def _envelope(study: Study, records: list[dict]) -> dict[str, Any]:
    """The calibration-error envelope: the largest box around zero error, a fraction
    ``severity`` of each drawn range, inside which the law converges.

    The cases are ordered by severity (their largest |draw| relative to its range) and cut
    into ``analysis.bins`` bins of equal count; the envelope ends at the upper edge of the
    last bin, counting from zero error, before the first whose success rate (status
    ``completed``) is below ``analysis.success_threshold`` (``edge_found`` is false if no bin
    is: the law converges in the whole drawn box). ``limits`` is that box per drawn
    parameter (|value - ideal| up to this), ``success_rate_inside`` the rate of the cases
    inside it.
    """
    threshold = study.analysis["success_threshold"]
    ordered = sorted(records, key=lambda r: _severity(study, r))
    severities = [_severity(study, r) for r in ordered]
    bins = np.array_split(np.arange(len(ordered)), min(study.analysis["bins"], len(ordered)))
    edge, table = 0.0, []
    for members in bins:
        rate = float(np.mean([ordered[i]["status"] == COMPLETED for i in members]))
        top = severities[members[-1]]
        table.append({"severity_low": severities[members[0]], "severity_high": top,
                      "cases": len(members), "success_rate": rate})
    for entry in table:
        if entry["success_rate"] < threshold:
            break
        edge = entry["severity_high"]
    inside = [r for r, sev in zip(ordered, severities, strict=True) if sev <= edge]
    rate = (sum(r["status"] == COMPLETED for r in inside) / len(inside)) if inside else None
    return {"success_threshold": threshold, "severity": edge,
            "edge_found": any(e["success_rate"] < threshold for e in table),
            "limits": {_column(k, spec): edge * _scale(spec) for k, spec in study.random.items()},
            "ideal": {_column(k, spec): spec["ideal"] for k, spec in study.random.items()},
            "cases_inside": len(inside), "success_rate_inside": rate, "bins": table}


def _paper_table1(study: Study, records: list[dict]) -> dict[str, Any] | None:
    """For a gain grid (``controller.alpha1`` x ``controller.alpha2``, one draw), the paper's
    Table I beside ours."""
    if list(study.grid) != ["controller.alpha1", "controller.alpha2"] or study.draws != 1:
        return None
    from cosim.files.report import read_paper_table

    paper = {(float(r["alpha1"]), float(r["alpha2"])): (float(r["rms_mm"]) if r["rms_mm"]
                                                       else None)
             for r in read_paper_table("table1_gains.csv")}
    cells = []
    for record in records:
        a1, a2 = (record["sampled"][k] for k in study.grid)
        ours = _rms_e_w(record)
        cells.append({"alpha1": a1, "alpha2": a2, "paper_rms_e_w_mm": paper.get((a1, a2)),
                      "ours_rms_e_w_mm": ours if math.isfinite(ours) else None,
                      "ours_status": record["status"]})
    return {"cells": cells}


def analyse_study(study: Study, out_dir: Path) -> dict[str, Any]:
    """Rebuild ``cases.csv`` from the log and write ``summary.json`` and the plots."""
    out_dir = Path(out_dir)
    write_cases_table(study, out_dir)
    records = read_cases(out_dir)
    statuses: dict[str, int] = {}
    for record in records:
        statuses[record["status"]] = statuses.get(record["status"], 0) + 1
    by_parameter = _by_parameter(study, records) if records else {}
    summary = {"study": study.name, "description": study.description,
               "cases": study.case_count, "finished": len(records), "statuses": statuses,
               "success_rate": statuses.get(COMPLETED, 0) / len(records) if records else None,
               "case_seconds_mean": _mean([r.get("seconds") for r in records]),
               "by_parameter": by_parameter,
               "envelope": _envelope(study, records) if study.random and records else None,
               "table1": _paper_table1(study, records), "environment": environment_info()}
    _plots(study, summary, records, out_dir)
    write_json(out_dir / SUMMARY, summary)
    return summary


def _mean(values: list) -> float | None:
    values = [v for v in values if v is not None]
    return sum(values) / len(values) if values else None


def _plots(study: Study, summary: dict, records: list[dict], out_dir: Path) -> None:
    from cosim.files.plots import heatmap_pair_plots, sweep_heatmap_plot

    if summary["by_parameter"]:
        study_parameter_plot(summary, out_dir / "parameters.png")
    if len(study.grid) == 2 and study.draws == 1 and len(records) == study.case_count:
        sweep = {"scenario": {"name": study.name}, "sweep": study.grid,
                 "cases": [{"status": r["status"], "metrics_converged": r["metrics_converged"]}
                           for r in records]}
        if not summary["table1"]:
            sweep_heatmap_plot(sweep, out_dir / "heatmap.png")
            return
        paper = copy.deepcopy(sweep)
        paper["scenario"]["name"] = "paper Table I"
        paper["cases"] = [{"status": COMPLETED if c["paper_rms_e_w_mm"] else "failed",
                           "metrics_converged": {"e_w_mm": {"rms": c["paper_rms_e_w_mm"]}}}
                          for c in summary["table1"]["cells"]]
        heatmap_pair_plots(sweep, paper, out_dir)  # one colour scale for both


def format_study(summary: Mapping[str, Any]) -> str:
    """A readable digest of ``summary.json``: counts, statuses, per-parameter success rate
    and median RMS e_w, the envelope."""
    rate = summary["success_rate"]
    lines = [f"{summary['study']}: {summary['finished']} of {summary['cases']} cases, "
             + ", ".join(f"{k} {v}" for k, v in sorted(summary["statuses"].items()))
             + (f"; success rate {rate:.1%}" if rate is not None else "")]
    for key, bins in summary["by_parameter"].items():
        lines.append(f"  {key}:")
        for b in bins:
            where = (f"{_cell(b['low'])}" if b["low"] == b["high"]
                     else f"{_number(b['low']):.4g} .. {_number(b['high']):.4g}")
            success = "-" if b["success_rate"] is None else f"{b['success_rate']:.0%}"
            rms = "-" if b["rms_e_w_mm_median"] is None else f"{b['rms_e_w_mm_median']:.4f}"
            lines.append(f"    {where:<22} {b['cases']:>5} cases  success {success:>4}  "
                         f"median RMS e_w {rms} mm")
    envelope = summary.get("envelope")
    if envelope:
        ideal = envelope.get("ideal", {})
        limits = ", ".join(f"|{k}{f' - {ideal[k]:g}' if ideal.get(k) else ''}| <= {v:.4g}"
                           for k, v in envelope["limits"].items())
        inside = envelope["success_rate_inside"]
        lines.append(f"envelope (success >= {envelope['success_threshold']:.0%} in every "
                     f"severity bin up to {envelope['severity']:.3g} of the drawn ranges): "
                     f"{limits}; {envelope['cases_inside']} cases inside, success "
                     f"{'-' if inside is None else f'{inside:.1%}'}"
                     + ("" if envelope["edge_found"] else
                        " (no edge inside the drawn ranges: widen them)"))
    return "\n".join(lines)


def study_parameter_plot(summary: Mapping[str, Any], path: Path) -> None:
    """Success rate and median RMS e_w (completed cases) against each varied parameter
    (``cosim.files.plots.parameters_plot``)."""
    from cosim.files.plots import parameters_plot

    parameters_plot(summary, path)

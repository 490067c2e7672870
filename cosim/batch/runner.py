"""Run a scenario, one case or a whole sweep, and write its results folder.

A scenario without a ``[sweep]`` is one case, written directly into ``out_dir``. A sweep writes
one sub-folder per case, named after its values (``controller.speed=0.015``), plus
``table.csv`` (one row per case) and ``summary.json`` (the scenario and every case's metrics).
Sweep cases run in parallel in worker processes; the outputs list them in the scenario's grid
order whatever order they finish in. A case that raises is recorded with status ``error`` and
its message, and the other cases go on.

Per case folder:

``timeseries.csv``  the master's series, one row per step (SI units, ``time`` in s)
``frames.csv``      one row per camera frame: time, errors, speed, true spot, controller values
``summary.json``    ``scenario``, ``seed``, ``status``, ``events``, ``metrics``,
                    ``metrics_converged``, ``environment`` (written last)
``*.png``           ``paths``, ``errors``, ``speed``, ``path3d``
``animation.gif``   the run in both images (paper Figs. 7, 11); one case only, unless asked

Every file is written complete or not at all, and only after its case has finished. This module
imports matplotlib only when it writes plots.
"""

from __future__ import annotations

import contextlib
import csv
import functools
import io
import json
import math
import multiprocessing
import os
import re
import sys
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

from cosim.files.results import environment_info, write_atomic, write_csv, write_frames, write_json
from cosim.run.case import run_case
from cosim.run.closed_loop import RunResult
from cosim.run.metrics import METRIC_KEYS
from cosim.run.scenario import Scenario, list_scenarios, load_scenario
from fmu.build import build_fmus

__all__ = ["STATISTICS", "case_name", "case_summary", "describe_scenarios", "format_metrics",
           "run_jobs", "run_scenario", "write_case", "write_sweep_table"]

STATISTICS = ("rms", "mean", "std", "max")
ERROR = "error"                  # status of a case that raised
_IN_FLIGHT = 4                   # jobs in flight per worker
_WORKER_TIMEOUT = 60.0           # s to wait for a Dask cluster's first worker
_NAME_CHARS = re.compile(r"[^A-Za-z0-9._=,+-]")
_MAX_NAME = 120
Job = tuple[dict[str, Any], Scenario, dict[str, Path], Path]   # values, case, FMUs, folder
_ROWS = (("e_L_px", "e_L (px)"), ("e_R_px", "e_R (px)"), ("e_L_mm", "e_L (mm)"),
         ("e_R_mm", "e_R (mm)"), ("e_w_mm", "e_w (mm)"), ("speed_mm_s", "speed (mm/s)"))


# ---- entry point ----

def run_scenario(scenario: Scenario, out_dir: Path, fmu_dir: Path | None = None,
                 workers: int | None = None, progress: bool = True,
                 animation: bool | None = None) -> dict[str, Any]:
    """Run every case of ``scenario`` in closed loop and write the results folder.

    Parameters
    ----------
    scenario : Scenario
        A validated scenario (``load_scenario``); with a ``[sweep]``, one case per combination.
    out_dir : Path
        Results folder: the case's files, or for a sweep one sub-folder per case plus
        ``table.csv`` and ``summary.json``.
    fmu_dir : Path, optional
        Where the plant FMUs are built (once, before any case runs; default ``build/fmu``).
    workers : int, optional
        Worker processes for a sweep (default ``os.cpu_count()``; 1 runs the cases here).
    progress : bool
        Show a progress bar on stderr: simulated time for one case, cases for a sweep.
    animation : bool, optional
        Also write each case's ``animation.gif`` (about a second each); default for one case
        yes, for a sweep no.

    Returns
    -------
    dict
        The summary written to ``summary.json``: for one case its status and metrics, for a
        sweep ``cases``, a list of the cases' values, folders, statuses and metrics in grid
        order.

    Raises
    ------
    ScenarioError, BuildError, FmuCallError
        For a single case, whatever stopped it; a sweep records its cases' errors instead.
    ValueError
        ``workers`` < 1.

    Examples
    --------
    >>> summary = run_scenario(load_scenario("paper-static-helix"), Path("results/helix"))
    >>> print(format_metrics(summary))  # doctest: +SKIP
    """
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    out_dir = Path(out_dir)
    fmu_paths = build_fmus(fmu_dir)
    if not scenario.data["sweep"]:
        with _time_bar(scenario, progress) as report:
            result = run_case(scenario, fmu_paths, progress=report)
        return write_case(result, scenario, out_dir, animation=animation is not False)
    return _run_sweep(scenario, fmu_paths, out_dir, workers, progress, bool(animation))


@contextlib.contextmanager
def _time_bar(scenario: Scenario, enabled: bool) -> Iterator[Callable[[float], None] | None]:
    """A progress bar over simulated time; yields the callback for ``run_closed_loop``."""
    if not enabled:
        yield None
        return
    from tqdm import tqdm

    duration = scenario["scenario"]["duration"]
    with tqdm(total=duration, desc=scenario.name, file=sys.stderr, unit="s",
              bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} s simulated "
                         "[{elapsed}<{remaining}]") as bar:
        def report(time: float) -> None:
            bar.update(min(time, duration) - bar.n)

        yield report


# ---- one case ----

def _scenario_record(scenario: Scenario) -> dict[str, Any]:
    return {"name": scenario.name, "source": str(scenario.source) if scenario.source else None,
            "data": scenario.data}


def case_summary(result: RunResult, scenario: Scenario) -> dict[str, Any]:
    """The summary of a finished run (the content of its ``summary.json``)."""
    return {"scenario": _scenario_record(scenario), "seed": scenario["scenario"]["seed"],
            "controller": scenario["controller"]["name"],
            "status": result.status, "reason": result.reason, "coverage": result.coverage,
            "events": dict(result.events),
            "metrics": _metric_table(result.metrics),
            "metrics_converged": _metric_table(result.metrics_converged),
            **({"loop_timing": result.loop_timing} if result.loop_timing else {}),
            **({"message": result.message} if result.message else {}),  # HIL: why it ended
            "environment": environment_info()}


def _metric_table(metrics: Mapping[str, Mapping[str, float]] | None) -> dict[str, dict]:
    """Exactly ``METRIC_KEYS`` x ``STATISTICS`` as floats (NaN where unknown)."""
    metrics = metrics or {}
    return {key: {stat: float(metrics.get(key, {}).get(stat, math.nan)) for stat in STATISTICS}
            for key in METRIC_KEYS}


def write_case(result: RunResult, scenario: Scenario, out_dir: Path, *,
               animation: bool = False) -> dict[str, Any]:
    """Write a finished run's CSVs, plots (with ``animation``, the animation too) and (last)
    ``summary.json``; return the summary."""
    from cosim.files.plots import closed_loop_plots

    out_dir = Path(out_dir)
    summary = case_summary(result, scenario)
    write_csv(out_dir / "timeseries.csv", result.series)
    write_frames(out_dir / "frames.csv", result.frames)
    closed_loop_plots(result, out_dir, scenario=scenario, animation=animation)
    _write_summary(out_dir / "summary.json", summary)
    return summary


def _write_summary(path: Path, summary: Mapping[str, Any]) -> None:
    """``write_json`` with NaN (and inf) written as null, so that strict JSON readers accept
    it."""
    write_json(path, _nan_to_none(summary))


def _nan_to_none(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: _nan_to_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_nan_to_none(v) for v in value]
    return value


# ---- sweeps ----

def _format_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list | dict):
        return json.dumps(value, separators=(",", ":"))
    return str(value)


def case_name(values: Mapping[str, Any]) -> str:
    """A folder name from a case's swept values: ``controller.alpha1=0.1,controller.alpha2=0.3``.

    Characters other than letters, digits and ``._=,+-`` become ``_``.
    """
    name = ",".join(f"{key}={_format_value(v)}" for key, v in values.items()) or "case"
    return _NAME_CHARS.sub("_", name)[:_MAX_NAME]


def _case_names(cases: Sequence[Mapping[str, Any]]) -> list[str]:
    """Unique folder names, in case order (a repeated name gets ``~2``, ``~3``, ...)."""
    names, seen = [], {}
    for values in cases:
        name = case_name(values)
        seen[name] = seen.get(name, 0) + 1
        names.append(name if seen[name] == 1 else f"{name}~{seen[name]}")
    return names


def _run_case(values: dict[str, Any], scenario: Scenario, fmu_paths: dict[str, Path],
              case_dir: Path, animation: bool = False) -> dict[str, Any]:
    """One sweep case, in a worker process: run, write its folder, return its record."""
    try:
        summary = write_case(run_case(scenario, fmu_paths), scenario, case_dir,
                             animation=animation)
    except Exception as error:  # recorded, so that the sweep goes on
        summary = {"scenario": _scenario_record(scenario), "seed": scenario["scenario"]["seed"],
                   "status": ERROR, "message": f"{type(error).__name__}: {error}",
                   "traceback": traceback.format_exc(), "events": {},
                   "metrics": _metric_table(None), "metrics_converged": _metric_table(None),
                   "environment": environment_info()}
        _write_summary(case_dir / "summary.json", summary)
    return _case_record(values, case_dir.name, summary)


def _case_record(values: dict[str, Any], folder: str, summary: Mapping[str, Any]) -> dict:
    record = {"values": values, "folder": folder, "status": summary["status"],
              "coverage": summary.get("coverage", math.nan), "reason": summary.get("reason", "")}
    if "message" in summary:
        record["message"] = summary["message"]
    return {**record, **{k: summary[k] for k in ("seed", "events", "metrics",
                                                 "metrics_converged")}}


def _lost_record(job: Job, message: str) -> dict[str, Any]:
    """The record of a case whose worker never returned (it died, or its job did not pickle)."""
    values, scenario, _, case_dir = job
    summary = {"status": ERROR, "message": message,
               "seed": scenario["scenario"]["seed"], "events": {},
               "metrics": _metric_table(None), "metrics_converged": _metric_table(None)}
    return _case_record(values, case_dir.name, summary)


def _run_sweep(scenario: Scenario, fmu_paths: dict[str, Path], out_dir: Path,
               workers: int | None, progress: bool, animation: bool = False) -> dict[str, Any]:
    cases = scenario.cases()
    names = _case_names([values for values, _ in cases])
    jobs = [(values, case, fmu_paths, out_dir / name)
            for (values, case), name in zip(cases, names, strict=True)]
    workers = min(workers or os.cpu_count() or 1, len(jobs))
    if scenario["hardware"]["mirror"] != "fmu":
        workers = 1  # one mirror: hardware-in-the-loop cases run one after the other
    run = functools.partial(_run_case, animation=True) if animation else _run_case
    records = _execute(jobs, workers, progress, scenario.name, run)
    summary = {"scenario": _scenario_record(scenario), "sweep": dict(scenario.data["sweep"]),
               "cases": records, "environment": environment_info()}
    write_sweep_table(out_dir / "table.csv", summary)
    from cosim.files.plots import sweep_plots

    sweep_plots(summary, out_dir)
    _write_summary(out_dir / "summary.json", summary)
    return summary


def _execute(jobs: list[Job], workers: int, progress: bool, name: str,
             run: Callable[..., dict] = _run_case) -> list[dict]:
    """Every job's record (``run(*job)``), in job order (``run_jobs`` with a list)."""
    from tqdm import tqdm

    records: list[dict | None] = [None] * len(jobs)
    with tqdm(total=len(jobs), desc=name, unit="case", file=sys.stderr,
              disable=not progress) as bar:
        def done(index: int, record: dict) -> None:
            records[index] = record
            bar.set_postfix_str(f"{record['folder']}: {record['status']}")
            bar.update()

        run_jobs(run, jobs, range(len(jobs)), done,
                 lambda index, message: _lost_record(jobs[index], message), workers=workers)
    return records


def run_jobs(run: Callable[..., dict], jobs: Sequence[tuple], indices: Sequence[int],
             done: Callable[[int, dict], None], lost: Callable[[int, str], dict], *,
             workers: int = 1, cluster: str | None = None) -> None:
    """Run ``run(*jobs[i])`` for each ``i`` in ``indices`` and call ``done(i, record)`` as each
    finishes (in any order): here (``workers`` = 1), in a spawn process pool, or on the Dask
    distributed cluster at ``cluster`` (``tcp://HOST:PORT``).

    The one executor of sweeps and studies. At most a few jobs per worker are in flight, so
    that memory stays flat whatever the number of jobs. A job whose worker dies or that cannot
    be sent gets ``done(i, lost(i, message))``; in a process pool the jobs of a dead worker are
    retried one at a time, so that only the job that kills its worker is lost.
    """
    indices = list(indices)
    if cluster is not None:
        _run_dask(run, jobs, indices, done, lost, cluster)
        return
    if workers == 1:
        for index in indices:
            done(index, run(*jobs[index]))
        return
    while indices:
        broken, indices = _run_pool(run, jobs, indices, workers, done, lost)
        for index in broken:  # alone in a fresh pool: a crash now is this case's own
            errors, _ = _run_pool(run, jobs, [index], 1, done, lost)
            for error in errors.values():
                done(index, lost(index, f"worker process died: {error}"))


def _run_pool(run: Callable[..., dict], jobs: Sequence[tuple], indices: Sequence[int],
              workers: int, done: Callable[[int, dict], None],
              lost: Callable[[int, str], dict]) -> tuple[dict[int, BaseException], list[int]]:
    """Run ``jobs[indices]`` in a process pool; returns the jobs lost to a broken pool and
    those never submitted because it broke."""
    context = multiprocessing.get_context("spawn")  # fresh interpreters: no forked FMU state
    broken: dict[int, BaseException] = {}
    pending = iter(indices)
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures: dict[Future, int] = {}

        def fill() -> None:
            while len(futures) < _IN_FLIGHT * workers and not broken:
                index = next(pending, None)
                if index is None:
                    return
                try:
                    futures[pool.submit(run, *jobs[index])] = index
                except BrokenProcessPool as error:
                    broken[index] = error

        fill()
        while futures:
            finished, _ = wait(futures, return_when=FIRST_COMPLETED)
            for future in finished:
                index = futures.pop(future)
                try:
                    done(index, future.result())
                except BrokenProcessPool as error:
                    broken[index] = error
                except Exception as error:  # e.g. the job could not be sent to the worker
                    done(index, lost(index, f"{type(error).__name__}: {error}"))
            fill()
    return dict(sorted(broken.items())), list(pending)


def _run_dask(run: Callable[..., dict], jobs: Sequence[tuple], indices: Sequence[int],
              done: Callable[[int, dict], None], lost: Callable[[int, str], dict],
              address: str) -> None:
    """``run_jobs`` on an existing Dask distributed cluster."""
    from distributed import Client, as_completed

    with Client(address) as client:
        client.wait_for_workers(1, timeout=_WORKER_TIMEOUT)
        pending = iter(indices)
        futures: dict[str, int] = {}

        def top_up(queue: as_completed) -> None:
            """Keep a few jobs per worker in flight (workers may join or leave meanwhile)."""
            while len(futures) < _IN_FLIGHT * max(len(client.nthreads()), 1):
                index = next(pending, None)
                if index is None:
                    return
                future = client.submit(run, *jobs[index], pure=False)
                futures[future.key] = index
                queue.add(future)

        queue = as_completed()
        top_up(queue)
        for future in queue:
            index = futures.pop(future.key)
            try:
                done(index, future.result())
            except Exception as error:  # KilledWorker, or the job did not pickle
                done(index, lost(index, f"{type(error).__name__}: {error}"))
            future.release()
            top_up(queue)


def _table_columns(sweep_keys: Sequence[str]) -> list[str]:
    stats = [f"{key}_{stat}" for key in METRIC_KEYS for stat in STATISTICS]
    return [*sweep_keys, "status", *stats, *(f"{s}_converged" for s in stats), "folder",
            "message"]


def write_sweep_table(path: Path, summary: Mapping[str, Any]) -> None:
    """``table.csv``: per case the swept values, status, then every metric's rms, mean, std,
    max over the whole run (``e_w_mm_rms``) and after convergence (``e_w_mm_rms_converged``)."""
    keys = list(summary["sweep"])
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(_table_columns(keys))
    for case in summary["cases"]:
        stats = [case[table][key][stat] for table in ("metrics", "metrics_converged")
                 for key in METRIC_KEYS for stat in STATISTICS]
        writer.writerow([*(_format_value(case["values"][k]) for k in keys), case["status"],
                         *(repr(float(v)) for v in stats), case["folder"],
                         case.get("message", "")])
    write_atomic(Path(path), text.getvalue().encode())


# ---- reports ----

def format_metrics(summary: Mapping[str, Any]) -> str:
    """A readable table of a ``run_scenario`` summary.

    One case: rows e_L, e_R (px, mm), e_w (mm), speed (mm/s); columns RMS, mean, std, max over
    the whole run and after convergence; then the status and the event counts. A sweep: one
    line per case with its values, status, and (after convergence) RMS e_w, RMS e_L and the
    mean speed.
    """
    if "cases" in summary:
        return _format_sweep(summary)
    settle = summary["scenario"]["data"]["scenario"]["settle_time"]
    header = f"{'':<14}{'whole run':^40}  {f'after convergence (t >= {settle:g} s)':^40}"
    columns = "".join(f"{c:>10}" for c in ("RMS", "mean", "std", "max"))
    lines = [f"{summary['scenario']['name']}: {summary['status']} "
             f"({summary.get('controller', '?')} controller, seed {summary['seed']})",
             f"  {summary.get('reason', '')}", header, f"{'':<14}{columns}  {columns}"]
    for key, label in _ROWS:
        cells = [_cell(summary[t][key][s]) for t in ("metrics", "metrics_converged")
                 for s in STATISTICS]
        lines.append(f"{label:<14}{''.join(cells[:4])}  {''.join(cells[4:])}")
    events = summary["events"]
    lines.append("events: " + (", ".join(f"{k} {v}" for k, v in sorted(events.items()))
                               or "none"))
    if "message" in summary:
        lines.append(f"error: {summary['message']}")
    return "\n".join(line.rstrip() for line in lines)


def _cell(value: float | None, width: int = 10) -> str:
    if value is None or not math.isfinite(value):
        return f"{'-':>{width}}"
    return f"{value:>{width}.4g}"


def _format_sweep(summary: Mapping[str, Any]) -> str:
    keys = list(summary["sweep"])
    widths = [max(len(k), *(len(_format_value(c["values"][k])) for c in summary["cases"]))
              for k in keys]
    head = "  ".join(f"{k:<{w}}" for k, w in zip(keys, widths, strict=True))
    lines = [f"{summary['scenario']['name']}: {len(summary['cases'])} cases "
             "(RMS and mean after convergence)",
             f"{head}  {'status':<11}{'coverage':>9}{'e_w (mm)':>10}{'e_L (px)':>10}"
             f"{'v (mm/s)':>10}"]
    for case in summary["cases"]:
        values = "  ".join(f"{_format_value(case['values'][k]):<{w}}"
                           for k, w in zip(keys, widths, strict=True))
        converged = case["metrics_converged"]
        coverage = case.get("coverage", math.nan)
        shown = f"{coverage:.1%}" if coverage == coverage else "—"
        line = (f"{values}  {case['status']:<11}{shown:>9}{_cell(converged['e_w_mm']['rms'])}"
                f"{_cell(converged['e_L_px']['rms'])}{_cell(converged['speed_mm_s']['mean'])}")
        if "message" in case:
            line += "  " + " ".join(case["message"].split())
        lines.append(line)
    return "\n".join(lines)


def describe_scenarios() -> dict[str, str]:
    """The shipped scenarios' names and one-line descriptions (from ``[scenario]``)."""
    out = {}
    for name, path in list_scenarios().items():
        try:
            out[name] = load_scenario(path)["scenario"]["description"] or "(no description)"
        except ValueError as error:
            out[name] = f"(cannot be loaded: {error})"
    return out

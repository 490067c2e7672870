"""What a study's records say: statuses and success rate, success rate and RMS e_w per varied
parameter, the envelope of the drawn errors inside which the law converges, and for the
paper's gain grid its Table I beside ours. Computation only: ``summarise`` returns the content
of ``summary.json``.

A case *succeeds* when its status is ``completed``. The envelope (``envelope``): the cases
ordered by *severity*, the largest |draw - ideal| relative to its range; cut into
``analysis.bins`` bins of equal count; the envelope ends at the upper edge of the last bin,
counting from zero error, before the first bin whose success rate is under
``analysis.success_threshold``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from cosim.batch.cases import case_at, column
from cosim.batch.definition import Study
from cosim.files.case_files import COMPLETED, ERROR
from cosim.files.paper_tables import read_paper_table
from cosim.files.results import environment_info

__all__ = ["gain_grid", "number", "rms_e_w", "summarise"]

GAIN_KEYS = ["controller.alpha1", "controller.alpha2"]


def summarise(study: Study, records: list[dict]) -> dict[str, Any]:
    """The content of ``summary.json``: ``study``, ``description``, ``cases`` (the study's
    count), ``finished``, ``statuses`` (count per status), ``errors`` (cases that raised),
    ``success_rate``, ``case_seconds_mean`` (s), ``by_parameter``, ``envelope`` (with random
    draws), ``table1`` (for the gain grid) and ``environment``."""
    statuses: dict[str, int] = {}
    for record in records:
        statuses[record["status"]] = statuses.get(record["status"], 0) + 1
    return {"study": study.name, "description": study.description,
            "cases": study.case_count, "finished": len(records), "statuses": statuses,
            "errors": statuses.get(ERROR, 0),
            "success_rate": statuses.get(COMPLETED, 0) / len(records) if records else None,
            "case_seconds_mean": _mean([r.get("seconds") for r in records]),
            "by_parameter": _by_parameter(study, records) if records else {},
            "envelope": _envelope(study, records) if study.random and records else None,
            "table1": _paper_table1(study, records), "environment": environment_info()}


def _mean(values: list) -> float | None:
    values = [v for v in values if v is not None]
    return sum(values) / len(values) if values else None


def rms_e_w(record: Mapping[str, Any]) -> float:
    """A record's RMS e_w after convergence (mm), NaN where not known."""
    table = record.get("metrics_converged", {}).get("e_w_mm")
    value = table.get("rms") if table else None
    return math.nan if value is None else float(value)


def number(value: Any) -> float:
    """A sampled value as a float (NaN for one that is not a number)."""
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) \
        else math.nan


def _by_parameter(study: Study, records: list[dict]) -> dict[str, list[dict]]:
    """Per varied parameter: its bins (grid values, or equal-width bins of the draws) with
    the case count, the success rate and the median RMS e_w of the completed cases."""
    out = {}
    for key in case_at(study, 0)["sampled"]:
        values = np.array([number(r["sampled"][key]) for r in records], float)
        ok = np.array([r["status"] == COMPLETED for r in records])
        rms = np.array([rms_e_w(r) for r in records])
        if key in study.grid:
            groups = [(v, v, _matches(records, key, v)) for v in study.grid[key]]
        else:
            edges = np.linspace(np.nanmin(values), np.nanmax(values), study.analysis["bins"] + 1)
            index = np.clip(np.digitize(values, edges[1:-1]), 0, len(edges) - 2)
            groups = [(edges[b], edges[b + 1], index == b) for b in range(len(edges) - 1)]
        out[key] = [_bin(low, high, mask, ok, rms) for low, high, mask in groups]
    return out


def _matches(records: list[dict], key: str, value: Any) -> np.ndarray:
    """The records whose grid value ``key`` is ``value`` (numbers, strings, lists alike)."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        return np.array([number(r["sampled"][key]) == float(value) for r in records])
    return np.array([r["sampled"][key] == value for r in records])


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
    return max(abs(number(record["sampled"][column(key, spec)]) - spec.get("ideal", 0.0))
               / _scale(spec)
               for key, spec in study.random.items())


def _envelope(study: Study, records: list[dict]) -> dict[str, Any]:
    """The calibration-error envelope: the largest box around zero error, a fraction
    ``severity`` of each drawn range, inside which the law converges.

    ``edge_found`` is false if no severity bin fails (the law converges in the whole drawn
    box); ``limits`` is the box per drawn parameter (|value - ideal| up to this),
    ``success_rate_inside`` the rate of the cases inside it.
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
            "limits": {column(k, spec): edge * _scale(spec) for k, spec in study.random.items()},
            "ideal": {column(k, spec): spec["ideal"] for k, spec in study.random.items()},
            "cases_inside": len(inside), "success_rate_inside": rate, "bins": table}


def gain_grid(study: Study) -> bool:
    """Whether the study is the paper's Table I: ``controller.alpha1`` x ``controller.alpha2``,
    one draw."""
    return list(study.grid) == GAIN_KEYS and study.draws == 1


def _paper_table1(study: Study, records: list[dict]) -> dict[str, Any] | None:
    """For the gain grid, the paper's Table I beside ours."""
    if not gain_grid(study):
        return None
    paper = {(float(r["alpha1"]), float(r["alpha2"])): (float(r["rms_mm"]) if r["rms_mm"]
                                                       else None)
             for r in read_paper_table("table1_gains.csv")}
    cells = []
    for record in records:
        a1, a2 = (record["sampled"][k] for k in study.grid)
        ours = rms_e_w(record)
        cells.append({"alpha1": a1, "alpha2": a2, "paper_rms_e_w_mm": paper.get((a1, a2)),
                      "ours_rms_e_w_mm": ours if math.isfinite(ours) else None,
                      "ours_status": record["status"]})
    return {"cells": cells}

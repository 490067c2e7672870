"""What ``lasersteer run`` and ``lasersteer study`` print: one case's metrics, a table of a
batch's cases, a study's digest. Text only; values are written as ``cosim.batch.cases``
``format_value`` writes them, numbers that are not known as ``-``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from cosim.batch.analysis import number
from cosim.batch.cases import format_value
from cosim.files.case_files import ERROR, STATISTICS

__all__ = ["format_cases", "format_errors", "format_metrics", "format_study"]

_ROWS = (("e_L_px", "e_L (px)"), ("e_R_px", "e_R (px)"), ("e_L_mm", "e_L (mm)"),
         ("e_R_mm", "e_R (mm)"), ("e_w_mm", "e_w (mm)"), ("speed_mm_s", "speed (mm/s)"))


def _cell(value: float | None, width: int = 10) -> str:
    if value is None or not math.isfinite(value):
        return f"{'-':>{width}}"
    return f"{value:>{width}.4g}"


def format_metrics(summary: Mapping[str, Any]) -> str:
    """A readable table of one case's summary (``summary.json``).

    Rows e_L, e_R (px, mm), e_w (mm), speed (mm/s); columns RMS, mean, std, max over the whole
    run and after convergence; then the status and the event counts.
    """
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


def _converged(record: Mapping[str, Any], key: str, stat: str) -> float | None:
    table = record.get("metrics_converged", {}).get(key)
    return table.get(stat) if table else None


def format_cases(name: str, records: Sequence[Mapping[str, Any]], keys: Sequence[str]) -> str:
    """One line per case: its values of ``keys``, status, coverage, and after convergence RMS
    e_w (mm), RMS e_L (px), mean speed (mm/s); a case that raised ends with its message."""
    widths = [max(len(k), *(len(format_value(r["sampled"].get(k))) for r in records))
              for k in keys]
    head = "  ".join(f"{k:<{w}}" for k, w in zip(keys, widths, strict=True))
    lines = [f"{name}: {len(records)} cases (RMS and mean after convergence)",
             f"{head}  {'status':<11}{'coverage':>9}{'e_w (mm)':>10}{'e_L (px)':>10}"
             f"{'v (mm/s)':>10}"]
    for record in records:
        values = "  ".join(f"{format_value(record['sampled'].get(k)):<{w}}"
                           for k, w in zip(keys, widths, strict=True))
        coverage = record.get("coverage")
        shown = "—" if coverage is None else f"{coverage:.1%}"
        line = (f"{values}  {record['status']:<11}{shown:>9}"
                f"{_cell(_converged(record, 'e_w_mm', 'rms'))}"
                f"{_cell(_converged(record, 'e_L_px', 'rms'))}"
                f"{_cell(_converged(record, 'speed_mm_s', 'mean'))}")
        if "message" in record:
            line += "  " + " ".join(record["message"].split())
        lines.append(line)
    return "\n".join(line.rstrip() for line in lines)


def format_study(summary: Mapping[str, Any]) -> str:
    """A readable digest of a study's ``summary.json``: counts, statuses, per-parameter
    success rate and median RMS e_w, the envelope."""
    rate = summary["success_rate"]
    lines = [f"{summary['study']}: {summary['finished']} of {summary['cases']} cases, "
             + ", ".join(f"{k} {v}" for k, v in sorted(summary["statuses"].items()))
             + (f"; success rate {rate:.1%}" if rate is not None else "")]
    for key, bins in summary["by_parameter"].items():
        lines.append(f"  {key}:")
        for b in bins:
            where = (format_value(b["low"]) if b["low"] == b["high"]
                     else f"{number(b['low']):.4g} .. {number(b['high']):.4g}")
            success = "-" if b["success_rate"] is None else f"{b['success_rate']:.0%}"
            rms = "-" if b["rms_e_w_mm_median"] is None else f"{b['rms_e_w_mm_median']:.4f}"
            lines.append(f"    {where:<22} {b['cases']:>5} cases  success {success:>4}  "
                         f"median RMS e_w {rms} mm")
    if summary.get("envelope"):
        lines.append(_format_envelope(summary["envelope"]))
    return "\n".join(lines)


def _format_envelope(envelope: Mapping[str, Any]) -> str:
    ideal = envelope.get("ideal", {})
    limits = ", ".join(f"|{k}{f' - {ideal[k]:g}' if ideal.get(k) else ''}| <= {v:.4g}"
                       for k, v in envelope["limits"].items())
    inside = envelope["success_rate_inside"]
    return (f"envelope (success >= {envelope['success_threshold']:.0%} in every severity bin "
            f"up to {envelope['severity']:.3g} of the drawn ranges): {limits}; "
            f"{envelope['cases_inside']} cases inside, success "
            f"{'-' if inside is None else f'{inside:.1%}'}"
            + ("" if envelope["edge_found"] else
               " (no edge inside the drawn ranges: widen them)"))


def format_errors(records: Sequence[Mapping[str, Any]]) -> str | None:
    """One line on the cases that raised (None if none did): how many (every case, or k of
    n), which, and the first one's message."""
    failed = [r for r in records if r["status"] == ERROR]
    if not failed:
        return None
    names = ", ".join(r.get("folder") or f"#{r['index']}" for r in failed[:10])
    more = f" and {len(failed) - 10} more" if len(failed) > 10 else ""
    if len(failed) == len(records):
        what, rest = f"every case raised ({len(failed)} of {len(records)})", ""
    else:
        what = f"{len(failed)} of {len(records)} cases raised"
        rest = "; the other cases ran and are written"
    first = " ".join(failed[0].get("message", "").split())
    return f"{what}: {names}{more}; first: {first} (see cases.csv{rest})"

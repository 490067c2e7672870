"""The paper's tables, as CSV files in ``docs/paper-tables/`` (the anchor of the report and of
the gain-grid analysis)."""

from __future__ import annotations

import csv

from fmu.build import REPO_ROOT

__all__ = ["PAPER_TABLES", "read_paper_table"]

PAPER_TABLES = REPO_ROOT / "docs" / "paper-tables"


def read_paper_table(name: str) -> list[dict[str, str]]:
    """Rows of a paper table CSV (``table1_gains.csv``; comment lines start with '#')."""
    with open(PAPER_TABLES / name, newline="") as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))

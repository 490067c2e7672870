"""The resumable log of a study's finished cases, ``DIR/cases.jsonl``, and ``DIR/study.json``.

Each finished case is appended to the log as one JSON line and fsynced before the next, so
that a study killed at any moment keeps every case it finished; a line torn by the kill is
ignored when reading (and that case runs again). ``study.json`` records the study the folder
belongs to: a rerun into the same folder must be the same study, and then it skips the cases
already logged.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, TextIO

from cosim.batch.definition import Study, StudyError
from cosim.files.results import write_json

__all__ = ["LOG", "STUDY_RECORD", "CaseLog", "claim_folder", "forget", "logged_indices",
           "read_cases"]

LOG, STUDY_RECORD = "cases.jsonl", "study.json"


def claim_folder(study: Study, out_dir: Path) -> None:
    """Write ``study.json``, or check that the one there is this study's.

    Raises
    ------
    StudyError
        ``out_dir`` holds the results of a different study.
    """
    path = Path(out_dir) / STUDY_RECORD
    record = json.loads(json.dumps(study.record()))
    if path.is_file():
        previous = json.loads(path.read_text())
        if previous != record:
            raise StudyError(f"{out_dir} holds the results of a different study "
                             f"({previous.get('name')!r} or other settings); choose another "
                             f"--out or delete it")
        return
    write_json(path, record)


def forget(out_dir: Path) -> None:
    """Drop the log and ``study.json`` of an earlier run (to start the study over)."""
    for name in (LOG, STUDY_RECORD):
        with contextlib.suppress(FileNotFoundError):
            (Path(out_dir) / name).unlink()


def _read_log(path: Path) -> Iterator[dict[str, Any]]:
    if not path.is_file():
        return
    with open(path) as f:
        for line in f:
            try:
                yield json.loads(line)
            except json.JSONDecodeError:  # a line torn by a kill
                continue


def logged_indices(out_dir: Path) -> set[int]:
    """The cases already in the log."""
    return {record["index"] for record in _read_log(Path(out_dir) / LOG)}


def read_cases(out_dir: Path) -> list[dict[str, Any]]:
    """The log's records in case order, one per case (the first if one was logged twice)."""
    records: dict[int, dict] = {}
    for record in _read_log(Path(out_dir) / LOG):
        records.setdefault(record["index"], record)
    return [records[i] for i in sorted(records)]


class CaseLog:
    """Appends records to ``DIR/cases.jsonl``, each flushed and fsynced as it is written.

    Use as a context manager; a line torn by an earlier kill is first ended with a newline,
    so that it stays on its own (ignored) line.
    """

    def __init__(self, out_dir: Path):
        self.path = Path(out_dir) / LOG
        self._file: TextIO | None = None

    def __enter__(self) -> CaseLog:
        _end_torn_line(self.path)
        self._file = open(self.path, "a")  # noqa: SIM115 (closed in __exit__)
        return self

    def __exit__(self, *_: object) -> None:
        if self._file is not None:
            self._file.close()

    def append(self, record: Mapping[str, Any]) -> None:
        """One record as one strict-JSON line, on disk when this returns."""
        assert self._file is not None, "CaseLog.append outside its with block"
        self._file.write(json.dumps(record, allow_nan=False) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())


def _end_torn_line(path: Path) -> None:
    if path.is_file() and path.stat().st_size:
        with open(path, "rb+") as f:
            f.seek(-1, os.SEEK_END)
            if f.read(1) != b"\n":
                f.write(b"\n")

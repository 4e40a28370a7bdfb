"""The results store: one JSON line per finished task in `<campaign>/results.jsonl`.

Each row is appended and fsync'ed as its task finishes, so a crash or a Ctrl-C loses at most the
tasks that were running. A line cut short by a crash is ignored on reading (and reported), and if
a task id appears twice the later row wins, so re-running never duplicates a task.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

RESULTS = "results.jsonl"


class ResultsStore:
    def __init__(self, directory: Path):
        self.path = Path(directory) / RESULTS
        self.damaged_lines = 0

    def rows(self) -> list[dict]:
        """Every stored row, one per task id (the last written), in first-written order."""
        if not self.path.is_file():
            return []
        by_id: dict[str, dict] = {}
        self.damaged_lines = 0
        for line in self.path.read_text().splitlines():
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                self.damaged_lines += 1
                continue
            if isinstance(row, dict) and "task_id" in row:
                by_id[row["task_id"]] = row
            else:
                self.damaged_lines += 1
        return list(by_id.values())

    def finished(self) -> set[str]:
        return {row["task_id"] for row in self.rows()}

    def append(self, row: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        needs_newline = False
        if self.path.is_file() and self.path.stat().st_size > 0:
            with self.path.open("rb") as existing:
                existing.seek(-1, os.SEEK_END)
                needs_newline = existing.read(1) != b"\n"
        with self.path.open("a") as handle:
            if needs_newline:  # a line cut short by a crash: start a fresh one
                handle.write("\n")
            handle.write(json.dumps(row, default=float, allow_nan=True) + "\n")
            handle.flush()
            os.fsync(handle.fileno())

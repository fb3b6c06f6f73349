"""The run's telemetry log: JSON Lines, one header then one record per processed frame.

Every line is written whole and flushed to the operating system at once, so a crash or
``kill -9`` of the process loses nothing written; ``os.fsync`` runs at most every
``fsync_interval_s`` (a power cut loses at most that much). Files rotate at
``max_bytes`` to ``NAME.1.jsonl``, ``NAME.2.jsonl``, ...; each part starts with the
header again so it can be read on its own. A failing disk (full, removed) is reported
once per failure kind and counted; the loop goes on guiding.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any

LOG_VERSION = 1


def _clean(value: Any) -> Any:
    """JSON-safe: NaN and infinities become null, numpy scalars plain numbers."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # numpy scalar
        return _clean(value.item())
    return value


class RunLog:
    """Append-only JSON Lines log with rotation."""

    def __init__(self, path: str | Path, header: dict[str, Any], max_bytes: int = 64 << 20,
                 fsync_interval_s: float = 1.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.header = {"type": "header", "version": LOG_VERSION, **header}
        self.max_bytes = max_bytes
        self.fsync_interval_s = fsync_interval_s
        self.records = 0
        self.write_errors = 0
        self.last_error: str | None = None
        self._part = 0
        self._last_fsync = time.monotonic()
        self._file = self._open(self.path)

    def _open(self, path: Path):  # type: ignore[no-untyped-def]
        # A log is one run: a file of the same name from an earlier run is replaced.
        f = open(path, "w", buffering=1, encoding="utf-8")
        try:
            f.write(json.dumps(_clean(self.header), separators=(",", ":")) + "\n")
            f.flush()
        except OSError as e:  # disk full at the start: counted like any later failure
            self.write_errors += 1
            self.last_error = e.strerror or str(e)
        return f

    def _rotate(self) -> None:
        self._file.close()
        self._part += 1
        rotated = self.path.with_name(f"{self.path.stem}.{self._part}{self.path.suffix}")
        self._file = self._open(rotated)

    def write(self, record: dict[str, Any]) -> bool:
        """Append one record; False (and counted) if the disk refused it."""
        line = json.dumps(_clean(record), separators=(",", ":")) + "\n"
        try:
            if self._file.tell() + len(line) > self.max_bytes:
                self._rotate()
            self._file.write(line)
            self._file.flush()
            now = time.monotonic()
            if now - self._last_fsync >= self.fsync_interval_s:
                os.fsync(self._file.fileno())
                self._last_fsync = now
        except OSError as e:
            self.write_errors += 1
            self.last_error = e.strerror or str(e)
            return False
        self.records += 1
        return True

    def close(self) -> None:
        try:
            self._file.flush()
            os.fsync(self._file.fileno())
        except OSError:
            pass
        try:
            self._file.close()
        except OSError:  # the last buffered bytes could not be written (disk full)
            self.write_errors += 1


def read_log(path: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Header and records of a log (a torn last line, from a power cut, is skipped)."""
    header: dict[str, Any] = {}
    records: list[dict[str, Any]] = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if rec.get("type") == "header":
                header = header or rec
            else:
                records.append(rec)
    return header, records

"""The sweep's journal (``journal.jsonl``: one row per finished mission, appended and flushed as it finishes)
and its final results table (``results.parquet`` with pyarrow, else ``results.csv``, written atomically).

The journal is what makes a sweep resumable: an interrupted or killed sweep leaves every finished row on disk
(a torn last line, from a kill in the middle of a write, is ignored), and the next run with the same ``--out``
skips the (seed, variant) keys it holds.
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from swarm import io
from swarm.sweep.task import COLUMNS

JOURNAL = "journal.jsonl"


def _json_default(obj: Any) -> Any:
    if hasattr(obj, "item"):
        return obj.item()
    return str(obj)


class Journal:
    """Append-only JSON-lines file of rows, each flushed and synced to disk when written."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._handle = None

    def read(self) -> tuple[list[dict[str, Any]], int]:
        """The rows on disk and the number of unreadable lines skipped (a torn last line)."""
        if not self.path.is_file():
            return [], 0
        rows, bad = [], 0
        with open(self.path, encoding="utf-8") as handle:
            for line in handle:
                line = line.strip()
                if not line:
                    continue
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:
                    bad += 1
                    continue
                if isinstance(row, dict) and "seed" in row and "variant" in row:
                    rows.append(row)
                else:
                    bad += 1
        return rows, bad

    def latest(self) -> dict[tuple[int, str], dict[str, Any]]:
        """The last row written for each (seed, variant) key."""
        rows, _ = self.read()
        return {(int(r["seed"]), str(r["variant"])): r for r in rows}

    def append(self, row: dict[str, Any]) -> None:
        """Write one row as a line, then flush and fsync (survives the process being killed right after)."""
        if self._handle is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._repair_tail()
            self._handle = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - kept open for appends
        self._handle.write(json.dumps(row, default=_json_default, allow_nan=True) + "\n")
        self._handle.flush()
        os.fsync(self._handle.fileno())

    def _repair_tail(self) -> None:
        """End a torn last line with a newline so the next row starts on its own line."""
        if self.path.is_file() and self.path.stat().st_size:
            with open(self.path, "rb+") as handle:
                handle.seek(-1, os.SEEK_END)
                if handle.read(1) != b"\n":
                    handle.write(b"\n")

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def ordered_columns(rows: Iterable[dict[str, Any]]) -> list[str]:
    """The fixed columns, with the ``vary.*`` columns after ``variant`` and any other keys at the end."""
    keys: dict[str, None] = {}
    for r in rows:
        keys.update(dict.fromkeys(r))
    vary = sorted(k for k in keys if k.startswith("vary."))
    head = ["seed", "variant", *vary]
    rest = [c for c in COLUMNS if c not in head]
    extra = [k for k in keys if k not in head and k not in rest]
    return head + rest + extra


def have_pyarrow() -> bool:
    """Whether pyarrow can be imported (then the results are Parquet)."""
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        return False
    return True


def write_results(out_dir: str | os.PathLike[str], rows: list[dict[str, Any]], *, fmt: str = "auto") -> Path:
    """Write ``results.parquet`` (``fmt`` ``auto`` with pyarrow, or ``parquet``) or ``results.csv``, atomically.

    Args:
        out_dir: The sweep directory.
        rows: One dict per mission, in the order to write.
        fmt: ``auto``, ``parquet`` or ``csv``.
    """
    out_dir = Path(out_dir)
    if fmt == "auto":
        fmt = "parquet" if have_pyarrow() else "csv"
    columns = ordered_columns(rows)
    table = [{c: r.get(c) for c in columns} for r in rows]
    if fmt == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        data = {c: [r[c] for r in table] for c in columns}
        arrays = {}
        for c, values in data.items():
            try:
                arrays[c] = pa.array(values)
            except (pa.ArrowInvalid, pa.ArrowTypeError):  # mixed kinds: keep them as text
                arrays[c] = pa.array([None if v is None else str(v) for v in values])
        path = out_dir / "results.parquet"
        with io.atomic_open(path, "wb") as handle:
            pq.write_table(pa.table(arrays), handle)
        return path
    if fmt != "csv":
        raise ValueError(f"unknown results format {fmt!r}")
    path = out_dir / "results.csv"
    with io.atomic_open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        for r in table:
            writer.writerow({c: "" if v is None else v for c, v in r.items()})
    return path


def read_results(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Read a results file back as rows (CSV cells as text, empty cells as ``None``)."""
    path = Path(path)
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        return pq.read_table(path).to_pylist()
    with open(path, encoding="utf-8", newline="") as handle:
        return [{k: (v if v != "" else None) for k, v in r.items()} for r in csv.DictReader(handle)]

"""Files in and out: every file the project writes goes through here, and TOML inputs are read here.

A file is written to a temporary sibling and renamed into place, so a reader never sees a half-written
output and an interrupted run leaves the previous version (or nothing), never a torn file.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w", **kwargs: Any) -> Iterator[IO[Any]]:
    """Open ``path`` for writing through a temporary file that is renamed over it on success.

    Args:
        path: Destination. Its parent directories are created.
        mode: ``"w"`` (text) or ``"wb"`` (binary).
        **kwargs: Passed to :func:`open` (e.g. ``encoding``).
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open mode must be 'w' or 'wb', not {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        if mode == "w":
            kwargs.setdefault("encoding", "utf-8")
        with os.fdopen(fd, mode, **kwargs) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def read_toml(path: str | os.PathLike[str], *, field: str, what: str) -> dict[str, Any]:
    """Read a TOML input file, or stop with one line naming ``field`` (a missing file) or the file (bad syntax).

    Args:
        path: The file.
        field: What the caller calls this input (e.g. ``"scenario"``).
        what: How the fix describes it (e.g. ``"a scenario .toml"``).
    """
    import tomllib

    from swarm.errors import SwarmInputError

    path = Path(path)
    if not path.is_file():
        raise SwarmInputError(field, f"no file {str(path)!r}", f"give the path of {what}")
    try:
        return tomllib.loads(path.read_text("utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise SwarmInputError(path.name, f"not valid TOML ({exc})", "fix the syntax") from None


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` atomically and return the path."""
    with atomic_open(path, "w") as handle:
        handle.write(text)
    return Path(path)


def write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically and return the path."""
    with atomic_open(path, "wb") as handle:
        handle.write(data)
    return Path(path)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot serialise {type(obj).__name__} to JSON")


def write_json(path: str | os.PathLike[str], obj: Any, *, indent: int = 2) -> Path:
    """Write ``obj`` as JSON atomically (numpy arrays and scalars are converted)."""
    return write_text(path, json.dumps(obj, indent=indent, default=_json_default) + "\n")


def write_npz(path: str | os.PathLike[str], **arrays: Any) -> Path:
    """Write arrays to an ``.npz`` file atomically."""
    with atomic_open(path, "wb") as handle:
        np.savez(handle, **arrays)
    return Path(path)


def save_figure(fig: Any, path: str | os.PathLike[str], **kwargs: Any) -> Path:
    """Save a matplotlib figure atomically (format from the suffix, PNG by default)."""
    path = Path(path)
    fmt = path.suffix.lstrip(".") or "png"
    with atomic_open(path, "wb") as handle:
        fig.savefig(handle, format=fmt, **kwargs)
    return path

"""Files in and out: every file the project writes goes through here, and every input file is read here.

A file is written to a temporary sibling and renamed into place, so a reader never sees a half-written
output and an interrupted run leaves the previous version (or nothing), never a torn file. Written files get
the mode the umask allows (``0o666 & ~umask``, like :func:`open`), not ``tempfile``'s private 0600.

Inputs (scenario, airframe, gains TOML; plan instance JSON) are read by :func:`read_text_input`, which turns
every way a file can be unreadable (missing, a folder, binary, not UTF-8, too large) into one
:class:`~swarm.errors.SwarmInputError` line. Output locations are checked before any work starts
(:func:`check_output_dir`, :func:`check_output_file`), and a run's set of outputs replaces the previous run's as
a whole (:func:`replace_outputs`).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from swarm.errors import SwarmInputError

#: Input files larger than this are refused (no scenario, airframe or plan instance comes near it).
MAX_INPUT_BYTES = 64 * 2**20

#: Hidden temporaries: ``.<name>.<pid>.<random>.tmp`` files and ``.staging.<pid>.<random>`` folders.
_TMP_RE = re.compile(r"^\..+\.(\d+)\.[A-Za-z0-9_]+\.tmp$")
_STAGING_RE = re.compile(r"^\.staging\.(\d+)\.[A-Za-z0-9_]+$")
_LEGACY_TMP_RE = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.tmp$")  # written before the pid was in the name
_LEGACY_AGE_S = 600.0


def umask() -> int:
    """The process's umask (from ``/proc/self/status`` where it exists, so nothing changes it meanwhile)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text("ascii").splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode a new output file gets: ``0o666`` less the umask."""
    return 0o666 & ~umask()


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
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, file_mode())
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


# ------------------------------------------------------------------------------------------------------
# inputs
# ------------------------------------------------------------------------------------------------------
def read_text_input(path: str | os.PathLike[str], *, field: str, what: str) -> str:
    """The text of an input file, or one line naming ``field`` when it cannot be read as UTF-8 text.

    Args:
        path: The file.
        field: What the caller calls this input (e.g. ``"scenario"`` or ``"--airframe"``).
        what: How the fix describes it (e.g. ``"a scenario .toml"``).
    """
    path = Path(path)
    shown = str(path)
    if not path.exists():
        raise SwarmInputError(field, f"no file {shown!r}", f"give the path of {what}")
    if path.is_dir():
        raise SwarmInputError(field, f"{shown!r} is a folder, not {what}", f"give the path of {what}")
    try:
        size = path.stat().st_size
        if size > MAX_INPUT_BYTES:
            raise SwarmInputError(field, f"{shown!r} is {size / 2**20:.0f} MiB, too large for {what}",
                                  f"give {what} under {MAX_INPUT_BYTES // 2**20} MiB")  # fmt: skip
        data = path.read_bytes()
    except OSError as exc:
        raise SwarmInputError(field, f"cannot read {shown!r} ({exc.strerror or exc})",
                              "check the path and its permissions") from None  # fmt: skip
    if b"\x00" in data:
        raise SwarmInputError(field, f"{shown!r} is a binary file, not {what}", f"give {what} (UTF-8 text)")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise SwarmInputError(field, f"{shown!r} is not UTF-8 text (bad byte at offset {exc.start})",
                              "save the file as UTF-8") from None  # fmt: skip


def read_toml(path: str | os.PathLike[str], *, field: str, what: str) -> dict[str, Any]:
    """Read a TOML input file, or stop with one line naming ``field`` (unreadable) or the file (bad syntax).

    Args:
        path: The file.
        field: What the caller calls this input (e.g. ``"scenario"``).
        what: How the fix describes it (e.g. ``"a scenario .toml"``).
    """
    import tomllib

    text = read_text_input(path, field=field, what=what)
    try:
        return tomllib.loads(text)
    except (ValueError, RecursionError) as exc:  # TOMLDecodeError is a ValueError; so are huge integers
        raise SwarmInputError(
            Path(path).name, f"not valid TOML ({_first_line(exc)})", "fix the syntax"
        ) from None


def read_json(path: str | os.PathLike[str], *, field: str, what: str) -> Any:
    """Read a JSON input file, or stop with one line naming ``field`` (unreadable) or the file (bad syntax)."""
    text = read_text_input(path, field=field, what=what)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise SwarmInputError(Path(path).name, f"invalid JSON at line {exc.lineno} column {exc.colno}",
                              "fix the JSON") from None  # fmt: skip
    except (ValueError, RecursionError) as exc:  # integers over the digit limit, absurd nesting
        raise SwarmInputError(
            Path(path).name, f"not usable JSON ({_first_line(exc)})", "fix the JSON"
        ) from None


def _first_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return text.splitlines()[0][:200]


# ------------------------------------------------------------------------------------------------------
# output locations, checked before any work
# ------------------------------------------------------------------------------------------------------
def _existing_ancestor(path: Path) -> Path:
    p = path.absolute()
    while not p.exists():
        if p.parent == p:
            break
        p = p.parent
    return p


def _check_creatable(folder: Path, flag: str, shown: str) -> None:
    """``folder`` is an existing writable folder, or can be created under one."""
    anc = _existing_ancestor(folder)
    if not anc.is_dir():
        raise SwarmInputError(flag, f"cannot create {shown!r}: {str(anc)!r} is a file, not a folder",
                              "choose a path under a folder")  # fmt: skip
    if not os.access(anc, os.W_OK | os.X_OK):
        raise SwarmInputError(flag, f"{str(anc)!r} is not writable", "choose a writable location")


def check_output_dir(path: str | os.PathLike[str], *, flag: str = "--out") -> Path:
    """Check (creating nothing) that ``path`` is, or can become, a writable output folder.

    Refuses an existing file where the folder is meant, a path under a file, and an unwritable location.
    """
    path = Path(path)
    shown = str(path)
    if path.exists() and not path.is_dir():
        raise SwarmInputError(flag, f"{shown!r} is an existing file, but an output folder is meant",
                              "give a folder path (or move the file away)")  # fmt: skip
    _check_creatable(path, flag, shown)
    return path


def prepare_output_dir(path: str | os.PathLike[str], *, flag: str = "--out") -> Path:
    """Check, create and probe an output folder, and remove temporaries left there by killed runs."""
    path = check_output_dir(path, flag=flag)
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=f".probe.{os.getpid()}.", suffix=".tmp", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise SwarmInputError(flag, f"cannot write into {str(path)!r} ({exc.strerror or exc})",
                              "choose a writable location") from None  # fmt: skip
    clean_stale_temporaries(path)
    return path


def check_output_file(
    path: str | os.PathLike[str], *, flag: str = "--out", suffix: str | None = None
) -> Path:
    """Check (creating nothing) that ``path`` can be written as a file.

    Refuses a path ending in a separator or naming an existing folder, a parent that is a file or unwritable,
    and (with ``suffix``) another extension.
    """
    text = os.fspath(path)
    shown = str(text)
    if not text or text.endswith((os.sep, "/")) or (os.altsep and text.endswith(os.altsep)):
        raise SwarmInputError(flag, f"{shown!r} names a folder, but a file is meant",
                              f"give a file path such as {os.path.join(text or '.', 'out' + (suffix or ''))!r}")  # fmt: skip
    path = Path(text)
    if path.is_dir():
        raise SwarmInputError(flag, f"{shown!r} is an existing folder, but a file is meant",
                              f"give a file path such as {str(path / ('out' + (suffix or '')))!r}")  # fmt: skip
    if suffix is not None and path.suffix != suffix:
        raise SwarmInputError(
            flag, f"must end in {suffix}, got {shown!r}", f"e.g. {path.stem or 'out'}{suffix}"
        )
    _check_creatable(path.parent, flag, shown)
    return path


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale_temporaries(folder: str | os.PathLike[str]) -> list[Path]:
    """Remove temporary files and staging folders that killed runs left in ``folder``; return them.

    A temporary names the process that wrote it, so only those of dead processes are removed (and unnamed ones
    from older versions once they are ten minutes old); a run writing into the same folder is left alone.
    """
    folder = Path(folder)
    removed = []
    try:
        entries = list(folder.iterdir())
    except OSError:
        return removed
    now = time.time()
    for entry in entries:
        name = entry.name
        m = _TMP_RE.match(name) or _STAGING_RE.match(name)
        if m:
            stale = not _pid_alive(int(m.group(1)))
        elif _LEGACY_TMP_RE.match(name):
            try:
                stale = now - entry.stat().st_mtime > _LEGACY_AGE_S
            except OSError:
                continue
        else:
            continue
        if not stale:
            continue
        with contextlib.suppress(OSError):
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
            removed.append(entry)
    return removed


@contextlib.contextmanager
def replace_outputs(
    folder: str | os.PathLike[str], owned: Iterable[str], *, marker: str | None = None
) -> Iterator[Path]:
    """Write a run's outputs into a hidden staging folder, then swap them into ``folder`` as one set.

    On success every file written into the staging folder replaces its namesake in ``folder``, and the files
    named in ``owned`` that this run did not write (a previous run's outputs) are removed, so outputs of two
    runs are never mixed. ``marker`` (e.g. ``summary.json``) is removed first and moved in last, so its presence
    means the set beside it is complete. On failure ``folder`` is left as it was.

    Yields:
        The staging folder to write into.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".staging.{os.getpid()}.", dir=folder))
    try:
        yield staging
        written = sorted(p.name for p in staging.iterdir())
        if marker is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(folder / marker)
        for name in set(owned) - set(written):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(folder / name)
        for name in sorted(written, key=lambda n: n == marker):
            os.replace(staging / name, folder / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


# ------------------------------------------------------------------------------------------------------
# writers
# ------------------------------------------------------------------------------------------------------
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

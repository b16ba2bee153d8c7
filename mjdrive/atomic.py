"""Files that are either complete or absent: write under a temporary name, then rename.

os.replace is atomic on POSIX within one file system, so a reader (or a rerun after a kill)
sees the old file or the new one, never half of one. The temporary name sits beside the
target so that the rename never crosses file systems.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from pathlib import Path
from mjdrive.errors import UsageError

LOCK_NAME = ".mjdrive.lock"


def temp_path(path) -> Path:
    """Where `path` is written before it is renamed; the pid keeps two writers apart."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def write_bytes(path, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_text(path, text: str) -> Path:
    return write_bytes(path, text.encode("utf-8"))


def dumps_strict(obj, **kwargs) -> str:
    """JSON that every RFC 8259 parser reads: NaN and infinities are refused, not written."""
    return json.dumps(obj, allow_nan=False, **kwargs)


def write_json(path, obj, indent: int | None = 1) -> Path:
    return write_text(path, dumps_strict(obj, indent=indent) + "\n")


def _check_writable_ancestor(path: Path, start: Path, option: str) -> None:
    """The nearest existing folder at or above `start` must be a folder we can write in."""
    existing = next((p for p in (start, *start.parents) if p.exists()), None)
    if existing is not None and not existing.is_dir():
        raise UsageError(f"{option} {path}: {existing} is a file, not a folder; choose another path")
    if existing is not None and not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {path}: cannot write in {existing} (permission denied); choose another path")


def check_output_file(path, option: str = "--out") -> Path:
    """Refuse, before any work, an output file path that cannot be written at the end."""
    path = Path(path)
    if path.is_dir():
        raise UsageError(f"{option} {path} is an existing folder; give a file path such as {path / 'data.h5'}")
    _check_writable_ancestor(path, path.parent, option)
    return path


def check_output_dir(path, option: str = "--out") -> Path:
    """Refuse, before any work, an output folder that cannot be created or written."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{option} {path} is an existing file, not a folder; choose another path")
    _check_writable_ancestor(path, path, option)
    return path


@contextlib.contextmanager
def exclusive(folder, what: str = "run"):
    """Hold `folder` for one process while the block runs: a second mjdrive process that writes
    the same folder is refused with the holder's pid, instead of both overwriting one another's
    checkpoints. The lock is the kernel's (flock on folder/.mjdrive.lock), so it goes with the
    process however that ends, kill -9 included: there is never a stale lock to delete."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_NAME
    with open(path, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "unknown"
            raise UsageError(f"{folder} is in use by another mjdrive {what} (pid {holder}): wait for it to "
                             "finish or stop it, then run this again; or choose another --out") from None
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        yield folder  # closing the file below releases the lock

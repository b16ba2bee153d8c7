"""Files that are either complete or absent: write under a temporary name, then rename.

os.replace is atomic on POSIX within one file system, so a reader (or a rerun after a kill)
sees the old file or the new one, never half of one. The temporary name sits beside the
target so that the rename never crosses file systems.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
from pathlib import Path
from mjdrive.utils.errors import DiskFullError, UsageError

LOCK_NAME = ".mjdrive.lock"


def temp_path(path) -> Path:
    """Where `path` is written before it is renamed; the pid keeps two writers apart."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def is_disk_full(exc: BaseException | None) -> bool:
    """A full file system (or quota), here or in what the exception was raised while handling
    (torch and h5py wrap the OSError of a failed write in errors of their own)."""
    while exc is not None:
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def no_space_left(path) -> bool:
    """Whether the file system holding `path` is full (for writers that drop what they cannot
    write without saying so, as rerun's file sink does). Root may also use the reserved blocks."""
    st = os.statvfs(Path(path).parent)
    return (st.f_bfree if os.geteuid() == 0 else st.f_bavail) == 0


def mount_point(path) -> Path:
    """The mount point of the file system that holds (or would hold) `path`."""
    p = Path(os.path.abspath(path))
    while not p.exists():
        p = p.parent
    while not os.path.ismount(p):
        p = p.parent
    return p


KEPT = "the last complete file, if any, is kept"


def disk_full(path, kept: str | None = KEPT) -> DiskFullError:
    """The one message for a full file system: which one, which file, what is left as it was
    (`kept` None: a write outside these helpers, whose leftovers are not known)."""
    cleanup = f"; the partial file was removed and {kept}" if kept else ""
    return DiskFullError(errno.ENOSPC, f"no space left on the file system at {mount_point(path)} while writing "
                                       f"{path}{cleanup}; free space there or write elsewhere, then run the same "
                                       "command again")


def replace_with(path, write, kept: str = KEPT) -> Path:
    """`write(tmp)` into a temporary beside `path`, then rename it over `path`. On any failure the
    temporary goes and `path` is left as it was; a full disk is named (DiskFullError), with
    `kept` saying what is left of the work."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if is_disk_full(exc):
            raise disk_full(path, kept) from exc
        raise
    return path


def write_bytes(path, data: bytes) -> Path:
    def write(tmp):
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())

    return replace_with(path, write)


def write_text(path, text: str) -> Path:
    return write_bytes(path, text.encode("utf-8"))


def dumps_strict(obj, **kwargs) -> str:
    """JSON that every RFC 8259 parser reads: NaN and infinities are refused, not written."""
    return json.dumps(obj, allow_nan=False, **kwargs)


def write_json(path, obj, indent: int | None = 1) -> Path:
    return write_text(path, dumps_strict(obj, indent=indent) + "\n")


def read_jsonl(path) -> list[dict]:
    """The entries of a JSON-lines log ([] when there is none). A last line cut by a kill mid-write
    is left out, as a resumed run rewrites the log from its checkpoint; a damaged line before the
    last is an error naming it."""
    path = Path(path)
    if not path.exists():
        return []
    lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    entries = []
    for k, line in enumerate(lines):
        try:
            entries.append(json.loads(line))
        except json.JSONDecodeError:
            if k == len(lines) - 1:
                break
            raise UsageError(f"{path} line {k + 1} is not JSON (damaged): restore the file, or delete the run's "
                             "folder to train it again") from None
    return entries


def _check_writable_ancestor(path: Path, start: Path, option: str) -> None:
    """The nearest existing folder at or above `start` must be a folder we can write in."""
    existing = next((p for p in (start, *start.parents) if p.exists()), None)
    if existing is not None and not existing.is_dir():
        raise UsageError(f"{option} {path}: {existing} is a file, not a folder; choose another path")
    if existing is None:
        return
    # os.access answers for permissions only: root is told yes under /proc or on a read-only
    # mount, and a full disk says nothing, so a file is made there (and removed)
    probe = existing / f".mjdrive-probe.{os.getpid()}"
    try:
        with open(probe, "x") as f:
            f.write("probe")
    except OSError as exc:
        if is_disk_full(exc):
            raise UsageError(f"{option} {path}: no space left on the file system at {mount_point(existing)}, "
                             "found before any work; free space there or choose another path") from None
        raise UsageError(f"{option} {path}: cannot write there ({exc.strerror or exc} in {existing}); "
                         "choose another path") from None
    finally:
        with contextlib.suppress(OSError):
            probe.unlink()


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

"""What a command says it wrote: each promised file that exists, and an error naming the missing
ones (a command exits non-zero unless the files it promised exist)."""

from __future__ import annotations

import sys
from pathlib import Path

from mjdrive.utils.errors import StateError


def wrote(*paths) -> None:
    """Print `wrote P` only for files that exist; a promised file that is missing is an error."""
    missing = [str(p) for p in paths if not Path(p).is_file()]
    if missing:
        raise StateError(f"expected output file(s) {', '.join(missing)} were not written")
    for p in paths:
        print(f"wrote {p}")


def report_written(paths) -> int:
    """Print `wrote P` for each promised file that exists and name the missing ones; the exit
    status: 1 if any is missing (finished work is still listed), else 0."""
    missing = [p for p in paths if not Path(p).exists()]
    for p in paths:
        if Path(p).exists():
            print(f"wrote {p}")
    if missing:
        print(f"error: missing {', '.join(map(str, missing))}", file=sys.stderr)
        return 1
    return 0

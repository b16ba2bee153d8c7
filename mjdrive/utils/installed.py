"""Catches a folder named mjdrive in the current directory (a clone of this repository, say)
shadowing the installed package. Python looks in the current directory first and imports such a
folder as an empty namespace package: mjdrive's own __init__ (which chooses the GL backend and
registers the gymnasium ids) never runs, and the failure shows up later as a missing EGL or a
missing attribute. The modules people import first call `check()` to say what happened."""

from __future__ import annotations

import sys


def check() -> None:
    package = sys.modules.get("mjdrive")
    if package is None or getattr(package, "__file__", None) is not None:
        return
    folder = next(iter(getattr(package, "__path__", [])), "a folder named mjdrive")
    raise ImportError(f"`import mjdrive` found {folder}, a folder without mjdrive's __init__.py (Python looks in "
                      "the current directory first), not the installed mjdrive; run from another folder (inside "
                      "the clone, for one) or rename that folder")

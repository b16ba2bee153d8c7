"""argparse types that refuse bad numbers at parse time, before any work starts.

    p.add_argument("--epochs", type=positive_int)
    p.add_argument("--lr", type=positive_float)

Each raises argparse.ArgumentTypeError, so argparse prints one line naming the option, the
value and what it must be, and exits with status 2.
"""

from __future__ import annotations

import argparse
import math

__all__ = ["finite_float", "nonneg_float", "nonneg_int", "positive_float", "positive_int", "probability",
           "camera_dim"]


def _int(text: str) -> int:
    try:
        return int(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None


def _float(text: str) -> float:
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def _checked(name: str, parse, ok, want: str):
    """An argparse type: `parse` the text, then refuse a value for which `ok` fails, saying what it must be."""
    def check(text: str):
        value = parse(text)
        if not ok(value):
            raise argparse.ArgumentTypeError(f"{value} must be {want}")
        return value

    check.__name__ = check.__qualname__ = name  # argparse names the type in some messages
    return check


positive_int = _checked("positive_int", _int, lambda v: v >= 1, "at least 1")
nonneg_int = _checked("nonneg_int", _int, lambda v: v >= 0, "0 or more")
finite_float = _checked("finite_float", _float, lambda v: True, "finite")
nonneg_float = _checked("nonneg_float", _float, lambda v: v >= 0, "0 or more")
positive_float = _checked("positive_float", _float, lambda v: v > 0, "greater than 0")
probability = _checked("probability", _float, lambda v: 0.0 <= v <= 1.0, "between 0 and 1")
# an image width or height: the cameras need at least 8 pixels (CameraConfig)
camera_dim = _checked("camera_dim", _int, lambda v: v >= 8, "at least 8 pixels")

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


def positive_int(text: str) -> int:
    value = _int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be at least 1")
    return value


def nonneg_int(text: str) -> int:
    value = _int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} must be 0 or more")
    return value


def finite_float(text: str) -> float:
    return _float(text)


def nonneg_float(text: str) -> float:
    value = _float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} must be 0 or more")
    return value


def positive_float(text: str) -> float:
    value = _float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{value} must be greater than 0")
    return value


def probability(text: str) -> float:
    value = _float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{value} must be between 0 and 1")
    return value


def camera_dim(text: str) -> int:
    """An image width or height: the cameras need at least 8 pixels (CameraConfig)."""
    value = _int(text)
    if value < 8:
        raise argparse.ArgumentTypeError(f"{value} must be at least 8 pixels")
    return value

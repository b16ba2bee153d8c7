"""Which torch device to train or drive on, checked before any work starts."""

from __future__ import annotations

import torch
from mjdrive.utils.errors import UsageError


def resolve_device(name: str) -> str:
    """`name` ("cpu", "cuda", "cuda:N", "mps") if this torch can use it, else a ValueError that
    says why and what to pass instead."""
    try:
        device = torch.device(str(name))
    except (RuntimeError, ValueError):
        raise UsageError(f"--device {name!r} is not a torch device; use cpu, cuda or cuda:N") from None
    if device.type == "cpu":
        return str(device)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            why = ("this torch was built without CUDA" if torch.version.cuda is None
                   else "no NVIDIA driver or GPU is visible")
            raise UsageError(f"--device {name}: no CUDA device is available ({why}, torch {torch.__version__}); "
                             f"use --device cpu")
        count = torch.cuda.device_count()
        if device.index is not None and device.index >= count:
            raise UsageError(f"--device {name}: there is no CUDA device {device.index} (this machine has "
                             f"{count}: cuda:0..cuda:{count - 1}); use --device cuda:0")
        return str(device)
    if device.type == "mps":
        if not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
            raise UsageError(f"--device {name}: no Apple MPS device is available; use --device cpu")
        return str(device)
    raise UsageError(f"--device {name}: device type {device.type!r} is not supported; use cpu or cuda")

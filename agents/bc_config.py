"""The behaviour-cloning config, torch-free so that the command line can read it cheaply."""

from __future__ import annotations

import dataclasses
import math

from mjdrive.agents.options import TARGET_ENCODINGS
from mjdrive.utils.errors import UsageError


@dataclasses.dataclass
class BCConfig:
    dataset: str = ""
    """Path of the demonstration dataset (mjdrive record)."""
    out: str = "runs/bc"
    """Folder for checkpoints (best.pt, last.pt), the JSONL log and the loss curve."""
    epochs: int = 30
    """Passes over the training episodes."""
    batch_size: int = 128
    """Samples per gradient step."""
    lr: float = 3e-4
    """Adam learning rate (the issue's BC value; the paper's PPO used 1e-4)."""
    val_fraction: float = 0.3
    """Share of episodes held out for validation (split by episode, 70 / 30)."""
    hidden: int = 512
    """Width of the hidden FC layer."""
    log_std: tuple[float, float] = (-2.0, -3.2)
    """Fixed log-std of the Gaussian policy: steer, throttle (the paper's values)."""
    target_encoding: str = "linear"
    """How the target point enters the network: linear (divided by 50 m; every BC figure in the docs was
    measured with it) or log (direction, distance as log(1 + d / 10 m), the learners' default; a BC
    policy meant for `train ... --init` must match the learner's); see agents/networks.py."""
    seed: int = 0
    """Seed of the split, the shuffling and the initial weights."""
    device: str = "cpu"
    """Torch device ("cpu", "cuda")."""
    max_samples_per_epoch: int = 0
    """If > 0, cap the training samples seen per epoch (quick runs)."""


def check_config(config: "BCConfig") -> None:
    """Every number checked before any work: a bad one is refused, not trained on."""
    def bad(name, must):
        raise UsageError(f"BC {name}={getattr(config, name)!r}: must be {must}")

    for name in ("epochs", "batch_size", "hidden"):
        v = getattr(config, name)
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            bad(name, "a whole number of at least 1")
    if isinstance(config.max_samples_per_epoch, bool) or not isinstance(config.max_samples_per_epoch, int) \
            or config.max_samples_per_epoch < 0:
        bad("max_samples_per_epoch", "a whole number >= 0")
    if not (isinstance(config.lr, (int, float)) and math.isfinite(config.lr) and config.lr > 0):
        bad("lr", "a finite number > 0")
    if not (isinstance(config.val_fraction, (int, float)) and 0.0 <= config.val_fraction < 1.0):
        bad("val_fraction", "in [0, 1)")
    if config.target_encoding not in TARGET_ENCODINGS:
        bad("target_encoding", f"one of {', '.join(TARGET_ENCODINGS)}")
    if len(config.log_std) != 2 or not all(math.isfinite(float(x)) for x in config.log_std):
        bad("log_std", "two finite numbers (steer, throttle)")


PRESETS = {
    # the paper's input size: 256x144 cameras
    "paper": dict(camera_size=(256, 144), record_noise=0.2, epochs=30),
    # small cameras (96x54: the smallest with room for a 4x1 map after 4 stride-2 convolutions
    # at this aspect) so BC trains in minutes on a 2-core CPU
    "fast": dict(camera_size=(96, 54), record_noise=0.2, epochs=40),
}

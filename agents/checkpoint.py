"""Self-describing checkpoints and the agent that drives from one.

A checkpoint is a torch file holding a dict: format "mjdrive-agent" v1, kind ("bc", "ppo",
"gail", "bcgail"), the training config, camera config (None for a state-only policy),
observation spec, mjdrive version, the policy's state_dict and (for resuming) optimizer state,
progress and log; the learners add the critic, normalisers, rng states and actor snapshots. Writes are atomic (temp file + rename).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

import mjdrive
from mjdrive.agents.networks import PolicyNetwork, to_tensors
from mjdrive.errors import MissingFileError, UsageError

FORMAT, VERSION = "mjdrive-agent", 1


def save_checkpoint(path, payload: dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format": FORMAT, "version": VERSION, "mjdrive_version": mjdrive.__version__, **payload}, tmp)
    os.replace(tmp, path)
    return path


def settings_difference(saved: dict, now: dict, keys) -> list[str]:
    """'key: old in the checkpoint, new now' for each of `keys` whose value changed (tuples and
    lists compare equal, as they come back from a checkpoint)."""
    norm = (lambda v: list(v) if isinstance(v, (tuple, list)) else v)  # noqa: E731
    return [f"{k}: {saved.get(k)!r} in the checkpoint, {now.get(k)!r} now" for k in keys
            if norm(saved.get(k)) != norm(now.get(k))]


def write_log(path, log: list[dict]) -> None:
    """The whole JSONL log from the checkpoint's copy, atomically, so log.jsonl and last.pt agree
    even after a kill between the two writes (a resume rewrites it from last.pt)."""
    from mjdrive import atomic

    atomic.write_text(path, "".join(atomic.dumps_strict(e) + "\n" for e in log))


def load_checkpoint(path, device="cpu") -> dict:
    path = Path(path)
    if not path.exists():
        raise MissingFileError(f"no checkpoint at {path}")
    try:
        data = torch.load(path, map_location=device, weights_only=False)
    except Exception as exc:
        raise UsageError(f"{path} is not a readable checkpoint ({type(exc).__name__}: {exc}); "
                         "train again or pick another file") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise UsageError(f"{path} is not an mjdrive agent checkpoint")
    if data.get("version") != VERSION:
        raise UsageError(f"{path} has checkpoint version {data.get('version')}, this mjdrive reads {VERSION}")
    return data


def policy_from_checkpoint(data: dict, device="cpu") -> PolicyNetwork:
    cam, cfg = data["camera"], data["config"]
    height, width = (cam["height"], cam["width"]) if cam else (None, None)
    # checkpoints from before these options were trained with what they now name
    net = PolicyNetwork(height, width, hidden=cfg["hidden"], log_std=tuple(cfg["log_std"]),
                        learn_log_std=bool(cfg.get("learn_log_std", False)),
                        value_head=cfg.get("value_head", "shared"),
                        target_encoding=cfg.get("target_encoding", "linear"))
    net.load_state_dict(data["policy"])
    return net.to(device).eval()


class CheckpointAgent:
    """Agent protocol (setup / reset / act) over a trained policy checkpoint."""

    def __init__(self, path, device: str = "cpu"):
        self.path = Path(path)
        self.data = load_checkpoint(path, device)
        self.device = device
        self.policy = policy_from_checkpoint(self.data, device)
        cam = self.data["camera"]
        self.camera_size = (cam["width"], cam["height"]) if cam else None  # None: a state-only policy
        self.name = f"{self.data.get('kind', 'agent')}:{self.path.parent.name}/{self.path.stem}"
        self.stochastic = False
        self.generator = torch.Generator().manual_seed(0)

    def setup(self, config: dict):
        self.stochastic = bool(config.get("stochastic", False))
        self.generator = torch.Generator().manual_seed(int(config.get("seed", 0)))

    def reset(self):
        pass

    @torch.no_grad()
    def act(self, observation) -> np.ndarray:
        a = self.policy.act(to_tensors(observation, self.device), self.stochastic, self.generator)
        return a[0].cpu().numpy().astype(np.float64)

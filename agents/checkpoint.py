"""Self-describing checkpoints and the agent that drives from one.

A checkpoint is a torch file holding a dict: format "mjdrive-agent" v1, kind ("bc", "ppo",
"gail", "bcgail"), the training config, camera config (None for a state-only policy),
observation spec, the versions of mjdrive, MuJoCo, dm_control and torch it was trained on, the
policy's state_dict and (for resuming) optimizer state, progress and log; the learners add the
critic, normalisers, rng states and actor snapshots. Writes are atomic (temp file + rename).

Checkpoints come from other people (leaderboards are made of them), and unpickling an arbitrary
file can run code, so reading one unpickles only torch's plain types plus the few classes listed
in `_safe_globals`, each rebuilt from its fields; a file naming anything else is refused unread.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import torch

import mjdrive
from mjdrive.utils import atomic
from mjdrive.agents.networks import PolicyNetwork, to_tensors
from mjdrive.utils.errors import MissingFileError, UsageError
from mjdrive.utils.versions import package_versions

FORMAT, VERSION = "mjdrive-agent", 1


def _safe_globals() -> list:
    """What a checkpoint holds besides tensors and plain containers: numpy arrays and scalars
    (rng states, normalisers, physics states) and the records of actor snapshots (the route
    driven, its polyline, the lighting, traffic vehicles). None of these runs code when rebuilt."""
    from numpy._core import multiarray

    from mjdrive.sim.lighting import Lighting
    from mjdrive.rules.route import RoadOption, Route
    from mjdrive.sim.town.geometry import Polyline
    from mjdrive.sim.traffic import Vehicle

    # checkpoints written before the subpackages (mjdrive/sim, mjdrive/rules) name these by their old module
    before_layout = {Route: "mjdrive.route.Route", RoadOption: "mjdrive.route.RoadOption",
                     Polyline: "mjdrive.town.geometry.Polyline", Lighting: "mjdrive.lighting.Lighting",
                     Vehicle: "mjdrive.traffic.Vehicle"}
    return [multiarray._reconstruct, multiarray.scalar, np.ndarray, np.dtype, *_numpy_dtype_classes(),
            *before_layout, *before_layout.items()]


def _numpy_dtype_classes() -> list:
    # numpy >= 1.25 pickles some dtypes by their class (numpy.dtypes.Float64DType, ...)
    import numpy.dtypes

    return [c for c in vars(numpy.dtypes).values() if isinstance(c, type) and issubclass(c, np.dtype)]


def save_checkpoint(path, payload: dict) -> Path:
    def write(tmp):
        with open(tmp, "wb") as f:  # a Python file: a failed write surfaces as its OSError
            torch.save({"format": FORMAT, "version": VERSION, "mjdrive_version": mjdrive.__version__,
                        **package_versions(), **payload}, f)

    return atomic.replace_with(path, write, kept=f"the {Path(path).name} written before, if any, is kept")


def settings_difference(saved: dict, now: dict, keys) -> list[str]:
    """'key: old in the checkpoint, new now' for each of `keys` whose value changed (tuples and
    lists compare equal, as they come back from a checkpoint)."""
    norm = (lambda v: list(v) if isinstance(v, (tuple, list)) else v)  # noqa: E731
    return [f"{k}: {saved.get(k)!r} in the checkpoint, {now.get(k)!r} now" for k in keys
            if norm(saved.get(k)) != norm(now.get(k))]


def write_log(path, log: list[dict]) -> None:
    """The whole JSONL log from the checkpoint's copy, atomically, so log.jsonl and last.pt agree
    even after a kill between the two writes (a resume rewrites it from last.pt)."""
    atomic.write_text(path, "".join(atomic.dumps_strict(e) + "\n" for e in log))


def load_checkpoint(path, device="cpu") -> dict:
    path = Path(path)
    if not path.exists():
        raise MissingFileError(f"no checkpoint at {path}")
    try:
        with torch.serialization.safe_globals(_safe_globals()):
            data = torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:
        # the safe reader refuses a disallowed name and a damaged pickle alike: tell them apart
        names = _unsafe_names(path) if isinstance(exc, pickle.UnpicklingError) else ""
        if names:
            raise UsageError(f"{path} was not loaded: it names {names} that an mjdrive checkpoint never holds, "
                             "and unpickling those could run code from the file; use a checkpoint that mjdrive "
                             "wrote (train one, or ask its author for one)") from exc
        raise UsageError(f"{path} is not a readable checkpoint ({type(exc).__name__}: {exc}); "
                         "train again or pick another file") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise UsageError(f"{path} is not an mjdrive agent checkpoint")
    if data.get("version") != VERSION:
        raise UsageError(f"{path} has checkpoint version {data.get('version')}, this mjdrive reads {VERSION}")
    return data


def _unsafe_names(path) -> str:
    """The globals in the file's pickle outside the allowed list (read without running them)."""
    try:
        names = torch.serialization.get_unsafe_globals_in_checkpoint(path)
    except Exception:  # not even a readable archive: the load error itself says enough
        return ""
    allowed = {g[1] if isinstance(g, tuple) else f"{g.__module__}.{g.__qualname__}" for g in _safe_globals()}
    return ", ".join(n for n in names if n not in allowed)


def policy_from_checkpoint(data: dict, device="cpu", readout: str | None = None) -> PolicyNetwork:
    """The checkpoint's policy; `readout` overrides the deterministic action it was trained with."""
    cam, cfg = data["camera"], data["config"]
    height, width = (cam["height"], cam["width"]) if cam else (None, None)
    # checkpoints from before these options were trained with what they now name
    net = PolicyNetwork(height, width, hidden=cfg["hidden"], log_std=tuple(cfg["log_std"]),
                        learn_log_std=bool(cfg.get("learn_log_std", False)),
                        value_head=cfg.get("value_head", "shared"),
                        target_encoding=cfg.get("target_encoding", "linear"),
                        readout=readout or cfg.get("readout", "mean"),
                        measurement_embed=int(cfg.get("measurement_embed", 0)))
    net.load_state_dict(data["policy"])
    return net.to(device).eval()


class CheckpointAgent:
    """Agent protocol (setup / reset / act) over a trained policy checkpoint."""

    # with stochastic False it drives the Gaussian's mean: the same observations give the same
    # actions in every episode (mjdrive evaluate then drives a fixed route once)
    deterministic = True

    def __init__(self, path, device: str = "cpu", readout: str | None = None):
        self.path = Path(path)
        self.data = load_checkpoint(path, device)
        self.device = device
        self.policy = policy_from_checkpoint(self.data, device, readout)
        cam = self.data["camera"]
        self.camera_size = (cam["width"], cam["height"]) if cam else None  # None: a state-only policy
        self.name = f"{self.data.get('kind', 'agent')}:{self.path.parent.name}/{self.path.stem}"
        if self.policy.readout != "mean":  # results name it: the same weights drive otherwise under the mean
            self.name += f" ({self.policy.readout} readout)"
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

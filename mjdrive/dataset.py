"""Demonstration datasets: expert episodes recorded to HDF5, loaded in batches without torch.

Layout of a dataset file (format "mjdrive-demos", version 1), N samples in E episodes:

    /observations/cameras  (N, 3, H, W, 3) uint8, gzip-compressed in chunks of 8 samples
    /observations/speed    (N, 1) float32      /observations/target  (N, 2) float32
    /observations/command  (N, 6) float32      /actions              (N, 2) float32 [steer, throttle]
    /executed_actions (N, 2) float32: what drove the car; /actions is the expert's action without
           its steering noise, the label to imitate (noise injection as in DART, Laskey et al. 2017)
    /rewards (N,) float32  /poses (N, 3) float64 [x, y, heading] of the car when observed
    /episodes/start (E,) int64, /episodes/length (E,), /episodes/seed (E,), /episodes/paper_score (E,)
    attrs: format, format_version, task, town_spec, camera_config, expert_config (JSON),
           mjdrive_version, n_episodes, n_samples, infractions (JSON list per episode), complete,
           fingerprint ("sha256:<hex>" of every array written, the episode table and the attrs
           that define the data; `DemoDataset(path).fingerprint`)

The fingerprint identifies a dataset by its content, not its path: the same file under another
path has the same fingerprint, a file re-recorded at the same path with other data another.
Files written before it existed get one computed on open from their attrs, episode table,
array shapes and first and last chunks ("legacy-sha256:<hex>", weaker but stable).

Samples are (observation, action) pairs: the observation the expert saw and the action it took.
Files are written under `PATH.partial` and renamed when complete, so an interrupted recording
never leaves a file under the final name.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np

import mjdrive
from mjdrive.atomic import check_output_file

FORMAT, VERSION = "mjdrive-demos", 1
OBS_KEYS = ("cameras", "speed", "target", "command")
CHUNK = 8


class DatasetError(ValueError):
    """A dataset file that cannot be used as asked; the message names the fix."""


# the attrs that say what the data is; the fingerprint covers them
IDENTITY_ATTRS = ("format", "format_version", "task", "town_spec", "camera_config", "expert_config")


def _hash_array(h, name: str, array: np.ndarray) -> None:
    h.update(f"{name}|{array.dtype.str}|{array.shape[1:]}|{len(array)}".encode())
    h.update(np.ascontiguousarray(array).tobytes())


def _hash_identity(h, attrs, episodes: dict) -> None:
    for key in IDENTITY_ATTRS:
        h.update(f"{key}={attrs.get(key)!s}".encode())
    for key in sorted(episodes):
        _hash_array(h, f"episodes/{key}", np.asarray(episodes[key], dtype=np.int64))


# -- recording ----------------------------------------------------------------------------------
class DatasetWriter:
    def __init__(self, path, task: str, camera_config, town_spec, expert_config, cameras: bool = True):
        import h5py

        self.path = Path(path)
        self.partial = self.path.with_name(self.path.name + ".partial")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.f = h5py.File(self.partial, "w")
        self.f.attrs.update(format=FORMAT, format_version=VERSION, task=task, complete=False,
                            mjdrive_version=mjdrive.__version__,
                            town_spec=json.dumps(town_spec.to_dict()),
                            camera_config=json.dumps(camera_config.to_dict() if cameras else None),
                            expert_config=json.dumps(dataclasses.asdict(expert_config)))
        self.cameras = cameras
        self.n = 0
        self.episodes: list[dict] = []
        self._sets = {}
        # hashed as written: hashing the finished file would mean reading it all back
        self._hash = hashlib.sha256()

    def _append(self, name, array, compress=False):
        array = np.asarray(array)
        if name not in self._sets:
            kwargs = dict(compression="gzip", compression_opts=4, shuffle=False,
                          chunks=(CHUNK,) + array.shape[1:]) if compress else {}
            self._sets[name] = self.f.create_dataset(name, shape=(0,) + array.shape[1:],
                                                     maxshape=(None,) + array.shape[1:],
                                                     dtype=array.dtype, **kwargs)
        _hash_array(self._hash, name, array)
        ds = self._sets[name]
        ds.resize(ds.shape[0] + len(array), axis=0)
        ds[-len(array):] = array

    def add_episode(self, observations: dict, actions, rewards, poses, seed: int, infractions: list,
                    paper_score: int, executed_actions=None):
        n = len(actions)
        for k in OBS_KEYS:
            if k == "cameras" and not self.cameras:
                continue
            self._append(f"observations/{k}", observations[k], compress=(k == "cameras"))
        self._append("actions", np.asarray(actions, dtype=np.float32))
        self._append("executed_actions", np.asarray(actions if executed_actions is None else executed_actions,
                                                    dtype=np.float32))
        self._append("rewards", np.asarray(rewards, dtype=np.float32))
        self._append("poses", np.asarray(poses, dtype=np.float64))
        self.episodes.append(dict(start=self.n, length=n, seed=seed, paper_score=paper_score,
                                  infractions=infractions))
        self.n += n

    def close(self):
        """Finish the file and move it under its final name."""
        f = self.f
        table = {key: np.array([e[key] for e in self.episodes], dtype=np.int64)
                 for key in ("start", "length", "seed", "paper_score")}
        for key, column in table.items():
            f.create_dataset(f"episodes/{key}", data=column)
        _hash_identity(self._hash, f.attrs, table)
        f.attrs.update(n_episodes=len(self.episodes), n_samples=self.n,
                       infractions=json.dumps([e["infractions"] for e in self.episodes]),
                       fingerprint="sha256:" + self._hash.hexdigest(), complete=True)
        f.close()
        os.replace(self.partial, self.path)

    def abort(self):
        try:
            self.f.close()
        finally:
            self.partial.unlink(missing_ok=True)


def record(task: str, episodes: int, out, seed: int = 0, camera_size=(256, 144), cameras: bool = True,
           steer_noise: float = 0.01, progress: bool = True) -> dict:
    """Record `episodes` expert episodes of `task` (seeds seed, seed+1, ...) into `out`."""
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise ValueError(f"episodes must be a whole number of at least 1, got {episodes!r}")
    if not (isinstance(steer_noise, (int, float)) and math.isfinite(steer_noise) and steer_noise >= 0):
        raise ValueError(f"steer_noise must be a finite number >= 0, got {steer_noise!r}")
    # checked before recording: a path that cannot take the file would lose the whole recording
    check_output_file(out)
    import mjdrive.tasks
    from mjdrive.expert import Expert, ExpertConfig
    from mjdrive.scoring import paper_score
    from mjdrive.sensors import CameraConfig
    from tqdm import tqdm

    env = mjdrive.tasks.load(task, seed=seed, cameras=cameras, camera_size=camera_size)
    config = ExpertConfig(steer_noise=steer_noise)
    t = env.task
    writer = DatasetWriter(out, task, t.cameras or CameraConfig(), t.network.spec, config, cameras)
    total_infractions = 0
    bar = tqdm(total=episodes, desc=f"record {task}", unit="episode", disable=not progress)
    try:
        for k in range(episodes):
            expert = Expert(env, config, seed=seed + k)
            ts = env.reset()
            obs = {key: [] for key in OBS_KEYS}
            actions, executed, rewards, poses = [], [], [], []
            while not ts.last():
                w = env.task.world
                poses.append([*w.position[:2], w.heading])
                for key, v in ts.observation.items():
                    obs[key].append(v)
                a = expert.act(ts.observation)
                actions.append(expert.clean_action[:2])
                executed.append(a[:2])
                ts = env.step(a)
                rewards.append(ts.reward)
            infs = [i.to_dict() for i in env.task.infractions]
            total_infractions += len(infs)
            writer.add_episode({k: np.stack(v) for k, v in obs.items() if v}, actions, rewards, poses,
                               seed + k, infs, paper_score(env.task.record), executed)
            bar.update(1)
            bar.set_postfix(samples=writer.n)
        writer.close()
    except BaseException:
        writer.abort()
        raise
    finally:
        bar.close()
    return {"path": str(out), "episodes": episodes, "samples": writer.n,
            "size_mb": round(Path(out).stat().st_size / 1e6, 1), "infractions": total_infractions}


# -- loading ------------------------------------------------------------------------------------
class DemoDataset:
    """A recorded dataset, checked on open. `camera_config` (if given) must match the file's."""

    def __init__(self, path, camera_config=None):
        import h5py

        self.path = Path(path)
        if not self.path.exists():
            partial = self.path.with_name(self.path.name + ".partial")
            hint = " (an interrupted recording left a .partial file; record again)" if partial.exists() else ""
            raise FileNotFoundError(f"no dataset at {self.path}{hint}")
        try:
            self.f = h5py.File(self.path, "r")
        except OSError as exc:
            raise DatasetError(f"{self.path} is truncated or not an HDF5 file ({exc}); "
                               f"record it again with `mjdrive record`") from exc
        a = self.f.attrs
        if a.get("format") != FORMAT:
            raise DatasetError(f"{self.path} is not an mjdrive demonstration file (format={a.get('format')!r})")
        if int(a.get("format_version", -1)) != VERSION:
            raise DatasetError(f"{self.path} has format version {a.get('format_version')}, this mjdrive reads {VERSION}")
        if not a.get("complete", False):
            raise DatasetError(f"{self.path} was not finished (recording interrupted); record it again")
        self.task = str(a["task"])
        self.camera_config = json.loads(a["camera_config"])
        if camera_config is not None:
            asked = camera_config.to_dict()
            have = self.camera_config
            norm = (lambda d: json.loads(json.dumps(d)))  # tuples vs lists
            if have is None or norm(asked) != norm(have):
                raise DatasetError(f"{self.path} was recorded with cameras {have}, but {asked} was asked for; "
                                   f"record a dataset with that camera config or load without one")
        self.n_samples = int(a["n_samples"])
        self.episode_start = self.f["episodes/start"][:]
        self.episode_length = self.f["episodes/length"][:]
        try:
            lengths = {k: self.f[f"observations/{k}"].shape[0] for k in self.f["observations"]}
            lengths["actions"] = self.f["actions"].shape[0]
            if set(lengths.values()) != {self.n_samples}:
                raise DatasetError(f"{self.path} is inconsistent: dataset lengths {lengths} != {self.n_samples}")
            if "cameras" in self.f["observations"]:
                self.f["observations/cameras"][-1]  # a truncated file fails here
        except (KeyError, OSError) as exc:
            raise DatasetError(f"{self.path} is damaged ({exc}); record it again") from exc
        self.infractions = json.loads(a["infractions"])
        self.fingerprint = str(a["fingerprint"]) if "fingerprint" in a else self._legacy_fingerprint()

    def _legacy_fingerprint(self) -> str:
        h = hashlib.sha256()
        _hash_identity(h, self.f.attrs, {k: self.f[f"episodes/{k}"][:] for k in self.f["episodes"]})
        names = [f"observations/{k}" for k in sorted(self.f["observations"])] + ["actions", "executed_actions",
                                                                               "rewards", "poses"]
        for name in (n for n in names if n in self.f):
            d = self.f[name]
            _hash_array(h, name, self._read(name, 0, min(CHUNK, len(d))))
            _hash_array(h, name, self._read(name, max(0, len(d) - CHUNK), len(d)))
        return "legacy-sha256:" + h.hexdigest()

    def _read(self, name: str, a: int, b: int) -> np.ndarray:
        d = self.f[name]
        try:
            return d[a:b]
        except OSError as exc:  # h5py: a compressed chunk that does not inflate
            error = exc
        # name the damaged chunk, not the whole request: read chunk by chunk until one fails
        step = d.chunks[0] if d.chunks else max(1, b - a)
        lo, hi = a, b
        for c in range(a - a % step, b, step):
            try:
                d[max(a, c):min(b, c + step)]
            except OSError as exc:
                lo, hi, error = max(a, c), min(b, c + step), exc
                break
        raise DatasetError(f"{self.path} is damaged: samples {lo}..{hi - 1} of /{name} cannot be read "
                           f"({error}); record it again with `mjdrive record` (or copy it again if it "
                           f"was transferred)") from None

    @property
    def n_episodes(self) -> int:
        return len(self.episode_start)

    def keys(self):
        return list(self.f["observations"].keys())

    def episode_indices(self, episodes) -> np.ndarray:
        return np.concatenate([np.arange(self.episode_start[e], self.episode_start[e] + self.episode_length[e])
                               for e in episodes]) if len(episodes) else np.zeros(0, dtype=int)

    def split(self, val_fraction: float = 0.3, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Sample indices of a train / validation split by episode."""
        order = np.random.default_rng(seed).permutation(self.n_episodes)
        n_val = max(1, int(round(val_fraction * self.n_episodes))) if self.n_episodes > 1 else 0
        return self.episode_indices(np.sort(order[n_val:])), self.episode_indices(np.sort(order[:n_val]))

    def get(self, indices) -> tuple[dict, np.ndarray]:
        """(observations, actions) of sorted sample indices."""
        idx = np.sort(np.asarray(indices))
        # h5py's point selection re-reads compressed chunks per element; contiguous slices
        # decompress each chunk once
        breaks = np.flatnonzero(np.diff(idx) != 1) + 1
        runs = [(int(r[0]), int(r[-1]) + 1) for r in np.split(idx, breaks) if len(r)]

        def read(name):
            return np.concatenate([self._read(name, a, b) for a, b in runs]) if runs else self.f[name][:0]

        return {k: read(f"observations/{k}") for k in self.keys()}, read("actions")

    def batches(self, indices, batch_size: int = 128, shuffle: bool = True, seed: int = 0):
        """Yield (observations, actions) batches over `indices`. Shuffling is by chunk-aligned
        blocks so that each compressed chunk is read once per epoch."""
        indices = np.asarray(indices)
        blocks = [indices[i:i + CHUNK] for i in range(0, len(indices), CHUNK)]
        if shuffle:
            rng = np.random.default_rng(seed)
            blocks = [blocks[i] for i in rng.permutation(len(blocks))]
        per = max(1, batch_size // CHUNK)
        for i in range(0, len(blocks), per):
            yield self.get(np.concatenate(blocks[i:i + per]))

    def close(self):
        self.f.close()

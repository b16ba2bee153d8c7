"""Demonstration datasets: expert episodes recorded to HDF5, loaded in batches without torch.

Layout of a dataset file (format "mjdrive-demos", version 2), N samples in E episodes:

    /observations/cameras  the three camera images of every sample, stored by attrs["camera_codec"]:
           "jpeg" (the default): (ceil(N / 8),) variable-length uint8, one baseline JPEG per chunk
               of 8 samples: the chunk's 8 x 3 images tiled (rows = samples, columns = left,
               centre, right views), each padded to a multiple of 16 pixels by repeating its edge
               so no 16 x 16 JPEG block spans two images; attrs on the dataset: `frame_shape`
               (3, H, W, 3), `samples_per_chunk` 8, `quality` (70 unless asked). Lossy: mean abs
               error ~4 of 255 at 256x144, ~19 KB a sample against 69 KB with gzip. The default
               from 256x144 up (`default_codec`).
           "zstd": (N, 3, H, W, 3) uint8, lossless, HDF5 Zstandard filter (hdf5plugin) in chunks
               of 8 samples; ~59 KB a sample at 256x144, 14 KB at 96x54. The default below
               256x144.
           Version 1 files (no camera_codec attr) hold (N, 3, H, W, 3) uint8 gzip chunks of 8; they
           are read as they are. `benchmarks/dataset_codecs.py` measures the codecs.
    /observations/speed    (N, 1) float32      /observations/target  (N, 2) float32
    /observations/command  (N, 6) float32      /actions              (N, 2) float32 [steer, throttle]
    /observations/privileged (N, 3) float32: lateral offset, heading error, distance to the next junction
           (the task's `privileged` observation; for privileged critics, never for policies); files
           recorded before it came have none
    /executed_actions (N, 2) float32: what drove the car; /actions is the expert's action without
           its steering noise, the label to imitate (noise injection as in DART, Laskey et al. 2017)
    /rewards (N,) float32  /poses (N, 3) float64 [x, y, heading] of the car when observed
    /episodes/start (E,) int64, /episodes/length (E,), /episodes/seed (E,), /episodes/paper_score (E,)
    /checksums/observations/cameras (ceil(N / 8), 32) uint8: the sha256 of each stored JPEG entry
    attrs: format, format_version, task, town_spec, camera_config, expert_config (JSON),
           mjdrive_version, mujoco_version, dm_control_version, torch_version ("" when not
           installed; files before these have none), n_episodes, n_samples, infractions (JSON
           list per episode), complete,
           checksums ("fletcher32+sha256"), fingerprint ("sha256:<hex>", `content_fingerprint`)

Every chunk is verified when it is read: HDF5's fletcher32 filter is on every array (checked
by HDF5 itself, for any reader), and JPEG entries, which HDF5 cannot filter (variable-length
data lives outside the chunks), are checked against their sha256 in /checksums. A chunk that
fails raises DatasetError naming the file and its samples. The fingerprint is a hash of what
is read, computed on open and compared with the one stored at recording: the attrs, the
episode table and every array but the images, and for the images the checksums each read of
them is verified against. So a file that opens with its recorded fingerprint reads as recorded.

The fingerprint identifies a dataset by its content, not its path: the same file under another
path has the same fingerprint, a file re-recorded at the same path with other data another.

Files recorded before checksums (no `checksums` attr) still load, unverified: a damaged chunk
is found only if HDF5 cannot inflate it (zstd, gzip), a damaged JPEG entry only if it does not
decode, and a damaged uncompressed array not at all; their fingerprint is the one stored at
recording (a hash of what was written), not checked against the content. Files older still
get one computed on open from their attrs, episode table, array shapes and first and last
chunks ("legacy-sha256:<hex>", weaker but stable). Whatever the age, the attrs and the episode
table are validated against the file on open, before anything is allocated from them.

Samples are (observation, action) pairs: the observation the expert saw and the action it took.
Files are written under `PATH.partial` and renamed when complete, so an interrupted recording
never leaves a file under the final name.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import os
from pathlib import Path

import numpy as np

import mjdrive
from mjdrive.utils import atomic
from mjdrive.utils.atomic import check_output_file
from mjdrive.utils.errors import MissingFileError, UsageError
from mjdrive.utils.versions import package_versions

FORMAT, VERSION = "mjdrive-demos", 2
READABLE_VERSIONS = (1, 2)
OBS_KEYS = ("cameras", "speed", "target", "command", "privileged")  # privileged: files recorded since it came
CHUNK = 8
CODECS = ("jpeg", "zstd", "gzip")  # gzip: version 1's layout, kept for tests of old files
DEFAULT_QUALITY = 70
CAMERAS = "observations/cameras"
DIGESTS = "checksums/observations/cameras"  # sha256 of each JPEG entry
CHECKSUMS = "fletcher32+sha256"  # attrs["checksums"] of a verified file
# what each array holds per sample; any other array in a file is refused
PER_SAMPLE = {"observations/speed": (1,), "observations/target": (2,), "observations/command": (6,),
              "observations/privileged": (3,),
              "actions": (2,), "executed_actions": (2,), "rewards": (), "poses": (3,)}
REQUIRED = ("observations/speed", "observations/target", "observations/command", "actions", "episodes/start",
            "episodes/length")
EPISODE_COLUMNS = ("start", "length", "seed", "paper_score")
MAX_SIDE = 8192  # pixels: a frame side above it is a damaged header, not a camera
FIX = "record it again with `mjdrive record` (or copy it again if it was transferred)"


def default_codec(width: int, height: int) -> str:
    """How camera images are stored when no codec is given (benchmarks/dataset_codecs.py, real
    frames): from the paper's 256x144 up, JPEG at quality 70, ~19 KB a sample, which puts a
    10-episode 2.5 km route under 1 GB (no lossless codec measured comes near: Zstandard ~59 KB,
    WebP lossless ~51 KB, gzip 69 KB); below, lossless Zstandard, which at 96x54 takes about
    what gzip took (14 KB a sample) but decodes ~2.5x faster than gzip and than JPEG, and keeps
    the frames the policy will see at test time exact."""
    return "jpeg" if width * height >= 256 * 144 else "zstd"


class DatasetError(UsageError):
    """A dataset file that cannot be used as asked; the message names the fix."""


# the attrs that say what the data is; the fingerprint covers them
IDENTITY_ATTRS = ("format", "format_version", "task", "town_spec", "camera_config", "expert_config")


def _hash_array(h, name: str, array: np.ndarray) -> None:
    h.update(f"{name}|{array.dtype.str}|{array.shape[1:]}|{len(array)}".encode())
    h.update(np.ascontiguousarray(array).tobytes())


def _hash_identity(h, attrs, episodes: dict) -> None:
    for key in IDENTITY_ATTRS:
        h.update(f"{key}={attrs.get(key)!s}".encode())
    if "camera_codec" in attrs:  # version 2 on; absent, version 1's fingerprints stay as they were
        h.update(f"camera_codec={attrs['camera_codec']!s}".encode())
    for key in sorted(episodes):
        _hash_array(h, f"episodes/{key}", np.asarray(episodes[key], dtype=np.int64))


def _plain(value):
    """An attr as plain Python, hashed the same on every numpy and h5py version."""
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value.item() if isinstance(value, np.generic) else value


def _whole(value, lo: int, hi: float = math.inf) -> bool:
    """Whether an attr is a whole number (not a bool) from lo to hi."""
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, np.integer)) and lo <= value <= hi


def _hash_attrs(h, name: str, attrs, skip=()) -> None:
    for key in sorted(k for k in attrs if k not in skip):
        h.update(json.dumps([name, key, _plain(attrs[key])]).encode())


def dataset_names(f) -> list[str]:
    """Every array in the file, sorted."""
    import h5py

    names = []
    f.visititems(lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset) else None)
    return sorted(names)


def _chunk_checksums(d, path) -> bytes:
    """The fletcher32 checksum HDF5 stores at the end of each chunk of `d`, with the chunk's
    place: what every read of the chunk is verified against. Read from the file's bytes, so
    that hashing the images costs one 4-byte read a chunk, not decoding them."""
    infos = []
    try:
        d.id.chunk_iter(infos.append)  # one pass (HDF5 >= 1.12.3)
    except (AttributeError, NotImplementedError, RuntimeError):  # one index lookup a chunk
        infos = [d.id.get_chunk_info(i) for i in range(d.id.get_num_chunks())]
    parts = []
    with open(path, "rb") as fh:
        for info in sorted(infos, key=lambda i: i.chunk_offset):
            fh.seek(info.byte_offset + info.size - 4)
            parts.append(f"{info.chunk_offset}|{info.filter_mask}|".encode() + fh.read(4))
    return b"".join(parts)


def content_fingerprint(f, arrays: dict, path) -> str:
    """"sha256:<hex>" of a verified file as it reads: every attr but the fingerprint, every
    array's name, dtype, shape and attrs, the content of `arrays` (every array but the images,
    as read) and, for the images, the checksums their reads are verified against (the sha256
    of each JPEG entry is one of `arrays`; HDF5-filtered images give their chunks' fletcher32)."""
    h = hashlib.sha256()
    _hash_attrs(h, "/", f.attrs, skip=("fingerprint",))
    for name in dataset_names(f):
        d = f[name]
        _hash_attrs(h, name, d.attrs)
        if name in arrays:
            _hash_array(h, name, arrays[name])
        else:
            h.update(f"{name}|{d.dtype.str}|{d.shape}".encode())
            if d.dtype.kind != "O":  # JPEG entries: checked against their sha256 in `arrays`
                h.update(_chunk_checksums(d, path))
    return "sha256:" + h.hexdigest()


def _digest(data: np.ndarray) -> np.ndarray:
    return np.frombuffer(hashlib.sha256(data.tobytes()).digest(), dtype=np.uint8)


# -- camera codecs ------------------------------------------------------------------------------
def _pad16(n: int) -> int:
    return -(-n // 16) * 16


def encode_chunk(frames: np.ndarray, quality: int = DEFAULT_QUALITY) -> np.ndarray:
    """(n, V, H, W, 3) uint8 frames -> one JPEG (uint8 bytes) of the n x V images tiled.

    One JPEG per chunk rather than per image: one decoder call per 8 samples instead of 24 makes
    loading ~1.3x faster and the file ~5% smaller (measured). Edge padding to multiples of 16
    keeps every 16 x 16 block (4:2:0 chroma) inside one image, so no view bleeds into another."""
    from PIL import Image

    n, v, h, w, c = frames.shape
    H, W = _pad16(h), _pad16(w)
    padded = np.pad(frames, ((0, 0), (0, 0), (0, H - h), (0, W - w), (0, 0)), mode="edge")
    tile = padded.transpose(0, 2, 1, 3, 4).reshape(n * H, v * W, c)
    buf = io.BytesIO()
    Image.fromarray(tile).save(buf, format="JPEG", quality=int(quality), subsampling=2, optimize=True)
    return np.frombuffer(buf.getvalue(), dtype=np.uint8)


def decode_chunk(data: np.ndarray, frame_shape) -> np.ndarray:
    """The inverse of encode_chunk: (n, V, H, W, 3) uint8."""
    from PIL import Image

    v, h, w, c = (int(x) for x in frame_shape)
    H, W = _pad16(h), _pad16(w)
    image = Image.open(io.BytesIO(data.tobytes()))
    # convert() copies even an RGB image, which doubled the decode time (measured at 256x144)
    tile = np.asarray(image if image.mode == "RGB" else image.convert("RGB"))
    if tile.shape[1] != v * W or tile.shape[0] % H:
        raise UsageError(f"a {tile.shape[1]}x{tile.shape[0]} JPEG does not hold {v} views of {w}x{h}")
    return tile.reshape(-1, H, v, W, c).transpose(0, 2, 1, 3, 4)[:, :, :h, :w]


def _zstd():
    import hdf5plugin  # registers the filter with HDF5 (a no-op after the first import)

    return hdf5plugin.Zstd(clevel=9)


# -- recording ----------------------------------------------------------------------------------
class DatasetWriter:
    """Writes a dataset file; `codec` is how camera images are stored ("jpeg" with `quality`, or
    "zstd" lossless; "gzip" writes version 1's layout). `checksums=False` writes the layout of
    the files recorded before checksums, kept for tests that such files still load."""

    def __init__(self, path, task: str, camera_config, town_spec, expert_config, cameras: bool = True,
                 codec: str | None = None, quality: int = DEFAULT_QUALITY, checksums: bool = True):
        import h5py

        codec = codec or default_codec(camera_config.width, camera_config.height)
        check_codec(codec, quality)
        self.path = Path(path)
        self.partial = self.path.with_name(self.path.name + ".partial")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = _WriteGuard(self.partial)
        try:
            self.f = h5py.File(self._file, "w")
            self.f.attrs.update(format=FORMAT, format_version=VERSION if codec != "gzip" else 1, task=task,
                                complete=False, mjdrive_version=mjdrive.__version__,
                                **{k: v or "" for k, v in package_versions().items()},  # "": not installed
                                town_spec=json.dumps(town_spec.to_dict()),
                                camera_config=json.dumps(camera_config.to_dict() if cameras else None),
                                expert_config=json.dumps(dataclasses.asdict(expert_config)))
            if codec != "gzip":
                self.f.attrs["camera_codec"] = codec
        except BaseException:  # a SIGTERM or Ctrl-C while the file is being made leaves no part of it
            self.abort()
            raise
        self.cameras = cameras
        self.codec, self.quality = codec, int(quality)
        self.checksums = checksums and codec != "gzip"
        self._pending = None  # jpeg: frames of the chunk not yet full (chunks span episodes)
        self.n = 0
        self.episodes: list[dict] = []
        self._sets = {}
        # files without checksums: hashed as written (reading the finished file back would cost
        # decoding every image); with them, the fingerprint is the content's, taken on close
        self._hash = None if self.checksums else hashlib.sha256()

    def _append(self, name, array, compress=False):
        array = np.asarray(array)
        if name not in self._sets:
            kwargs = dict(fletcher32=True) if self.checksums else {}
            if compress and self.codec == "zstd":
                kwargs.update(compression=_zstd(), chunks=(CHUNK,) + array.shape[1:])
            elif compress:
                kwargs.update(compression="gzip", compression_opts=4, shuffle=False, chunks=(CHUNK,) + array.shape[1:])
            self._sets[name] = self.f.create_dataset(name, shape=(0,) + array.shape[1:],
                                                     maxshape=(None,) + array.shape[1:],
                                                     dtype=array.dtype, **kwargs)
        if self._hash is not None:
            _hash_array(self._hash, name, array)
        ds = self._sets[name]
        ds.resize(ds.shape[0] + len(array), axis=0)
        ds[-len(array):] = array

    def _append_jpeg(self, frames, final: bool = False):
        import h5py

        name = CAMERAS
        frames = np.asarray(frames, dtype=np.uint8)
        if name not in self._sets:
            d = self.f.create_dataset(name, shape=(0,), maxshape=(None,), chunks=(64,),
                                      dtype=h5py.vlen_dtype(np.uint8))
            d.attrs.update(frame_shape=frames.shape[1:], samples_per_chunk=CHUNK, quality=self.quality)
            self._sets[name] = d
        if len(frames) and self._hash is not None:
            _hash_array(self._hash, name, frames)  # what the expert saw; the codec is in the attrs
        if self._pending is not None and len(self._pending):
            frames = np.concatenate([self._pending, frames])
        full = len(frames) if final else len(frames) - len(frames) % CHUNK
        d = self._sets[name]
        chunks = [encode_chunk(frames[i:i + CHUNK], self.quality) for i in range(0, full, CHUNK)]
        if chunks:
            d.resize(d.shape[0] + len(chunks), axis=0)
            d[-len(chunks):] = chunks
            if self.checksums:  # HDF5 cannot filter variable-length data: a checksum of our own
                self._append(DIGESTS, np.stack([_digest(c) for c in chunks]))
        self._pending = frames[full:]

    def add_episode(self, observations: dict, actions, rewards, poses, seed: int, infractions: list,
                    paper_score: int, executed_actions=None):
        n = len(actions)
        for k in OBS_KEYS:
            if k == "cameras" and not self.cameras or k not in observations:
                continue
            if k == "cameras" and self.codec == "jpeg":
                self._append_jpeg(observations[k])
            else:
                self._append(f"observations/{k}", observations[k], compress=(k == "cameras"))
        self._append("actions", np.asarray(actions, dtype=np.float32))
        self._append("executed_actions", np.asarray(actions if executed_actions is None else executed_actions,
                                                    dtype=np.float32))
        self._append("rewards", np.asarray(rewards, dtype=np.float32))
        self._append("poses", np.asarray(poses, dtype=np.float64))
        self.episodes.append(dict(start=self.n, length=n, seed=seed, paper_score=paper_score,
                                  infractions=infractions))
        self.n += n
        self._check_written()

    def _check_written(self):
        if self._file.error is not None:
            raise atomic.disk_full(self.path) if atomic.is_disk_full(self._file.error) else self._file.error

    def close(self):
        """Finish the file and move it under its final name."""
        f = self.f
        if self.cameras and self.codec == "jpeg" and self._pending is not None:
            self._append_jpeg(self._pending[:0], final=True)  # the last, partial chunk
        table = {key: np.array([e[key] for e in self.episodes], dtype=np.int64)
                 for key in ("start", "length", "seed", "paper_score")}
        for key, column in table.items():
            f.create_dataset(f"episodes/{key}", data=column, **(dict(fletcher32=True) if self.checksums else {}))
        f.attrs.update(n_episodes=len(self.episodes), n_samples=self.n,
                       infractions=json.dumps([e["infractions"] for e in self.episodes]), complete=True)
        if self.checksums:
            f.attrs["checksums"] = CHECKSUMS
            f.flush()  # the chunks' checksums are read from the file
            self._check_written()
            arrays = {name: f[name][()] for name in dataset_names(f) if name != CAMERAS}
            f.attrs["fingerprint"] = content_fingerprint(f, arrays, self.partial)
        else:
            _hash_identity(self._hash, f.attrs, table)
            f.attrs["fingerprint"] = "sha256:" + self._hash.hexdigest()
        f.close()
        self._file.close()
        self._check_written()
        os.replace(self.partial, self.path)

    def abort(self):
        try:
            if hasattr(self, "f"):  # not there when opening it was interrupted
                self.f.close()
        finally:
            try:
                self._file.close()
            finally:
                self.partial.unlink(missing_ok=True)


class _WriteGuard:
    """The file HDF5 writes through (h5py's fileobj driver). HDF5 cannot recover from a failed
    write: the file stays dirty and the library crashes the process at exit (SIGSEGV) while
    flushing it again. So the first failed write (a full disk) is kept in `error` and every write
    reports success; HDF5 then closes cleanly and the writer raises `error`, removing the file."""

    def __init__(self, path):
        self.raw = open(path, "w+b", buffering=0)  # unbuffered: a failed write fails here, not later
        self.error: OSError | None = None

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        done = 0
        while self.error is None and done < len(view):
            try:
                done += self.raw.write(view[done:])
            except OSError as exc:
                self.error = exc
        return len(view)

    def read(self, n=-1):
        return self.raw.read(n)

    def readinto(self, buffer):
        return self.raw.readinto(buffer)

    def seek(self, offset, whence=0):
        return self.raw.seek(offset, whence)

    def tell(self):
        return self.raw.tell()

    def truncate(self, size=None):
        try:
            return self.raw.truncate(size)
        except OSError as exc:
            self.error = self.error or exc
            return self.raw.tell() if size is None else size

    def flush(self):
        pass  # unbuffered

    def close(self):
        self.raw.close()


def check_codec(codec: str | None, quality: int = DEFAULT_QUALITY) -> None:
    if codec is not None and codec not in CODECS:
        raise UsageError(f"camera codec must be one of {', '.join(CODECS[:2])} (gzip: the old layout), got {codec!r}")
    if isinstance(quality, bool) or not isinstance(quality, (int, np.integer)) or not 1 <= quality <= 95:
        raise UsageError(f"JPEG quality must be a whole number from 1 to 95, got {quality!r}")


def _finite_nonneg(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value >= 0


def record(task: str, episodes: int, out, seed: int = 0, camera_size=(256, 144), cameras: bool = True,
           steer_noise: float = 0.01, progress: bool = True, codec: str | None = None,
           quality: int = DEFAULT_QUALITY, checksums: bool = True, speed_pid=None) -> dict:
    """Record `episodes` expert episodes of `task` (seeds seed, seed+1, ...) into `out`; camera
    images stored with `codec` ("jpeg" at `quality`, or "zstd", lossless; default
    `default_codec(w, h)`). `speed_pid`: the expert's throttle gains (kp, ki, kd), default
    ExpertConfig's; ki 0 makes the throttle label a function of what the policy observes (with ki > 0
    and executed noise the labels carry the integral's wind-up: docs/reproduction/label_bias.py).
    `checksums=False`: the unverified layout of older files (for tests)."""
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise UsageError(f"episodes must be a whole number of at least 1, got {episodes!r}")
    if not _finite_nonneg(steer_noise):
        raise UsageError(f"steer_noise must be a finite number >= 0, got {steer_noise!r}")
    if speed_pid is not None and not (len(speed_pid) == 3 and all(map(_finite_nonneg, speed_pid))):
        raise UsageError(f"speed_pid must be three finite gains >= 0 (kp, ki, kd), got {speed_pid!r}")
    # checked before recording: a path that cannot take the file would lose the whole recording
    check_output_file(out)
    check_codec(codec, quality)
    import mjdrive.tasks
    from mjdrive.data.expert import Expert, ExpertConfig
    from mjdrive.rules.scoring import paper_score
    from mjdrive.sim.sensors import CameraConfig
    from tqdm import tqdm

    # the privileged state too, for critics that read it (--critic-input state); policies do not
    env = mjdrive.tasks.load(task, seed=seed, cameras=cameras, camera_size=camera_size, privileged=True)
    config = ExpertConfig(steer_noise=steer_noise)
    if speed_pid is not None:
        config = dataclasses.replace(config, speed_pid=tuple(map(float, speed_pid)))
    t = env.task
    total_infractions = 0
    writer = bar = None
    try:  # an interrupt anywhere from here on leaves no partial file (the writer cleans up its own opening)
        writer = DatasetWriter(out, task, t.cameras or CameraConfig(), t.network.spec, config, cameras,
                               codec=codec, quality=quality, checksums=checksums)
        bar = tqdm(total=episodes, desc=f"record {task}", unit="episode", disable=not progress)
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
        if writer is not None:
            writer.abort()
        raise
    finally:
        if bar is not None:
            bar.close()
    return {"path": str(out), "episodes": episodes, "samples": writer.n,
            "size_mb": round(Path(out).stat().st_size / 1e6, 1), "infractions": total_infractions}


def recode(src, dst, codec: str | None = None, quality: int = DEFAULT_QUALITY) -> dict:
    """Copy dataset `src` (any readable version) to `dst` with camera images stored by `codec`
    (default `default_codec` of its size): how a version 1 gzip file becomes a smaller, faster one
    without driving again. Episodes, seeds, infractions and the recording's attrs are kept."""
    from types import SimpleNamespace

    from mjdrive.data.expert import ExpertConfig

    check_output_file(dst)
    check_codec(codec, quality)
    ds = DemoDataset(src)
    a = ds.f.attrs
    cams = ds.camera_config
    cam = SimpleNamespace(width=cams["width"], height=cams["height"], to_dict=lambda: cams) if cams else None
    spec = SimpleNamespace(to_dict=lambda: json.loads(a["town_spec"]))
    writer = DatasetWriter(dst, ds.task, cam or SimpleNamespace(width=0, height=0, to_dict=lambda: None), spec,
                           ExpertConfig(), cameras=cam is not None, codec=codec, quality=quality)
    writer.f.attrs["expert_config"] = a["expert_config"]  # the recording's, not today's defaults
    try:
        scores = ds.f["episodes/paper_score"][:]
        seeds = ds.f["episodes/seed"][:]
        for e in range(ds.n_episodes):
            idx = ds.episode_indices([e])
            obs, actions = ds.get(idx)
            lo, hi = int(idx[0]), int(idx[-1]) + 1
            extra = {k: ds.f[k][lo:hi] for k in ("executed_actions", "rewards", "poses")}
            writer.add_episode(obs, actions, extra["rewards"], extra["poses"], int(seeds[e]), ds.infractions[e],
                               int(scores[e]), extra["executed_actions"])
        writer.close()
    except BaseException:
        writer.abort()
        raise
    finally:
        ds.close()
    return {"path": str(dst), "samples": writer.n, "size_mb": round(Path(dst).stat().st_size / 1e6, 1)}


def check_task(ds, task: str, allow_other: bool = False) -> None:
    """Refuse demonstrations of another task than the one a run trains on: long-route
    demonstrations given to a short-route run were taken silently, and the policy then imitated
    a drive it never makes. `allow_other`: learning `task` from them is meant."""
    if ds.task != task and not allow_other:
        raise DatasetError(f"{ds.path} holds demonstrations of {ds.task}, but the run trains on {task}: record "
                           f"demonstrations of {task} (mjdrive record --task {task}) and pass those, or pass "
                           f"--allow-other-task (allow_other=True) if learning {task} from {ds.task} is meant")


# -- loading ------------------------------------------------------------------------------------
class DemoDataset:
    """A recorded dataset, checked on open. `camera_config` (if given) must match the file's."""

    def __init__(self, path, camera_config=None):
        import h5py

        self.path = Path(path)
        if not self.path.exists():
            partial = self.path.with_name(self.path.name + ".partial")
            hint = " (an interrupted recording left a .partial file; record again)" if partial.exists() else ""
            raise MissingFileError(f"no dataset at {self.path}{hint}")
        try:
            self.f = h5py.File(self.path, "r")
        except OSError as exc:
            raise DatasetError(f"{self.path} is truncated or not an HDF5 file ({exc}); "
                               f"record it again with `mjdrive record`") from exc
        try:
            self._check(camera_config)
        except BaseException as exc:
            # closed, or HDF5 would hand this open file, its cached metadata included, to the
            # next open of the same path
            self.f.close()
            if isinstance(exc, (KeyError, OSError, RuntimeError)):  # h5py: damaged structure
                raise DatasetError(f"{self.path} is damaged ({exc}); {FIX}") from exc
            raise

    def _check(self, camera_config) -> None:
        """Everything `__init__` promises: the attrs, the arrays and the episode table checked
        against the file, every array but the images read (and verified), the fingerprint."""
        a = self.f.attrs
        if a.get("format") != FORMAT:
            raise DatasetError(f"{self.path} is not an mjdrive demonstration file (format={a.get('format')!r})")
        version = a.get("format_version")
        if not isinstance(version, (int, np.integer)) or int(version) not in READABLE_VERSIONS:
            raise DatasetError(f"{self.path} has format version {a.get('format_version')}, this mjdrive "
                               f"{mjdrive.__version__} reads versions {', '.join(map(str, READABLE_VERSIONS))}; "
                               f"upgrade mjdrive (pip install -U mjdrive) or record the dataset again")
        if not a.get("complete", False):
            raise DatasetError(f"{self.path} was not finished (recording interrupted); record it again")
        self.task = a.get("task")
        if not isinstance(self.task, str) or not self.task:
            raise self._bad("attribute task", f"is {self.task!r}, not a task name")
        self.camera_config = self._json_attr("camera_config", (dict, type(None)))
        self.town_spec, self.expert_config = (self._json_attr(key, dict) for key in ("town_spec", "expert_config"))
        if camera_config is not None:
            asked = camera_config.to_dict()
            have = self.camera_config
            norm = (lambda d: json.loads(json.dumps(d)))  # tuples vs lists
            if have is None or norm(asked) != norm(have):
                raise DatasetError(f"{self.path} was recorded with cameras {have}, but {asked} was asked for; "
                                   f"record a dataset with that camera config or load without one")
        self.camera_codec = str(a.get("camera_codec", "gzip"))
        if self.camera_codec not in CODECS:
            raise DatasetError(f"{self.path} stores camera images as {self.camera_codec!r}, which this mjdrive "
                               f"{mjdrive.__version__} cannot decode; upgrade mjdrive or record the dataset again")
        if self.camera_codec == "zstd":
            try:
                import hdf5plugin  # noqa: F401  registers the Zstandard filter with HDF5
            except ImportError:
                raise DatasetError(f"{self.path} is compressed with Zstandard: pip install hdf5plugin") from None
        # decoded camera chunks that a batch used only part of, by chunk index (oldest first): the
        # rest of such a chunk is usually the next batch's start
        self._chunks: dict[int, np.ndarray] = {}
        self._scratch = None  # a reused buffer for HDF5 chunk reads (fresh arrays cost page faults)
        self._layout: dict = {}  # facts of the file read once: h5py group and attr lookups cost ~0.3 ms
        self._small: dict[str, np.ndarray] = {}  # every array but the images, read whole on open
        self._dsets: dict = {}  # h5py lookups by name cost ~1 ms each: done once
        self.checksums = a.get("checksums") == CHECKSUMS
        # everything a read would allocate from is checked against the file before it is read
        self.n_samples = self._check_arrays()
        self.episode_start, self.episode_length = self._episode_table()
        self._small = {name: self._read(name, 0, self.f[name].shape[0])  # verified as read
                       for name in dataset_names(self.f) if name != CAMERAS}
        if "cameras" in self.f["observations"]:
            self._read(CAMERAS, self.n_samples - 1, self.n_samples)  # a truncated file fails here
        self.infractions = self._json_attr("infractions", list)
        if len(self.infractions) != self.n_episodes:
            raise self._bad("attribute infractions", f"lists {len(self.infractions)} episodes, the episode table "
                                                     f"{self.n_episodes}")
        self.fingerprint = self._verified_fingerprint() if self.checksums else (
            str(a["fingerprint"]) if "fingerprint" in a else self._legacy_fingerprint())

    # -- checks on open: every field a read allocates from, against the file --------------------
    def _bad(self, field: str, problem: str) -> DatasetError:
        return DatasetError(f"{self.path} is damaged: {field} {problem}; {FIX}")

    def _json_attr(self, key: str, kinds):
        """Attr `key` parsed as JSON, which must be one of `kinds` (types)."""
        try:
            value = json.loads(self.f.attrs[key])
        except KeyError:
            raise self._bad(f"attribute {key}", "is missing") from None
        except (TypeError, ValueError) as exc:  # JSONDecodeError is a ValueError
            raise self._bad(f"attribute {key}", f"is not JSON ({exc})") from None
        if not isinstance(value, kinds):
            wanted = " or ".join("null" if k is type(None) else k.__name__ for k in kinds)
            raise self._bad(f"attribute {key}", f"is a JSON {type(value).__name__}, not {wanted}")
        return value

    def _count_attr(self, key: str) -> int:
        value = self.f.attrs.get(key)
        if not _whole(value, 1):
            raise self._bad(f"attribute {key}", f"is {_plain(value)!r}, not a whole number >= 1")
        return int(value)

    def _stored(self, name: str):
        """Dataset `name`, refused when its declared size is more than the file stores for it
        (an uncompressed array stores at least its bytes): what bounds everything read from it."""
        d = self.f[name]
        declared = d.size * d.dtype.itemsize
        if d.dtype.kind != "O" and d.compression is None and d.id.get_storage_size() < declared:
            raise self._bad(f"/{name}", f"declares shape {d.shape} ({declared} bytes) but the file stores "
                                        f"{d.id.get_storage_size()} bytes of it")
        return d

    def _check_arrays(self) -> int:
        """The number of samples, after checking every array's shape against it and the images'
        against the camera config."""
        n = self._count_attr("n_samples")
        names = dataset_names(self.f)
        known = {*PER_SAMPLE, CAMERAS, DIGESTS, *(f"episodes/{k}" for k in EPISODE_COLUMNS)}
        for name in names:
            if name not in known:
                raise self._bad(f"/{name}", "is not an array mjdrive writes")
        for name in REQUIRED:
            if name not in names:
                raise self._bad(f"/{name}", "is missing")
        for name in (x for x in PER_SAMPLE if x in names):
            d = self._stored(name)
            if d.shape != (n, *PER_SAMPLE[name]):
                raise self._bad(f"/{name}", f"has shape {d.shape}, not {(n, *PER_SAMPLE[name])} (attribute n_samples "
                                            f"is {n})")
        if self.checksums and self.jpeg != (DIGESTS in names):
            raise self._bad(f"/{DIGESTS}", "is missing" if self.jpeg else "is there without JPEG images")
        self._check_cameras(n)
        return n

    def _check_cameras(self, n: int) -> None:
        cams = self.camera_config
        if ("cameras" in self.f["observations"]) != (cams is not None):
            images = "holds" if cams is None else "has no"
            raise self._bad("attribute camera_config", f"is {cams} but the file {images} camera images")
        if cams is None:
            return
        side = {k: cams.get(k) for k in ("width", "height")}
        for k, v in side.items():
            if not _whole(v, 8, MAX_SIDE):
                raise self._bad(f"attribute camera_config {k}", f"is {v!r}, not a whole number of pixels from 8 to "
                                                                f"{MAX_SIDE}")
        frame = (3, side["height"], side["width"], 3)
        d = self.f[CAMERAS]
        if not self.jpeg:  # a chunk is what a read decodes at once
            if d.shape != (n, *frame) or d.dtype != np.uint8 or not d.chunks or not 1 <= d.chunks[0] <= 1024:
                raise self._bad(f"/{CAMERAS}", f"holds {d.dtype} {d.shape} in chunks of {d.chunks}, not uint8 "
                                               f"{(n, *frame)} (n_samples, camera_config) in chunks of 1 to 1024")
            return
        shape = np.asarray(d.attrs.get("frame_shape"))
        if shape.shape != (4,) or shape.dtype.kind not in "iu" or tuple(int(x) for x in shape) != frame:
            raise self._bad(f"/{CAMERAS} attribute frame_shape", f"is {shape.tolist()}, not {list(frame)} "
                                                                 f"(camera_config {side['width']}x{side['height']})")
        per = d.attrs.get("samples_per_chunk")
        if not _whole(per, 1, 1024):
            raise self._bad(f"/{CAMERAS} attribute samples_per_chunk", f"is {_plain(per)!r}, not a whole number "
                                                                       f"from 1 to 1024")
        entries = -(-n // int(per))
        if d.shape != (entries,):
            raise self._bad(f"/{CAMERAS}", f"holds {d.shape[0]} entries, not {entries} ({n} samples, {per} an entry)")
        if self.checksums and self.f[DIGESTS].shape != (entries, 32):
            raise self._bad(f"/{DIGESTS}", f"has shape {self.f[DIGESTS].shape}, not {(entries, 32)}")

    def _episode_table(self) -> tuple[np.ndarray, np.ndarray]:
        """(start, length) of every episode, checked to tile the samples: episodes are stored one
        after another, each at least one sample long."""
        n, count = self.n_samples, self._count_attr("n_episodes")
        for key in (k for k in EPISODE_COLUMNS if f"episodes/{k}" in self.f):
            d = self._stored(f"episodes/{key}")
            if d.shape != (count,) or d.dtype.kind not in "iu":
                raise self._bad(f"/episodes/{key}", f"holds {d.dtype} {d.shape}, not {count} whole numbers (attribute "
                                                    f"n_episodes)")
        if count > n:
            raise self._bad("attribute n_episodes", f"is {count}, more than the {n} samples (attribute n_samples)")
        start = self._read("episodes/start", 0, count).astype(np.int64)
        length = self._read("episodes/length", 0, count).astype(np.int64)
        wrong = np.flatnonzero((length < 1) | (length > n))
        if len(wrong):
            e = wrong[0]
            raise self._bad(f"/episodes/length[{e}]", f"is {length[e]}, not from 1 to the {n} samples the file holds")
        begins = np.r_[0, np.cumsum(length)[:-1]]  # at most n * n: no overflow below 3e9 samples
        wrong = np.flatnonzero(start != begins)
        if len(wrong):
            e = wrong[0]
            raise self._bad(f"/episodes/start[{e}]", f"is {start[e]}, not {begins[e]} (episodes are stored one after "
                                                     f"another from sample 0)")
        if start[-1] + length[-1] != n:
            raise self._bad("/episodes/length", f"adds up to {start[-1] + length[-1]} samples, the file holds {n} "
                                                f"(attribute n_samples)")
        return start, length

    def _verified_fingerprint(self) -> str:
        """The content's fingerprint, which must be the one stored at recording; when it is not,
        the chunk whose checksum changed is named if there is one."""
        computed = content_fingerprint(self.f, self._small, self.path)
        stored = self.f.attrs.get("fingerprint")
        if stored is not None and str(stored) != computed:
            self.verify()
            raise DatasetError(f"{self.path} has changed since it was recorded: its content hashes to {computed}, "
                               f"not to its recorded fingerprint {stored}; {FIX}")
        return computed

    def verify(self) -> None:
        """Read every stored image chunk against its checksum (JPEG entries are not decoded):
        DatasetError naming the first damaged samples. The other arrays are verified on open.
        A file without checksums gets only what HDF5's filters catch."""
        if "cameras" not in self.f["observations"]:
            return
        for c in range(-(-self.n_samples // self.camera_chunk)):
            if not self.jpeg:
                self._read_chunk(c)
                continue
            try:
                self._entry(c)
            except (OSError, ValueError) as exc:
                raise self._damaged(*self._chunk_rows(c), exc) from None

    def _chunk_rows(self, c: int) -> tuple[int, int]:
        """The samples lo..hi-1 that stored image chunk c holds."""
        per = self.camera_chunk
        return c * per, min(self.n_samples, (c + 1) * per)

    @property
    def jpeg(self) -> bool:
        return self.camera_codec == "jpeg" and "cameras" in self.f["observations"]

    @property
    def _per_chunk(self) -> int:
        return int(self.f["observations/cameras"].attrs["samples_per_chunk"])

    @property
    def frame_shape(self) -> tuple | None:
        """(3, H, W, 3) of a sample's camera images, whatever the codec; None without cameras."""
        if "cameras" not in self.f["observations"]:
            return None
        d = self.f["observations/cameras"]
        return tuple(int(x) for x in d.attrs["frame_shape"]) if self.jpeg else tuple(d.shape[1:])

    def sample_nbytes(self, keys=None) -> int:
        """Bytes one decoded sample takes in memory (observations of `keys`, default all), for
        deciding whether a dataset fits in memory; the stored sizes say nothing about it."""
        total = 0
        for k in keys if keys is not None else self.keys():
            d = self.f[f"observations/{k}"]
            shape = self.frame_shape if k == "cameras" else d.shape[1:]
            total += int(np.prod(shape)) * (1 if k == "cameras" else d.dtype.itemsize)
        return total

    def _dset(self, name: str):
        if name not in self._dsets:
            self._dsets[name] = self.f[name]
        return self._dsets[name]

    @property
    def camera_chunk(self) -> int:
        """Samples per stored camera chunk: the unit the file decodes in (8 as mjdrive writes)."""
        if "chunk" not in self._layout:
            d = self._dset("observations/cameras")
            self._layout.update(chunk=self._per_chunk if self.jpeg else (d.chunks[0] if d.chunks else CHUNK),
                                jpeg=self.jpeg, frame_shape=self.frame_shape, keys=self.keys())
        return self._layout["chunk"]

    def _damaged(self, lo: int, hi: int, exc, name: str = CAMERAS) -> DatasetError:
        rows = "episodes" if name.startswith("episodes/") else "entries" if name == DIGESTS else "samples"
        return self._bad(f"{rows} {lo}..{hi - 1} of /{name}", f"cannot be read ({exc})")

    def _entry(self, c: int) -> np.ndarray:
        """JPEG entry c's bytes, checked against their sha256 when the file has checksums."""
        data = self._dset(CAMERAS)[c]
        digests = self._small.get(DIGESTS)
        if digests is not None and not np.array_equal(_digest(data), digests[c]):
            raise ValueError("its sha256 is not the one recorded")
        return data

    def _read_chunk(self, c: int, into=None) -> np.ndarray:
        """Chunk c's frames decoded (written to `into` when given). Whole chunks only: HDF5
        decodes a whole chunk for any part of it read, and its chunk cache (1 MiB in HDF5 1.14,
        8 MiB in 2.0) is no help over a 2.4 GB dataset, so the per-block reads this replaced
        decoded most chunks twice when episode starts fell off the chunk grid."""
        d = self._dset(CAMERAS)
        per = self.camera_chunk
        lo, hi = self._chunk_rows(c)
        try:
            if self._layout["jpeg"]:
                frames = decode_chunk(self._entry(c), self._layout["frame_shape"])
                if len(frames) != hi - lo:
                    raise ValueError(f"chunk {c} holds {len(frames)} samples, not {hi - lo}")
                if into is not None:
                    into[...] = frames
                return frames
            if into is None:
                if self._scratch is None:
                    self._scratch = np.empty((per,) + d.shape[1:], dtype=d.dtype)
                into = self._scratch[:hi - lo]
            d.read_direct(into, np.s_[lo:hi], np.s_[0:hi - lo])
            return into
        except (OSError, ValueError) as exc:
            raise self._damaged(lo, hi, exc) from None

    def _read_cameras(self, idx: np.ndarray) -> np.ndarray:
        """Frames of sorted sample indices (repeats allowed): each chunk they touch decoded once,
        straight into the result when all of it is wanted."""
        per = self.camera_chunk
        out = np.empty((len(idx),) + self._layout["frame_shape"], dtype=np.uint8)
        chunk = idx // per
        bounds = np.flatnonzero(np.diff(chunk)) + 1
        for p0, p1 in zip(np.r_[0, bounds], np.r_[bounds, len(idx)]):
            c = int(chunk[p0])
            rows = idx[p0:p1] - c * per
            whole = p1 - p0 == min(per, self.n_samples - c * per) and rows[-1] - rows[0] == p1 - p0 - 1
            if c in self._chunks:
                out[p0:p1] = self._chunks[c][rows]
            elif whole:
                self._read_chunk(c, into=out[p0:p1])
            else:
                frames = self._read_chunk(c)
                out[p0:p1] = frames[rows]
                self._chunks[c] = frames.copy() if frames.base is self._scratch else frames
                while len(self._chunks) > 4:  # a batch leaves one, or a few at a split's edges
                    del self._chunks[next(iter(self._chunks))]
        return out

    def _read_jpeg(self, a: int, b: int) -> np.ndarray:
        return self._read_cameras(np.arange(a, b))

    def _legacy_fingerprint(self) -> str:
        h = hashlib.sha256()
        _hash_identity(h, self.f.attrs, {k: self.f[f"episodes/{k}"][:] for k in self.f["episodes"]})
        names = [f"observations/{k}" for k in sorted(self.f["observations"])] + ["actions", "executed_actions",
                                                                               "rewards", "poses"]
        for name in (n for n in names if n in self.f):
            n = self.n_samples  # every array holds one row per sample (a JPEG entry holds 8)
            _hash_array(h, name, self._read(name, 0, min(CHUNK, n)))
            _hash_array(h, name, self._read(name, max(0, n - CHUNK), n))
        return "legacy-sha256:" + h.hexdigest()

    def _read(self, name: str, a: int, b: int) -> np.ndarray:
        if name == "observations/cameras" and self.jpeg:
            return self._read_jpeg(a, b)
        d = self._dset(name)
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
        raise self._damaged(lo, hi, error, name) from None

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

    def get(self, indices, actions: str = "actions", keys=None) -> tuple[dict, np.ndarray]:
        """(observations, actions) of sample indices, in sorted order (repeats kept). `actions`:
        "actions" (the expert's labels) or "executed_actions" (what drove the car, noise included).
        `keys`: the observations to read (default all); a reader that needs no images names the
        others, and no image is decoded."""
        if actions not in ("actions", "executed_actions"):
            raise ValueError(f"actions must be 'actions' or 'executed_actions', got {actions!r}")
        idx = np.sort(np.asarray(indices, dtype=np.int64).reshape(-1))
        if len(idx) and (idx[0] < 0 or idx[-1] >= self.n_samples):
            raise IndexError(f"sample indices must lie in 0..{self.n_samples - 1} ({self.path} holds "
                             f"{self.n_samples} samples), got {idx[0] if idx[0] < 0 else idx[-1]}")
        if "keys" not in self._layout:
            self._layout["keys"] = self.keys()
        stored = self._layout["keys"]
        if keys is not None and (unknown := sorted(set(keys) - set(stored))):
            raise KeyError(f"{self.path} stores no observations {unknown}; it has {stored}")

        def read(name):
            if name == "observations/cameras":
                return self._read_cameras(idx)
            # the small arrays (11 floats a sample) are read once: per-run h5py reads cost
            # ~1 ms each, which made them, not the images, the loader's bottleneck
            if name not in self._small:
                self._small[name] = self._read(name, 0, self.n_samples)
            return self._small[name][idx]

        return {k: read(f"observations/{k}") for k in (stored if keys is None else keys)}, read(actions)

    def batches(self, indices, batch_size: int = 128, shuffle: bool = True, seed: int = 0):
        """Yield (observations, actions) batches of `batch_size` over `indices`. Shuffling moves
        whole stored chunks (the indices of one chunk stay together), so each chunk is decoded
        about once an epoch wherever the split's episodes begin."""
        if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
            raise ValueError(f"batch_size must be a whole number of at least 1, got {batch_size!r}")
        indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        if shuffle and len(indices):
            per = self.camera_chunk if "cameras" in self.keys() else CHUNK
            chunk = indices // per
            bounds = np.flatnonzero(np.diff(chunk)) + 1
            groups = np.split(indices, bounds)
            order = np.random.default_rng(seed).permutation(len(groups))
            indices = np.concatenate([groups[i] for i in order])
        for i in range(0, len(indices), batch_size):
            yield self.get(indices[i:i + batch_size])

    def close(self):
        self.f.close()

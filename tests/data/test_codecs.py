"""Camera codecs of the dataset files: JPEG chunks (default), lossless Zstandard, and version 1's
gzip files, which stay readable; damaged or too-new files are refused with the fix named."""

import h5py
import numpy as np
import pytest

from mjdrive.data.dataset import DatasetError, DemoDataset, decode_chunk, encode_chunk, record

SIZE = (40, 27)  # neither side a multiple of 16: the padding path


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """The same two expert episodes (same seeds, so the same frames) under each codec."""
    root = tmp_path_factory.mktemp("codecs")
    paths = {}
    for codec in ("jpeg", "zstd", "gzip"):
        paths[codec] = root / f"{codec}.h5"
        record("short_route", 2, paths[codec], seed=0, camera_size=SIZE, progress=False, codec=codec)
    return paths


def test_the_codecs_decode_the_same_frames(recorded):
    sets = {c: DemoDataset(p) for c, p in recorded.items()}
    n = sets["gzip"].n_samples
    assert all(ds.n_samples == n for ds in sets.values())
    assert sets["gzip"].f.attrs["format_version"] == 1 and "camera_codec" not in sets["gzip"].f.attrs
    frames = {c: ds.get(np.arange(n))[0]["cameras"] for c, ds in sets.items()}
    assert frames["zstd"].shape == (n, 3, SIZE[1], SIZE[0], 3) and frames["jpeg"].dtype == np.uint8
    np.testing.assert_array_equal(frames["zstd"], frames["gzip"])  # both lossless
    err = np.abs(frames["jpeg"].astype(np.int16) - frames["gzip"]).mean()
    assert 0 < err < 12, err  # lossy (quality 70 at 40x27), but close
    # random, unsorted, chunk-straddling indices read the same rows as the whole
    idx = np.array([n - 1, 3, 7, 8, 9, 40, 41, 0])
    got = sets["jpeg"].get(idx)[0]["cameras"]
    np.testing.assert_array_equal(got, frames["jpeg"][np.sort(idx)])
    for ds in sets.values():
        assert ds.frame_shape == (3, SIZE[1], SIZE[0], 3)
        assert ds.sample_nbytes(["cameras"]) == frames["gzip"][0].nbytes
    assert recorded["jpeg"].stat().st_size < recorded["zstd"].stat().st_size


def test_fingerprints_tell_codecs_apart_and_are_deterministic(recorded, tmp_path):
    again = tmp_path / "again.h5"
    record("short_route", 2, again, seed=0, camera_size=SIZE, progress=False, codec="jpeg")
    assert DemoDataset(again).fingerprint == DemoDataset(recorded["jpeg"]).fingerprint
    with h5py.File(again) as a, h5py.File(recorded["jpeg"]) as b:  # byte-identical JPEGs
        assert all(np.array_equal(x, y) for x, y in zip(a["observations/cameras"][:], b["observations/cameras"][:]))
    assert len({DemoDataset(p).fingerprint for p in recorded.values()}) == 3


def test_jpeg_chunks_round_trip_with_padding():
    # 5 samples (a partial chunk) of smooth images whose sides are not multiples of 16
    y, x = np.mgrid[0:28, 0:45]
    frames = np.stack([np.stack([np.stack([(x * 5 + k * 9 + v * 40) % 256, y * 8 + v * 20, np.full_like(x, 60 * v)],
                                          -1) for v in range(3)]) for k in range(5)]).astype(np.uint8)
    data = encode_chunk(frames, quality=90)
    back = decode_chunk(data, frames.shape[1:])
    assert back.shape == frames.shape
    assert np.abs(back.astype(int) - frames).mean() < 4
    with pytest.raises(ValueError, match="does not hold"):
        decode_chunk(data, (3, 40, 40, 3))


def test_a_damaged_jpeg_names_the_samples_and_the_fix(recorded, tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(recorded["jpeg"].read_bytes())
    with h5py.File(bad) as f:
        entry = f["observations/cameras"][3].tobytes()  # samples 24..31
    raw = bad.read_bytes()
    at = raw.index(entry)
    bad.write_bytes(raw[:at] + b"\x00" * 32 + raw[at + 32:])  # its JPEG header, zeroed
    ds = DemoDataset(bad)
    ds.get(np.arange(0, 24))
    with pytest.raises(DatasetError) as exc:
        ds.get(np.arange(20, 30))
    msg = str(exc.value)
    assert str(bad) in msg and "samples 24..31" in msg and "record it again" in msg


def test_newer_formats_and_codecs_are_refused_with_the_fix(recorded, tmp_path):
    for attr, value, words in (("format_version", 3, "upgrade mjdrive"), ("camera_codec", "av1", "cannot decode")):
        f = tmp_path / f"{attr}.h5"
        f.write_bytes(recorded["jpeg"].read_bytes())
        with h5py.File(f, "a") as h:
            h.attrs[attr] = value
        with pytest.raises(DatasetError, match=words) as exc:
            DemoDataset(f)
        assert "record the dataset again" in str(exc.value)


def test_the_default_codec_follows_the_frame_size():
    from mjdrive.data.dataset import default_codec

    assert default_codec(256, 144) == default_codec(320, 180) == "jpeg"
    assert default_codec(96, 54) == "zstd"


def test_bad_codec_arguments_are_refused_before_recording(tmp_path):
    with pytest.raises(ValueError, match="camera codec must be one of jpeg, zstd"):
        record("short_route", 1, tmp_path / "x.h5", codec="png", progress=False)
    with pytest.raises(ValueError, match="quality"):
        record("short_route", 1, tmp_path / "x.h5", quality=0, progress=False)
    assert not list(tmp_path.iterdir())


def test_an_old_gzip_file_recodes_to_a_new_one(recorded, tmp_path):
    from mjdrive.data.dataset import recode

    out = recode(recorded["gzip"], tmp_path / "new.h5", codec="zstd")
    old, new = DemoDataset(recorded["gzip"]), DemoDataset(out["path"])
    assert new.f.attrs["format_version"] == 2 and new.camera_codec == "zstd"
    assert new.n_samples == old.n_samples and list(new.episode_length) == list(old.episode_length)
    assert new.infractions == old.infractions and new.f.attrs["expert_config"] == old.f.attrs["expert_config"]
    a, b = old.get(np.arange(old.n_samples)), new.get(np.arange(new.n_samples))
    np.testing.assert_array_equal(a[0]["cameras"], b[0]["cameras"])
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(old.f["poses"][:], new.f["poses"][:])


def test_the_learner_decides_memory_by_decoded_size_of_jpeg_files(recorded):
    """A JPEG file stores one entry per 8 samples; its stored shape says nothing of the frames'
    size in memory. The learner's choice between memory and disk uses the decoded size."""
    from mjdrive.agents.learner import ExpertData

    ds = DemoDataset(recorded["jpeg"])
    camera, n = ds.camera_config, ds.n_samples
    keys = ["cameras", "speed", "target", "command"]
    decoded = ds.sample_nbytes(keys)
    assert decoded == 3 * SIZE[1] * SIZE[0] * 3 + (1 + 2 + 6) * 4
    assert ds.f["observations/cameras"].shape == (-(-n // 8),)  # what the stored shape would have suggested
    fits = ExpertData(recorded["jpeg"], camera, memory_limit=decoded * n)
    assert fits.memory is not None and fits.memory[0]["cameras"].nbytes == 3 * SIZE[1] * SIZE[0] * 3 * n
    too_big = ExpertData(recorded["jpeg"], camera, memory_limit=decoded * n - 1)
    assert too_big.memory is None
    np.testing.assert_array_equal(too_big.sample(20, np.random.default_rng(3))[0]["cameras"],
                                  fits.sample(20, np.random.default_rng(3))[0]["cameras"])


def test_batches_decode_each_chunk_about_once_off_the_chunk_grid(recorded):
    """A split whose episodes start off the 8-sample grid (as long recordings' do): batches of
    exactly batch_size, every index once, and each stored chunk decoded about once an epoch (the
    per-block reads before decoded most chunks twice). Repeated indices read the same rows."""

    class Counting(DemoDataset):
        decoded = 0

        def _read_chunk(self, c, into=None):
            self.decoded += 1
            return super()._read_chunk(c, into)

    for codec, path in recorded.items():
        ds = Counting(path)
        n = ds.n_samples
        full_obs, full_actions = ds.get(np.arange(n))
        idx = np.r_[3:n // 2 - 5, n // 2 + 2:n - 1]  # two runs, neither on the grid
        ds.decoded = 0
        sizes, seen = [], []
        for obs, actions in ds.batches(idx, batch_size=50, seed=4):
            sizes.append(len(actions))
            assert obs["cameras"].shape == (len(actions), 3, SIZE[1], SIZE[0], 3)
            seen.append(actions)
        assert sizes[:-1] == [50] * (len(sizes) - 1) and sum(sizes) == len(idx), codec
        np.testing.assert_array_equal(np.sort(np.concatenate(seen), axis=0), np.sort(full_actions[idx], axis=0))
        touched = len(np.unique(idx // 8))
        assert ds.decoded <= touched + 2, (codec, ds.decoded, touched)
        rep = np.array([n - 1, 5, 5, 6, 17, 17, 17, 0])
        obs, actions = ds.get(rep)
        np.testing.assert_array_equal(obs["cameras"], full_obs["cameras"][np.sort(rep)])
        np.testing.assert_array_equal(actions, full_actions[np.sort(rep)])
        with pytest.raises(IndexError, match=f"0..{n - 1}"):
            ds.get([n])

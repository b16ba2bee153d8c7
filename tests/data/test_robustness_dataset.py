"""Datasets are identified by content and a damaged one names the file, the samples and the fix."""

import shutil

import h5py
import numpy as np
import pytest

from mjdrive.data.dataset import DatasetError, DemoDataset, record

SIZE = (32, 18)


@pytest.fixture(scope="module")
def one_episode(tmp_path_factory):
    path = tmp_path_factory.mktemp("fp") / "a.h5"
    record("short_route", 1, path, seed=0, camera_size=SIZE, progress=False)
    return path


def test_fingerprint_follows_content_not_path(one_episode, tmp_path, monkeypatch):
    fp = DemoDataset(one_episode).fingerprint
    assert fp.startswith("sha256:") and len(fp) == 7 + 64
    with h5py.File(one_episode) as f:
        assert f.attrs["fingerprint"] == fp  # stored at recording time
    copy = tmp_path / "copy.h5"
    shutil.copy(one_episode, copy)
    monkeypatch.chdir(tmp_path)
    assert DemoDataset("copy.h5").fingerprint == fp  # another path, a relative one: the same data
    other = tmp_path / "other.h5"
    record("short_route", 1, other, seed=5, camera_size=SIZE, steer_noise=0.2, cameras=False, progress=False)
    assert DemoDataset(other).fingerprint != fp


def test_files_without_a_fingerprint_get_a_stable_one(one_episode, tmp_path):
    old = tmp_path / "old.h5"
    record("short_route", 1, old, seed=0, camera_size=SIZE, progress=False, checksums=False)
    with h5py.File(old, "a") as f:
        del f.attrs["fingerprint"]
    a, b = DemoDataset(old).fingerprint, DemoDataset(old).fingerprint
    assert a == b and a.startswith("legacy-sha256:")
    # a verified file's fingerprint is its content's: without the stored one it is the same
    new = tmp_path / "new.h5"
    shutil.copy(one_episode, new)
    with h5py.File(new, "a") as f:
        del f.attrs["fingerprint"]
    assert DemoDataset(new).fingerprint == DemoDataset(one_episode).fingerprint


def test_a_bad_compressed_chunk_names_file_samples_and_fix(tmp_path):
    # lossless images are HDF5-filtered chunks (JPEG entries are tested in test_codecs.py)
    bad = tmp_path / "bad.h5"
    record("short_route", 1, bad, seed=0, camera_size=SIZE, progress=False, codec="zstd")
    with h5py.File(bad) as f:
        d = f["observations/cameras"]
        n = d.shape[0]
        middle = d.id.get_chunk_info(d.id.get_num_chunks() // 2)
    start = middle.chunk_offset[0]
    with open(bad, "r+b") as f:  # overwrite the middle chunk's deflate stream with junk
        f.seek(middle.byte_offset)
        f.write(b"\xff" * min(middle.size, 64))
    ds = DemoDataset(bad)  # the header and the last chunk are fine
    ds.get(np.arange(0, 8))
    with pytest.raises(DatasetError) as exc:
        ds.get(np.arange(n))
    msg = str(exc.value)
    assert str(bad) in msg and f"samples {start}.." in msg and "record it again" in msg


def test_record_refuses_bad_arguments_before_recording(tmp_path):
    with pytest.raises(ValueError, match="episodes"):
        record("short_route", -2, tmp_path / "x.h5", cameras=False, progress=False)
    with pytest.raises(ValueError, match="steer_noise"):
        record("short_route", 1, tmp_path / "x.h5", steer_noise=float("nan"), cameras=False, progress=False)
    (tmp_path / "dir").mkdir()
    with pytest.raises(ValueError, match="existing folder"):
        record("short_route", 1, tmp_path / "dir", cameras=False, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir"]

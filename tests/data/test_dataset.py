import json

import h5py
import numpy as np
import pytest

from mjdrive.data.dataset import DatasetError, DemoDataset, record
from mjdrive.sim.sensors import CameraConfig

SIZE = (64, 36)


@pytest.fixture(scope="module")
def short_dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("ds") / "short.h5"
    summary = record("short_route", 3, path, seed=0, camera_size=SIZE, progress=False)
    assert summary["infractions"] == 0
    return path, summary


def test_recorded_dataset_contents(short_dataset):
    path, summary = short_dataset
    ds = DemoDataset(path, camera_config=CameraConfig(width=64, height=36))
    assert ds.n_episodes == 3 and ds.n_samples == summary["samples"] > 500
    assert sorted(ds.keys()) == ["cameras", "command", "privileged", "speed", "target"]
    obs, actions = ds.get(np.arange(10))
    # the privileged state of an expert drive: near the lane centre, roughly along it, and the first
    # episode's distance to the turn's junction falling from its start as the car drives to it
    privileged = ds.get(np.arange(ds.episode_length[0]))[0]["privileged"]
    assert np.abs(privileged[:, 0]).max() < 1.0 and np.abs(privileged[:, 1]).max() < 0.5
    to_junction = privileged[:, 2]
    assert to_junction[0] > 30 and np.any(to_junction == 0)
    first = int(np.argmax(to_junction == 0))
    assert np.all(np.diff(to_junction[:first]) <= 0)
    assert obs["cameras"].dtype == np.uint8 and obs["cameras"].shape == (10, 3, 36, 64, 3)
    assert actions.shape == (10, 2) and np.all(np.abs(actions[:, 0]) <= 1)
    with h5py.File(path) as f:
        assert f.attrs["camera_codec"] == "zstd" and f.attrs["format_version"] == 2
        assert json.loads(f.attrs["town_spec"])["seed"] == 1
        assert f["rewards"][:].sum() == 3 * 80  # every episode scores the whole route
        assert list(f["episodes/paper_score"][:]) == [80, 80, 80]


def test_split_is_by_episode_and_batches_cover_it(short_dataset):
    ds = DemoDataset(short_dataset[0])
    train, val = ds.split(val_fraction=0.3)
    assert len(set(train) & set(val)) == 0 and len(train) + len(val) == ds.n_samples
    starts = set(ds.episode_start.tolist())
    assert sum(i in starts for i in val) == 1  # one whole episode
    seen = sum(len(a) for _, a in ds.batches(train, batch_size=64))
    assert seen == len(train)


def test_mismatched_camera_config_is_refused(short_dataset):
    with pytest.raises(DatasetError, match="recorded with cameras"):
        DemoDataset(short_dataset[0], camera_config=CameraConfig())


def test_truncated_file_is_refused(short_dataset, tmp_path):
    data = short_dataset[0].read_bytes()
    bad = tmp_path / "truncated.h5"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="record it again|truncated"):
        DemoDataset(bad)
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not a dataset at all")
    with pytest.raises(DatasetError, match="not an HDF5"):
        DemoDataset(junk)


def test_interrupted_recording_leaves_no_file(tmp_path, monkeypatch):
    import mjdrive.data.dataset as dsmod

    out = tmp_path / "interrupted.h5"

    def boom(self, *a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(dsmod.DatasetWriter, "close", boom)
    with pytest.raises(KeyboardInterrupt):
        record("short_route", 1, out, camera_size=SIZE, progress=False)
    assert not out.exists() and not (tmp_path / "interrupted.h5.partial").exists()
    with pytest.raises(FileNotFoundError):
        DemoDataset(out)


def test_an_interrupt_while_the_file_is_being_made_leaves_none_of_it(tmp_path, monkeypatch):
    """A SIGTERM lands where it lands: here after the partial file exists, before recording starts
    (the writer writes the versions of the packages into it; a loaded machine takes its time there)."""
    import mjdrive.data.dataset as dsmod

    def boom():
        raise KeyboardInterrupt

    monkeypatch.setattr(dsmod, "package_versions", boom)
    out = tmp_path / "interrupted.h5"
    with pytest.raises(KeyboardInterrupt):
        record("short_route", 1, out, cameras=False, progress=False)
    assert list(tmp_path.iterdir()) == []

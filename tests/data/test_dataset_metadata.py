"""Absurd metadata in a dataset file (the episode table, the counts, the frame shape, the camera
config) is refused on open with one DatasetError naming the file and the field, before anything
is allocated from it: in verified files and in files recorded before checksums alike."""

import json
import shutil
import tracemalloc

import h5py
import numpy as np
import pytest

from mjdrive.data.dataset import DatasetError, DemoDataset, record

SIZE = (32, 18)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Two episodes as JPEG and as Zstandard, with checksums and without (older files)."""
    root = tmp_path_factory.mktemp("meta")
    paths = {}
    for codec in ("jpeg", "zstd"):
        for checksums in (True, False):
            path = paths[codec, checksums] = root / f"{codec}_{checksums}.h5"
            record("short_route", 2, path, seed=0, camera_size=SIZE, progress=False, codec=codec,
                   checksums=checksums)
    return paths


def camera_config(**change) -> str:
    from mjdrive.sim.sensors import CameraConfig

    return json.dumps({**CameraConfig(width=SIZE[0], height=SIZE[1]).to_dict(), **change})


def set_column(key, e, value):
    def edit(f):
        f[f"episodes/{key}"][e] = value
    return edit


def set_attr(key, value, where="/"):
    def edit(f):
        f[where].attrs[key] = value
    return edit


def grow_every_array(f):
    """Every per-sample array declared 10^9 rows long, the counts and table to match: only the
    storage behind the arrays says they are not."""
    n = 10 ** 9
    for name in ("observations/speed", "observations/target", "observations/command", "actions",
                 "executed_actions", "rewards", "poses"):
        f[name].resize(n, axis=0)
    f.attrs["n_samples"] = n
    f["episodes/length"][-1] = n - f["episodes/start"][-1]


CASES = {  # edit -> (codecs it applies to, words the message must hold)
    "episode length 10^9": (set_column("length", 0, 10 ** 9), ("jpeg", "zstd"), "/episodes/length[0] is 1000000000"),
    "negative length": (set_column("length", 1, -5), ("jpeg", "zstd"), "/episodes/length[1] is -5"),
    "start past the end": (set_column("start", 1, 10 ** 6), ("jpeg", "zstd"), "/episodes/start[1] is 1000000"),
    "frame shape 100000 x 100000": (set_attr("frame_shape", np.array([3, 100000, 100000, 3]), "observations/cameras"),
                                    ("jpeg",), "frame_shape is [3, 100000, 100000, 3]"),
    "frame shape -54": (set_attr("frame_shape", -54, "observations/cameras"), ("jpeg",), "frame_shape is -54"),
    "camera side 100000": (set_attr("camera_config", camera_config(width=100000, height=100000)), ("jpeg", "zstd"),
                           "camera_config width is 100000"),
    "camera side -54": (set_attr("camera_config", camera_config(height=-54)), ("jpeg", "zstd"),
                        "camera_config height is -54"),
    "camera config not JSON": (set_attr("camera_config", '{"width": 32, '), ("jpeg", "zstd"),
                               "attribute camera_config is not JSON"),
    "camera config a list": (set_attr("camera_config", "[32, 18]"), ("jpeg", "zstd"),
                             "attribute camera_config is a JSON list"),
    "samples 10^9": (set_attr("n_samples", 10 ** 9), ("jpeg", "zstd"), "attribute n_samples is 1000000000"),
    "samples -3": (set_attr("n_samples", -3), ("jpeg", "zstd"), "attribute n_samples is -3"),
    "episodes 10^9": (set_attr("n_episodes", 10 ** 9), ("jpeg", "zstd"), "attribute n_episodes"),
    "infractions not JSON": (set_attr("infractions", "[[], ["), ("jpeg", "zstd"), "attribute infractions is not JSON"),
    "infractions of 3 episodes": (set_attr("infractions", "[[], [], []]"), ("jpeg", "zstd"),
                                  "attribute infractions lists 3 episodes"),
    "town spec not JSON": (set_attr("town_spec", "{"), ("jpeg", "zstd"), "attribute town_spec is not JSON"),
    "no task": (set_attr("task", ""), ("jpeg", "zstd"), "attribute task is ''"),
    "every array 10^9 rows": (grow_every_array, ("jpeg", "zstd"), "/observations/speed declares shape (1000000000, 1)"),
}


@pytest.mark.parametrize("checksums", [True, False], ids=["verified", "older"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_absurd_metadata_is_refused_on_open_naming_the_field(recorded, tmp_path, case, checksums):
    edit, codecs, words = CASES[case]
    for codec in codecs:
        bad = tmp_path / f"{codec}.h5"
        shutil.copy(recorded[codec, checksums], bad)
        with h5py.File(bad, "a") as f:
            edit(f)
        tracemalloc.start()
        try:
            with pytest.raises(DatasetError) as exc:
                DemoDataset(bad)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        msg = str(exc.value)
        assert str(bad) in msg and words in msg and "record it again" in msg, msg
        assert peak < 20e6, f"{case}: {peak / 1e6:.0f} MB allocated before refusing"


def test_view_refuses_an_absurd_episode_length_without_allocating(recorded, tmp_path, capsys):
    """`mjdrive view` once ate 22 GB on this file."""
    from mjdrive.cli.main import main

    bad = tmp_path / "long.h5"
    shutil.copy(recorded["zstd", True], bad)
    with h5py.File(bad, "a") as f:
        f["episodes/length"][0] = 10 ** 9
    assert main(["view", str(bad), "--rrd", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err
    assert "/episodes/length[0] is 1000000000" in err and "Traceback" not in err
    assert not (tmp_path / "x.rrd").exists()

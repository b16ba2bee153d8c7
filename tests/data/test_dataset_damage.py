"""A damaged or changed dataset file is refused, never read as other data: every chunk is
verified as it is read (fletcher32, and a sha256 per JPEG entry), the error names the file and
the damaged samples, and the fingerprint is that of the content, so a resumed run refuses a
file whose content changed. Files recorded before checksums still load."""

import dataclasses
import shutil

import h5py
import numpy as np
import pytest

from mjdrive.data.dataset import DatasetError, DemoDataset, record

SIZE = (48, 46)  # the smallest the policy network takes, for the resume test
SAMPLES = r"samples \d+\.\.\d+ of /observations/cameras"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Two expert episodes stored each way the recorder stores images."""
    root = tmp_path_factory.mktemp("damage")
    paths = {}
    for codec in ("jpeg", "zstd"):
        paths[codec] = root / f"{codec}.h5"
        record("short_route", 2, paths[codec], seed=0, camera_size=SIZE, progress=False, codec=codec)
    return paths


def read_everything(path) -> dict:
    """Every array of the dataset as its reader returns it, and the fingerprint."""
    ds = DemoDataset(path)
    try:
        every = np.arange(ds.n_samples)
        obs, labels = ds.get(every)
        return {**obs, "actions": labels, "executed_actions": ds.get(every, "executed_actions")[1],
                "rewards": ds.f["rewards"][:], "poses": ds.f["poses"][:], "start": ds.episode_start,
                "length": ds.episode_length, "fingerprint": ds.fingerprint}
    finally:
        ds.close()


def flipped(src, dst, at: int, n: int):
    """A copy of `src` with the n bytes from `at` inverted."""
    data = bytearray(src.read_bytes())
    data[at:at + n] = bytes(b ^ 0xFF for b in data[at:at + n])
    dst.write_bytes(bytes(data))
    return dst


@pytest.mark.parametrize("codec", ["jpeg", "zstd"])
def test_4_kb_flipped_mid_file_names_the_damaged_samples(recorded, tmp_path, codec):
    size = recorded[codec].stat().st_size
    bad = flipped(recorded[codec], tmp_path / "bad.h5", size // 2, 4096)
    with pytest.raises(DatasetError, match=SAMPLES) as exc:
        read_everything(bad)
    assert str(bad) in str(exc.value) and "record it again" in str(exc.value)


@pytest.mark.parametrize("codec", ["jpeg", "zstd"])
def test_64_bytes_flipped_anywhere_are_refused_or_harmless(recorded, tmp_path, codec):
    """At 10..99% of the file: refused naming the file, or (free space, padding) read exactly
    as the original. Never other pixels or other actions."""
    good = read_everything(recorded[codec])
    size = recorded[codec].stat().st_size
    refused = 0
    for fraction in (0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70, 0.80, 0.90, 0.99):
        at = min(int(fraction * size), size - 64)
        bad = flipped(recorded[codec], tmp_path / f"bad{fraction}.h5", at, 64)
        try:
            got = read_everything(bad)
        except DatasetError as exc:
            assert str(bad) in str(exc)
            refused += 1
            continue
        for key, value in good.items():
            same = np.array_equal(got[key], value)
            assert same, f"{codec}: 64 bytes at {fraction:.0%} changed {key} unnoticed"
    assert refused >= 8  # nearly every byte of these files is data


def test_a_changed_file_is_refused_on_open(recorded, tmp_path):
    """Content rewritten through HDF5 (its checksums recomputed): the fingerprint read no longer
    matches the recorded one."""
    edited = tmp_path / "edited.h5"
    shutil.copy(recorded["zstd"], edited)
    with h5py.File(edited, "a") as f:
        f["actions"][5] = [0.5, 0.5]
    with pytest.raises(DatasetError, match="changed since it was recorded") as exc:
        DemoDataset(edited)
    assert str(edited) in str(exc.value)


def test_a_damaged_checksum_names_the_samples_on_open(recorded, tmp_path):
    """The chunk's stored fletcher32 itself damaged: the fingerprint differs, and the chunk whose
    checksum no longer holds is named."""
    with h5py.File(recorded["zstd"]) as f:
        info = f["observations/cameras"].id.get_chunk_info(3)  # samples 24..31
    bad = flipped(recorded["zstd"], tmp_path / "bad.h5", info.byte_offset + info.size - 4, 4)
    with pytest.raises(DatasetError, match="samples 24..31 of /observations/cameras"):
        DemoDataset(bad)


def test_resuming_on_a_damaged_or_changed_file_is_refused_and_keeps_the_run(recorded, tmp_path):
    """The run resumes on the same content wherever it lies (the file copied elsewhere); a copy
    that arrived damaged, or whose content was changed, is refused and last.pt is kept."""
    from mjdrive.agents.bc import BCConfig, train_bc

    config = BCConfig(dataset=str(recorded["zstd"]), out=str(tmp_path / "bc"), epochs=1, hidden=16, batch_size=64)
    train_bc(config, progress=False)
    last = tmp_path / "bc" / "last.pt"
    kept = last.read_bytes()
    with h5py.File(recorded["zstd"]) as f:
        middle = f["observations/cameras"].id.get_chunk_info(20)
    damaged = flipped(recorded["zstd"], tmp_path / "damaged.h5", middle.byte_offset + 16, 64)  # inside frames
    changed = tmp_path / "changed.h5"
    shutil.copy(recorded["zstd"], changed)
    with h5py.File(changed, "a") as f:
        f["observations/speed"][7] = 3.0
    config.epochs = 2
    with pytest.raises(DatasetError, match=SAMPLES):
        train_bc(dataclasses.replace(config, dataset=str(damaged)), progress=False)
    with pytest.raises(DatasetError, match="changed since it was recorded"):
        train_bc(dataclasses.replace(config, dataset=str(changed)), progress=False)
    assert last.read_bytes() == kept


def test_files_recorded_before_checksums_still_load(tmp_path):
    old = tmp_path / "old.h5"
    record("short_route", 1, old, seed=0, camera_size=SIZE, progress=False, codec="jpeg", checksums=False)
    with h5py.File(old) as f:
        assert "checksums" not in f.attrs and "checksums" not in f
        assert not f["actions"].fletcher32
        stored = f.attrs["fingerprint"]
    ds = DemoDataset(old)
    assert not ds.checksums and ds.fingerprint == stored  # the recorded one, not checked against content
    obs, actions = ds.get(np.arange(ds.n_samples))
    assert obs["cameras"].shape == (ds.n_samples, 3, SIZE[1], SIZE[0], 3) and len(actions) == ds.n_samples


def test_a_file_refused_on_open_is_closed(recorded, tmp_path):
    """HDF5 hands a path still open in the process, its cache included, to every later open of
    it: while a refused file stayed open (its error kept, as a caller may), the versions later
    written over it in place (as `cp` does) were read from that cache: a good copy was still
    refused, and a damaged one after it read as the good one."""
    path = tmp_path / "d.h5"

    def write_in_place(data: bytes):
        with open(path, "r+b" if path.exists() else "wb") as f:  # the same inode
            f.write(data)
            f.truncate()

    edited = tmp_path / "edited.h5"
    shutil.copy(recorded["jpeg"], edited)
    with h5py.File(edited, "a") as f:
        f["episodes/length"][0] = -5
    write_in_place(edited.read_bytes())
    with pytest.raises(DatasetError, match="length") as refused:
        DemoDataset(path)
    good = recorded["jpeg"].read_bytes()
    write_in_place(good)
    read_everything(path)  # every chunk read once
    write_in_place(flipped(recorded["jpeg"], tmp_path / "bad.h5", len(good) // 2, 64).read_bytes())
    with pytest.raises(DatasetError, match=SAMPLES):
        read_everything(path)
    assert str(path) in str(refused.value)

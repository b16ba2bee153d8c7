"""A full disk mid-write: one message naming the file system and the file, the last good file
kept, no temporaries left, a non-zero exit (and no crash in native code). Each test runs the
real command onto a real, small tmpfs."""

import os
import subprocess
import sys
import uuid

import pytest

from mjdrive.utils.atomic import write_json
from mjdrive.utils.errors import DiskFullError


@pytest.fixture
def small_disk(tmp_path):
    """mount(size) -> the folder of a fresh tmpfs of that size (needs root, as in CI)."""
    mounted = []

    def mount(size: str):
        where = tmp_path / f"disk-{uuid.uuid4().hex[:6]}"
        where.mkdir()
        res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                             capture_output=True, text=True)
        if res.returncode:
            pytest.skip(f"cannot mount a small tmpfs here ({res.stderr.strip()}): this needs root")
        mounted.append(where)
        return where

    yield mount
    for where in mounted:
        subprocess.run(["umount", str(where)], capture_output=True)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "mjdrive.cli", *args], capture_output=True, text=True)


def _one_message(res, path):
    assert res.returncode == 2, (res.returncode, res.stderr[-3000:])  # not -11 (SIGSEGV) nor -7 (SIGBUS)
    assert "Traceback" not in res.stderr, res.stderr[-3000:]
    assert "no space left on the file system at" in res.stderr and f"while writing {path}" in res.stderr


def _leftovers(folder):
    return [p.name for p in folder.rglob("*") if p.name.endswith((".tmp", ".partial")) or ".tmp." in p.name]


def test_record_onto_a_full_disk_keeps_the_old_file_and_ends_cleanly(small_disk):
    disk = small_disk("64k")
    out = disk / "demos.h5"
    out.write_bytes(b"the dataset recorded before")
    res = _cli("record", "--task", "short_route", "--episodes", "3", "--no-cameras", "--out", str(out))
    _one_message(res, out)
    assert out.read_bytes() == b"the dataset recorded before"
    assert _leftovers(disk) == []


def test_train_onto_a_full_disk_keeps_the_last_checkpoint(small_disk):
    disk = small_disk("400k")  # room for the first last.pt, not for everything after it
    out = disk / "run"
    res = _cli("train", "ppo", "--task", "short_route", "--preset", "state", "--actors", "1",
               "--interactions", "2400", "--out", str(out))
    assert res.returncode == 2 and "no space left on the file system at" in res.stderr, res.stderr[-3000:]
    assert "Traceback" not in res.stderr and "inline_container" not in res.stderr
    assert _leftovers(disk) == []
    from mjdrive.agents.checkpoint import load_checkpoint

    assert load_checkpoint(out / "last.pt")["interactions"] in (0, 2400)


def test_evaluate_onto_a_full_disk(small_disk):
    disk = small_disk("16k")
    out = disk / "ev"
    res = _cli("evaluate", "--agent", "expert", "--task", "short_route", "--episodes", "1", "--out", str(out))
    _one_message(res, out / "results.json")
    assert _leftovers(disk) == []


def test_atomic_writes_raise_disk_full_and_leave_the_old_file(small_disk):
    disk = small_disk("16k")
    path = disk / "x.json"
    write_json(path, {"old": True})
    with pytest.raises(DiskFullError, match=f"no space left on the file system at {disk} while writing {path}"):
        write_json(path, {"big": "x" * 100_000})
    assert path.read_text().strip() == '{\n "old": true\n}' and os.listdir(disk) == ["x.json"]


def test_a_rerun_recording_cut_by_a_full_disk_is_never_renamed_as_complete(small_disk, tmp_path):
    """rerun's file sink drops what does not fit without raising: the recording is checked before
    its rename, and the run ends with the one message."""
    disk = small_disk("64k")  # the town's geometry alone is larger
    rrd = disk / "eval.rrd"
    res = _cli("evaluate", "--agent", "expert", "--task", "short_route", "--episodes", "1",
               "--out", str(tmp_path / "ev"), "--rrd", str(rrd))
    _one_message(res, rrd)
    assert not rrd.exists() and list(disk.iterdir()) == []

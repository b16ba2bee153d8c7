"""Bad numbers and names are refused before any work starts, with one line naming the fix."""

import subprocess
import sys

import pytest
import torch

from mjdrive.cli.main import main


def refused(capsys, *argv):
    with pytest.raises(SystemExit) as exc:
        main(list(argv))
    assert exc.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize("argv, option", [
    (("train", "bc", "--dataset", "d.h5", "--out", "o", "--epochs", "-3"), "--epochs"),
    (("train", "bc", "--dataset", "d.h5", "--out", "o", "--batch-size", "0"), "--batch-size"),
    (("train", "bc", "--dataset", "d.h5", "--out", "o", "--lr", "nan"), "--lr"),
    (("train", "bc", "--dataset", "d.h5", "--out", "o", "--lr", "-1"), "--lr"),
    (("record", "--out", "x.h5", "--episodes", "-2"), "--episodes"),
    (("record", "--out", "x.h5", "--noise", "-0.5"), "--noise"),
    (("record", "--out", "x.h5", "--noise", "inf"), "--noise"),
    (("record", "--out", "x.h5", "--width", "4"), "--width"),
    (("record", "--out", "x.h5", "--speed-pid", "0.5", "-0.05", "0"), "--speed-pid"),
    (("record", "--out", "x.h5", "--speed-pid", "0.5", "nan", "0"), "--speed-pid"),
    (("record", "--out", "x.h5", "--speed-pid", "0.5", "0"), "--speed-pid"),
    (("evaluate", "--agent", "expert", "--out", "o", "--episodes", "0"), "--episodes"),
    (("demo", "--eval-episodes", "-1"), "--eval-episodes"),
])
def test_invalid_numbers_are_refused_at_parse_time(capsys, tmp_path, monkeypatch, argv, option):
    monkeypatch.chdir(tmp_path)
    err = refused(capsys, *argv)
    assert option in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # nothing was started


def test_misspelt_task_is_refused_before_the_first_episode(capsys, tmp_path):
    out = tmp_path / "eval"
    rc = main(["evaluate", "--agent", "expert", "--task", "short_route", "long_rout", "--episodes", "1",
               "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "long_rout" in err and "valid tasks" in err and "long_route" in err
    assert not out.exists()  # no episode of short_route was run and thrown away


def test_record_into_an_existing_folder_is_refused_before_recording(capsys, tmp_path):
    folder = tmp_path / "data"
    folder.mkdir()
    rc = main(["record", "--out", str(folder), "--episodes", "1", "--no-cameras"])
    err = capsys.readouterr().err
    assert rc == 2 and "is an existing folder" in err and "data.h5" in err
    assert list(folder.iterdir()) == [] and sorted(p.name for p in tmp_path.iterdir()) == ["data"]


def test_cuda_without_a_cuda_device_is_a_one_line_error(capsys, tmp_path):
    device = f"cuda:{torch.cuda.device_count()}" if torch.cuda.is_available() else "cuda"
    rc = main(["train", "bc", "--dataset", str(tmp_path / "none.h5"), "--out", str(tmp_path / "run"),
               "--device", device])
    err = capsys.readouterr().err
    assert rc == 2 and "CUDA device" in err and "--device" in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()


def test_resolve_device_is_importable_and_checks_the_name():
    from mjdrive.agents.device import resolve_device

    assert resolve_device("cpu") == "cpu"
    with pytest.raises(ValueError, match="not a torch device"):
        resolve_device("gpu0")


def test_help_works_without_rendering(tmp_path):
    """`mjdrive --help` never needs a GL backend (MUJOCO_GL names one that is not there)."""
    import os

    for gl in ("disable", "osmesa"):
        res = subprocess.run([sys.executable, "-m", "mjdrive.cli", "--help"], capture_output=True, text=True,
                             env={**os.environ, "MUJOCO_GL": gl}, timeout=120)
        assert res.returncode == 0 and "usage: mjdrive" in res.stdout, res.stderr[-2000:]


@pytest.mark.skipif(__import__("os").geteuid() != 0, reason="os.access only says yes under /proc as root")
@pytest.mark.parametrize("argv", [
    ("record", "--no-cameras", "--episodes", "1", "--out", "/proc/mjdrive-cannot-write/data.h5"),
    ("train", "ppo", "--preset", "state", "--actors", "1", "--out", "/proc/mjdrive-cannot-write/run"),
    ("train", "bc", "--dataset", "d.h5", "--out", "/proc/mjdrive-cannot-write/bc"),
])
def test_an_output_that_only_looks_writable_is_refused_before_any_work(capsys, argv):
    """os.access says yes to root under /proc; a file made there says no, before the first episode."""
    assert main(list(argv)) == 2
    err = capsys.readouterr().err
    assert "cannot write there" in err and "/proc" in err and "Traceback" not in err

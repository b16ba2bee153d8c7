"""BC resumes only what it can resume faithfully, and never claims a checkpoint it did not write."""

import json
import subprocess
import sys

import pytest

from mjdrive.agents.bc import BCConfig, train_bc
from mjdrive.agents.checkpoint import load_checkpoint
from mjdrive.data.dataset import record

FAST = (96, 54)
QUICK = dict(hidden=32, max_samples_per_epoch=64, batch_size=32)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("bcr") / "demo.h5"
    record("short_route", 1, path, camera_size=FAST, steer_noise=0.2, progress=False)
    return path


def log_epochs(out):
    return [json.loads(line)["epoch"] for line in (out / "log.jsonl").read_text().splitlines()]


def test_resume_by_content_relative_path_and_same_settings(data, tmp_path, monkeypatch):
    out = tmp_path / "run"
    train_bc(BCConfig(dataset=str(data), out=str(out), epochs=1, **QUICK), progress=False)
    monkeypatch.chdir(data.parent)
    # the same file by a relative path resumes
    train_bc(BCConfig(dataset=data.name, out=str(out), epochs=2, **QUICK), progress=False)
    assert log_epochs(out) == [0, 1]
    # changed hyper-parameters are refused with the difference named, not silently ignored
    with pytest.raises(ValueError, match=r"lr: 0.0003 in the checkpoint, 0.5 now"):
        train_bc(BCConfig(dataset=data.name, out=str(out), epochs=3, lr=0.5, **QUICK), progress=False)
    assert load_checkpoint(out / "last.pt")["config"]["lr"] == 3e-4 and log_epochs(out) == [0, 1]


def test_dataset_re_recorded_at_the_same_path_is_refused(data, tmp_path):
    path = tmp_path / "d.h5"
    record("short_route", 1, path, seed=0, camera_size=FAST, steer_noise=0.2, progress=False)
    out = tmp_path / "run"
    train_bc(BCConfig(dataset=str(path), out=str(out), epochs=1, **QUICK), progress=False)
    record("short_route", 1, path, seed=7, camera_size=FAST, steer_noise=0.3, progress=False)
    with pytest.raises(ValueError, match="another dataset"):
        train_bc(BCConfig(dataset=str(path), out=str(out), epochs=2, **QUICK), progress=False)


def test_log_and_checkpoint_agree_after_a_kill_between_them(data, tmp_path):
    out = tmp_path / "run"
    train_bc(BCConfig(dataset=str(data), out=str(out), epochs=1, **QUICK), progress=False)
    # what a kill after the log write and before the checkpoint save leaves behind
    with open(out / "log.jsonl", "a") as f:
        f.write(json.dumps({"epoch": 1, "train_loss": 0.0, "val_loss": 0.0}) + "\n")
    train_bc(BCConfig(dataset=str(data), out=str(out), epochs=2, **QUICK), progress=False)
    ck = load_checkpoint(out / "last.pt")
    assert log_epochs(out) == [0, 1] == [e["epoch"] for e in ck["log"]]
    assert [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()] == ck["log"]


def test_diverging_run_stops_with_an_error_and_claims_nothing(data, tmp_path):
    out = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "mjdrive.cli", "train", "bc", "--dataset", str(data), "--out",
                          str(out), "--epochs", "2", "--lr", "1e6", "--batch-size", "32"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode != 0 and "diverged" in res.stderr and "--lr" in res.stderr
    assert "wrote" not in res.stdout
    if (out / "best.pt").exists():  # only ever from an epoch whose losses were finite
        assert all(e["val_loss"] < float("inf") for e in load_checkpoint(out / "best.pt")["log"])


def test_bad_config_numbers_are_refused_before_training(data, tmp_path):
    for bad in (dict(epochs=-3), dict(lr=float("nan")), dict(batch_size=0), dict(val_fraction=1.5)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            train_bc(BCConfig(dataset=str(data), out=str(tmp_path / "r"), **bad), progress=False)
    assert not (tmp_path / "r").exists()

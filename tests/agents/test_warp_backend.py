"""`mjdrive train --backend warp`: the learners on batched worlds of MuJoCo Warp (its CPU device here)."""

import json
import subprocess
import sys

import pytest
import torch

from mjdrive.agents.checkpoint import load_checkpoint

pytest.importorskip("mujoco_warp", reason='pip install "mjdrive[warp]" (setup.sh installs it)')

MJDRIVE = [sys.executable, "-m", "mjdrive.cli"]
WARP = ["--backend", "warp", "--warp-device", "cpu", "--preset", "state", "--actors", "4",
        "--timesteps-per-update", "200", "--minibatch-size", "100", "--hidden", "32", "--seed", "2"]
CRITIC = ["--critic-hidden", "32", "--critic-updates", "2", "--critic-input", "state"]


@pytest.fixture(scope="module")
def state_demos(tmp_path_factory):
    from mjdrive.data.dataset import record

    path = tmp_path_factory.mktemp("demos") / "short_state.h5"
    record("short_route", 2, path, cameras=False, progress=False)
    return path


def _run(args):
    return subprocess.run(MJDRIVE + args, capture_output=True, text=True, timeout=900)


def test_gail_trains_on_warp_worlds_and_resumes_exactly(tmp_path, state_demos):
    """GAIL with the state critic (the worlds' privileged state in its rollouts), 4 worlds in training
    mode: a run raised from 2 to 3 updates ends with the parameters of a run of 3 straight."""
    base = ["train", "gail", "--dataset", str(state_demos), *WARP, *CRITIC]
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    r = _run(base + ["--out", str(straight), "--interactions", "600"])
    assert r.returncode == 0, r.stderr
    assert "Module " not in r.stdout  # warp's kernel loading is not printed
    log = [json.loads(line) for line in (straight / "log.jsonl").read_text().splitlines()]
    assert [e["interactions"] for e in log] == [200, 400, 600]
    assert sum(e["train_episodes"] for e in log) > 0 and sum(sum(e["start_hist"]) for e in log) > 0
    assert all(e["eval_score"] is not None for e in log)  # scored by the MuJoCo evaluator
    assert _run(base + ["--out", str(resumed), "--interactions", "400"]).returncode == 0
    r = _run(base + ["--out", str(resumed), "--interactions", "600"])
    assert r.returncode == 0 and "resuming from" in r.stdout, r.stderr
    a, b = load_checkpoint(straight / "last.pt"), load_checkpoint(resumed / "last.pt")
    for k in a["policy"]:
        assert torch.equal(a["policy"][k], b["policy"][k]), k
    strip = lambda log: [{k: v for k, v in e.items() if not k.endswith("_s") and k != "wall_time"} for e in log]  # noqa
    assert strip(a["log"]) == strip(b["log"])
    # the worlds' snapshot is in the checkpoint; a process backend does not take it over
    local = _run(base + ["--out", str(resumed), "--interactions", "800", "--backend", "local", "--warp-device", ""])
    assert local.returncode != 0 and "backend: 'warp' in the checkpoint, 'local' now" in local.stderr


def test_the_warp_backend_refuses_what_it_does_not_run(tmp_path):
    r = _run(["train", "ppo", "--task", "random_route", "--out", str(tmp_path / "x"), "--interactions", "200", *WARP])
    assert r.returncode != 0 and "--backend warp runs the fixed routes" in r.stderr
    assert not (tmp_path / "x").exists()  # refused before any work
    r = _run(["train", "ppo", "--out", str(tmp_path / "y"), "--interactions", "200", "--warp-device", "cpu"])
    assert r.returncode != 0 and "add --backend warp" in r.stderr


def test_the_camera_policy_trains_on_warp_frames(tmp_path):
    out = tmp_path / "fast"
    r = _run(["train", "ppo", "--preset", "fast", "--backend", "warp", "--warp-device", "cpu", "--actors", "2",
              "--timesteps-per-update", "20", "--minibatch-size", "10", "--interactions", "20", "--out", str(out),
              "--no-eval-stochastic"])
    assert r.returncode == 0, r.stderr
    ck = load_checkpoint(out / "last.pt")
    assert ck["camera"]["width"] == 96 and ck["interactions"] == 20
    assert ck["actors"]["worlds"]["qpos"].shape[0] == 2  # the worlds' snapshot, for the resume

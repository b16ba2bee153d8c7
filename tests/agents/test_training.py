"""The learners end to end: real actors, real tasks, real files, real process kills."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from mjdrive.actors.local import ActorFailure, Actors, ActorSpec
from mjdrive.agents.checkpoint import load_checkpoint

MJDRIVE = [sys.executable, "-m", "mjdrive.cli"]
TINY = ["--preset", "state", "--actors", "2", "--timesteps-per-update", "200", "--minibatch-size", "100",
        "--hidden", "32"]
CRITIC = ["--critic-hidden", "32", "--critic-updates", "2"]


@pytest.fixture(scope="module")
def state_demos(tmp_path_factory):
    from mjdrive.data.dataset import record

    path = tmp_path_factory.mktemp("demos") / "short_state.h5"
    record("short_route", 2, path, cameras=False, progress=False)
    return path


def _run(args, **kw):
    return subprocess.run(MJDRIVE + args, capture_output=True, text=True, timeout=600, **kw)


def _actor_pids(pid: int) -> list[int]:
    """The learner's actor processes (not multiprocessing's resource tracker)."""
    with open(f"/proc/{pid}/task/{pid}/children") as f:
        children = [int(p) for p in f.read().split()]
    return [c for c in children if b"resource_tracker" not in Path(f"/proc/{c}/cmdline").read_bytes()]


def _log_lines(out: Path) -> int:
    p = out / "log.jsonl"
    return len(p.read_text().splitlines()) if p.exists() else 0


def test_a_train_run_leaves_its_files_and_its_checkpoint_drives_evaluate(tmp_path, state_demos):
    out = tmp_path / "gail"
    r = _run(["train", "gail", "--dataset", str(state_demos), "--out", str(out), "--interactions", "400", *TINY, *CRITIC])
    assert r.returncode == 0, r.stderr
    for name in ("last.pt", "best.pt", "log.jsonl", "curve.png", "train.rrd"):
        assert (out / name).exists(), name
    assert "gail config:" in r.stdout and f"wrote {out / 'best.pt'}" in r.stdout
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]  # strict JSON
    assert [e["interactions"] for e in log] == [200, 400]
    for key in ("train_score", "eval_score", "critic_loss", "d_expert", "d_policy", "gradient_penalty",
                "policy_loss", "value_loss", "env_s", "inference_s", "update_s", "interactions_per_s"):
        assert key in log[-1], key
    assert log[-1]["eval_score"] is not None and np.isfinite(log[-1]["critic_loss"])
    # the recording holds one trajectory per evaluation over the town and the planned route
    from rrd_read import RERUN, rrd_rows

    assert subprocess.run([RERUN, "rrd", "verify", str(out / "train.rrd")], capture_output=True).returncode == 0
    rows = rrd_rows(out / "train.rrd")
    assert rows["/world/eval_00001/trajectory"] == rows["/world/eval_00002/trajectory"] == 1
    assert rows["/world/plan/route/dense"] == 1 and rows["/world/town/buildings"] == 1
    ev = _run(["evaluate", "--agent", str(out / "best.pt"), "--episodes", "1", "--out", str(tmp_path / "ev")])
    assert ev.returncode == 0, ev.stderr
    results = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert results["episodes"][0]["paper_score"] == log[[e["eval_score"] for e in log].index(
        max(e["eval_score"] for e in log))]["eval_score"]  # the same deterministic episode


def test_resume_after_a_kill_continues_bit_identically(tmp_path, state_demos):
    """BC-GAIL (so the critic, the normaliser, expert sampling and alpha are all in play) killed
    mid-run and started again with the same command ends with the very parameters of an
    uninterrupted run."""
    args = ["train", "bcgail", "--dataset", str(state_demos), "--interactions", "1000", "--seed", "3", *TINY, *CRITIC]
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    assert _run(args + ["--out", str(straight)]).returncode == 0
    proc = subprocess.Popen(MJDRIVE + args + ["--out", str(killed)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 300
    while _log_lines(killed) < 2 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be killed"
    proc.kill()
    proc.wait()
    assert 2 <= _log_lines(killed) < 5
    r = _run(args + ["--out", str(killed)])
    assert r.returncode == 0 and "resuming from" in r.stdout, r.stderr
    a = load_checkpoint(straight / "last.pt")
    b = load_checkpoint(killed / "last.pt")
    for k in a["policy"]:
        assert torch.equal(a["policy"][k], b["policy"][k]), k
    for k in a["critic"]["net"]:
        assert torch.equal(a["critic"]["net"][k], b["critic"]["net"][k]), k
    assert [e["alpha"] for e in a["log"]] == [e["alpha"] for e in b["log"]]
    strip = lambda log: [{k: v for k, v in e.items() if not k.endswith("_s") and k != "wall_time"} for e in log]  # noqa
    assert strip(a["log"]) == strip(b["log"])
    # the log on disk agrees with the checkpoint: no update twice
    assert [json.loads(x)["update"] for x in (killed / "log.jsonl").read_text().splitlines()] == [1, 2, 3, 4, 5]


def test_changed_settings_on_resume_are_refused_with_the_difference_named(tmp_path):
    out = tmp_path / "ppo"
    base = ["train", "ppo", "--out", str(out), "--interactions", "200", *TINY]
    assert _run(base).returncode == 0
    r = _run(base + ["--lr", "0.5"])
    assert r.returncode != 0 and "lr: 0.0003 in the checkpoint, 0.5 now" in r.stderr
    more = _run(base[:5] + ["400"] + base[6:])  # a bigger budget is a resumption
    assert more.returncode == 0 and "resuming from" in more.stdout


def test_a_killed_actor_stops_the_run_with_a_resumable_checkpoint(tmp_path):
    out = tmp_path / "ppo"
    args = ["train", "ppo", "--out", str(out), "--interactions", "100000", *TINY]
    proc = subprocess.Popen(MJDRIVE + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while _log_lines(out) < 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    victim = _actor_pids(proc.pid)[1]  # training actor 1
    os.kill(victim, signal.SIGKILL)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode != 0
    assert "actor 1 died during step (signal 9)" in err and "resumes it with the same command" in err
    assert "position=" in err and "episode_step=" in err  # the task's state when it died
    ck = load_checkpoint(out / "last.pt")
    assert ck["updates"] >= 1 and all(np.isfinite(v).all() for v in (p.numpy() for p in ck["policy"].values()))
    assert f"last.pt (update {ck['updates']}) resumes it" in err  # the update last.pt holds


def test_an_actor_lost_after_an_update_names_the_update_last_pt_holds(tmp_path):
    """The evaluator's death is found at the evaluation after an update, before that update is
    saved: the message names the update last.pt holds, not the one that was under way."""
    out = tmp_path / "ppo"
    proc = subprocess.Popen(MJDRIVE + ["train", "ppo", "--out", str(out), "--interactions", "100000", *TINY],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while not (out / "last.pt").exists() and time.monotonic() < deadline:  # every actor up, update 0 saved
        time.sleep(0.05)
    os.kill(_actor_pids(proc.pid)[2], signal.SIGKILL)  # created after the two training actors
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2 and "actor 0 died" in err, err[-2000:]
    held = load_checkpoint(out / "last.pt")["updates"]
    assert f"last.pt (update {held}) resumes it" in err, err[-2000:]


def test_a_hung_or_dead_actor_is_named_not_waited_for():
    specs = [ActorSpec("short_route", k, dict(cameras=False, mode="training")) for k in range(2)]
    with Actors(specs, timeout=3.0) as actors:
        actors.reset()
        actors.step([[0.0, 0.5]] * 2)
        os.kill(actors.pids[1], signal.SIGSTOP)  # alive, never answers
        t0 = time.monotonic()
        with pytest.raises(ActorFailure, match=r"actor 1 did not answer step within 3 s \(hung\)") as info:
            actors.step([[0.0, 0.5]] * 2)
        assert time.monotonic() - t0 < 10 and info.value.actor_id == 1
        assert info.value.state["task"] == "short_route" and info.value.state["episode_step"] == 1
    with Actors(specs, timeout=30.0) as actors:
        actors.reset()
        os.kill(actors.pids[0], signal.SIGKILL)
        with pytest.raises(ActorFailure, match="actor 0 died during step"):
            actors.step([[0.0, 0.5]] * 2)


def test_actors_report_a_task_error_with_its_traceback():
    with Actors([ActorSpec("short_route", 0, dict(cameras=False))]) as actors:
        actors.reset()
        with pytest.raises(ActorFailure, match="actor 0 raised during step.*non-finite"):
            actors.step([[float("nan"), 0.5]])


def test_same_seed_same_actor_count_same_rollouts():
    from mjdrive.agents.networks import PolicyNetwork
    from mjdrive.agents.rollout import collect

    def once():
        torch.manual_seed(0)
        policy = PolicyNetwork(None, None, 32)
        specs = [ActorSpec("short_route", k, dict(cameras=True, camera_size=(64, 36), mode="training"))
                 for k in range(2)]
        heard = []  # what a progress bar is told, step by step
        with Actors(specs) as actors:
            rollout, _ = collect(actors, policy, actors.reset(), 60, torch.Generator().manual_seed(1),
                                 on_steps=heard.append)
        assert heard == [2] * 60  # every lock step, as it is made: the bar moves during the rollout
        return rollout

    a, b = once(), once()
    assert np.array_equal(a.actions, b.actions) and np.array_equal(a.obs["cameras"], b.obs["cameras"])
    assert np.array_equal(a.env_rewards, b.env_rewards) and np.array_equal(a.dones, b.dones)


def test_bad_train_inputs_are_refused_before_any_actor_starts(tmp_path, state_demos):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    cases = [
        (["train", "ppo", "--out", str(a_file)], "is an existing file, not a folder"),
        (["train", "gail", "--out", str(tmp_path / "g"), "--dataset", str(state_demos), "--preset", "fast"],
         "stores no cameras, the policy reads 96x54"),
        (["train", "bcgail", "--out", str(tmp_path / "b")], "bcgail needs --dataset"),
        (["train", "ppo", "--out", str(tmp_path / "p"), "--actors", "7"], "must be a multiple of actors"),
        (["train", "ppo", "--out", str(tmp_path / "p"), "--device", "cuda:7"], "cuda"),
        (["train", "ppo", "--out", str(tmp_path / "p"), "--task", "short_rout"], "invalid choice: 'short_rout'"),
        (["train", "ppo", "--out", str(tmp_path / "p"), "--lr", "inf"], "not a finite number"),
    ]
    for args, message in cases:
        r = _run(args)
        assert r.returncode == 2 and message in r.stderr, (args, r.stderr)
    assert not (tmp_path / "g").exists() and not (tmp_path / "p").exists()  # nothing half-made


def test_init_from_a_bc_checkpoint_starts_from_its_weights(tmp_path):
    from mjdrive.agents.bc import BCConfig, train_bc
    from mjdrive.data.dataset import record

    record("short_route", 1, tmp_path / "d.h5", camera_size=(96, 54), progress=False)
    train_bc(BCConfig(dataset=str(tmp_path / "d.h5"), out=str(tmp_path / "bc"), epochs=1), progress=False)
    bc = load_checkpoint(tmp_path / "bc" / "best.pt")["policy"]
    out = tmp_path / "ppo"
    r = _run(["train", "ppo", "--out", str(out), "--init", str(tmp_path / "bc" / "best.pt"), "--preset", "fast",
              "--actors", "2", "--timesteps-per-update", "100", "--minibatch-size", "100", "--epochs", "1",
              "--interactions", "100", "--lr", "0", "--value-head", "shared", "--no-learn-log-std",
              "--log-std", "-2", "-3.2", "--target-encoding", "linear"])
    assert r.returncode == 0 and "initialised the policy from" in r.stdout, r.stderr
    after = load_checkpoint(out / "last.pt")["policy"]
    assert all(torch.equal(bc[k], after[k]) for k in bc)  # lr 0: the BC weights, untouched
    # PPO's own network (a separate value head, a learned log-std): the shared parts and the mean heads
    own = _run(["train", "ppo", "--out", str(tmp_path / "own"), "--init", str(tmp_path / "bc" / "best.pt"),
                "--preset", "fast", "--actors", "2", "--timesteps-per-update", "100", "--minibatch-size", "100",
                "--epochs", "1", "--interactions", "100", "--lr", "0", "--target-encoding", "linear"])
    assert own.returncode == 0 and "(new: log_std, value_fc.0.bias" in own.stdout, own.stderr
    after = load_checkpoint(tmp_path / "own" / "last.pt")["policy"]
    assert all(torch.equal(bc[k], after[k]) for k in bc if k.startswith("encoder") or k.startswith("fc.0"))
    assert torch.equal(bc["fc.2.weight"][:2], after["fc.2.weight"])
    encoding = _run(["train", "ppo", "--out", str(tmp_path / "p3"), "--init", str(tmp_path / "bc" / "best.pt"),
                     "--preset", "fast", "--actors", "2", "--timesteps-per-update", "100", "--interactions", "100"])
    assert encoding.returncode == 2 and "add --target-encoding linear" in encoding.stderr, encoding.stderr
    # at width 9 the module's output has the raw measurements' shape: refused by name, not left to the copy
    embed = _run(["train", "ppo", "--out", str(tmp_path / "p4"), "--init", str(tmp_path / "bc" / "best.pt"),
                  "--preset", "fast", "--actors", "2", "--timesteps-per-update", "100", "--interactions", "100",
                  "--target-encoding", "linear", "--measurement-embed", "9"])
    assert embed.returncode == 2 and "add --measurement-embed 0" in embed.stderr, embed.stderr
    wrong = _run(["train", "ppo", "--out", str(tmp_path / "p2"), "--init", str(tmp_path / "bc" / "best.pt"),
                  "--preset", "state"])
    assert wrong.returncode == 2 and "pick the matching --preset" in wrong.stderr

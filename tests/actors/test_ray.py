"""The Ray actor backend: a real local Ray (ray.init(num_cpus=2)), real actor processes, real kills."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

ray = pytest.importorskip("ray", reason='the Ray backend needs pip install "mjdrive[ray]" (setup.sh installs it)')

from mjdrive.actors.local import Actors, ActorSpec  # noqa: E402
from mjdrive.agents.networks import PolicyNetwork, to_tensors  # noqa: E402
from mjdrive.agents.rollout import collect  # noqa: E402
from mjdrive.actors.ray import RayActors  # noqa: E402

MJDRIVE = [sys.executable, "-m", "mjdrive.cli"]
TINY = ["--preset", "state", "--actors", "2", "--timesteps-per-update", "200", "--minibatch-size", "100",
        "--hidden", "32"]
SPECS = [ActorSpec("short_route", k, dict(cameras=False, camera_size=None, mode="training", protocol="paper"))
         for k in range(2)]


def test_train_with_backend_ray_starts_and_stops_its_own_ray(tmp_path):
    """The command line: --backend ray on a machine without a running Ray starts a local one
    (this machine's 2 CPUs shared by 4 actors) and shuts it down at the end."""
    out = tmp_path / "ppo"
    args = ["train", "ppo", "--out", str(out), "--interactions", "400", "--backend", "ray", *TINY]
    args[args.index("--actors") + 1] = "4"
    env = {**os.environ, "RAY_agent_register_timeout_ms": "120000"}
    env.pop("RAY_ADDRESS", None)
    r = subprocess.run(MJDRIVE + args, capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [e["interactions"] for e in log] == [200, 400] and log[-1]["actor_restarts"] == []
    # bad input is named with its fix, before any actor starts
    bad = subprocess.run(MJDRIVE + ["train", "ppo", "--out", str(tmp_path / "x"), "--ray-address", "h:6379"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "add --backend ray" in bad.stderr


def _policy(seed=0):
    torch.manual_seed(seed)
    return PolicyNetwork(None, None, 32, (-2.0, -3.2))


def _rollout(actors, steps=40, seed=0):
    obs = actors.reset()
    actors.get_state()  # the snapshot a restarted actor goes back to (the learner takes one per update)
    return collect(actors, _policy(), obs, steps, torch.Generator().manual_seed(seed))[0]


def test_ray_actors_give_the_rollouts_of_local_ones(local_ray):
    with Actors(SPECS) as local:
        a = _rollout(local)
    with RayActors(SPECS) as remote:
        assert len(remote.pids) == 2 and remote.num_cpus == 1.0
        b = _rollout(remote)
    for name in ("actions", "log_probs", "values", "env_rewards", "dones", "trunc_values", "last_values"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for k in a.obs:
        np.testing.assert_array_equal(a.obs[k], b.obs[k], err_msg=k)
    assert a.episodes == b.episodes and b.restarts == [] and b.recollected == []


class KillAt:
    """RayActors whose actor `victim` is sent SIGKILL, by its pid, before the step `at` of a
    rollout; the actions it was sent until then (its half segment) are kept to look for later."""

    def __init__(self, actors, victim, at):
        self.actors, self.victim, self.at, self.calls, self.half = actors, victim, at, 0, []

    def __len__(self):
        return len(self.actors)

    def step(self, actions, which=None):
        which = list(range(len(self))) if which is None else list(which)
        if self.calls == self.at:
            os.kill(self.actors.pids[self.victim], signal.SIGKILL)
        elif self.calls < self.at:
            self.half.append(np.asarray(actions[which.index(self.victim)], dtype=np.float32))
        self.calls += 1
        return self.actors.step(actions, which)


def test_an_actor_killed_mid_rollout_is_restarted_and_its_segment_collected_again(local_ray):
    steps = 40
    with RayActors(SPECS) as actors:
        obs = actors.reset()
        snapshot = actors.get_state()[1]
        old_pid = actors.pids[1]
        killer = KillAt(actors, victim=1, at=17)
        policy = _policy()
        rollout, end_obs = collect(killer, policy, obs, steps, torch.Generator().manual_seed(0))
        assert actors.pids[1] != old_pid
        [record] = actors.pop_restarts()
        assert record["actor"] == 1 and record["command"] == "step" and record["pid"] == old_pid
        assert record["new_pid"] == actors.pids[1] and record["cause"]
        assert rollout.restarts == [record] and rollout.recollected == [1]
        # the restarted actor answers on: it steps on from where its column ended
        assert len(actors.step(np.zeros((2, 2)))) == 2
    # no action of the half segment is in the rollout (they were sampled, so a reused one would match)
    assert len(killer.half) == 17
    for a in killer.half:
        assert not (rollout.actions[:, 1] == a).all(axis=1).any()
    # the column is one whole segment from the snapshot: replayed on a local actor it gives the very
    # observations and rewards, and its log-probabilities are of its own actions
    with Actors([SPECS[1]]) as replay:
        o = replay.set_state([snapshot])[0]
        for t in range(steps):
            for k, v in rollout.obs.items():
                np.testing.assert_array_equal(v[t, 1], o[k], err_msg=f"{k} at step {t}")
            r = replay.step([rollout.actions[t, 1]])[0]
            assert r.reward == rollout.env_rewards[t, 1] and bool(r.episode) == rollout.dones[t, 1]
            o = r.observation
        for k in o:
            np.testing.assert_array_equal(end_obs[1][k], o[k])
    with torch.no_grad():
        col = {k: v[:, 1] for k, v in rollout.obs.items()}
        lp = policy.log_prob(to_tensors(col, "cpu"), torch.from_numpy(rollout.actions[:, 1])).numpy()
    np.testing.assert_allclose(lp, rollout.log_probs[:, 1], rtol=1e-5, atol=1e-5)
    # the other actor was never interrupted: its column matches an uninterrupted local rollout's first
    # 17 steps (same seeds, same noise until the kill)
    with Actors(SPECS) as local:
        clean = _rollout(local, steps)
    np.testing.assert_array_equal(clean.actions[:17, 0], rollout.actions[:17, 0])


def test_training_goes_on_when_an_actor_is_killed_and_logs_the_restart(local_ray, tmp_path):
    from mjdrive.agents.learner import train
    from mjdrive.agents.ppo import PPOConfig

    out = tmp_path / "ppo"
    config = PPOConfig(out=str(out), preset="state", actors=2, timesteps_per_update=400, minibatch_size=100,
                       hidden=32, interactions=1200, eval_every=0, backend="ray")
    killed = {}

    def kill_in_the_second_rollout():
        raylet = ray._private.worker._global_node.all_processes["raylet"][0].process.pid
        log = out / "log.jsonl"
        while not (log.exists() and log.read_text().strip()):  # update 1 is logged: rollout 2 begins
            time.sleep(0.01)
        for pid in _children(raylet):
            if Path(f"/proc/{pid}/cmdline").read_bytes().startswith(b"ray::_Worker"):
                os.kill(pid, signal.SIGKILL)
                killed["pid"] = pid
                return

    thread = threading.Thread(target=kill_in_the_second_rollout, daemon=True)
    thread.start()
    summary = train(config, progress=False)
    thread.join(timeout=5)
    assert summary["interactions"] == 1200 and "pid" in killed
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [e["interactions"] for e in log] == [400, 800, 1200]
    restarts = [r for e in log for r in e["actor_restarts"]]
    assert len(restarts) == 1 and restarts[0]["pid"] == killed["pid"]
    assert restarts[0]["update"] == 2 and restarts[0]["command"] == "step" and restarts[0]["cause"]
    ck = torch.load(out / "last.pt", weights_only=False)
    assert all(torch.isfinite(p).all() for p in ck["policy"].values())


def _children(pid: int) -> list[int]:
    with open(f"/proc/{pid}/task/{pid}/children") as f:
        return [int(p) for p in f.read().split()]

"""A Ray actor killed (SIGKILL, by its pid) at each of the four calls the learner makes — step,
reset, get_state, set_state — is restarted, put back where it belongs, and the actors go on with
the answers an uninterrupted set of local actors gives. Real Ray, real actor processes, real kills.

Two moments per call: "between calls", the process is killed and Ray has started the new one
before the call is sent (the call reaches a process that was never reset: issue 28's "actor 1
raised during get_state ... reset the environment before taking a snapshot"); "as the call is
sent", the process is killed just before it, so the call meets the dying one.
"""

import os
import signal
import time

import numpy as np
import pytest
import torch

ray = pytest.importorskip("ray", reason='the Ray backend needs pip install "mjdrive[ray]" (setup.sh installs it)')

from mjdrive.actors.local import Actors, ActorSpec  # noqa: E402
from mjdrive.agents.networks import PolicyNetwork  # noqa: E402
from mjdrive.agents.rollout import collect  # noqa: E402
from mjdrive.actors.ray import RayActors  # noqa: E402

SPECS = [ActorSpec("short_route", k, dict(cameras=False, camera_size=None, mode="training", protocol="paper"))
         for k in range(2)]
ACTIONS = np.array([[0.05, 0.7], [-0.05, 0.6]])
VICTIM = 1


def _same_obs(a: dict, b: dict, what: str):
    assert a.keys() == b.keys(), what
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=f"{what}: {k}")


def _same_steps(a, b, what: str):
    for i, (x, y) in enumerate(zip(a, b)):
        assert x.restarted is None and y.restarted is None, f"{what}, actor {i}"
        _same_obs(x.observation, y.observation, f"{what}, actor {i}")
        assert x.reward == y.reward and bool(x.episode) == bool(y.episode), f"{what}, actor {i}"


def _kill(actors: RayActors, i: int, when: str) -> int:
    """SIGKILL actor i's process; "between calls": return once Ray answers from a new process."""
    pid = actors.pids[i]
    os.kill(pid, signal.SIGKILL)
    deadline = time.monotonic() + 300
    while when == "between calls":
        assert time.monotonic() < deadline, "Ray did not restart the actor"
        try:
            if ray.get(actors.workers[i].ready.remote(), timeout=60)[0] != pid:
                break
        except ray.exceptions.RayActorError:  # still restarting
            pass
        time.sleep(0.1)
    return pid


@pytest.mark.parametrize("when", ["between calls", "as the call is sent"])
@pytest.mark.parametrize("cmd", ["step", "reset", "get_state", "set_state"])
def test_an_actor_killed_at_any_call_is_put_back_and_the_actors_go_on(local_ray, cmd, when):
    with Actors(SPECS) as local, RayActors(SPECS) as actors:
        # the learner's rhythm: reset, snapshot (the segment's start), steps
        first = actors.reset()
        for a, b in zip(first, local.reset()):
            _same_obs(a, b, "reset")
        snap = actors.get_state()
        local.get_state()
        for t in range(5):
            last = actors.step(ACTIONS)
            _same_steps(last, local.step(ACTIONS), f"step {t}")
        old = _kill(actors, VICTIM, when)

        if cmd == "step":  # the victim is back at the snapshot; the other actor stepped on
            got, want = actors.step(ACTIONS), local.step(ACTIONS)
            _same_steps(got[:VICTIM], want[:VICTIM], "the other actor")
            assert got[VICTIM].restarted is not None and got[VICTIM].restarted["command"] == "step"
            _same_obs(got[VICTIM].observation, first[VICTIM], "the victim at its snapshot")
        elif cmd == "reset":  # a new episode for all; the new process's first reset is the old one's
            got, want = actors.reset(), local.reset()
            _same_obs(got[0], want[0], "the other actor")
            _same_obs(got[VICTIM], first[VICTIM], "the victim's reset")
        elif cmd == "set_state":  # every actor at the snapshot given, the victim too
            for i, (a, b) in enumerate(zip(actors.set_state(snap), local.set_state(snap))):
                _same_obs(a, b, f"set_state, actor {i}")
            _same_steps(actors.step(ACTIONS), local.step(ACTIONS), "the step after set_state")
        else:  # get_state: the victim's segment is lost; it is back at the previous snapshot, which it
            # reports, and the next segment (the learner's collect) re-collects its column from there
            actors.get_state()
            torch.manual_seed(0)
            policy = PolicyNetwork(None, None, 32, (-2.0, -3.2))
            rollout, _ = collect(actors, policy, [r.observation for r in last], 10, torch.Generator().manual_seed(0))
            assert rollout.recollected == [VICTIM] and [r["command"] for r in rollout.restarts] == ["get_state"]
            with Actors([SPECS[VICTIM]]) as replay:
                o = replay.set_state([snap[VICTIM]])[0]
                for t in range(10):
                    _same_obs({k: v[t, VICTIM] for k, v in rollout.obs.items()}, o, f"re-collected step {t}")
                    r = replay.step([rollout.actions[t, VICTIM]])[0]
                    assert r.reward == rollout.env_rewards[t, VICTIM]
                    o = r.observation

        [record] = actors.pop_restarts()
        assert record["actor"] == VICTIM and record["command"] == cmd and record["cause"]
        assert record["pid"] == old and record["new_pid"] == actors.pids[VICTIM] != old
        # and the actors go on: from wherever they are now, they step as local actors put there do
        states = actors.get_state()
        for a, b in zip(local.set_state(states), actors.set_state(states)):
            _same_obs(a, b, "after the restart")
        for t in range(3):
            _same_steps(actors.step(ACTIONS), local.step(ACTIONS), f"step {t} after the restart")
        assert actors.pop_restarts() == []

"""Rollout actors on Ray: the interface of `mjdrive.actors.local.Actors`, run by Ray on one machine or a
cluster, with Ray restarting an actor whose process dies.

Each actor is a Ray actor holding one `TaskHandler`, so it builds its task, and so its GL context,
inside its own worker process (dm_control opens its EGL display at import; nothing GL-related may
cross a process boundary). MuJoCo reads MUJOCO_GL once, at import, so the renderer and the
project's settings reach the workers as `runtime_env` environment variables, set before the
worker imports anything. Each actor declares its resources: CPUs (`num_cpus`) and, when asked, a
GPU share to render on (`num_gpus`). Actors are tracked here one by one (no `ray.util.ActorPool`:
one dead actor can wedge it, ray#50313).

Only observations and actions travel, one step at a time in lock step (as with local processes):
the policy runs in the learner, batched over the actors, so no weights are ever sent.

Restarts. Ray restarts a dead actor (`max_restarts`); a call in flight then fails, and this class
waits for the new process, puts the actor back to its last snapshot (the last `get_state()` or
`set_state()`, which the learner takes at the start of every rollout segment) and answers that
actor's step with a `StepResult` whose `restarted` holds the restart's record and whose
`observation` is the snapshot's. The learner's `collect` then re-collects that actor's whole
segment from the snapshot; the half segment is never used. An actor that dies in `get_state` is
put back to the previous snapshot, which `get_state` returns for it, and its next step reports
the restart. An actor that dies between two calls is handled alike whatever the next call is
(step, reset, get_state, set_state): Ray may hand that call to the new process, which has never
been reset; each call names the process it is meant for (`_Worker.incarnation`), so the new one
refuses it unanswered and it is put back before the call is sent again. Each restart is also
kept for `pop_restarts()` (the learner's log). An actor that raises, hangs (`timeout`) or runs
out of restarts raises `ActorFailure`, as a local one does.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from mjdrive.actors.local import (START_TIMEOUT, ActorFailure, ActorGroup, ActorSpec, StepResult, TaskHandler,
                            check_actor_count, worker_env)
from mjdrive.utils.errors import MjdriveError, UsageError

MAX_RESTARTS = 3  # per actor and run: an actor that keeps dying has a cause a restart will not fix
INSTALL = 'Ray is not installed: pip install "mjdrive[ray]" (or pip install ray), or use --backend local'


def import_ray():
    try:
        import ray
    except ImportError as exc:
        raise UsageError(INSTALL) from exc
    return ray


class _Worker:
    """The body of one Ray actor (made remote in RayActors).

    `incarnation` is drawn anew each time Ray builds the actor, so a restarted actor knows the
    learner's calls were meant for the process it replaces: Ray delivers a call sent after a
    death it had not yet reported to the new process, whose task has not been reset or put back
    to any snapshot. Such a call is answered "restarted" and not run."""

    def __init__(self, spec: ActorSpec):
        self.handler = TaskHandler(spec)
        self.incarnation = os.urandom(8).hex()

    def ready(self) -> tuple[int, str]:
        return os.getpid(), self.incarnation

    def call(self, cmd: str, arg, incarnation: str) -> tuple:
        if incarnation != self.incarnation:
            return ("restarted", None, None)
        return self.handler.answer(cmd, arg)


class ActorRestarted(Exception):
    """An actor's process ended between two calls (none in flight) and Ray started a new one."""


def _cause(exc) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text[:300]}"


class RayActors(ActorGroup):
    """N task actors on Ray, stepped in lock step.

    `address`: a Ray cluster to join; empty: an initialised Ray is used as it is, else Ray's own
    rule (RAY_ADDRESS, or a new local Ray with this machine's cores). `num_cpus`: CPUs each actor
    reserves; 0: one per actor on a cluster, and on a local Ray started here its cores shared
    among the actors (10 actors on 2 cores run as 10 processes, as with the local backend).
    `num_gpus`: GPU share each actor reserves to render on (0: render on the CPU). A Ray started
    here is shut down by close(); one started by the caller is left running."""

    def __init__(self, specs: list[ActorSpec], timeout: float = 120.0, address: str = "",
                 num_cpus: float = 0.0, num_gpus: float = 0.0, env_vars: dict | None = None,
                 max_restarts: int = MAX_RESTARTS):
        ray = self.ray = import_ray()
        self.specs = list(specs)
        self.timeout = timeout
        self.max_restarts = max_restarts
        self.state = [{"task": s.task, "command": "start", "episode_step": 0} for s in self.specs]
        self.workers, self.pids = [], []
        self.incarnations = []  # each actor's current process, as its calls name it (_Worker)
        self.snapshots = [None] * len(self.specs)  # where a restarted actor is put back
        self.pending = {}  # actor -> (restart record, observation): reported by its next step
        self.restart_count = [0] * len(self.specs)
        self.events = []  # restart records not yet taken by pop_restarts()
        self.owns_ray = False
        if not ray.is_initialized():
            local = not address and not os.environ.get("RAY_ADDRESS")
            if local:  # a Ray started here runs every actor on this machine
                check_actor_count(len(self.specs))
            # a loaded machine can take longer than Ray's default to start its agents
            os.environ.setdefault("RAY_agent_register_timeout_ms", "120000")
            try:
                if local:
                    ray.init(include_dashboard=False, log_to_driver=False)
                else:
                    ray.init(address=address or None, log_to_driver=False)
            except ConnectionError as exc:
                raise UsageError(f"cannot reach the Ray cluster at {address or os.environ.get('RAY_ADDRESS')} "
                                 f"({exc}): start it with `ray start --head` and pass its address, e.g. "
                                 "--ray-address HEAD_IP:6379") from exc
            except Exception as exc:  # Ray raises a bare Exception when its own processes start too slowly
                if not local:
                    raise
                raise MjdriveError(f"Ray could not start on this machine ({exc}); on a busy machine start it "
                                   "first with `ray start --head` and pass --ray-address 127.0.0.1:6379, or "
                                   "use --backend local") from exc
            self.owns_ray = True
        else:
            local = False
        try:
            self._start(num_cpus, num_gpus, env_vars, local)
        except BaseException:
            self.close()
            raise

    def _start(self, num_cpus, num_gpus, env_vars, local):
        ray, n = self.ray, len(self.specs)
        total = float(ray.cluster_resources().get("CPU", 0.0))
        if not num_cpus:
            # Ray schedules by declared CPUs: one per actor on a cluster; on this machine alone,
            # its cores shared, so that as many actors run as with the local backend
            # (rounded down: Ray keeps 4 decimals, and 3 x 0.6667 would not fit on 2 cores)
            num_cpus = 1.0 if not local else min(1.0, math.floor(total / n * 1e4) / 1e4)
        if num_cpus * n > total + 1e-9:
            msg = (f"{n} actors x {num_cpus:g} CPUs need {num_cpus * n:g} CPUs; the Ray cluster has {total:g}: "
                   f"lower --actor-cpus to {math.floor(total / n * 100) / 100:g}, add nodes (ray start --address ...), or use fewer --actors")
            if local:
                raise UsageError(msg)
            print(f"warning: {msg}; actors wait for free CPUs", flush=True)
        self.num_cpus, self.num_gpus = num_cpus, num_gpus
        remote = ray.remote(_Worker).options(
            num_cpus=num_cpus, num_gpus=num_gpus, max_restarts=self.max_restarts, max_task_retries=0,
            runtime_env={"env_vars": worker_env(env_vars)}, scheduling_strategy="SPREAD")
        self.workers = [remote.remote(spec) for spec in self.specs]
        refs = [w.ready.remote() for w in self.workers]
        ready, _ = ray.wait(refs, num_returns=n, timeout=START_TIMEOUT)
        for i, ref in enumerate(refs):
            if ref not in ready:
                self._fail(i, f"did not start within {START_TIMEOUT:.0f} s",
                           f"{ray.available_resources().get('CPU', 0):g} CPUs free in the cluster; each actor "
                           f"needs {num_cpus:g}")
            try:
                pid, incarnation = ray.get(ref)
            except ray.exceptions.RayError as exc:
                self._fail(i, "died during start", _cause(exc))
            self.pids.append(pid)
            self.incarnations.append(incarnation)

    # -- transport -----------------------------------------------------------------------------
    def _fail(self, i: int, what: str, detail: str = ""):
        state = dict(self.state[i], pid=self.pids[i] if i < len(self.pids) else None)
        self.close()
        raise ActorFailure(i, what, state, detail)

    def _send(self, which: list, cmd: str, args: list) -> dict:
        """{actor: ("ok", reply) | ("died", exception)}; raises ActorFailure for an actor that
        raised or hung. An actor that died before the call (its new process answers "restarted")
        counts as one that died during it."""
        ray = self.ray
        refs = {}
        for i, arg in zip(which, args):
            self.state[i]["command"] = cmd
            refs[i] = self.workers[i].call.remote(cmd, arg, self.incarnations[i])
        ready, _ = ray.wait(list(refs.values()), num_returns=len(refs), timeout=self.timeout)
        ready = set(ready)
        out = {}
        for i, ref in refs.items():
            if ref not in ready:
                self._fail(i, f"did not answer {cmd} within {self.timeout:.0f} s (hung)")
            try:
                status, reply, position = ray.get(ref)
            except ray.exceptions.RayActorError as exc:  # the process died (or its node went away)
                out[i] = ("died", exc)
                continue
            if status == "restarted":
                out[i] = ("died", ActorRestarted(f"the process (pid {self.pids[i]}) ended before {cmd} was sent and "
                                                 "Ray started a new one"))
                continue
            self.state[i]["position"] = position
            if status == "error":
                self._fail(i, f"raised during {cmd}", reply)
            out[i] = ("ok", reply)
        return out

    def _recover(self, i: int, cmd: str, exc) -> tuple[dict, object]:
        """Wait for Ray's restart of actor i, put it back to its last snapshot; returns the
        restart's record and the actor's observation there."""
        ray = self.ray
        record = {"actor": i, "command": cmd, "episode_step": self.state[i]["episode_step"], "cause": _cause(exc),
                  "pid": self.pids[i]}
        while True:
            self.restart_count[i] += 1
            if self.restart_count[i] > self.max_restarts:
                self._fail(i, f"died during {cmd} after {self.max_restarts} restarts", record["cause"])
            deadline = time.monotonic() + START_TIMEOUT
            while True:  # calls fail while Ray restarts the actor; the first that answers is the new one
                try:
                    self.pids[i], self.incarnations[i] = ray.get(self.workers[i].ready.remote(),
                                                                 timeout=max(1.0, deadline - time.monotonic()))
                    break
                except ray.exceptions.ActorUnavailableError:
                    if time.monotonic() > deadline:
                        self._fail(i, f"was not restarted within {START_TIMEOUT:.0f} s", record["cause"])
                    time.sleep(0.1)
                except ray.exceptions.GetTimeoutError:
                    self._fail(i, f"was not restarted within {START_TIMEOUT:.0f} s", record["cause"])
                except ray.exceptions.RayActorError as again:  # out of restarts, or no node can host it
                    self._fail(i, f"died during {cmd} and could not be restarted", _cause(again))
            back = ("set_state", self.snapshots[i]) if self.snapshots[i] is not None else ("reset", None)
            got = self._send([i], *back[:1], [back[1]])[i]
            if got[0] == "ok":
                self.state[i]["episode_step"] = 0
                record["new_pid"] = self.pids[i]
                self.events.append(record)
                return record, got[1]
            exc = got[1]  # it died again while being put back: restart again

    def _call(self, cmd: str, args: list, which=None) -> list:
        """Send `cmd` to each actor; an actor that died is restarted and put back (its answer is
        then the observation at its snapshot, and its next step reports the restart)."""
        which = list(range(len(self))) if which is None else list(which)
        answers = self._send(which, cmd, args)
        replies = []
        for i in which:
            status, value = answers[i]
            while status == "died":
                record, obs = self._recover(i, cmd, value)
                if cmd != "get_state":  # reset and set_state: redone by the recovery itself
                    status, value = "ok", obs
                    continue
                # its state after this segment is lost: it is back at its snapshot, which is
                # what it reports now; its next step tells the learner to re-collect from there
                self.pending[i] = (record, obs)
                status, value = self._send([i], "get_state", [None])[i]
            replies.append(value)
        return replies

    # -- commands ------------------------------------------------------------------------------
    def reset(self, which=None) -> list[dict]:
        which = list(range(len(self))) if which is None else list(which)
        for i in which:
            self.state[i]["episode_step"] = 0
            self.snapshots[i] = None  # a restart now means: reset again
            self.pending.pop(i, None)
        return self._call("reset", [None] * len(which), which)

    def step(self, actions, which=None) -> list[StepResult]:
        which = list(range(len(self))) if which is None else list(which)
        actions = [np.asarray(a, dtype=np.float64) for a in actions]
        results = {i: StepResult(obs, 0.0, False, False, restarted=rec)
                   for i, (rec, obs) in ((i, self.pending.pop(i)) for i in which if i in self.pending)}
        send = [i for i in which if i not in results]
        answers = self._send(send, "step", [a for i, a in zip(which, actions) if i not in results]) if send else {}
        for i in send:
            status, value = answers[i]
            if status == "died":
                rec, obs = self._recover(i, "step", value)
                results[i] = StepResult(obs, 0.0, False, False, restarted=rec)
            else:
                results[i] = value
                self.state[i]["episode_step"] = 0 if value.episode else self.state[i]["episode_step"] + 1
        return [results[i] for i in which]

    def get_state(self) -> list[dict]:
        states = self._call("get_state", [None] * len(self))
        self.snapshots = list(states)
        return states

    def set_state(self, states: list[dict]) -> list[dict]:
        if len(states) != len(self):
            raise UsageError(f"{len(states)} actor snapshots for {len(self)} actors")
        self.snapshots = list(states)
        self.pending.clear()
        return self._call("set_state", states)

    def pop_restarts(self) -> list[dict]:
        events, self.events = self.events, []
        return events

    def close(self):
        ray = self.ray
        for w in self.workers:
            try:
                ray.kill(w, no_restart=True)
            except Exception:  # already gone: nothing to end
                pass
        self.workers = []
        if self.owns_ray:
            ray.shutdown()
            self.owns_ray = False

"""Rollout actors: each steps its own task instance in its own process; observations out, actions in.

A learner drives N actors in lock step (`Actors.step(actions)`), so a run is deterministic for a
seed and an actor count. Each actor process is started with the `spawn` method and creates its
task, and so its GL context, inside itself: a process forked after its parent rendered hangs in
Mesa's `mjr_makeContext`, and no GL state may cross a process boundary. Nothing here imports
torch: the policy runs in the learner, batched over the actors (one forward pass for N
observations is cheaper than N passes of one, and keeps torch out of the simulator).

An actor resets its episode itself when one ends (the training mode's restart rule then applies)
and reports the finished episode with the step that ended it. A truncated episode (route timeout,
agent blocked) also sends the observation it ended in, for the learner to bootstrap its value.

An actor that dies, raises or stops answering raises `ActorFailure` in the learner, naming the
actor, what it was doing and the state of its episode; the other actors are shut down.

One machine runs at most `actor_limit()` actors (8 per CPU core, at least 16; the environment
variable MJDRIVE_MAX_ACTORS overrides): more are refused before the first starts, by both
backends on this machine and by the command line before any work.

`ActorGroup` is the interface the learner drives; `Actors` (here) and `mjdrive.actors.ray.RayActors`
(Ray actors, restarted when they die) implement it, both answering through one `TaskHandler`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing
import os
import time
import traceback

import numpy as np
from mjdrive.utils.errors import MjdriveError, UsageError

# llvmpipe starts one render thread per core in every context; with several actors per core
# those threads only compete (measured: benchmarks/train_throughput.py). An actor is one thread of
# work: numpy's BLAS and any OpenMP runtime get one thread too (docs/learner_speed.md), read when
# they load, so these are set before the actor's process starts, not inside it.
DEFAULT_ENV = {"LP_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
START_TIMEOUT = 600.0  # seconds for an actor to build its task (town compile, GL context)
# The most actors one machine runs: each is a process with its own task and GL context (~230 MB
# with cameras), stepped in lock step, so past a few per core they only wait for each other.
ACTORS_PER_CORE = 8
MIN_ACTOR_LIMIT = 16  # so that the paper's 10 run on any machine
MAX_ACTORS_ENV = "MJDRIVE_MAX_ACTORS"


def actor_limit() -> tuple[int, str]:
    """(the most actors this machine may run, the rule that gave it): ACTORS_PER_CORE per CPU
    core (os.cpu_count()), at least MIN_ACTOR_LIMIT; the MJDRIVE_MAX_ACTORS environment variable,
    where set, instead."""
    text = os.environ.get(MAX_ACTORS_ENV, "").strip()
    if text:
        try:
            limit = int(text)
        except ValueError:
            limit = 0
        if limit < 1:
            raise UsageError(f"{MAX_ACTORS_ENV}={text!r} is not a whole number >= 1: set it to the most actors "
                             "this machine may run, or unset it for the default rule")
        return limit, f"{MAX_ACTORS_ENV}={limit}"
    cores = os.cpu_count() or 1
    return (max(MIN_ACTOR_LIMIT, ACTORS_PER_CORE * cores),
            f"{ACTORS_PER_CORE} per CPU core, at least {MIN_ACTOR_LIMIT}; this machine has {cores} cores")


def check_actor_count(n: int) -> None:
    """Refuse more actors than this machine may run (`actor_limit`), before any starts."""
    limit, rule = actor_limit()
    if n > limit:
        raise UsageError(f"{n} actors are more than this machine may run: at most {limit} ({rule}); use fewer "
                         f"--actors, set {MAX_ACTORS_ENV}={n} to allow them, or run them on a Ray cluster "
                         "(--backend ray --ray-address HEAD_IP:6379)")


@dataclasses.dataclass(frozen=True)
class ActorSpec:
    """What one actor runs: `mjdrive.tasks.load(task, seed=seed, **task_kwargs)`."""

    task: str
    seed: int
    task_kwargs: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class StepResult:
    """One actor's answer to a step. `observation` is the next one to act on: after an episode
    ended, the first of the next episode, and the last one of the ended episode is in
    `final_observation` when the episode was truncated."""

    observation: dict
    reward: float
    terminated: bool
    truncated: bool
    final_observation: dict | None = None
    episode: dict | None = None  # summary of the episode that ended at this step
    # set instead of a step's answer when the backend restarted this actor (RayActors): the actor
    # was put back to its last get_state/set_state snapshot, `observation` is that snapshot's
    # observation, and the value is the restart's record (actor, command, cause, pids)
    restarted: dict | None = None


class ActorFailure(MjdriveError, RuntimeError):
    """An actor process died, raised or hung. `state` is the last known state of its episode."""

    def __init__(self, actor_id: int, what: str, state: dict, detail: str = ""):
        self.actor_id, self.what, self.state, self.detail = actor_id, what, state, detail
        where = ", ".join(f"{k}={v}" for k, v in state.items())
        super().__init__(f"actor {actor_id} {what} ({where}){': ' + detail if detail else ''}")


def episode_summary(env, with_trajectory: bool = False) -> dict:
    """Scores of the episode that just ended in `env` (a route task)."""
    from mjdrive.rules.scoring import score_episode

    task = env.task
    record = task.record
    out = {"status": task.status, "start_index": task.start_index, "steps": task.step_count,
           **score_episode(record)}
    if with_trajectory:
        out["trajectory"] = record.positions[:: max(1, len(record.positions) // 400)].round(2).tolist()
        out["infractions"] = [i.to_dict() for i in record.infractions]
        out["route"] = record.route
    return out


def _position(env) -> list:
    world = env.task.world
    return [round(float(v), 2) for v in world.position[:2]] if world is not None else []


class TaskHandler:
    """One actor's task and its answers to the commands, shared by both backends (a process of
    `Actors` here, a Ray actor in `mjdrive.actors.ray`), so that both answer bit for bit alike.
    Built inside the actor's own process: the task opens its GL context there."""

    def __init__(self, spec: ActorSpec):
        import mjdrive.tasks  # in the actor: the environment chose the GL backend before this import

        self.env = mjdrive.tasks.load(spec.task, seed=spec.seed, **spec.task_kwargs)
        self.evaluation = spec.task_kwargs.get("mode", "evaluation") == "evaluation"

    def handle(self, cmd: str, arg):
        env = self.env
        if cmd == "reset":
            return dict(env.reset().observation)
        if cmd == "step":
            ts = env.step(arg)
            reply = StepResult(dict(ts.observation), float(ts.reward), False, False)
            if ts.last():
                reply.terminated = ts.discount == 0.0
                reply.truncated = not reply.terminated
                reply.episode = episode_summary(env, with_trajectory=self.evaluation)
                if reply.truncated:
                    reply.final_observation = reply.observation
                if not self.evaluation:
                    reply.observation = dict(env.reset().observation)
            return reply
        if cmd == "get_state":
            return env.get_state()
        if cmd == "set_state":
            return dict(env.set_state(arg).observation)
        raise UsageError(f"unknown actor command {cmd!r}")

    def answer(self, cmd: str, arg) -> tuple:
        """("ok", reply, position) or ("error", traceback text, position): a task error goes back
        to the learner with the actor's state instead of ending the actor."""
        try:
            return ("ok", self.handle(cmd, arg), _position(self.env))
        except Exception as exc:
            return ("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}", _position(self.env))


def _serve(conn, spec: ActorSpec):
    """The actor process: build the task, then answer commands until told to close. Its environment
    (worker_env) was set when the process was spawned."""
    handler = TaskHandler(spec)
    conn.send(("ready", os.getpid()))
    while True:
        cmd, arg = conn.recv()
        if cmd == "close":
            break
        conn.send(handler.answer(cmd, arg))


@contextlib.contextmanager
def _environment(env_vars: dict):
    """os.environ with `env_vars` set, restored after (the learner's own thread settings stay its own)."""
    before = {k: os.environ.get(k) for k in env_vars}
    os.environ.update(env_vars)
    try:
        yield
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _exit_cause(code) -> str:
    return f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"


def worker_env(env_vars: dict | None = None) -> dict:
    """The environment an actor starts with: the renderer the learner chose (MuJoCo reads
    MUJOCO_GL once, at import, so it must be set before the actor imports anything) and the
    project's settings."""
    names = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "MUJOCO_EGL_DEVICE_ID", "MJDRIVE_GL_REQUESTED")
    env = {**DEFAULT_ENV, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    env.update({k: os.environ[k] for k in names if k in os.environ})
    return {**env, **(env_vars or {})}


class ActorGroup:
    """What a learner needs from its actors, whichever backend runs them: `len()`, `pids`,
    `reset(which)`, `step(actions, which) -> [StepResult]`, `get_state()`, `set_state(states)`,
    `pop_restarts()`, `close()`, and use as a context manager. `Actors` runs them as local
    processes; `mjdrive.actors.ray.RayActors` as Ray actors that Ray restarts when they die."""

    specs: list

    def __len__(self):
        return len(self.specs)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def pop_restarts(self) -> list[dict]:
        """Restarts since the last call (none here: a local actor that dies stops the run)."""
        return []

    def close(self):
        raise NotImplementedError


class Actors(ActorGroup):
    """N actor processes stepped in lock step. Use as a context manager, or call close()."""

    def __init__(self, specs: list[ActorSpec], timeout: float = 120.0, env_vars: dict | None = None):
        check_actor_count(len(specs))
        ctx = multiprocessing.get_context("spawn")
        self.specs = list(specs)
        self.timeout = timeout
        self.state = [{"task": s.task, "command": "start", "episode_step": 0} for s in self.specs]
        env = worker_env(env_vars)
        self.conns, self.processes, self.pids = [], [], []
        try:
            for i, spec in enumerate(self.specs):
                parent, child = ctx.Pipe()
                p = ctx.Process(target=_serve, args=(child, spec), name=f"mjdrive-actor-{i}", daemon=True)
                with _environment(env):  # a spawned process starts with this process's environment
                    p.start()
                child.close()
                self.conns.append(parent)
                self.processes.append(p)
            for i in range(len(self.specs)):
                self.pids.append(self._receive(i, "start", START_TIMEOUT)[1])
        except BaseException:
            self.close()
            raise

    # -- transport -----------------------------------------------------------------------------
    def _receive(self, i: int, what: str, timeout: float | None = None):
        conn, proc = self.conns[i], self.processes[i]
        deadline = time.monotonic() + (timeout or self.timeout)
        while not conn.poll(0.05):
            if not proc.is_alive():
                self._fail(i, f"died during {what} ({_exit_cause(proc.exitcode)})")
            if time.monotonic() > deadline:
                self._fail(i, f"did not answer {what} within {timeout or self.timeout:.0f} s (hung)")
        try:
            msg = conn.recv()
        except (EOFError, OSError) as exc:
            proc.join(timeout=10.0)  # a closed pipe mostly means a dead process: say how it died
            if proc.exitcode is not None:
                self._fail(i, f"died during {what} ({_exit_cause(proc.exitcode)})")
            self._fail(i, f"lost its connection during {what}", repr(exc))
        if msg[0] == "error":
            self.state[i]["position"] = msg[2]
            self._fail(i, f"raised during {what}", msg[1])
        if len(msg) > 2:
            self.state[i]["position"] = msg[2]
        return msg

    def _fail(self, i: int, what: str, detail: str = ""):
        state = dict(self.state[i], pid=self.processes[i].pid)
        self.close()
        raise ActorFailure(i, what, state, detail)

    def _call(self, cmd: str, args: list, which=None) -> list:
        which = range(len(self)) if which is None else which
        for i, arg in zip(which, args):
            self.state[i]["command"] = cmd
            try:
                self.conns[i].send((cmd, arg))
            except (BrokenPipeError, OSError):
                self._receive(i, cmd)  # reports how the actor died
                self._fail(i, f"could not be sent {cmd}")
        return [self._receive(i, cmd)[1] for i in which]

    # -- commands ------------------------------------------------------------------------------
    def reset(self, which=None) -> list[dict]:
        which = range(len(self)) if which is None else list(which)
        for i in which:
            self.state[i]["episode_step"] = 0
        return self._call("reset", [None] * len(which), which)

    def step(self, actions, which=None) -> list[StepResult]:
        which = range(len(self)) if which is None else list(which)
        results = self._call("step", [np.asarray(a, dtype=np.float64) for a in actions], which)
        for i, r in zip(which, results):
            self.state[i]["episode_step"] = 0 if r.episode else self.state[i]["episode_step"] + 1
        return results

    def get_state(self) -> list[dict]:
        """Snapshots of every actor's episode (for checkpoints)."""
        return self._call("get_state", [None] * len(self))

    def set_state(self, states: list[dict]) -> list[dict]:
        """Restore snapshots of get_state; returns the observations to act on."""
        if len(states) != len(self):
            raise UsageError(f"{len(states)} actor snapshots for {len(self)} actors")
        return self._call("set_state", states)

    def close(self):
        for conn, proc in zip(self.conns, self.processes):
            try:
                if proc.is_alive():
                    conn.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for proc in self.processes:
            proc.join(timeout=2.0)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=2.0)
        for conn in self.conns:
            conn.close()
        self.conns, self.processes = [], []

"""Leaderboard-style evaluation: agents drive routes from their start; scores go to results.json.

Agent protocol (CARLA leaderboard style), for a user's Python file:

    class MyAgent:
        def setup(self, config: dict): ...     # config: task, camera size, seed, stochastic
        def reset(self): ...                   # a new episode begins
        def act(self, observation) -> action   # observation dict as in the tasks; [steer, throttle]

The file either sets `AGENT = MyAgent` or defines exactly one class with `setup`, `reset` and
`act`. Optional attributes: `name` (agent id in the results), `camera_size` ((w, h) the agent
wants; None for state-only agents) and `brake` (True: act returns [steer, throttle, brake];
protocols that choose the action space, such as nocrash, turn the task's brake on for it; the
tasks' own setting applies elsewhere). On a task with the brake action (the traffic tasks) an
agent that returns [steer, throttle] drives with brake 0, and a one-line note on stderr says so.

An agent file runs in a process of its own (a fresh interpreter, never a fork; `load_agent`
returns a ContainedAgent that forwards the calls): an act() or reset() that does not return within
`act_timeout` seconds (`--act-timeout`, default 60; setup() and loading get at least 600), or an
agent that ends its process (sys.exit, os._exit, a crash), fails the evaluation with that agent,
call and step named, instead of hanging it or ending it without a word. Checkpoints (.pt) and the
expert run in the evaluator's process.

results.json schema (version 1), every field written:

    {"schema": "mjdrive-results/1", "agent": id, "mjdrive_version", "git_commit" (null outside git),
     "mujoco_version", "dm_control_version", "torch_version" (the installed distributions' versions,
     read from their metadata; null when one is not installed),
     "stochastic": bool (sampled actions / expert steering noise), "seed": int (episode k of every
     task has seed SEED + k: the expert's noise, the route draws), "protocol": "leaderboard" | "paper"
     | "nocrash" (CARLA's NoCrash: its own tasks, extra episode fields and a "nocrash" section,
     documented in mjdrive/bench/nocrash.py),
     "tasks": [names], "episodes_per_task": int,
     "run_once": [the tasks driven once: a deterministic agent (one that says so, as mjdrive's
                  checkpoints and the expert do, without --stochastic) on a task whose episodes all
                  start from the same state (a fixed route, no traffic, fixed lighting) drives the same
                  episode every time, so its one episode stands for episodes_per_task; every_episode
                  (--every-episode) drives them all],
     "complete": bool (false while running or after a failure),
     "error": null (complete runs only) | {agent, task, episode, call, exception, message, log}
              (an incomplete file always has one: the failure, or, while the run goes on, an
              "unfinished" entry naming the evaluating process: if that process is gone, it ended
              before finishing),
     "episodes": [{task, episode, seed, route, status, paper_score, paper_score_max,
                   route_completion, infraction_penalty, driving_score, infractions_per_km,
                   distance_driven, duration, km_completed,
                   infractions: [{kind, step, time, position, detail}],
                   trajectory: [[x, y], ...] (metres, at most ~400 points of the drive)}],
     "global": {task: {n_episodes, paper_score, route_completion, driving_score,
                       infraction_penalty: {mean, std}, infractions_per_km, paper_score_max}}} The file is strict JSON:
a value that does not exist (a mean over no episodes) is null, never NaN. Infractions per km use
km of route completed floored at 1 m (mjdrive.rules.scoring.MIN_KM), in the episode and the summary.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import inspect
import json
import os
import signal
import subprocess
import sys
import time
import traceback
import weakref
from pathlib import Path

import numpy as np

import mjdrive
from mjdrive.utils import atomic
from mjdrive.utils.atomic import check_output_dir
from mjdrive.utils.versions import package_versions
from mjdrive.rules.scoring import infractions_per_km_of, score_episode
from mjdrive.utils.errors import MjdriveError, UsageError

SCHEMA = "mjdrive-results/1"
METRICS = ("paper_score", "route_completion", "driving_score", "infraction_penalty")


class AgentError(UsageError):
    """An agent that cannot be loaded or does not follow the protocol; `call` names the agent
    method whose result broke it, when there is one."""

    def __init__(self, message: str, call: str | None = None):
        super().__init__(message)
        self.call = call


class ExpertAgent:
    """The privileged expert behind the agent protocol (it reads the env, not the cameras)."""

    name = "expert"
    camera_size = None
    brake = True  # it brakes when the task has the brake action, and drives without it too
    deterministic = True  # without --stochastic it has no steering noise: the same drive every episode

    def setup(self, config):
        from mjdrive.data.expert import ExpertConfig

        self.config = ExpertConfig(steer_noise=0.01 if config.get("stochastic") else 0.0)
        self.seed = config.get("seed", 0)
        self.expert = None

    def bind_env(self, env, seed: int | None = None):
        """A new expert for each episode, its noise seeded with the episode's recorded seed: one
        seed for all episodes made every --stochastic episode the same drive."""
        from mjdrive.data.expert import Expert

        self.expert = Expert(env, self.config, seed=self.seed if seed is None else seed)

    def reset(self):
        self.expert.reset()

    def act(self, observation):
        return self.expert.act(observation)


def _check_protocol(obj, where: str):
    missing = [m for m in ("setup", "reset", "act") if not callable(getattr(obj, m, None))]
    if missing:
        raise AgentError(f"agent from {where} lacks method(s) {', '.join(missing)}; "
                         f"an agent defines setup(config), reset() and act(observation)")
    return obj


DEFAULT_ACT_TIMEOUT = 60.0  # seconds an act() or reset() of an agent file may take
SETUP_TIMEOUT = 600.0  # at least this for loading an agent file and for its setup() (models load there)


def check_act_timeout(value) -> float:
    if (isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating))
            or not np.isfinite(value) or value <= 0):
        raise UsageError(f"act_timeout must be a number of seconds > 0, got {value!r}")
    return float(value)


def load_agent(spec: str, act_timeout: float = DEFAULT_ACT_TIMEOUT, contained: bool = True,
               readout: str | None = None):
    """'expert', a checkpoint file of mjdrive's agents (.pt), or a Python file with an agent class.
    A Python file's agent runs in its own process (ContainedAgent, with `act_timeout`);
    `contained=False` runs it in this one (no time limit: for a debugger). `readout` overrides a
    checkpoint's deterministic action (agents/options.py READOUTS)."""
    if readout is not None and not (spec.endswith((".pt", ".pth"))):
        raise AgentError(f"--readout applies to .pt checkpoints, not to {spec!r}; leave it out")
    if spec == "expert":
        return ExpertAgent()
    path = Path(spec)
    if not path.exists():
        raise AgentError(f"agent {spec!r} is neither 'expert' nor an existing file")
    if path.suffix == ".py":
        if contained:
            return ContainedAgent(path, act_timeout)
        return _agent_from_file(path)
    if path.suffix in (".pt", ".pth"):
        from mjdrive.agents.checkpoint import CheckpointAgent

        return _check_protocol(CheckpointAgent(path, readout=readout), str(path))
    raise AgentError(f"agent file {path} must be a .py file or a .pt checkpoint")


def _agent_from_file(path: Path):
    """The agent of a Python file (module docstring), created in this process."""
    mod_spec = importlib.util.spec_from_file_location(f"mjdrive_user_agent_{path.stem}", path)
    module = importlib.util.module_from_spec(mod_spec)
    try:
        mod_spec.loader.exec_module(module)
    except Exception as exc:
        raise AgentError(f"importing agent file {path} failed: {type(exc).__name__}: {exc}") from exc
    cls = getattr(module, "AGENT", None)
    if cls is None:
        found = [c for _, c in inspect.getmembers(module, inspect.isclass)
                 if c.__module__ == module.__name__ and all(hasattr(c, m) for m in ("setup", "reset", "act"))]
        if len(found) != 1:
            raise AgentError(f"{path} must set AGENT = <class> or define exactly one class with "
                             f"setup/reset/act; found {len(found)}")
        cls = found[0]
    try:
        agent = cls()
    except Exception as exc:
        raise AgentError(f"creating the agent from {path} failed: {type(exc).__name__}: {exc}") from exc
    if not getattr(agent, "name", None):
        agent.name = path.stem
    return _check_protocol(agent, str(path))


# -- agent files in a process of their own -------------------------------------------------------
AGENT_ATTRIBUTES = ("name", "camera_size", "brake", "deterministic")  # the optional attributes the evaluator reads


def _die_with_parent() -> None:
    """Linux: the kernel kills this process when the evaluator dies, even by SIGKILL (an agent
    stuck in act() would otherwise outlive it)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _agent_process(fd: int, path: str, sys_path: list) -> None:
    """The agent's process: load the file, then answer (call, args) with ("ok", result) or
    ("raised", exception, traceback) until told to close or the evaluator goes away."""
    from multiprocessing.connection import Connection

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the evaluator's; it ends this process
    _die_with_parent()
    sys.path[:] = sys_path  # the evaluator's: the agent imports what it would have imported there
    conn = Connection(fd)
    try:
        agent = _agent_from_file(Path(path))
    except AgentError as exc:
        conn.send(("load_error", str(exc)))
        return
    conn.send(("ready", {a: getattr(agent, a) for a in AGENT_ATTRIBUTES if hasattr(agent, a)}))
    while True:
        try:
            call, args = conn.recv()
        except (EOFError, OSError):
            return
        if call == "close":
            return
        try:
            result = getattr(agent, call)(*args)
        except BaseException as exc:  # SystemExit included: it is reported, the process stays
            conn.send(("raised", f"{type(exc).__name__}: {exc}", "".join(traceback.format_exception(exc))))
            continue
        try:
            conn.send(("ok", result))  # pickled before anything is written: a failure sends nothing
        except Exception as exc:
            conn.send(("unsendable", type(result).__name__, f"{type(exc).__name__}: {exc}"))


# The agent's process is a fresh interpreter (never a fork: the evaluator may hold a GL context),
# started as a command rather than by multiprocessing's spawn, which would import the caller's
# __main__ again (a script without `if __name__ == "__main__":` would start evaluating twice).
_AGENT_MAIN = ("import json, sys; from mjdrive.bench.evaluate import _agent_process; "
               "_agent_process(int(sys.argv[1]), sys.argv[2], json.loads(sys.argv[3]))")


def _exit_cause(code) -> str:
    return f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"


def _stop_process(proc, conn) -> None:
    try:
        if proc.poll() is None:
            conn.send(("close", None))
    except (OSError, ValueError):
        pass
    try:
        proc.wait(timeout=2.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5.0)
    conn.close()


class ContainedAgent:
    """An agent file run in a process of its own (a new interpreter: the evaluator may hold a GL
    context, which no forked process may inherit). setup/reset/act are forwarded; act() and reset() must
    answer within `act_timeout` seconds, setup() within max(act_timeout, SETUP_TIMEOUT). A call
    that times out, or a process that ends, raises AgentCallError naming the call; the process
    is then stopped, and a later call starts the agent afresh (its setup runs again)."""

    def __init__(self, path, act_timeout: float = DEFAULT_ACT_TIMEOUT):
        self.path = Path(path)
        self.act_timeout = check_act_timeout(act_timeout)
        self._proc = self._conn = None
        self._finalizer = None
        self.name = self.path.stem
        for key, value in self._start().items():
            setattr(self, key, value)

    def _start(self) -> dict:
        import socket
        from multiprocessing.connection import Connection

        ours, theirs = socket.socketpair()
        try:
            proc = subprocess.Popen([sys.executable, "-c", _AGENT_MAIN, str(theirs.fileno()), str(self.path),
                                     json.dumps(sys.path)], pass_fds=(theirs.fileno(),))
        finally:
            theirs.close()
        self._proc, self._conn = proc, Connection(ours.detach())
        self._finalizer = weakref.finalize(self, _stop_process, proc, self._conn)
        timeout = max(self.act_timeout, SETUP_TIMEOUT)
        try:
            msg = self._receive(timeout)
        except (TimeoutError, _ProcessEnded) as exc:
            self.close()
            what = f"no answer within {timeout:g} s" if isinstance(exc, TimeoutError) else f"its process ended ({exc})"
            raise AgentError(f"loading agent file {self.path} failed: {what}; an agent file defines its class "
                             f"and does no work at import") from None
        if msg[0] == "load_error":
            self.close()
            raise AgentError(msg[1])
        return msg[1]

    def _receive(self, timeout: float):
        """The next message; TimeoutError after `timeout` s, _ProcessEnded when the process is
        gone (its end of the connection closes with it)."""
        deadline = time.monotonic() + timeout
        if not self._conn.poll(max(0.0, deadline - time.monotonic())):
            raise TimeoutError(f"no answer within {timeout:g} s")
        try:
            return self._conn.recv()
        except (EOFError, OSError):
            try:
                code = self._proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                code = None
            raise _ProcessEnded(_exit_cause(code) if code is not None else "its connection closed") from None

    def call(self, call: str, where: str, *args):
        """agent.call(*args) in the agent's process; failures as AgentCallError / AgentError."""
        if self._proc is None or self._proc.poll() is not None:
            self.close()
            self._start()
        timeout = self.act_timeout if call != "setup" else max(self.act_timeout, SETUP_TIMEOUT)
        try:
            self._conn.send((call, args))
            msg = self._receive(timeout)
        except TimeoutError:
            self._proc.kill()  # it is busy: a polite close would only wait
            self.close()
            raise AgentCallError(self.name, call, where, exception=f"TimeoutError: {call}() did not return "
                                 f"within {timeout:g} s", tb="",
                                 message=f"agent {self.name!r} did not return from {call}() within {timeout:g} s "
                                         f"({where}); make it faster, or allow more with --act-timeout") from None
        except (_ProcessEnded, OSError) as exc:
            cause = str(exc) if isinstance(exc, _ProcessEnded) else "its pipe closed"
            self.close()
            raise AgentCallError(self.name, call, where, exception=f"AgentProcessEnded: {cause}", tb="",
                                 message=f"agent {self.name!r} ended its process ({cause}) in {call}() ({where}); "
                                         f"an agent must return from its calls, not exit") from None
        if msg[0] == "raised":
            raise AgentCallError(self.name, call, where, exception=msg[1], tb=msg[2])
        if msg[0] == "unsendable":
            raise AgentError(f"agent {self.name!r} {call}() returned {msg[1]}, which cannot be passed back from "
                             f"the agent's process ({where}): {msg[2]}; return plain numbers", call=call)
        return msg[1]

    def setup(self, config):
        return self.call("setup", "setup", config)

    def reset(self):
        return self.call("reset", "reset")

    def act(self, observation):
        return self.call("act", "act", observation)

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def close(self) -> None:
        """Stop the agent's process (a later call starts a new one)."""
        if self._finalizer is not None:
            self._finalizer()
        self._proc = self._conn = self._finalizer = None


class _ProcessEnded(Exception):
    """The agent's process ended; the message is how (exit code or signal)."""


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


class AgentCallError(MjdriveError, RuntimeError):
    """An agent raised (or exited, or timed out) inside one of its calls; names the agent, the
    call and where. `exception` is the "Type: message" of what happened, `traceback` its text
    (for a contained agent, as its process reported it)."""

    def __init__(self, agent_name: str, call: str, where: str, exc: BaseException | None = None, *,
                 exception: str | None = None, tb: str | None = None, message: str | None = None):
        self.agent_name, self.call, self.where, self.exc = agent_name, call, where, exc
        self.exception = exception if exception is not None else f"{type(exc).__name__}: {exc}"
        self.traceback = tb if tb is not None else "".join(traceback.format_exception(exc))
        super().__init__(message or f"agent {agent_name!r} raised {self.exception} in {call}() ({where})")


def agent_name(agent) -> str:
    return getattr(agent, "name", None) or type(agent).__name__


def _call(agent, call: str, where: str, *args):
    # BaseException: an agent calling sys.exit() must not end the evaluation with status 0 and
    # no results; Ctrl-C is the user's, not the agent's, and passes through.
    if isinstance(agent, ContainedAgent):
        return agent.call(call, where, *args)
    try:
        return getattr(agent, call)(*args)
    except KeyboardInterrupt:
        raise
    except BaseException as exc:
        raise AgentCallError(agent_name(agent), call, where, exc) from exc


ACTION_NAMES = {2: "[steer, throttle]", 3: "[steer, throttle, brake]"}


def _wanted(n: int) -> str:
    """What an agent should return on a task with `n` actions."""
    return (f"{n} numbers {ACTION_NAMES[n]}" + (" (or 2, [steer, throttle], to drive with brake 0)" if n == 3 else ""))


def _check_action(agent, action, n: int, where: str) -> np.ndarray:
    """The agent's action as a float array of the env's size (or [steer, throttle] on a task
    with the brake action, which run_episode completes with brake 0), or an AgentError saying
    what came back and what the task takes."""
    name = agent_name(agent)
    if isinstance(action, (dict, str, bytes)) or action is None:
        raise AgentError(f"agent {name!r} act() returned {type(action).__name__} ({where}); "
                         f"return a sequence of {_wanted(n)}")
    try:
        a = np.asarray(action, dtype=float)
    except (TypeError, ValueError) as exc:
        raise AgentError(f"agent {name!r} act() returned {type(action).__name__} that is not numbers ({where}): "
                         f"{exc}; return {_wanted(n)}") from None
    if a.shape != (n,) and not (n == 3 and a.shape == (2,)):
        if n == 2 and a.shape == (3,):
            says = " (the agent says brake = True)" if getattr(agent, "brake", False) else ""
            raise AgentError(f"agent {name!r} act() returned 3 numbers{says} ({where}), but this task has no brake "
                             f"action: return 2 numbers [steer, throttle], or evaluate on a task with the brake "
                             f"(the *_traffic tasks)")
        raise AgentError(f"agent {name!r} act() returned shape {a.shape} ({where}); return {_wanted(n)}")
    if not np.all(np.isfinite(a)):
        raise AgentError(f"agent {name!r} act() returned non-finite values {a.tolist()} ({where})")
    return a


def run_episode(env, agent, logger=None, episode_name: str = "", where: str = "", seed: int | None = None,
                notes: set | None = None):
    """Drive one episode from the route start; returns (record, status). Agent failures raise
    AgentCallError / AgentError naming the agent, the call and the step. `seed` (the episode's
    recorded seed) goes to agents with `bind_env(env, seed)`, such as the expert. On a task with
    the brake action, [steer, throttle] drives with brake 0, said once on stderr (once per run
    when the runner passes its `notes` set)."""
    notes = set() if notes is None else notes
    ts = env.reset()
    if hasattr(agent, "bind_env"):
        agent.bind_env(env, seed=seed)
    _call(agent, "reset", where)
    if logger is not None:
        logger.begin_episode(episode_name, env, agent=getattr(logger, "episode_prefix", None) or agent_name(agent))
    n = env.action_spec().shape[0]
    step = 0
    while not ts.last():
        at = f"{where}, step {step}" if where else f"step {step}"
        try:
            action = _check_action(agent, _call(agent, "act", at, ts.observation), n, at)
        except AgentError as exc:
            exc.call = exc.call or "act"
            raise
        if len(action) < n:
            if "no brake" not in notes:
                notes.add("no brake")
                from tqdm import tqdm  # above a progress bar, not through it

                tqdm.write(f"note: agent {agent_name(agent)!r} returns [steer, throttle] on a task with the brake "
                           f"action ({where or 'this task'}); it drives with brake 0", file=sys.stderr)
            action = np.append(action, 0.0)
        ts = env.step(action)
        step += 1
        if logger is not None:
            logger.log_step(env, ts, action, step)
    if logger is not None:
        logger.end_episode(env)
    return env.task.record, env.task.status


def check_tasks(tasks) -> list[str]:
    """The task names, all checked before any episode runs."""
    import mjdrive.tasks

    if isinstance(tasks, str):
        tasks = [tasks]
    tasks = list(tasks)
    if not tasks:
        raise UsageError("no task given; valid tasks: " + ", ".join(mjdrive.tasks.TASK_NAMES))
    unknown = [t for t in tasks if t not in mjdrive.tasks.TASK_NAMES]
    if unknown:
        raise UsageError(f"unknown task(s) {', '.join(map(repr, unknown))}; valid tasks: "
                         f"{', '.join(mjdrive.tasks.TASK_NAMES)}")
    if len(set(tasks)) != len(tasks):
        raise UsageError(f"task list {tasks} names a task twice; name each once")
    return tasks


def summarize(results: dict) -> dict:
    """Per-task summary of the finished episodes; strict-JSON values only (null for none)."""
    out = {}
    for task in results.get("tasks") or sorted({e["task"] for e in results["episodes"]}):
        eps = [e for e in results["episodes"] if e["task"] == task]
        g = {"n_episodes": len(eps)}
        for m in METRICS:
            vals = np.array([e[m] for e in eps], dtype=float)
            g[m] = ({"mean": round(float(vals.mean()), 4), "std": round(float(vals.std()), 4)}
                    if len(vals) else {"mean": None, "std": None})
        km = sum(e.get("km_completed", e["distance_driven"] / 1000.0) for e in eps)
        n_inf = sum(len(e["infractions"]) for e in eps)
        g["infractions_per_km"] = round(infractions_per_km_of(n_inf, km), 4) if eps else None
        g["paper_score_max"] = eps[0]["paper_score_max"] if eps else None
        out[task] = g
    return out


RESUME_KEYS = ("agent", "tasks", "episodes_per_task", "seed", "stochastic", "protocol")


def check_episodes(episodes) -> int:
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise UsageError(f"episodes must be a whole number of at least 1, got {episodes!r}")
    return int(episodes)


def _resume_from(path: Path, fresh: dict, same=None) -> dict:
    """`fresh` with the finished episodes of the run in `path`, which must have been run with the
    same RESUME_KEYS settings and the same `same(results)` (a protocol's own settings)."""
    try:
        old = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise UsageError(f"cannot resume from {path}: {exc}; use another --out or delete it") from exc
    if old.get("schema") != SCHEMA:
        raise UsageError(f"cannot resume from {path}: not an mjdrive results file; use another --out")
    diff = [f"{k}: {old.get(k)!r} there, {fresh[k]!r} now" for k in RESUME_KEYS if old.get(k) != fresh[k]]
    if same is not None and not diff and same(old) != same(fresh):
        diff = [f"{old.get('protocol')} settings: {same(old)!r} there, {same(fresh)!r} now"]
    if diff:
        raise UsageError(f"cannot resume {path}: it was run with other settings ({'; '.join(diff)}); "
                         f"rerun with the same settings, or use another --out")
    fresh["episodes"] = [e for e in old["episodes"]]
    return fresh


def new_results(agent, *, tasks, episodes: int, seed: int, stochastic: bool, protocol: str) -> dict:
    """The results dict of a run that has not driven yet (schema in the module docstring)."""
    return {"schema": SCHEMA, "agent": agent_name(agent), "mjdrive_version": mjdrive.__version__,
            "git_commit": git_commit(), **package_versions(), "stochastic": stochastic, "seed": seed,
            "protocol": protocol,
            "tasks": list(tasks), "episodes_per_task": int(episodes), "complete": False, "error": None,
            "episodes": [], "run_once": [], "global": {}}


def camera_size_for(agent, logger=None):
    """The (w, h) an agent's cameras render at, None for a state-only agent (cameras off)."""
    cam = getattr(agent, "camera_size", (256, 144))
    if logger is not None and cam is None:
        cam = (256, 144)  # the recording shows the cameras even for state-only agents
    return cam


def episode_entry(task: str, k: int, seed: int, record, status: str, **fields) -> dict:
    """One results.json episode record from an episode's record and status."""
    scores = score_episode(record)
    return {
        "task": task, "episode": k, "seed": seed, "route": record.route.name, "status": status,
        **{key: (round(v, 6 if key == "km_completed" else 4) if isinstance(v, float) else v)
           for key, v in scores.items()},
        "infractions": [i.to_dict() for i in record.infractions],
        "trajectory": record.positions[:: max(1, len(record.positions) // 400)].round(2).tolist(),
        **fields,
    }


@dataclasses.dataclass
class Setup:
    """A plan item: call the agent's setup(config) before the episodes of `task`."""

    task: str
    config: dict


@dataclasses.dataclass
class Episode:
    """A plan item: drive episode `k` of `task` in `env` (reset by the runner); `fields` are
    added to its results.json record."""

    task: str
    k: int
    seed: int
    env: object
    fields: dict = dataclasses.field(default_factory=dict)


def run_plan(agent, results: dict, plan, *, total: int, out=None, logger=None, progress: bool = True,
             desc: str = "evaluate", summarize_fn=None) -> dict:
    """Drive a plan (an iterable of Setup and Episode items; the plan skips finished episodes
    itself) and keep `results` up to date: OUT/results.json rewritten atomically after every
    episode with "complete": false until the last. A failure (the agent's or any other) leaves
    the finished episodes, an "error" entry and OUT/error.log, and is raised again.
    `summarize_fn(results)` refreshes the summaries before each write (default: "global")."""
    from tqdm import tqdm

    name = agent_name(agent)
    if out is not None:
        check_output_dir(out)  # before any work: a folder that only looks writable is found now
    notes: set = set()
    state = {"task": (results["tasks"] or [None])[0], "k": 0}

    def save():
        results["global"] = summarize(results)
        if summarize_fn is not None:
            summarize_fn(results)
        if not results["complete"] and results["error"] is None:
            # an incomplete file never reads as a clean one: if this process dies without a word
            # (killed, or an in-process agent's os._exit), this entry is what is left
            results["error"] = unfinished_error(name, state["task"], state["k"], len(results["episodes"]))
        if out is not None:
            write_results(results, out)
        if results["error"] is not None and results["error"].get("call") == UNFINISHED:
            results["error"] = None

    bar = tqdm(total=total, desc=f"{desc} {name}", unit="episode", disable=not progress,
               initial=len(results["episodes"]))
    task, k = (results["tasks"] or [None])[0], 0
    try:
        with contextlib.closing(iter(plan)) as items:
            for item in items:
                if isinstance(item, Setup):
                    task, k = item.task, 0
                    _call(agent, "setup", f"task {task}", item.config)
                    continue
                task, k = item.task, item.k
                state.update(task=task, k=k)
                prefix = getattr(logger, "episode_prefix", "")
                record, status = run_episode(item.env, agent, logger, f"{prefix + '_' if prefix else ''}{task}_{k}",
                                             where=f"task {task}, episode {k}", seed=item.seed, notes=notes)
                results["episodes"].append(episode_entry(task, k, item.seed, record, status, **item.fields))
                save()
                bar.update(1)
    except BaseException as exc:
        results["error"] = {"agent": name, "task": task, "episode": k,
                            "call": getattr(exc, "call", None),
                            "exception": f"{type(exc).__name__}: {exc}" if not isinstance(exc, AgentCallError)
                            else exc.exception,
                            "message": str(exc) or type(exc).__name__}
        if out is not None:
            tb = exc.traceback if isinstance(exc, AgentCallError) else "".join(traceback.format_exception(exc))
            atomic.write_text(out / "error.log", f"{results['error']['message']}\n\n{tb}")
            results["error"]["log"] = str(out / "error.log")
        save()
        raise
    finally:
        bar.close()
    results["complete"] = True
    save()
    if out is not None:  # an earlier sitting's failure, now resumed past: its log would contradict results.json
        (out / "error.log").unlink(missing_ok=True)
    return results


UNFINISHED = "(unfinished)"  # the "call" of the error entry of a run still going on


def unfinished_error(agent: str, last_task, last_episode: int, done: int) -> dict:
    """The "error" entry results.json holds while its run goes on (module docstring). Its task and
    episode are None: the episode after the last finished one may be the next task's first."""
    return {"agent": agent, "task": None, "episode": None, "call": UNFINISHED, "exception": None,
            "message": f"unfinished: evaluation process {os.getpid()} wrote this after {done} finished episode(s), "
                       f"the last task {last_task} episode {last_episode}; if that process is no longer running it "
                       f"ended before finishing (killed, or its process exited): rerun with --resume to finish",
            "log": None}


def evaluate(agent, tasks, episodes: int = 10, seed: int = 0, stochastic: bool = False, logger=None,
             progress: bool = True, protocol: str = "leaderboard", out=None, resume: bool = False,
             every_episode: bool = False) -> dict:
    """Evaluate from the route start. protocol 'leaderboard' (default) follows CARLA: collisions
    and lane invasions are penalised but the drive goes on; 'paper' ends at the first mistake.
    The paper score (points before the first infraction) is the same under both. (CARLA's
    NoCrash protocol, with its own tasks, is mjdrive.bench.nocrash.nocrash.)

    With `out`, OUT/results.json is rewritten (atomically) after every episode with
    "complete": false until the last one; an agent that fails leaves the finished episodes, an
    "error" entry (agent, task, episode, call, exception) and OUT/error.log (the traceback), and
    `resume=True` continues after the finished episodes (same agent and settings only).
    Episode k of a task starts from the same state whether run fresh or resumed; an agent's
    own random state is not restored. A deterministic agent (`agent.deterministic`, without
    `stochastic`) drives a task whose episodes repeat exactly (`RouteTask.repeats_exactly`) once,
    listed in "run_once", unless `every_episode`."""
    import mjdrive.tasks
    from mjdrive.tasks import PROTOCOLS

    tasks = check_tasks(tasks)
    episodes = check_episodes(episodes)
    if protocol not in PROTOCOLS:
        raise UsageError(f"protocol must be one of {sorted(PROTOCOLS)}, got {protocol!r}"
                         + ("; NoCrash is mjdrive.bench.nocrash.nocrash()" if protocol == "nocrash" else ""))
    out = None if out is None else check_output_dir(out)
    results = new_results(agent, tasks=tasks, episodes=episodes, seed=seed, stochastic=stochastic,
                          protocol=protocol)
    if resume and out is not None and (out / "results.json").exists():
        results = _resume_from(out / "results.json", results)
    done = {(e["task"], e["episode"]) for e in results["episodes"]}
    cam = camera_size_for(agent, logger)
    once = not (stochastic or every_episode) and getattr(agent, "deterministic", False) is True

    def plan():
        for task in tasks:
            if all((task, j) in done for j in range(episodes)):
                continue
            kwargs = dict(cameras=cam is not None, camera_size=cam, protocol=protocol)
            if task.startswith("random_route"):  # random_route, random_route_traffic: held-out routes
                kwargs["split"] = "eval"
            env = mjdrive.tasks.load(task, seed=seed, **kwargs)
            yield Setup(task, {"task": task, "camera_size": cam, "seed": seed, "stochastic": stochastic})
            n = episodes
            if once and episodes > 1 and env.task.repeats_exactly:  # the same drive each time: once
                n = 1
                if task not in results["run_once"]:
                    results["run_once"].append(task)
            for k in range(n):
                if (task, k) in done:
                    env.reset()  # the next episode starts where a fresh run's would (route draws)
                    continue
                yield Episode(task, k, seed + k, env)

    return run_plan(agent, results, plan(), total=len(tasks) * episodes, out=out, logger=logger,
                    progress=progress)


def write_results(results: dict, out_dir) -> Path:
    """OUT/results.json, atomically, as strict JSON (RFC 8259: no NaN or Infinity)."""
    return atomic.write_json(Path(out_dir) / "results.json", results)


def format_table(results: dict) -> str:
    w = max([14, *map(len, results["global"])])  # short_route_traffic is wider than the paper's names
    rows = [f"agent: {results['agent']}",
            f"{'task':{w}s} {'episodes':>8s} {'paper score':>16s} {'completion %':>16s} {'driving score':>16s} {'inf/km':>7s}"]
    for task, g in results["global"].items():
        if not g["n_episodes"]:
            continue
        ps = f"{g['paper_score']['mean']:.1f}±{g['paper_score']['std']:.1f}/{g['paper_score_max']}"
        rc = f"{g['route_completion']['mean']:.1f}±{g['route_completion']['std']:.1f}"
        ds = f"{g['driving_score']['mean']:.1f}±{g['driving_score']['std']:.1f}"
        rows.append(f"{task:{w}s} {g['n_episodes']:8d} {ps:>16s} {rc:>16s} {ds:>16s} {g['infractions_per_km']:7.2f}")
    if results.get("run_once"):
        rows.append(f"driven once: {', '.join(results['run_once'])} (a deterministic policy on a fixed route drives "
                    f"the same episode every time; --every-episode drives all {results['episodes_per_task']})")
    return "\n".join(rows)

"""Leaderboard-style evaluation: agents drive routes from their start; scores go to results.json.

Agent protocol (CARLA leaderboard style), for a user's Python file:

    class MyAgent:
        def setup(self, config: dict): ...     # config: task, camera size, seed, stochastic
        def reset(self): ...                   # a new episode begins
        def act(self, observation) -> action   # observation dict as in the tasks; [steer, throttle]

The file either sets `AGENT = MyAgent` or defines exactly one class with `setup`, `reset` and
`act`. Optional attributes: `name` (agent id in the results) and `camera_size` ((w, h) the agent
wants; None for state-only agents).

results.json schema (version 1): {"schema": "mjdrive-results/1", "agent": id, "mjdrive_version",
"git_commit", "episodes": [{task, episode, seed, route, status, paper_score, paper_score_max,
route_completion, infraction_penalty, driving_score, infractions_per_km, distance_driven, duration,
infractions: [{kind, step, time, position, detail}]}], "global": {task: {n_episodes, paper_score,
route_completion, driving_score, infraction_penalty: {mean, std}, infractions_per_km}}}.
"""

from __future__ import annotations

import importlib.util
import inspect
import json
import os
import subprocess
from pathlib import Path

import numpy as np

import mjdrive
from mjdrive.scoring import score_episode

SCHEMA = "mjdrive-results/1"
METRICS = ("paper_score", "route_completion", "driving_score", "infraction_penalty")


class AgentError(ValueError):
    """An agent that cannot be loaded or does not follow the protocol."""


class ExpertAgent:
    """The privileged expert behind the agent protocol (it reads the env, not the cameras)."""

    name = "expert"
    camera_size = None

    def setup(self, config):
        from mjdrive.expert import ExpertConfig

        self.config = ExpertConfig(steer_noise=0.01 if config.get("stochastic") else 0.0)
        self.seed = config.get("seed", 0)
        self.expert = None

    def bind_env(self, env):
        from mjdrive.expert import Expert

        self.expert = Expert(env, self.config, seed=self.seed)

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


def load_agent(spec: str):
    """'expert', a checkpoint file of mjdrive's agents (.pt), or a Python file with an agent class."""
    if spec == "expert":
        return ExpertAgent()
    path = Path(spec)
    if not path.exists():
        raise AgentError(f"agent {spec!r} is neither 'expert' nor an existing file")
    if path.suffix == ".py":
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
    if path.suffix in (".pt", ".pth"):
        from mjdrive.agents.checkpoint import CheckpointAgent

        return _check_protocol(CheckpointAgent(path), str(path))
    raise AgentError(f"agent file {path} must be a .py file or a .pt checkpoint")


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def run_episode(env, agent, logger=None, episode_name: str = ""):
    """Drive one episode from the route start; returns (record, status)."""
    ts = env.reset()
    if hasattr(agent, "bind_env"):
        agent.bind_env(env)
    agent.reset()
    if logger is not None:
        logger.begin_episode(episode_name, env)
    step = 0
    while not ts.last():
        action = agent.act(ts.observation)
        ts = env.step(action)
        step += 1
        if logger is not None:
            logger.log_step(env, ts, np.asarray(action, dtype=float), step)
    if logger is not None:
        logger.end_episode(env)
    return env.task.record, env.task.status


def evaluate(agent, tasks, episodes: int = 10, seed: int = 0, stochastic: bool = False, logger=None,
             progress: bool = True, protocol: str = "leaderboard") -> dict:
    """Evaluate from the route start. protocol 'leaderboard' (default) follows CARLA: collisions
    and lane invasions are penalised but the drive goes on; 'paper' ends at the first mistake.
    The paper score (points before the first infraction) is the same under both."""
    import mjdrive.tasks
    from tqdm import tqdm

    results = {"schema": SCHEMA, "agent": getattr(agent, "name", type(agent).__name__),
               "mjdrive_version": mjdrive.__version__, "git_commit": git_commit(),
               "stochastic": stochastic, "seed": seed, "protocol": protocol, "episodes": [], "global": {}}
    cam = getattr(agent, "camera_size", (256, 144))
    if logger is not None and cam is None:
        cam = (256, 144)  # the recording shows the cameras even for state-only agents
    bar = tqdm(total=len(tasks) * episodes, desc=f"evaluate {results['agent']}", unit="episode",
               disable=not progress)
    for task in tasks:
        kwargs = dict(cameras=cam is not None, camera_size=cam, protocol=protocol)
        if task == "random_route":
            kwargs["split"] = "eval"
        env = mjdrive.tasks.load(task, seed=seed, **kwargs)
        agent.setup({"task": task, "camera_size": cam, "seed": seed, "stochastic": stochastic})
        for k in range(episodes):
            prefix = getattr(logger, "episode_prefix", "")
            record, status = run_episode(env, agent, logger, f"{prefix + '_' if prefix else ''}{task}_{k}")
            scores = score_episode(record)
            results["episodes"].append({
                "task": task, "episode": k, "seed": seed + k, "route": record.route.name, "status": status,
                **{key: (round(v, 4) if isinstance(v, float) else v) for key, v in scores.items()},
                "infractions": [i.to_dict() for i in record.infractions],
                "trajectory": record.positions[:: max(1, len(record.positions) // 400)].round(2).tolist(),
            })
            bar.update(1)
    bar.close()
    for task in tasks:
        eps = [e for e in results["episodes"] if e["task"] == task]
        g = {"n_episodes": len(eps)}
        for m in METRICS:
            vals = np.array([e[m] for e in eps], dtype=float)
            g[m] = {"mean": round(float(vals.mean()), 4), "std": round(float(vals.std()), 4)}
        km = sum(e["distance_driven"] for e in eps) / 1000.0
        n_inf = sum(len(e["infractions"]) for e in eps)
        g["infractions_per_km"] = round(n_inf / km, 4) if km > 0 else 0.0
        g["paper_score_max"] = eps[0]["paper_score_max"] if eps else 0
        results["global"][task] = g
    return results


def write_results(results: dict, out_dir) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "results.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(results, indent=1))
    os.replace(tmp, path)
    return path


def format_table(results: dict) -> str:
    rows = [f"agent: {results['agent']}",
            f"{'task':14s} {'episodes':>8s} {'paper score':>16s} {'completion %':>16s} {'driving score':>16s} {'inf/km':>7s}"]
    for task, g in results["global"].items():
        ps = f"{g['paper_score']['mean']:.1f}±{g['paper_score']['std']:.1f}/{g['paper_score_max']}"
        rc = f"{g['route_completion']['mean']:.1f}±{g['route_completion']['std']:.1f}"
        ds = f"{g['driving_score']['mean']:.1f}±{g['driving_score']['std']:.1f}"
        rows.append(f"{task:14s} {g['n_episodes']:8d} {ps:>16s} {rc:>16s} {ds:>16s} {g['infractions_per_km']:7.2f}")
    return "\n".join(rows)


def load_results(path) -> list[dict]:
    """The results in a results.json (or a folder holding one); a demo's file holds several."""
    p = Path(path)
    if p.is_dir():
        p = p / "results.json"
    try:
        data = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read results file {p}: {exc}") from exc
    if data.get("schema") == "mjdrive-results-set/1":
        return data["results"]
    if data.get("schema") != SCHEMA:
        raise ValueError(f"{p} is not an mjdrive results file (schema {data.get('schema')!r})")
    return [data]


def leaderboard(paths) -> str:
    """One markdown table (agent x task) from several results files or folders."""
    rows = ["| agent | task | episodes | paper score | route completion % | driving score |",
            "| --- | --- | ---: | ---: | ---: | ---: |"]
    for r in (r for p in paths for r in load_results(p)):
        for task, g in r["global"].items():
            def ms(m):
                return f"{g[m]['mean']:.1f} ± {g[m]['std']:.1f}"
            rows.append(f"| {r['agent']} | {task} | {g['n_episodes']} | {ms('paper_score')} / {g['paper_score_max']} "
                        f"| {ms('route_completion')} | {ms('driving_score')} |")
    return "\n".join(rows)

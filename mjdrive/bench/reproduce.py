"""`mjdrive reproduce`: the paper's experiment on one route, resumable, with its report.

The protocol is the paper's: one dataset of 10 expert demonstrations (recorded with the paper's
steering noise 0.01, or DART's 0.2 with --demo-protocol dart); BC on it; GAIL and BC-GAIL from
scratch on it, each for N seeds. Each agent's final policy is then evaluated from the route start
under CARLA's leaderboard rules (the paper score is the same under the paper's rules): 10
stochastic episodes and the deterministic one (which 10 would repeat), and, beyond the paper, the 20 held-out
random routes (there under the paper's rule, an episode ends at the first mistake, so a lost
car does not drive on for minutes).

    DIR/plan.json                         the settings that must stay fixed across sittings
    DIR/data/<task>_<preset>.h5           the demonstrations
    DIR/<method>/seed<S>/                 each training run (last.pt, best.pt, log.jsonl, curve.png, train.rrd)
    DIR/eval/<method>/seed<S>/<unit><N>/<kind>/results.json   kind: deterministic | stochastic | generalisation;
                                          <unit><N>: the training progress evaluated (interactions, or BC epochs)
    DIR/timings.json                      seconds spent per stage, summed over sittings
    DIR/results.json, report.md, curves.png, trajectories.png, trajectories.rrd

Every stage keeps what is finished: the command run again skips finished stages, resumes
interrupted ones from their checkpoints, and may raise --interactions or add seeds and methods.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import time
from pathlib import Path

from mjdrive.utils import atomic
from mjdrive.bench.reproduce_plan import ReproduceConfig, dataset_path, run_dir, stage_key, check_plan

class Timings:
    """Seconds per stage, summed over sittings (an interrupted one included), in DIR/timings.json."""

    def __init__(self, out: Path):
        self.path = out / "timings.json"
        self.data = json.loads(self.path.read_text()) if self.path.exists() else {}

    def add(self, key: str, seconds: float) -> None:
        self.data[key] = round(self.data.get(key, 0.0) + seconds, 2)
        atomic.write_json(self.path, self.data)

    @contextlib.contextmanager
    def timed(self, key: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.add(key, time.perf_counter() - start)


# -- the stages ----------------------------------------------------------------------------------------
def ensure_dataset(config: ReproduceConfig, timings: Timings) -> Path:
    """The demonstrations: reused when a complete file of this task and camera size is there."""
    from mjdrive.data.dataset import DatasetError, DemoDataset, record

    path = dataset_path(config)
    if path.exists():
        ds = DemoDataset(path)
        noise = ds.expert_config.get("steer_noise")
        have = (ds.task, (ds.camera_config or {}).get("width"), (ds.camera_config or {}).get("height"), ds.n_episodes,
                noise)
        privileged = "privileged" in ds.keys()
        ds.close()
        want = (config.task, *config.camera_size, config.demonstrations, config.demo_noise)
        if have != want:
            raise DatasetError(f"{path} holds (task, width, height, episodes, steering noise) {have}, this experiment "
                               f"needs {want}; delete it to record it again, or use another --out")
        if config.critic_input == "state" and not privileged and config.learners:
            raise DatasetError(f"{path} stores no privileged state (recorded by an older mjdrive), which "
                               "--critic-input state reads; delete it to record it again, or use another --out")
        print(f"      reusing {path}")
        return path
    with timings.timed("record"):
        summary = record(config.task, config.demonstrations, path, seed=0, camera_size=config.camera_size,
                         steer_noise=config.demo_noise)
    print(f"      {summary['samples']} samples, {summary['size_mb']} MB, {summary['infractions']} infractions")
    return path


def train_bc_seed(config: ReproduceConfig, seed: int, timings: Timings) -> dict:
    from mjdrive.agents.bc import train_bc

    with timings.timed(stage_key("bc", seed)):
        return train_bc(config.bc_config(seed))


def finished_interactions(run: Path) -> int:
    """Interactions a learner run has done, from its log (0 when it has not started)."""
    log = atomic.read_jsonl(run / "log.jsonl")
    return int(log[-1]["interactions"]) if log else 0


def train_learner(config: ReproduceConfig, method: str, seed: int, timings: Timings) -> None:
    from mjdrive.agents.learner import train

    learner = config.learner_config(method, seed)
    if finished_interactions(Path(learner.out)) >= learner.interactions:
        print(f"      {method} seed {seed}: finished ({learner.interactions} interactions)")
        return
    with timings.timed(stage_key(method, seed)):
        train(learner)


def run_finished(config: ReproduceConfig, method: str, seed: int) -> bool:
    run = run_dir(config, method, seed)
    if method == "bc":
        return (run / "best.pt").exists() and len(atomic.read_jsonl(run / "log.jsonl")) >= config.bc_epochs
    return finished_interactions(run) >= config.budget(method)


def agent_checkpoint(config: ReproduceConfig, method: str, seed: int) -> tuple[Path, dict]:
    """The final policy of a run, and how far it trained: {"count": N, "unit": "epochs" | "interactions"}."""
    run = run_dir(config, method, seed)
    if method == "bc":
        return run / "best.pt", {"count": len(atomic.read_jsonl(run / "log.jsonl")), "unit": "epochs"}
    return run / "last.pt", {"count": finished_interactions(run), "unit": "interactions"}


def evaluation_dir(config: ReproduceConfig, method: str, seed: int, trained: dict) -> Path:
    """Where the evaluations of one policy live; a policy trained further gets a new folder."""
    return Path(config.out) / "eval" / method / f"seed{seed}" / f"{trained['unit']}{trained['count']}"


EVALUATIONS = ("deterministic", "stochastic", "generalisation")


def evaluation_settings(config: ReproduceConfig, kind: str) -> dict:
    if kind == "generalisation":
        return dict(tasks=["random_route"], episodes=config.generalisation_routes, stochastic=False, protocol="paper")
    return dict(tasks=[config.task], episodes=config.eval_episodes, stochastic=kind == "stochastic",
                protocol="leaderboard")


def evaluate_agent(config: ReproduceConfig, method: str, seed: int, timings: Timings) -> dict:
    """The three evaluations of one agent's final policy; each reused when complete (with
    `evaluate` off, only those)."""
    from mjdrive.agents.checkpoint import CheckpointAgent
    from mjdrive.bench.evaluate import evaluate

    ckpt, trained = agent_checkpoint(config, method, seed)
    where = evaluation_dir(config, method, seed, trained)
    results = {}
    agent = None
    for kind in EVALUATIONS:
        s = evaluation_settings(config, kind)
        if not s["episodes"]:
            continue
        out = where / kind
        done = _read_json(out / "results.json")
        if done and done.get("complete") and done.get("episodes_per_task") == s["episodes"]:
            results[kind] = done
            continue
        if not config.evaluate:
            continue
        agent = agent or CheckpointAgent(ckpt, device="cpu")
        agent.name = f"{method} seed {seed}"
        with timings.timed("eval/" + stage_key(method, seed)):
            results[kind] = evaluate(agent, s["tasks"], episodes=s["episodes"], seed=0, stochastic=s["stochastic"],
                                     protocol=s["protocol"], out=out, resume=True)
    return {"checkpoint": str(ckpt), "trained": trained,
            "evaluations": str(where.relative_to(config.out)), **results}


def _read_json(path):
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


# -- the whole experiment ---------------------------------------------------------------------------
def reproduce(config: ReproduceConfig) -> dict:
    """Run (or continue) the experiment and write its results and report. Returns results.json's content.
    The experiment's folder is held while it runs: a second `reproduce` into it is refused."""
    config = config.resolved()
    from mjdrive.agents.device import resolve_device

    out = atomic.check_output_dir(config.out)
    resolve_device(config.device)  # a missing GPU is named before any work
    with atomic.exclusive(out, "reproduce"):
        return _reproduce(config, out)


def _reproduce(config: ReproduceConfig, out: Path) -> dict:
    from mjdrive.bench.reproduce_report import collect_results, write_report

    check_plan(config)
    timings = Timings(out)
    learners = config.learners
    stages = 1 + ("bc" in config.methods) + len(learners) + 2
    step = iter(range(1, stages + 1))
    if not config.train:
        return report_finished(config, timings)
    print(f"[{next(step)}/{stages}] {config.demonstrations} expert demonstrations on {config.task} "
          f"({config.camera_size[0]}x{config.camera_size[1]} cameras)", flush=True)
    ensure_dataset(config, timings)
    if "bc" in config.methods:
        print(f"[{next(step)}/{stages}] BC, {config.seeds} seed(s), {config.bc_epochs} epochs", flush=True)
        for seed in range(config.seeds):
            train_bc_seed(config, seed, timings)
    for method in learners:
        print(f"[{next(step)}/{stages}] {method} from scratch, {config.seeds} seed(s), {config.budget(method)} "
              f"interactions each, {config.actors} actors", flush=True)
        for seed in range(config.seeds):
            train_learner(config, method, seed, timings)
    print(f"[{next(step)}/{stages}] evaluation of every final policy: {config.eval_episodes} deterministic and "
          f"{config.eval_episodes} stochastic episodes on {config.task}, {config.generalisation_routes} held-out "
          "random routes", flush=True)
    evaluations = {m: [evaluate_agent(config, m, s, timings) for s in range(config.seeds)] for m in config.methods}
    print(f"[{next(step)}/{stages}] results, report and figures", flush=True)
    results = collect_results(config, evaluations, timings.data, machine())
    atomic.write_json(out / "results.json", results)
    write_report(config, results)
    return results


def report_finished(config: ReproduceConfig, timings: Timings) -> dict:
    """--no-train: evaluate what has finished, report everything at its progress."""
    from mjdrive.bench.reproduce_report import collect_results, write_report

    out = Path(config.out)
    runs = [(m, s) for m in config.methods for s in range(config.seeds)]
    done = [(m, s) for m, s in runs if run_finished(config, m, s)]
    print(f"[1/2] evaluation of the {len(done)} finished run(s) of {len(runs)} (no training"
          f"{'' if config.evaluate else ', complete evaluations on disk only'})", flush=True)
    evaluations = {m: [evaluate_agent(config, m, s, timings) if (m, s) in done else None
                       for s in range(config.seeds)] for m in config.methods}
    print("[2/2] results, report and figures (interim)" if len(done) < len(runs) else "[2/2] results, report and figures",
          flush=True)
    results = collect_results(config, evaluations, timings.data, machine())
    atomic.write_json(out / "results.json", results)
    write_report(config, results)
    return results


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()}

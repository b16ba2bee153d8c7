"""`mjdrive reproduce`: the paper's experiment on one route, resumable, with its report.

The protocol is the paper's: one dataset of 10 expert demonstrations; BC on it; GAIL and
BC-GAIL from scratch on it, each for N seeds. Each agent's final policy is then evaluated from
the route start under CARLA's leaderboard rules (the paper score is the same under the paper's
rules): 10 deterministic and 10 stochastic episodes, and, beyond the paper, the 20 held-out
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
import dataclasses
import json
import os
import platform
import time
from pathlib import Path

from mjdrive import atomic
from mjdrive.errors import UsageError

TASKS = ("short_route", "long_route")
METHODS = ("bc", "gail", "bcgail")
SCHEMA = "mjdrive-reproduction/2"  # 2: a run's "trained" is {"count", "unit"}, its evaluations' folder beside it
# Fixed across sittings: changing one would mix incomparable runs in one report.
PLAN_KEYS = ("task", "preset", "actors", "demonstrations", "bc_epochs", "eval_episodes", "generalisation_routes",
             "timesteps_per_update")
DEFAULT_INTERACTIONS = {"short_route": 200_000, "long_route": 1_500_000}


@dataclasses.dataclass
class ReproduceConfig:
    task: str = "short_route"
    """The paper's route: short_route (100 m, one turn) or long_route (2.5 km, four turns)."""
    out: str = "runs/reproduce"
    """Folder of the whole experiment; run the same command again to continue it."""
    methods: tuple[str, ...] = METHODS
    """Methods to run: bc, gail, bcgail."""
    seeds: int = 3
    """Seeds per method (0 .. N-1)."""
    preset: str = "fast"
    """Camera input: fast (96x54, a CPU) or paper (256x144, a GPU learner)."""
    interactions: int = 0
    """Environment steps per GAIL / BC-GAIL run; 0: 200,000 short, 1,500,000 long (the paper's long curves)."""
    actors: int = 10
    """Parallel actor processes per run (the paper: 10)."""
    device: str = "cpu"
    """Torch device of the learners: cpu, cuda or cuda:N."""
    demonstrations: int = 10
    """Expert demonstrations recorded (the paper: 10)."""
    bc_epochs: int = 40
    """BC epochs (the fast preset's 40), each over at most bc_samples_per_epoch samples."""
    bc_samples_per_epoch: int = 5000
    """Cap on BC's samples per epoch, so the long route's 50,000 samples cost what the short route's do."""
    eval_episodes: int = 10
    """Evaluation episodes per agent on the route, deterministic and stochastic each (the paper: 10)."""
    generalisation_routes: int = 20
    """Held-out random routes each agent drives (0: skip)."""
    timesteps_per_update: int = 0
    """Environment steps per update; 0: Table I's 2,400 (short) / 7,200 (long)."""
    train: bool = True
    """--no-train: record and train nothing; evaluate the runs that have finished their budget and
    report them, with the unfinished ones listed at their progress (an interim report)."""
    evaluate: bool = True
    """--no-evaluate (with --no-train): run no evaluation either; report the evaluations already
    complete on disk."""
    backend: str = "local"
    """Where the GAIL / BC-GAIL actors run: local (processes) or ray (Ray actors; docs/scaling.md)."""
    ray_address: str = ""
    """Ray cluster to join with --backend ray; empty: RAY_ADDRESS if set, else a local Ray."""

    def resolved(self) -> "ReproduceConfig":
        out = dataclasses.replace(self, methods=tuple(self.methods),
                                  interactions=self.interactions or DEFAULT_INTERACTIONS.get(self.task, 0))
        out.validate()
        return out

    def validate(self) -> None:
        from mjdrive.agents.ppo import PRESETS

        if self.task not in TASKS:
            raise UsageError(f"reproduce runs the paper's routes {', '.join(TASKS)}, not {self.task!r}")
        bad = [m for m in self.methods if m not in METHODS]
        if bad or not self.methods or len(set(self.methods)) != len(self.methods):
            raise UsageError(f"methods must be distinct names among {', '.join(METHODS)}, got {list(self.methods)}")
        if self.preset not in PRESETS or self.preset == "state":
            raise UsageError(f"preset must be fast or paper, got {self.preset!r}")
        for name in ("seeds", "interactions", "actors", "demonstrations", "bc_epochs", "eval_episodes"):
            if getattr(self, name) < 1:
                raise UsageError(f"{name} must be at least 1, got {getattr(self, name)}")
        if not self.evaluate and self.train:
            raise UsageError("--no-evaluate goes with --no-train (a training sitting evaluates what it trained)")
        if self.generalisation_routes < 0 or self.bc_samples_per_epoch < 0 or self.timesteps_per_update < 0:
            raise UsageError("generalisation_routes, bc_samples_per_epoch and timesteps_per_update must be >= 0")

    @property
    def camera_size(self):
        from mjdrive.agents.ppo import PRESETS

        return PRESETS[self.preset]

    def learner_config(self, method: str, seed: int):
        """The GAIL or BC-GAIL config of one run: Table I, with this experiment's budget."""
        from mjdrive.agents.bcgail import BCGAILConfig
        from mjdrive.agents.gail import GAILConfig

        cls = {"gail": GAILConfig, "bcgail": BCGAILConfig}[method]
        return cls(task=self.task, out=str(run_dir(self, method, seed)), dataset=str(dataset_path(self)),
                   preset=self.preset, actors=self.actors, interactions=self.interactions, seed=seed,
                   device=self.device, timesteps_per_update=self.timesteps_per_update, backend=self.backend,
                   ray_address=self.ray_address).resolved()

    def bc_config(self, seed: int):
        from mjdrive.agents.bc import BCConfig

        return BCConfig(dataset=str(dataset_path(self)), out=str(run_dir(self, "bc", seed)), epochs=self.bc_epochs,
                        seed=seed, device=self.device, max_samples_per_epoch=self.bc_samples_per_epoch)


def dataset_path(config: ReproduceConfig) -> Path:
    return Path(config.out) / "data" / f"{config.task}_{config.preset}.h5"


def run_dir(config: ReproduceConfig, method: str, seed: int) -> Path:
    return Path(config.out) / method / f"seed{seed}"


def stage_key(method: str, seed: int) -> str:
    """A run's name in DIR/timings.json (`gail/seed0`); its evaluations are `eval/` + this."""
    return f"{method}/seed{seed}"


# -- the plan, kept across sittings -----------------------------------------------------------------
def check_plan(config: ReproduceConfig) -> dict:
    """Write DIR/plan.json on the first sitting; refuse a later one whose fixed settings differ."""
    path = Path(config.out) / "plan.json"
    now = {k: getattr(config, k) for k in PLAN_KEYS}
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise UsageError(f"{path} cannot be read ({exc}); use another --out") from exc
        diff = [f"{k}: {old.get(k)!r} there, {now[k]!r} now" for k in PLAN_KEYS if old.get(k) != now[k]]
        if diff:
            raise UsageError(f"{config.out} holds an experiment with other settings ({'; '.join(diff)}); run it "
                             "with its settings (only --interactions, --seeds, --methods and --device may change), "
                             "or use another --out")
        return old
    atomic.write_json(path, now)
    return now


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
    from mjdrive.dataset import DatasetError, DemoDataset, record

    path = dataset_path(config)
    if path.exists():
        ds = DemoDataset(path)
        have = (ds.task, (ds.camera_config or {}).get("width"), (ds.camera_config or {}).get("height"), ds.n_episodes)
        ds.close()
        want = (config.task, *config.camera_size, config.demonstrations)
        if have != want:
            raise DatasetError(f"{path} holds (task, width, height, episodes) {have}, this experiment needs {want}; "
                               "delete it to record it again, or use another --out")
        print(f"      reusing {path}")
        return path
    from mjdrive.agents.bc_config import PRESETS

    with timings.timed("record"):
        summary = record(config.task, config.demonstrations, path, seed=0, camera_size=config.camera_size,
                         steer_noise=PRESETS[config.preset]["record_noise"])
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
    return finished_interactions(run) >= config.interactions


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
    from mjdrive.evaluate import evaluate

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
    from mjdrive.reproduce_report import collect_results, write_report

    check_plan(config)
    timings = Timings(out)
    learners = [m for m in config.methods if m != "bc"]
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
        print(f"[{next(step)}/{stages}] {method} from scratch, {config.seeds} seed(s), {config.interactions} "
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
    from mjdrive.reproduce_report import collect_results, write_report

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


# -- the command -----------------------------------------------------------------------------------
def add_parser(sub) -> None:
    """`mjdrive reproduce TASK --out DIR ...`, one option per ReproduceConfig field."""
    from mjdrive.cli_config import add_config_arguments, field_docs

    p = sub.add_parser("reproduce", help="the paper's experiment on one route: BC, GAIL, BC-GAIL over seeds, "
                       "report and figures (resumable)",
                       description="Run, or continue, the paper's experiment; DIR/report.md holds the result.")
    p.add_argument("task", choices=TASKS, help=field_docs(ReproduceConfig)["task"])
    add_config_arguments(p, ReproduceConfig, skip=("task",),
                         choices={"methods": METHODS, "preset": ("fast", "paper")})
    p.set_defaults(func=cmd_reproduce)


def cmd_reproduce(args) -> int:
    from mjdrive.cli_config import config_from_args

    config = config_from_args(ReproduceConfig, args)
    start = time.perf_counter()
    results = reproduce(config)
    out = Path(config.out)
    promised = [out / n for n in ("results.json", "report.md", "curves.png")]
    if any(m in results["methods"] for m in ("gail", "bcgail")):
        promised += [out / "trajectories.png", out / "trajectories.rrd"]
    print(f"done in {(time.perf_counter() - start) / 60:.1f} min ({results['total_time_s'] / 60:.1f} min over all sittings)")
    from mjdrive.reproduce_report import main_table

    print("\n".join(main_table(results)))
    from mjdrive.commands import report_written

    return report_written(promised)

"""The plan of `mjdrive reproduce`: its settings (ReproduceConfig), the ones fixed across sittings
(DIR/plan.json), and where each part of the experiment lives under DIR (mjdrive/bench/reproduce.py
has the folder layout). Read by the runner (reproduce) and the report (reproduce_report)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from mjdrive.utils import atomic
from mjdrive.utils.errors import UsageError

TASKS = ("short_route", "long_route")
METHODS = ("bc", "gail", "bcgail")
SCHEMA = "mjdrive-reproduction/2"  # 2: a run's "trained" is {"count", "unit"}, its evaluations' folder beside it
# Fixed across sittings: changing one would mix incomparable runs in one report.
PLAN_KEYS = ("task", "preset", "actors", "demonstrations", "demo_protocol", "bc_epochs", "eval_episodes",
             "generalisation_routes", "timesteps_per_update", "critic_input", "recipe")
# how the expert's demonstrations are recorded: the steering noise it drives with (the label stays clean)
DEMO_PROTOCOLS = {"paper": 0.01, "dart": 0.2}
# plan.json files written before a setting existed: what those experiments ran with
PLAN_DEFAULTS_BEFORE = {"demo_protocol": "dart", "critic_input": "cameras", "recipe": "paper"}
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
    """Environment steps per GAIL / BC-GAIL run; 0: each learner's recipe budget where its recipe anneals the lr
    to 0 over one (`mjdrive train --interactions`: paper-annealed, BC-GAIL's default, 74,400 short, 750,000 long;
    sb3-annealed 151,200 on every route), else 200,000 short, 1,500,000 long (Table I; the paper's long curves).
    An experiment begun with 0 before these budgets trained every learner to the latter."""
    actors: int = 10
    """Parallel actor processes per run (the paper: 10)."""
    device: str = "cpu"
    """Torch device of the learners: cpu, cuda or cuda:N."""
    demonstrations: int = 10
    """Expert demonstrations recorded (the paper: 10)."""
    demo_protocol: str = "paper"
    """How they are recorded: paper (the expert steers with 0.01·N(0, 1) noise, as the paper's expert drove)
    or dart (noise 0.2 executed, the clean action as the label: DART, Laskey et al. 2017, which hands BC the
    recovery data the paper's BC lacked; the protocol of the reports before this setting)."""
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
    critic_input: str = "cameras"
    """What GAIL's and BC-GAIL's critic sees: cameras (the paper) or state (beyond the paper: privileged
    low-dimensional state while the policy drives from the cameras; its steps cost ~1/200 of the camera
    critic's here, docs/learner_speed.md). The demonstrations carry both."""
    recipe: str = ""
    """GAIL's and BC-GAIL's PPO and policy settings (`mjdrive train --recipe`: paper, sb3-annealed,
    paper-annealed); empty: each learner's default with the cameras (GAIL: paper, Table I; BC-GAIL:
    paper-annealed, measured here). Experiments begun before this setting ran paper."""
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
        out = dataclasses.replace(self, methods=tuple(self.methods))
        out.validate()
        return out

    def validate(self) -> None:
        from mjdrive.agents.ppo import PRESETS

        if self.task not in TASKS:
            raise UsageError(f"reproduce runs the paper's routes {', '.join(TASKS)}, not {self.task!r}")
        bad = [m for m in self.methods if m not in METHODS]
        if bad or not self.methods or len(set(self.methods)) != len(self.methods):
            raise UsageError(f"methods must be distinct names among {', '.join(METHODS)}, got {list(self.methods)}")
        from mjdrive.agents.gail import CRITIC_INPUTS

        if self.critic_input not in CRITIC_INPUTS:
            raise UsageError(f"critic_input must be one of {', '.join(CRITIC_INPUTS)}, got {self.critic_input!r}")
        from mjdrive.agents.gail import RECIPES

        if self.recipe and self.recipe not in RECIPES:
            raise UsageError(f"recipe must be one of {', '.join(RECIPES)} (or empty: each learner's default), "
                             f"got {self.recipe!r}")
        if self.demo_protocol not in DEMO_PROTOCOLS:
            raise UsageError(f"demo_protocol must be one of {', '.join(DEMO_PROTOCOLS)}, got {self.demo_protocol!r}")
        if self.preset not in PRESETS or self.preset == "state":
            raise UsageError(f"preset must be fast or paper, got {self.preset!r}")
        for name in ("seeds", "actors", "demonstrations", "bc_epochs", "eval_episodes"):
            if getattr(self, name) < 1:
                raise UsageError(f"{name} must be at least 1, got {getattr(self, name)}")
        if not self.evaluate and self.train:
            raise UsageError("--no-evaluate goes with --no-train (a training sitting evaluates what it trained)")
        if min(self.interactions, self.generalisation_routes, self.bc_samples_per_epoch, self.timesteps_per_update) < 0:
            raise UsageError("interactions, generalisation_routes, bc_samples_per_epoch and timesteps_per_update "
                             "must be >= 0")

    @property
    def learners(self) -> list[str]:
        """The methods that train from interactions with a critic (GAIL, BC-GAIL): all but BC."""
        return [m for m in self.methods if m != "bc"]

    @property
    def demo_noise(self) -> float:
        """The expert's steering noise while recording (demo_protocol)."""
        return DEMO_PROTOCOLS[self.demo_protocol]

    @property
    def camera_size(self):
        from mjdrive.agents.ppo import PRESETS

        return PRESETS[self.preset]

    def learner_config(self, method: str, seed: int):
        """The GAIL or BC-GAIL config of one run: the learner's defaults or --recipe, with this experiment's
        budget."""
        from mjdrive.agents.bcgail import BCGAILConfig
        from mjdrive.agents.gail import GAILConfig

        cls = {"gail": GAILConfig, "bcgail": BCGAILConfig}[method]
        config = cls(task=self.task, out=str(run_dir(self, method, seed)), dataset=str(dataset_path(self)),
                     preset=self.preset, actors=self.actors, interactions=self.interactions or None, seed=seed,
                     device=self.device, timesteps_per_update=self.timesteps_per_update, backend=self.backend,
                     ray_address=self.ray_address, critic_input=self.critic_input, recipe=self.recipe)
        # with no --interactions: the recipe's budget where it anneals the lr over one, else the paper's curves'
        return config.with_recipe(budget=DEFAULT_INTERACTIONS[self.task]).resolved()

    def budget(self, method: str) -> int:
        """Interactions per run of a learner (--interactions, or its recipe's budget)."""
        return self.learner_config(method, 0).interactions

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
            old = {**PLAN_DEFAULTS_BEFORE, **json.loads(path.read_text())}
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

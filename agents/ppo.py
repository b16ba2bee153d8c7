"""PPO (clipped surrogate, GAE) with the paper's Table I defaults, and the config every learner shares.

`PPOConfig` alone trains PPO on the task's dense reward (points crossed): a baseline and a
check of PPO itself. GAIL (`agents/gail.py`) replaces that reward by the critic's, and
BC-GAIL adds a behaviour-cloning term to the policy loss; all three run the one loop in
`agents/learner.py`. The configs are torch-free (the command line reads them); the losses take
torch tensors.
"""

from __future__ import annotations

import dataclasses
import math
from mjdrive.agents.options import READOUTS, TARGET_ENCODINGS, VALUE_HEADS
from mjdrive.tasks import check_share
from mjdrive.utils.errors import UsageError

# The paper's Table I differs between its two routes; random routes are long, like the long one.
PER_TASK = {"short_route": dict(timesteps_per_update=2400, minibatch_size=300)}
LONG = dict(timesteps_per_update=7200, minibatch_size=900)
EVAL_PROTOCOLS = ("paper", "leaderboard")
BACKENDS = ("local", "ray", "warp")
ADVANTAGE_NORMS = ("rollout", "minibatch")
COMPLETION_RESTARTS = ("start", "random")
# PPO's and the tasks' settings of the first version here (agents/gail.py's FIRST_VERSION adds the
# critic's): `PPOConfig(**FIRST_VERSION_PPO)` trains as that version did.
LOG_STD_UNBOUNDED = 2.0  # e^2 = 7.4: wider than any useful std over actions in [-1, 1]
FIRST_VERSION_PPO = dict(lr=1e-4, epochs=4, minibatch_size=0, clip=0.1, log_std=(-2.0, -3.2), adam_eps=1e-5, adam_betas=(0.9, 0.999), value_clip=0.0, advantage_norm="minibatch",
                         target_encoding="linear", restart_back_off=0.0, restart_after_completion="random",
                         learn_log_std=False, value_head="shared")
PRESETS = {
    "fast": (96, 54),  # the smallest 16:9 input with room for 4 stride-2 convolutions; minutes on a CPU
    "paper": (256, 144),  # the paper's cameras
    "state": None,  # no cameras: speed, target and command only (fast checks of the learners)
}


@dataclasses.dataclass
class PPOConfig:
    algorithm = "ppo"

    task: str = "short_route"
    """Registered task to train on (mjdrive tasks), run in training mode."""
    out: str = "runs/ppo"
    """Folder for log.jsonl, curve.png, train.rrd, best.pt and last.pt."""
    dataset: str = ""
    """Demonstrations (mjdrive record): required by GAIL and BC-GAIL, unused by PPO."""
    preset: str = "fast"
    """Camera input: fast (96x54), paper (256x144) or state (no cameras)."""
    actors: int = 10
    """Parallel actor processes collecting experience (the paper: 10)."""
    interactions: int = 500_000
    """Environment steps to train for, over all actors (a resumed run may raise it)."""
    seed: int = 0
    """Seed of the weights, the actors' tasks, action sampling and minibatches."""
    device: str = "cpu"
    """Torch device of the learner: cpu or cuda (the actors always run on the CPU)."""
    init: str = ""
    """A policy checkpoint (e.g. runs/bc/best.pt) to start from; empty: from scratch (the paper)."""
    lr: float = 3e-4
    """Adam learning rate of the policy. PPO alone: 3e-4 (SB3's default; measured here: with Table I's 1e-4, 4
    epochs of 300 and clip 0.1 PPO on the dense reward sat at the left turn, 52 / 80); GAIL and BC-GAIL: Table I's 1e-4."""
    adam_eps: float = 1e-8
    """Adam epsilon of the policy (the authors' code, gail-carla 1e4a437; the first version here: CleanRL's 1e-5)."""
    adam_betas: tuple[float, float] = (0.9, 0.99)
    """Adam betas of the policy (the authors' code; the first version here: torch's 0.9, 0.999)."""
    epochs: int = 10
    """PPO epochs over each rollout. PPO alone: 10 (SB3); GAIL and BC-GAIL: Table I's 4."""
    timesteps_per_update: int = 0
    """Environment steps per update over all actors; 0: Table I's 2,400 (short) / 7,200 (long)."""
    minibatch_size: int = 64
    """Samples per gradient step; 0: Table I's 300 (short) / 900 (long). PPO alone: 64 (SB3); GAIL and BC-GAIL: 0."""
    gamma: float = 0.99
    """Discount factor (Table I)."""
    gae_lambda: float = 0.95
    """GAE lambda (Table I)."""
    clip: float = 0.2
    """Clipping range of the probability ratio. PPO alone: 0.2 (SB3); GAIL and BC-GAIL: Table I's 0.1. With a
    fixed small std the clip bounds how far the mean moves per update (~clip x std)."""
    value_clip: float = 0.1
    """Clipping range of the value around its rollout estimate (the authors' code: 0.1; 0: unclipped, the
    first version here)."""
    advantage_norm: str = "rollout"
    """Normalise advantages over the whole rollout (the authors' code) or per minibatch (CleanRL, the first
    version here)."""
    value_coef: float = 0.5
    """Weight of the value loss (Table I)."""
    entropy_coef: float = 0.0
    """Weight of the entropy bonus (Table I: 0; with a fixed log-std the entropy is constant)."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip (CleanRL)."""
    normalize_reward: bool = True
    """Divide rewards by a running std of the discounted return."""
    hidden: int = 512
    """Width of the policy's hidden FC layer (the paper's network)."""
    log_std: tuple[float, float] = (0.0, 0.0)
    """Initial log-std of the Gaussian policy: steer, throttle. PPO alone learns it from here (SB3's 0; measured
    here: with the paper's fixed -2.0, -3.2 PPO on the dense reward never passed 53 / 80 in 400,800 interactions,
    and a learned one from -1, -2 sat at 52 / 80)."""
    learn_log_std: bool = True
    """Learn the log-std by gradient (PPO alone); GAIL and BC-GAIL keep the paper's fixed one."""
    log_std_max: float = LOG_STD_UNBOUNDED
    """Upper bound of a learned log-std, both actions (projected after every step: the std may shrink but
    not grow past e^bound); 2 (std 7.4, 3.7 times the action range): no bound, the first version. Measured
    in docs/reproduction/ablation.md: GAIL's std learned from -1 grew to 0.46 while it lost 80 / 80."""
    log_std_anneal: int = 0
    """Interactions over which the log-std bound moves linearly from --log-std-max to --log-std-max-final,
    then stays there; 0: it stays at --log-std-max. Beyond the paper (measured here: GAIL with the std
    bounded at e^-1 reached 80 / 80 on 3 of 3 seeds and kept it on 1; with a fixed e^-2 it kept it on the
    one seed of 3 that reached it): a wide std early to find the route, a narrow one late to keep it."""
    log_std_max_final: float = LOG_STD_UNBOUNDED
    """The log-std bound at the end of --log-std-anneal (at most --log-std-max)."""
    lr_anneal: int = 0
    """Interactions over which the policy's learning rate falls linearly from --lr to 0 (CleanRL's
    anneal_lr, over its whole run: set it to --interactions); 0: constant, the paper. After them the
    policy no longer changes."""
    measurement_embed: int = 0
    """Width of a measurement module the policy's 9 measurements pass through (two FC layers, LeakyReLU) before
    they join the camera features, as CIL's (Codevilla et al. 2018) and CILRS's; 0: the paper's network, the
    measurements concatenated raw beside the conv map's 1,024 features (at the fast preset), where they move the
    hidden layer less than the images do (docs/reproduction/ablation.md). Beyond the paper."""
    augment_shift: int = 0
    """Random-shift augmentation of the policy's images in every PPO and BC minibatch (RAD, Laskin et al. 2020;
    DrQ, Kostrikov et al. 2021): each image padded by N pixels, its edge repeated, and cropped back at a random
    offset, so the policy cannot key on where exactly a feature sits in the frame; the rollouts and evaluations
    see the images as rendered. 0: none, the paper. Beyond the paper, not yet measured here (DrQ: 4 at 84x84);
    at most a quarter of the camera's height."""
    value_head: str = "separate"
    """separate: the value has its own hidden layer (PPO alone, as SB3's MLP policy); shared: one hidden layer
    with a linear value head (the paper's network, GAIL and BC-GAIL)."""
    target_encoding: str = "log"
    """How the target point enters the networks: log (direction, distance as log(1 + d / 10 m): under 3.7
    on the long route) or linear (divided by 50 m, the first version: up to 5.3 on the long route)."""
    readout: str = "mean"
    """What the deterministic policy drives (evaluations, `mjdrive evaluate`): mean, the Gaussian's mean
    (SB3's deterministic action; PPO alone, whose wide learned std puts means past the bounds), or
    expected, the mean of the action the car executes under the policy's noise, E[clip(N(mean, std))]
    (GAIL and BC-GAIL, whose throttle mean sits at 0 while the policy drives on its noise); measured
    both ways in docs/reproduction/ablation.md. Evaluation only: it may change on resume."""
    restart_back_off: float = 20.0
    """Training restarts at the last infraction start this many metres of route before it, so the approach
    to a mistake is driven again (0: at the infraction, the paper; measured in docs/reproduction/ablation.md)."""
    restart_after_completion: str = "start"
    """Where a training episode starts after one that completed the route: start (the route start) or
    random (a random dense point, the paper's branch for one episode in ten)."""
    route_start_share: float = 0.0
    """Training mode: this share of the training episodes starts at the route start, whatever ended the one
    before; 0: the paper's restarts alone (90% at the last infraction, so a policy that fails in the turn
    seldom drives the approach again). Beyond the paper: a fast-preset GAIL run that trained in the turn
    forgot the route's start (docs/reproduction/ablation.md, session 27)."""
    stall_time: float = 0.0
    """Training mode: a car below `stall_speed` for this many seconds is blocked, and the learner takes that
    ending as terminal (no bootstrap), a mistake like leaving the lane, after which the actor restarts
    before it; 0: the task's rule (CARLA's: below 0.1 m/s for 30 s, a truncation whose value is
    bootstrapped). Beyond the paper: a GAIL policy whose reward is always positive learned to stand at the
    turn until the route's timeout (docs/reproduction/ablation.md, session 26). Evaluations keep the task's rule."""
    stall_speed: float = 0.5
    """Training mode with `stall_time`: the speed, m/s, under which the car counts as standing still."""
    eval_every: int = 1
    """Updates between deterministic evaluation episodes from the route start (0: never)."""
    eval_stochastic: bool = True
    """At each evaluation also drive one episode of the stochastic policy from the route start (the
    top panels of the paper's figures 5 and 6)."""
    stop_score: float = 0.0
    """End the run at the first deterministic evaluation scoring at least this (as SB3's
    StopTrainingOnRewardThreshold; 80: the short route's maximum under the paper's protocol); 0: train
    every --interactions. Stopped, last.pt resumes it with a lower --stop-score or 0."""
    eval_protocol: str = "paper"
    """paper: the evaluation episode ends at the first mistake; leaderboard: CARLA's rules."""
    actor_timeout: float = 120.0
    """Seconds without an answer after which an actor counts as hung."""
    backend: str = "local"
    """Where the actors run: local (processes on this machine), ray (Ray actors on this machine or a
    cluster, restarted when they die; pip install "mjdrive[ray]"; see docs/scaling.md) or warp (the
    --actors episodes as worlds of one batched environment on MuJoCo Warp, on a GPU where there is one;
    the fixed routes of the empty town; pip install "mjdrive[warp]"; see docs/warp.md). The evaluator is
    a MuJoCo process on every backend."""
    warp_device: str = ""
    """The warp device the worlds of --backend warp run on (cpu, cuda:0, ...); empty: warp's default, the
    first GPU, else the CPU."""
    ray_address: str = ""
    """Ray cluster to join with --backend ray (e.g. HEAD_IP:6379); empty: RAY_ADDRESS if set, else a
    local Ray on this machine's cores."""
    actor_cpus: float = 0.0
    """CPUs each Ray actor reserves; 0: one on a cluster, this machine's cores shared among the actors on
    a local Ray."""
    actor_gpus: float = 0.0
    """GPU share each Ray actor reserves to render its cameras on (EGL on the GPU); 0: render on the CPU."""
    threads: int = 0
    """Torch threads of the learner's update (critic and PPO steps); 0: every core this process may run on
    (agents/threads.py, measured in docs/learner_speed.md)."""
    inference_threads: int = 0
    """Torch threads of the policy's forward passes while the actors collect; 0: one (more only spin against
    the actors on a small machine: docs/learner_speed.md)."""
    overlap: bool = False
    """Collect the next rollout while the learner updates on this one (as APPO / IMPALA): the actors drive
    the policy of one update before, whose log-probabilities PPO's ratio uses, so the loop waits for the
    slower of the two instead of their sum. Off: the paper's alternation."""

    def resolved(self) -> "PPOConfig":
        """A copy with the task's Table I values filled in, checked."""
        per_task = PER_TASK.get(self.task, LONG)
        out = dataclasses.replace(
            self, timesteps_per_update=self.timesteps_per_update or per_task["timesteps_per_update"],
            minibatch_size=self.minibatch_size or per_task["minibatch_size"], log_std=tuple(self.log_std),
            adam_betas=tuple(self.adam_betas))
        out.validate()
        return out

    def validate(self):
        if self.preset not in PRESETS:
            raise UsageError(f"preset must be one of {', '.join(PRESETS)}, got {self.preset!r}")
        for name in ("actors", "interactions", "epochs", "timesteps_per_update", "minibatch_size", "hidden"):
            if getattr(self, name) < 1:
                raise UsageError(f"{name} must be at least 1, got {getattr(self, name)}")
        for name in ("threads", "inference_threads"):
            if getattr(self, name) < 0:
                raise UsageError(f"{name} must be >= 0 (0: chosen for the cores there are), got {getattr(self, name)}")
        if self.measurement_embed < 0:
            raise UsageError(f"measurement_embed must be >= 0 (0: the measurements join raw, the paper's network), "
                             f"got {self.measurement_embed}")
        if self.augment_shift < 0:
            raise UsageError(f"augment_shift must be >= 0 (0: no augmentation, the paper), got {self.augment_shift}")
        if self.augment_shift and self.camera_size is None:
            raise UsageError(f"augment_shift shifts the policy's images, and --preset {self.preset} has none: "
                             "drop --augment-shift or pick --preset fast or paper")
        if self.augment_shift and self.augment_shift > self.camera_size[1] // 4:
            raise UsageError(f"augment_shift {self.augment_shift} would shift the {self.camera_size[1]}-pixel-high "
                             f"images by more than a quarter of their height: at most {self.camera_size[1] // 4}")
        if self.timesteps_per_update % self.actors:
            raise UsageError(f"timesteps_per_update ({self.timesteps_per_update}) must be a multiple of actors "
                             f"({self.actors}): each actor collects the same number of steps")
        for name in ("lr", "adam_eps", "gamma", "gae_lambda", "clip", "value_coef", "entropy_coef",
                     "max_grad_norm", "actor_timeout"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise UsageError(f"{name} must be a finite number >= 0, got {v}")
        if not (0 < self.gamma <= 1 and 0 <= self.gae_lambda <= 1):
            raise UsageError("gamma must be in (0, 1] and gae_lambda in [0, 1]")
        if self.eval_every < 0:
            raise UsageError(f"eval_every must be >= 0, got {self.eval_every}")
        if self.backend not in BACKENDS:
            raise UsageError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.backend == "warp":
            from mjdrive.tasks.batched import SUPPORTED

            if self.task not in SUPPORTED:
                raise UsageError(f"--backend warp runs the fixed routes {', '.join(SUPPORTED)}, not {self.task!r} "
                                 "(random routes and traffic are not built on it yet: docs/warp.md); use --backend local")
        elif self.warp_device:
            raise UsageError("--warp-device places the worlds of --backend warp: add --backend warp")
        if self.backend == "local" and (self.ray_address or self.actor_cpus or self.actor_gpus):
            raise UsageError("--ray-address, --actor-cpus and --actor-gpus place Ray actors: add --backend ray")
        for name in ("actor_cpus", "actor_gpus"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise UsageError(f"{name} must be a finite number >= 0, got {v}")
        for name, allowed in (("advantage_norm", ADVANTAGE_NORMS), ("value_head", VALUE_HEADS),
                              ("target_encoding", TARGET_ENCODINGS), ("readout", READOUTS),
                              ("restart_after_completion", COMPLETION_RESTARTS)):
            if getattr(self, name) not in allowed:
                raise UsageError(f"{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        if self.stop_score and not self.eval_every:
            raise UsageError("--stop-score ends the run at an evaluation: set --eval-every >= 1")
        if self.stall_time and self.backend == "warp":
            raise UsageError("--stall-time is not built on --backend warp yet (its worlds take the task's blocking "
                             "rule): use --backend local or ray, or --stall-time 0")
        check_share(self.route_start_share)
        if self.stall_time and not self.stall_speed > 0:
            raise UsageError(f"stall_speed must be above 0 m/s with --stall-time, got {self.stall_speed}")
        for name in ("value_clip", "restart_back_off", "stop_score", "stall_time", "stall_speed"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise UsageError(f"{name} must be a finite number >= 0, got {v}")
        if len(self.log_std) != 2 or not all(math.isfinite(float(x)) for x in self.log_std):
            raise UsageError(f"log_std must be two finite numbers (steer, throttle), got {self.log_std!r}")
        if not math.isfinite(self.log_std_max):
            raise UsageError(f"log_std_max must be a finite number, got {self.log_std_max}")
        for name in ("log_std_anneal", "lr_anneal"):
            if getattr(self, name) < 0:
                raise UsageError(f"{name} must be >= 0 interactions (0: no schedule), got {getattr(self, name)}")
        if self.log_std_anneal and not (math.isfinite(self.log_std_max_final)
                                        and self.log_std_max_final <= self.log_std_max):
            raise UsageError(f"log_std_max_final ({self.log_std_max_final}) must be a finite number at most "
                             f"log_std_max ({self.log_std_max}): the annealed bound narrows the std")
        if len(self.adam_betas) != 2 or not all(0 <= float(b) < 1 for b in self.adam_betas):
            raise UsageError(f"adam_betas must be two numbers in [0, 1), got {self.adam_betas!r}")
        if self.eval_protocol not in EVAL_PROTOCOLS:
            raise UsageError(f"eval_protocol must be paper or leaderboard, got {self.eval_protocol!r}")

    @property
    def camera_size(self):
        return PRESETS[self.preset]


def log_std_bound(config: PPOConfig, interactions: int) -> float:
    """The learned log-std's upper bound once `interactions` steps are trained on."""
    if not config.log_std_anneal:
        return config.log_std_max
    done = min(1.0, interactions / config.log_std_anneal)
    return config.log_std_max + done * (config.log_std_max_final - config.log_std_max)


def lr_at(config: PPOConfig, interactions: int) -> float:
    """The policy's learning rate for the update that starts after `interactions` steps."""
    if not config.lr_anneal:
        return config.lr
    return config.lr * max(0.0, 1.0 - interactions / config.lr_anneal)


def frozen_tail_note(config: PPOConfig) -> str | None:
    """A note for a run that goes on past the end of its lr anneal, where the policy no longer changes."""
    if not config.lr_anneal or config.interactions <= config.lr_anneal:
        return None
    return (f"note: the policy's lr reaches 0 at {config.lr_anneal:,} of this run's {config.interactions:,} interactions "
            f"(--lr-anneal): the last {config.interactions - config.lr_anneal:,} change nothing; --interactions "
            f"{config.lr_anneal} stops there, and a new run with --lr-anneal {config.interactions} anneals over the "
            "whole of it (a resumed run keeps its schedule)")


def normalise_advantages(advantages):
    """(A - mean) / std over the given advantages (numpy or torch)."""
    return (advantages - advantages.mean()) / (advantages.std() + 1e-8) if len(advantages) > 1 else advantages


def ppo_loss(log_prob, old_log_prob, advantages, values, returns, clip: float, value_coef: float,
             old_values=None, value_clip: float = 0.0, normalise: bool = True):
    """(policy loss, value loss) of one minibatch: the clipped surrogate (on advantages normalised
    within the minibatch when `normalise`; the learner may have normalised them over the rollout),
    and 0.5 * squared error of the value, clipped to `value_clip` around `old_values` when given
    (the larger of the clipped and unclipped errors, as PPO2 and the authors' code)."""
    adv = normalise_advantages(advantages) if normalise else advantages
    ratio = (log_prob - old_log_prob).exp()
    surrogate = (-adv * ratio).maximum(-adv * ratio.clamp(1 - clip, 1 + clip)).mean()
    error = (values - returns) ** 2
    if value_clip and old_values is not None:
        clipped = old_values + (values - old_values).clamp(-value_clip, value_clip)
        error = error.maximum((clipped - returns) ** 2)
    return surrogate, value_coef * 0.5 * error.mean()

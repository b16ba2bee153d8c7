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
from mjdrive.errors import UsageError

# The paper's Table I differs between its two routes; random routes are long, like the long one.
PER_TASK = {"short_route": dict(timesteps_per_update=2400, minibatch_size=300)}
LONG = dict(timesteps_per_update=7200, minibatch_size=900)
EVAL_PROTOCOLS = ("paper", "leaderboard")
BACKENDS = ("local", "ray")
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
    lr: float = 1e-4
    """Adam learning rate of the policy (Table I)."""
    adam_eps: float = 1e-5
    """Adam epsilon (CleanRL)."""
    epochs: int = 4
    """PPO epochs over each rollout (Table I)."""
    timesteps_per_update: int = 0
    """Environment steps per update over all actors; 0: Table I's 2,400 (short) / 7,200 (long)."""
    minibatch_size: int = 0
    """Samples per gradient step; 0: Table I's 300 (short) / 900 (long)."""
    gamma: float = 0.99
    """Discount factor (Table I)."""
    gae_lambda: float = 0.95
    """GAE lambda (Table I)."""
    clip: float = 0.1
    """Clipping range of the probability ratio (Table I)."""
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
    log_std: tuple[float, float] = (-2.0, -3.2)
    """Fixed log-std of the Gaussian policy: steer, throttle (the paper)."""
    eval_every: int = 1
    """Updates between deterministic evaluation episodes from the route start (0: never)."""
    eval_stochastic: bool = True
    """At each evaluation also drive one episode of the stochastic policy from the route start (the
    top panels of the paper's figures 5 and 6)."""
    eval_protocol: str = "paper"
    """paper: the evaluation episode ends at the first mistake; leaderboard: CARLA's rules."""
    actor_timeout: float = 120.0
    """Seconds without an answer after which an actor counts as hung."""
    backend: str = "local"
    """Where the actors run: local (processes on this machine) or ray (Ray actors on this machine or a
    cluster, restarted when they die; pip install "mjdrive[ray]"; see docs/scaling.md)."""
    ray_address: str = ""
    """Ray cluster to join with --backend ray (e.g. HEAD_IP:6379); empty: RAY_ADDRESS if set, else a
    local Ray on this machine's cores."""
    actor_cpus: float = 0.0
    """CPUs each Ray actor reserves; 0: one on a cluster, this machine's cores shared among the actors on
    a local Ray."""
    actor_gpus: float = 0.0
    """GPU share each Ray actor reserves to render its cameras on (EGL on the GPU); 0: render on the CPU."""

    def resolved(self) -> "PPOConfig":
        """A copy with the task's Table I values filled in, checked."""
        per_task = PER_TASK.get(self.task, LONG)
        out = dataclasses.replace(
            self, timesteps_per_update=self.timesteps_per_update or per_task["timesteps_per_update"],
            minibatch_size=self.minibatch_size or per_task["minibatch_size"], log_std=tuple(self.log_std))
        out.validate()
        return out

    def validate(self):
        if self.preset not in PRESETS:
            raise UsageError(f"preset must be one of {', '.join(PRESETS)}, got {self.preset!r}")
        for name in ("actors", "interactions", "epochs", "timesteps_per_update", "minibatch_size", "hidden"):
            if getattr(self, name) < 1:
                raise UsageError(f"{name} must be at least 1, got {getattr(self, name)}")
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
            raise UsageError(f"backend must be local or ray, got {self.backend!r}")
        if self.backend == "local" and (self.ray_address or self.actor_cpus or self.actor_gpus):
            raise UsageError("--ray-address, --actor-cpus and --actor-gpus place Ray actors: add --backend ray")
        for name in ("actor_cpus", "actor_gpus"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise UsageError(f"{name} must be a finite number >= 0, got {v}")
        if self.eval_protocol not in EVAL_PROTOCOLS:
            raise UsageError(f"eval_protocol must be paper or leaderboard, got {self.eval_protocol!r}")

    @property
    def camera_size(self):
        return PRESETS[self.preset]


def ppo_loss(log_prob, old_log_prob, advantages, values, returns, clip: float, value_coef: float):
    """(policy loss, value loss) of one minibatch: the clipped surrogate on advantages normalised
    within the minibatch, and 0.5 * squared error of the value."""
    adv = (advantages - advantages.mean()) / (advantages.std() + 1e-8) if len(advantages) > 1 else advantages
    ratio = (log_prob - old_log_prob).exp()
    surrogate = (-adv * ratio).maximum(-adv * ratio.clamp(1 - clip, 1 + clip)).mean()
    value_loss = 0.5 * ((values - returns) ** 2).mean()
    return surrogate, value_coef * value_loss

"""GAIL: PPO on the reward of a Wasserstein critic trained against the demonstrations.

The critic, its gradient penalty and its rewards are in `agents/critic.py`; the loop that runs
them is `agents/learner.py`. This module stays torch-free so that the command line can read the
config without importing torch.
"""

from __future__ import annotations

import dataclasses
import math

from mjdrive.agents.ppo import FIRST_VERSION_PPO, LOG_STD_UNBOUNDED, PPOConfig
from mjdrive.utils.errors import UsageError

REWARD_KINDS = ("softplus", "linear", "sigmoid")
CRITIC_BOUNDS = ("tanh", "none")
CRITIC_ACTIONS = ("executed", "labels")
CRITIC_INPUTS = ("cameras", "state", "measurements")
CAMERA_FREE_CRITIC_INPUTS = ("state", "measurements")  # the critics that read no camera
CRITIC_PRECISIONS = ("float32", "bfloat16")
EXPERT_SAMPLINGS = ("uniform", "matched")
# The settings of the first version here, before the authors' recipe: every change of the issue "GAIL
# that learns" switched off. `GAILConfig(**FIRST_VERSION)` (BCGAILConfig: also FIRST_VERSION_ALPHA)
# trains exactly as that version did; the ablation adds the changes back one at a time.
FIRST_VERSION = dict(
    FIRST_VERSION_PPO, critic_updates=4, critic_batch=0, critic_hidden=512, critic_bound="none", critic_dropout=0.0,
    critic_ct_weight=0.0, critic_max_grad_norm=0.0, critic_actions="labels", readout="mean", recipe="paper")
FIRST_VERSION_ALPHA = dict(alpha=1.0, alpha_half_life=10.0)
# The authors' critic schedule per route (gail-carla b42f4bb short, 1e4a437 long): epochs over the
# rollout after a warm-up that starts at `critic_warmup_epochs`; random routes are long.
CRITIC_PER_TASK = {"short_route": dict(critic_epochs=4, critic_warmup_epochs=20)}
CRITIC_LONG = dict(critic_epochs=2, critic_warmup_epochs=10)
# The imitators' PPO and policy settings, named (--recipe); a GAILConfig field left at None takes its
# recipe's value. paper: the paper's Table I (a fixed std, one hidden layer shared with the value).
# sb3-annealed: measured here (docs/reproduction/ablation.md, row gail_sb3_std_lr_anneal: 80 / 80 on 3 of 3
# seeds of state-preset GAIL, where Table I's reached it on none in 400,800 interactions): SB3's PPO
# settings, a log-std learned from -1 whose bound narrows from -1 to -2 over 100,000 interactions (wide to
# find the route, narrow to keep it) and the lr annealed to 0 over 151,200 (the policy stops following a
# critic that still tells it from the expert), with the value on its own hidden layer.
RECIPES = {
    "paper": dict(lr=1e-4, epochs=4, minibatch_size=0, clip=0.1, log_std=(-2.0, -3.2), learn_log_std=False,
                  log_std_max=LOG_STD_UNBOUNDED, log_std_anneal=0, log_std_max_final=LOG_STD_UNBOUNDED, lr_anneal=0,
                  value_head="shared"),
    "sb3-annealed": dict(lr=3e-4, epochs=10, minibatch_size=64, clip=0.2, log_std=(-1.0, -1.0), learn_log_std=True,
                         log_std_max=-1.0, log_std_anneal=100_000, log_std_max_final=-2.0, lr_anneal=151_200,
                         value_head="separate"),
    "paper-annealed": dict(lr=1e-4, epochs=4, minibatch_size=0, clip=0.1, log_std=(-2.0, -2.0), learn_log_std=True,
                           log_std_max=-2.0, log_std_anneal=50_000, log_std_max_final=-3.0, lr_anneal=74_400,
                           value_head="shared"),
}
# paper-annealed: measured here with BC-GAIL at the fast preset (docs/reproduction/ablation.md, rows "the throttle's
# std and the two anneals": 80 / 80 on 3 of 3 seeds, every final policy 80 deterministic and 80.0 stochastic, where
# Table I's ended at 53-54): Table I's PPO and network, a log-std learned from e^-2 on both actions (the throttle's
# e^-3.2 could not slow for the turn) whose bound narrows from -2 to -3 over 50,000 interactions, the lr annealed to
# 0 over the short route's 74,400. Its schedules are in interactions: on the long routes they are stretched to the
# long route's 750,000-interaction budget (issue "the paper's headline"), a choice not yet measured there.
RECIPE_LONG = {"paper-annealed": dict(log_std_anneal=500_000, lr_anneal=750_000)}


@dataclasses.dataclass
class GAILConfig(PPOConfig):
    """PPO on the critic's reward instead of the task's."""

    algorithm = "gail"

    out: str = "runs/gail"
    """Folder for log.jsonl, curve.png, train.rrd, best.pt and last.pt."""
    critic_lr: float = 2.5e-4
    """Adam learning rate of the critic (the authors' code)."""
    critic_betas: tuple[float, float] = (0.9, 0.99)
    """Adam betas of the critic (the authors' code)."""
    recipe: str = ""
    """The PPO and policy settings that the options whose default is none take (RECIPES): paper (Table I),
    sb3-annealed or paper-annealed (both measured here, docs/reproduction/ablation.md); empty: GAIL takes
    sb3-annealed with --preset state, where it drove the short route 80 / 80 on 3 of 3 seeds and Table I's on
    none, and paper with the cameras (not yet measured there); BC-GAIL takes paper-annealed with the cameras."""
    interactions: int | None = None
    """Environment steps to train; none: the budget the recipe was measured with where it anneals the lr to 0
    over one (its --lr-anneal: paper-annealed 74,400 on the short route, 750,000 on the long ones; sb3-annealed
    151,200 on every route), else PPO's 500,000. Past --lr-anneal the policy no longer changes: a longer run only costs time."""
    lr: float | None = None
    """Adam learning rate of the policy; none: the recipe's (paper, paper-annealed: Table I's 1e-4;
    sb3-annealed: 3e-4)."""
    epochs: int | None = None
    """PPO epochs over each rollout; none: the recipe's (paper, paper-annealed: Table I's 4; sb3-annealed: 10)."""
    minibatch_size: int | None = None
    """Samples per gradient step; none: the recipe's (paper, paper-annealed: 0, Table I's 300
    (short) / 900 (long); sb3-annealed: 64)."""
    clip: float | None = None
    """Clipping range of the probability ratio; none: the recipe's (paper, paper-annealed: Table I's 0.1;
    sb3-annealed: 0.2)."""
    log_std: tuple[float, float] | None = None
    """Log-std of the Gaussian policy, steer and throttle (its start when learned); none: the recipe's (paper:
    the paper's fixed -2, -3.2; sb3-annealed: -1, -1; paper-annealed: -2, -2)."""
    learn_log_std: bool | None = None
    """Learn the log-std by gradient; none: the recipe's (paper: off, the paper's fixed one; the
    annealed ones: on)."""
    log_std_max: float | None = None
    """Upper bound of a learned log-std (see PPO's); none: the recipe's (paper: 2, unbounded; sb3-annealed: -1;
    paper-annealed: -2)."""
    log_std_anneal: int | None = None
    """Interactions over which the bound moves to --log-std-max-final; none: the recipe's (paper: 0;
    sb3-annealed: 100,000; paper-annealed: 50,000 on the short route, 500,000 on the long ones)."""
    log_std_max_final: float | None = None
    """The log-std bound after --log-std-anneal; none: the recipe's (paper: 2; sb3-annealed: -2; paper-annealed: -3)."""
    lr_anneal: int | None = None
    """Interactions over which the lr falls linearly to 0; none: the recipe's (paper: 0, constant;
    sb3-annealed: 151,200, its measured budget: a longer run stops learning there; paper-annealed: 74,400 on the
    short route, its measured budget, 750,000 on the long ones)."""
    value_head: str | None = None
    """shared: the paper's network (one hidden layer, linear value head); separate: the value has its own; none:
    the recipe's (paper, paper-annealed: shared; sb3-annealed: separate)."""
    readout: str = "expected"
    """What the deterministic policy drives: expected, E[clip(N(mean, std))], the mean of what the car
    executes (a GAIL policy slows for the turn by putting its throttle mean at 0 and driving on its
    noise: the mean stands still); mean: the Gaussian's mean (PPO alone's, the first version's)."""
    critic_epochs: int = 0
    """Passes of the critic over each rollout, in minibatches of critic_batch each paired with an expert
    minibatch; 0: the authors' 4 (short route) / 2 (long)."""
    critic_warmup_epochs: int = 0
    """Critic epochs at the first update, falling linearly to critic_epochs over critic_warmup_updates; 0: the
    authors' 20 (short) / 10 (long)."""
    critic_warmup_updates: int = 5
    """The authors' gail_thre: updates 1 .. gail_thre - 1 train the critic for more epochs (5: 20, 16, 13, 10
    on the short route, then 4; 0 or 1: no warm-up)."""
    critic_updates: int = 0
    """If > 0, instead of epochs: this many critic steps per update on random batches (the first version
    here: 4, ~15-75x fewer steps than the authors')."""
    critic_batch: int = 128
    """Policy samples (and as many expert samples) per critic step (the authors: 128); 0: the PPO minibatch size."""
    critic_bound: str = "tanh"
    """Bound on D in the Wasserstein terms: tanh (the authors') or none (the first version here, whose
    unbounded D made the reward a near-constant survival bonus)."""
    critic_dropout: float = 0.5
    """Dropout of the critic after every conv and its hidden layer (the authors: 0.5)."""
    critic_ct_weight: float = 2.0
    """Weight of the consistency term (two dropout passes over expert samples; the authors: 2; needs dropout)."""
    critic_max_grad_norm: float = 0.5
    """Gradient-norm clip of each critic step (the authors: 0.5; 0: none)."""
    critic_eps: float = 1e-8
    """Adam epsilon of the critic (the authors' code)."""
    critic_actions: str = "executed"
    """Expert actions the critic compares with the policy's samples: executed (what drove the car, recording
    noise included, as noisy as the policy's sampled actions) or labels (the clean expert action, the first
    version here). The BC term always uses the labels."""
    gp_weight: float = 10.0
    """Weight lambda of the gradient penalty (WGAN-GP: 10)."""
    reward: str = "softplus"
    """Policy reward from D: softplus = -log(1 - sigmoid(D)) (the authors' final choice), linear = D,
    sigmoid = sigmoid(D)."""
    critic_hidden: int = 100
    """Width of the critic's hidden FC layer (the authors: 100; the first version here: 512)."""
    critic_input: str = "cameras"
    """What the critic and its reward see: cameras, the policy's own observation (the paper); state, beyond the
    paper, privileged low-dimensional state instead of images (the 9 measurements, the lateral offset and heading
    error against the route, the distance to the next junction; the action) while the policy still drives from its
    observation, as the privileged teachers of LBC and Roach and hGAIL's bird's-eye critic. It needs a dataset
    with the privileged state (`mjdrive record` writes it) and makes the critic's steps nearly free; measurements,
    beyond the paper, the policy's own 9 measurements and the action, no camera and no privileged state: what the
    state rung's critic reads, where GAIL from scratch drives the short route (docs/reproduction/ablation.md)."""
    critic_precision: str = "float32"
    """The critic's arithmetic: float32, or bfloat16 (torch's autocast; the parameters and Adam stay float32), beyond
    the paper, for the camera critic's cost on CPUs with AVX512-BF16 and on GPUs (benchmarks/critic_step.py).
    Off by default: no run here has measured what it does to learning."""
    critic_expert_sampling: str = "uniform"
    """How each critic epoch draws its expert samples: uniform, a shuffled pass over them all (the authors'); matched,
    beyond the paper, drawn so that their place on the route (dense points crossed) has the rollout's distribution
    over 20 equal parts of the route (agents/progress.py). The training restarts crowd the policy's samples where it
    fails; a uniform critic then marks that stretch as the policy's whoever drives it (measured here,
    docs/reproduction/ablation.md), a matched one compares the two drives there. Measured there, it is not the better
    default: on the state rung it first drove 80 / 80 sooner on 2 seeds of 3 and its final policies were worse; at the
    fast preset (one seed) it never did. Needs the dataset's rewards."""

    def validate(self):
        super().validate()
        if not self.dataset:
            raise UsageError(f"{self.algorithm} needs --dataset: demonstrations recorded with `mjdrive record`")
        if self.reward not in REWARD_KINDS:
            raise UsageError(f"reward must be one of {', '.join(REWARD_KINDS)}, got {self.reward!r}")
        for name, allowed in (("critic_bound", CRITIC_BOUNDS), ("critic_actions", CRITIC_ACTIONS),
                              ("critic_input", CRITIC_INPUTS), ("critic_precision", CRITIC_PRECISIONS),
                              ("critic_expert_sampling", EXPERT_SAMPLINGS)):
            if getattr(self, name) not in allowed:
                raise UsageError(f"{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        for name in ("critic_updates", "critic_batch", "critic_epochs", "critic_warmup_epochs",
                     "critic_warmup_updates"):
            if getattr(self, name) < 0:
                raise UsageError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("gp_weight", "critic_ct_weight", "critic_max_grad_norm", "critic_eps"):
            if not math.isfinite(getattr(self, name)) or getattr(self, name) < 0:
                raise UsageError(f"{name} must be a finite number >= 0, got {getattr(self, name)}")
        if not (math.isfinite(self.critic_lr) and self.critic_lr > 0):
            raise UsageError(f"critic_lr must be a finite number > 0, got {self.critic_lr}")
        if not 0 <= self.critic_dropout < 1:
            raise UsageError(f"critic_dropout must be in [0, 1), got {self.critic_dropout}")
        if self.critic_ct_weight and not self.critic_dropout:
            raise UsageError("the consistency term compares two dropout passes: set --critic-dropout > 0 or "
                             "--critic-ct-weight 0")

    def default_recipe(self) -> str:
        """The recipe of an empty --recipe: the measured one for the state preset."""
        return "sb3-annealed" if self.preset == "state" else "paper"

    def with_recipe(self, budget: int = PPOConfig.interactions) -> "GAILConfig":
        """A copy with --recipe named and every field left at none set from it; interactions left at none
        become the recipe's lr anneal where it has one, else `budget`."""
        name = self.recipe or self.default_recipe()
        if name not in RECIPES:
            raise UsageError(f"recipe must be one of {', '.join(RECIPES)}, got {name!r}")
        values = RECIPES[name] if self.task == "short_route" else {**RECIPES[name], **RECIPE_LONG.get(name, {})}
        out = dataclasses.replace(self, recipe=name, **{k: v for k, v in values.items() if getattr(self, k) is None})
        if out.interactions is None:  # the recipe's budget: a run past its lr anneal learns nothing more
            out.interactions = out.lr_anneal or budget
        return out

    def resolved(self):
        out = super(GAILConfig, self.with_recipe()).resolved()
        per_task = CRITIC_PER_TASK.get(out.task, CRITIC_LONG)
        out.critic_batch = out.critic_batch or out.minibatch_size
        out.critic_epochs = out.critic_epochs or per_task["critic_epochs"]
        out.critic_warmup_epochs = out.critic_warmup_epochs or per_task["critic_warmup_epochs"]
        out.critic_betas = tuple(out.critic_betas)
        return out


def critic_epochs_at(config: GAILConfig, update: int) -> int:
    """Critic epochs before PPO in update `update` (0-based): the authors' warm-up, linear from
    critic_warmup_epochs at the first update down to critic_epochs after critic_warmup_updates."""
    w = config.critic_warmup_updates
    if update + 1 >= w:  # the authors': `if i_update < gail_thre` with i_update counted from 1
        return config.critic_epochs
    return int(config.critic_epochs + (config.critic_warmup_epochs - config.critic_epochs) * (w - update) / w)

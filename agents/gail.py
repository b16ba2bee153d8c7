"""GAIL: PPO on the reward of a Wasserstein critic trained against the demonstrations.

The critic, its gradient penalty and its rewards are in `agents/critic.py`; the loop that runs
them is `agents/learner.py`. This module stays torch-free so that the command line can read the
config without importing torch.
"""

from __future__ import annotations

import dataclasses

from mjdrive.agents.ppo import PPOConfig
from mjdrive.errors import UsageError

REWARD_KINDS = ("softplus", "linear", "sigmoid")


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
    critic_updates: int = 4
    """Critic steps per PPO iteration, each on a fresh policy and expert batch."""
    critic_batch: int = 0
    """Policy samples (and as many expert samples) per critic step; 0: the PPO minibatch size."""
    gp_weight: float = 10.0
    """Weight lambda of the gradient penalty (WGAN-GP: 10)."""
    reward: str = "softplus"
    """Policy reward from D: softplus = -log(1 - sigmoid(D)) (the authors' final choice), linear = D,
    sigmoid = sigmoid(D)."""
    critic_hidden: int = 512
    """Width of the critic's hidden FC layer."""

    def validate(self):
        super().validate()
        if not self.dataset:
            raise UsageError(f"{self.algorithm} needs --dataset: demonstrations recorded with `mjdrive record`")
        if self.reward not in REWARD_KINDS:
            raise UsageError(f"reward must be one of {', '.join(REWARD_KINDS)}, got {self.reward!r}")
        if self.critic_updates < 0 or self.critic_batch < 0 or not self.critic_lr > 0 or self.gp_weight < 0:
            raise UsageError("critic_updates, critic_batch and gp_weight must be >= 0 and critic_lr > 0")

    def resolved(self):
        out = super().resolved()
        out.critic_batch = out.critic_batch or out.minibatch_size
        out.critic_betas = tuple(out.critic_betas)
        return out

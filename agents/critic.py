"""GAIL's critic: a Wasserstein discriminator D(s, a) with a gradient penalty, and its reward.

Critic loss (minimised): -(E_expert[D] - E_policy[D]) + lambda * E[(||grad D(x_hat)|| - 1)^2],
x_hat = eps * x_expert + (1 - eps) * x_policy with one eps per sample shared by every part of
the input: the three images, the 9 measurements and the action. (The authors' code penalised
the image gradient only; here the norm is over the whole input.) Policy samples come from the
current rollout, expert samples from the demonstrations.

Reward for the policy, from D on its own samples: "softplus" -log(1 - sigmoid(D)) (default, the
authors' final choice), "linear" D, or "sigmoid" sigmoid(D); the learner normalises it by a
running std of the discounted return.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from mjdrive.agents.gail import REWARD_KINDS
from mjdrive.agents.networks import Discriminator, to_tensors
from mjdrive.errors import UsageError

REWARDS = {
    "softplus": F.softplus,  # -log(1 - sigmoid(D)) = log(1 + e^D)
    "linear": lambda d: d,
    "sigmoid": torch.sigmoid,
}
assert tuple(REWARDS) == REWARD_KINDS


def gradient_penalty(score, expert_inputs: tuple, policy_inputs: tuple, generator=None) -> torch.Tensor:
    """E[(||grad_x score(x)|| - 1)^2] over per-sample interpolates of every input part.

    `score(*parts) -> (B,)`; `expert_inputs` and `policy_inputs` are tuples of tensors with a
    batch dimension (None parts are skipped: a state-only critic has no images)."""
    parts = [p for p in expert_inputs if p is not None]
    b = parts[0].shape[0]
    eps = torch.rand(b, generator=generator).to(parts[0].device)
    mixed = []
    for e, p in zip(expert_inputs, policy_inputs):
        if e is None:
            mixed.append(None)
            continue
        w = eps.view((b,) + (1,) * (e.dim() - 1))
        mixed.append((w * e.float() + (1 - w) * p.float()).requires_grad_(True))
    out = score(*mixed)
    inputs = [m for m in mixed if m is not None]
    grads = torch.autograd.grad(out.sum(), inputs, create_graph=True)
    norm = torch.sqrt(sum(g.flatten(1).pow(2).sum(1) for g in grads) + 1e-12)
    return ((norm - 1.0) ** 2).mean()


class Critic:
    """The discriminator with its own Adam, updated on rollout and expert batches."""

    def __init__(self, height, width, hidden: int, lr: float, betas, gp_weight: float, reward: str,
                 device="cpu"):
        if reward not in REWARDS:
            raise UsageError(f"critic reward must be one of {', '.join(REWARDS)}, got {reward!r}")
        self.net = Discriminator(height, width, hidden).to(device)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=lr, betas=tuple(betas))
        self.gp_weight, self.reward_kind, self.device = gp_weight, reward, device

    def _inputs(self, obs: dict, actions) -> tuple:
        o = to_tensors(obs, self.device)
        images, meas = self.net.encoder.normalise(o)
        return images, meas, torch.as_tensor(np.asarray(actions), dtype=torch.float32, device=self.device)

    def update(self, policy_obs: dict, policy_actions, expert_obs: dict, expert_actions, generator=None) -> dict:
        """One Adam step on the Wasserstein loss with gradient penalty."""
        self.net.train()
        e_in = self._inputs(expert_obs, expert_actions)
        p_in = self._inputs(policy_obs, policy_actions)
        d_expert, d_policy = self.net.score(*e_in), self.net.score(*p_in)
        wasserstein = d_expert.mean() - d_policy.mean()
        gp = gradient_penalty(self.net.score, e_in, p_in, generator)
        loss = -wasserstein + self.gp_weight * gp
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        return {"critic_loss": loss.item(), "wasserstein": wasserstein.item(), "gradient_penalty": gp.item(),
                "d_expert": d_expert.mean().item(), "d_policy": d_policy.mean().item()}

    @torch.no_grad()
    def rewards(self, obs: dict, actions, batch_size: int = 512) -> np.ndarray:
        """The policy's reward for each (s, a), in batches."""
        self.net.eval()
        n = len(actions)
        out = np.empty(n, dtype=np.float32)
        for i in range(0, n, batch_size):
            d = self.net(to_tensors({k: v[i:i + batch_size] for k, v in obs.items()}, self.device),
                         torch.as_tensor(actions[i:i + batch_size], device=self.device))
            out[i:i + batch_size] = REWARDS[self.reward_kind](d).cpu().numpy()
        return out

    def state_dict(self) -> dict:
        return {"net": self.net.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict):
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])

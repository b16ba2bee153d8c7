"""GAIL's critic: a Wasserstein discriminator D(s, a) with a gradient penalty, and its reward.

Critic loss (minimised), as the authors' code (gail-carla, 1e4a437):

    -(E_expert[b(D)] - E_policy[b(D)]) + lambda_gp * GP + lambda_ct * CT

- b bounds the Wasserstein terms: tanh (the authors') or the identity ("none", the first version
  here, whose unbounded D let the reward drift to a constant).
- GP = E[(||grad D(x_hat)|| - 1)^2], x_hat = eps * x_expert + (1 - eps) * x_policy with one eps per
  sample shared by every part of the input: the three images, the 9 measurements and the action.
  (The authors' code penalised the image gradient only; here the norm is over the whole input.)
- CT, the consistency term of CT-GAN as the authors wrote it: two dropout passes over the expert
  batch, ||D1 - D2|| + 0.1 * ||h1 - h2|| (h: the hidden layer), averaged; it needs dropout.
- Each step's gradient is clipped to `max_grad_norm` (the authors: 0.5).
- precision "bfloat16" runs the passes under torch's autocast, beyond the paper, for the camera
  critic's cost (benchmarks/critic_step.py measures both); the parameters, Adam's state, the
  gradient penalty's norm and the losses stay float32.

Reward for the policy, from the raw D on its own samples: "softplus" -log(1 - sigmoid(D)) (default,
the authors' final choice), "linear" D, or "sigmoid" sigmoid(D); the learner divides it by a
running std of the discounted return.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from mjdrive.agents.gail import CRITIC_BOUNDS, CRITIC_PRECISIONS, REWARD_KINDS
from mjdrive.agents.networks import Discriminator, to_tensors
from mjdrive.utils.errors import UsageError

REWARDS = {
    "softplus": F.softplus,  # -log(1 - sigmoid(D)) = log(1 + e^D)
    "linear": lambda d: d,
    "sigmoid": torch.sigmoid,
}
BOUNDS = {"tanh": torch.tanh, "none": lambda d: d}
assert tuple(REWARDS) == REWARD_KINDS and tuple(BOUNDS) == CRITIC_BOUNDS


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


def consistency_term(net: Discriminator, inputs: tuple) -> torch.Tensor:
    """CT-GAN's term as the authors' code has it: two passes with independent dropout masks,
    mean of ||D1 - D2|| + 0.1 * ||h1 - h2||."""
    d1, h1 = net.score_and_hidden(*inputs)
    d2, h2 = net.score_and_hidden(*inputs)
    return ((d1 - d2).abs() + 0.1 * (h1 - h2).norm(dim=-1)).mean()


def ranking_accuracy(d_expert: np.ndarray, d_policy: np.ndarray) -> float:
    """P(D(expert sample) > D(policy sample)) over all pairs (ties count half): the critic's
    accuracy as a ranking, 0.5 for a critic that cannot tell them apart."""
    from scipy.stats import rankdata

    ranks = rankdata(np.concatenate([d_expert, d_policy]))  # ties get their mean rank
    n_e, n_p = len(d_expert), len(d_policy)
    return float((ranks[:n_e].sum() - n_e * (n_e + 1) / 2) / (n_e * n_p))


class Critic:
    """The discriminator with its own Adam, updated on rollout and expert batches."""

    def __init__(self, height, width, hidden: int, lr: float, betas, gp_weight: float, reward: str,
                 device="cpu", eps: float = 1e-8, bound: str = "tanh", dropout: float = 0.0, ct_weight: float = 0.0,
                 max_grad_norm: float = 0.0, target_encoding: str = "linear", privileged: bool = False,
                 precision: str = "float32"):
        if reward not in REWARDS:
            raise UsageError(f"critic reward must be one of {', '.join(REWARDS)}, got {reward!r}")
        if bound not in BOUNDS:
            raise UsageError(f"critic bound must be one of {', '.join(BOUNDS)}, got {bound!r}")
        if ct_weight and not dropout:
            raise UsageError("the consistency term compares two dropout passes: give the critic dropout > 0 "
                             "or set its weight to 0")
        if precision not in CRITIC_PRECISIONS:
            raise UsageError(f"critic precision must be one of {', '.join(CRITIC_PRECISIONS)}, got {precision!r}")
        self.net = Discriminator(height, width, hidden, target_encoding, dropout, privileged).to(device)
        self.bfloat16 = precision == "bfloat16"
        self.keys = self.net.encoder.keys  # what it reads of an observation (a state critic: no cameras)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=lr, betas=tuple(betas), eps=eps)
        self.gp_weight, self.reward_kind, self.device = gp_weight, reward, device
        self.bound, self.ct_weight, self.max_grad_norm = BOUNDS[bound], ct_weight, max_grad_norm

    def _read(self, obs: dict) -> dict:
        missing = [k for k in self.keys if k not in obs]
        if missing:
            raise UsageError(f"the critic reads {', '.join(missing)}, which these observations lack: a privileged "
                             "critic needs the tasks' privileged state (TaskConfig.privileged) and a dataset "
                             "recorded with it")
        return {k: obs[k] for k in self.keys}

    def _inputs(self, obs: dict, actions) -> tuple:
        o = to_tensors(self._read(obs), self.device)
        images, meas = self.net.encoder.normalise(o)
        return images, meas, torch.as_tensor(np.asarray(actions), dtype=torch.float32, device=self.device)

    def update(self, policy_obs: dict, policy_actions, expert_obs: dict, expert_actions, generator=None) -> dict:
        """One Adam step on the bounded Wasserstein loss with its penalties."""
        self.net.train()
        e_in = self._inputs(expert_obs, expert_actions)
        p_in = self._inputs(policy_obs, policy_actions)
        with self._autocast():
            d_expert, d_policy = self.net.score(*e_in).float(), self.net.score(*p_in).float()
            wasserstein = self.bound(d_expert).mean() - self.bound(d_policy).mean()
            gp = gradient_penalty(self.net.score, e_in, p_in, generator)
            ct = consistency_term(self.net, e_in) if self.ct_weight else torch.zeros(())
            loss = -wasserstein + self.gp_weight * gp.float() + self.ct_weight * ct.float()
        self.optimizer.zero_grad()
        loss.backward()
        if self.max_grad_norm:
            torch.nn.utils.clip_grad_norm_(self.net.parameters(), self.max_grad_norm)
        self.optimizer.step()
        return {"critic_loss": loss.item(), "wasserstein": wasserstein.item(), "gradient_penalty": gp.item(),
                "consistency_term": ct.item(), "d_expert": d_expert.mean().item(), "d_policy": d_policy.mean().item()}

    def _autocast(self):
        return torch.autocast(torch.device(self.device).type, dtype=torch.bfloat16, enabled=self.bfloat16)

    @torch.no_grad()
    def scores(self, obs: dict, actions, batch_size: int = 512) -> np.ndarray:
        """Raw D for each (s, a), in batches, without dropout."""
        self.net.eval()
        obs = self._read(obs)
        n = len(actions)
        out = np.empty(n, dtype=np.float32)
        for i in range(0, n, batch_size):
            with self._autocast():
                d = self.net(to_tensors({k: v[i:i + batch_size] for k, v in obs.items()}, self.device),
                             torch.as_tensor(np.asarray(actions[i:i + batch_size]), dtype=torch.float32,
                                             device=self.device))
            out[i:i + batch_size] = d.float().cpu().numpy()
        return out

    def rewards(self, obs: dict, actions, batch_size: int = 512) -> np.ndarray:
        """The policy's reward for each (s, a), from the raw D."""
        return REWARDS[self.reward_kind](torch.from_numpy(self.scores(obs, actions, batch_size))).numpy()

    def estimate(self, policy_obs: dict, policy_actions, expert_obs: dict, expert_actions) -> dict:
        """How well the critic, as it is, tells these expert samples from these policy samples:
        the bounded Wasserstein estimate E_expert[b(D)] - E_policy[b(D)] and the ranking accuracy
        P(D_expert > D_policy). On a rollout it has not trained on yet, this is a held-out measure."""
        d_e = self.scores(expert_obs, expert_actions)
        d_p = self.scores(policy_obs, policy_actions)
        b = lambda d: self.bound(torch.from_numpy(d)).mean().item()  # noqa: E731
        return {"w_estimate": b(d_e) - b(d_p), "critic_accuracy": ranking_accuracy(d_e, d_p)}

    def state_dict(self) -> dict:
        return {"net": self.net.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict):
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])

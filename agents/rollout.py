"""The rollout shared by the learners: T steps of N actors into (T, N) buffers, then GAE.

Buffers are numpy arrays indexed [t, actor]. `dones[t, i]` says that actor i's episode ended
at step t (terminated or truncated); the actor then restarted by itself, so `obs[t + 1, i]` is
the first observation of its next episode. A truncated episode (route timeout, agent blocked, and
the rollout's own end) is not terminal: the value of the state it was cut in is bootstrapped,
`trunc_values[t, i] = V(s_final)`, added as gamma * V(s_final) to that step's reward.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch

from mjdrive.agents.networks import OBS_KEYS, to_tensors


@dataclasses.dataclass
class Rollout:
    obs: dict  # key -> (T, N, ...) arrays
    actions: np.ndarray  # (T, N, 2) sampled actions
    log_probs: np.ndarray  # (T, N) log pi(a|s) when sampled
    values: np.ndarray  # (T, N) V(s) when sampled
    env_rewards: np.ndarray  # (T, N) the task's reward (dense points crossed)
    dones: np.ndarray  # (T, N) bool: the episode ended at this step
    trunc_values: np.ndarray  # (T, N) V(final observation) where the episode was truncated, else 0
    last_values: np.ndarray  # (N,) V of the observation after the last step
    episodes: list  # summaries of the episodes that ended in this rollout
    env_time: float = 0.0  # seconds spent waiting on the actors
    inference_time: float = 0.0  # seconds of the learner's share of the steps: its forward passes and bookkeeping
    restarts: list = dataclasses.field(default_factory=list)  # records of actors restarted meanwhile
    recollected: list = dataclasses.field(default_factory=list)  # their columns, collected again
    policy_time: float = 0.0  # of inference_time, the policy's own steps (forward, sampling, log-probs)

    @property
    def n_steps(self) -> int:
        return self.actions.shape[0] * self.actions.shape[1]

    def flat_obs(self, idx) -> dict:
        """Observations at flat indices t * N + i."""
        return {k: v.reshape((-1,) + v.shape[2:])[idx] for k, v in self.obs.items()}


def stack_obs(observations: list[dict]) -> dict:
    return {k: np.stack([o[k] for o in observations]) for k in OBS_KEYS if k in observations[0]}


@torch.no_grad()
def policy_step(policy, obs: dict, device, generator):
    o = to_tensors(obs, device)
    mean, value = policy(o)
    action = mean + policy.log_std.exp() * torch.randn(mean.shape, generator=generator).to(device)
    log_prob = policy.gaussian_log_prob(mean, action)
    return action.cpu().numpy(), log_prob.cpu().numpy(), value.cpu().numpy()


@torch.no_grad()
def values_of(policy, obs: dict, device) -> np.ndarray:
    return policy(to_tensors(obs, device))[1].cpu().numpy()


def collect(actors, policy, obs: list[dict], n_steps: int, generator: torch.Generator, device="cpu",
            on_steps=None):
    """Step every actor `n_steps` times with actions sampled from `policy` (batched over the
    actors in one forward pass). Returns (rollout, observations to continue from). `on_steps(k)`
    hears of every k interactions as they are made (a progress bar; re-collections count again).

    An actor that its backend restarted during the segment (`StepResult.restarted`: its process
    died, Ray started it again and put it back to the snapshot of this segment's start) leaves
    the lock step; when the others are done, its whole column is collected again from that
    snapshot, alone, with the same (unchanged) policy. Its half segment is dropped, rewards,
    episodes and all, never mixed with the new one. Re-collecting rather than dropping the
    column keeps the rollout T x N, so the per-actor return normaliser, GAE, the minibatch sizes
    and the interaction count stay as they are; it costs one actor's T steps once."""
    n = len(actors)
    first = stack_obs(obs)
    buf = {k: np.empty((n_steps, n) + v.shape[1:], dtype=v.dtype) for k, v in first.items()}
    actions = np.empty((n_steps, n, 2), dtype=np.float32)
    log_probs, values, rewards, trunc_values = (np.zeros((n_steps, n), dtype=np.float32) for _ in range(4))
    dones = np.zeros((n_steps, n), dtype=bool)
    last_values = np.zeros(n, dtype=np.float32)
    episodes = [[] for _ in range(n)]  # per actor, so that a re-collected column drops its own
    end_obs, restarts, recollected = list(obs), [], []
    timing = {"env": 0.0, "inference": 0.0, "policy": 0.0}
    policy.eval()

    def segment(columns: list[int], start: list[dict]) -> dict:
        """Steps 0..n_steps-1 of `columns` in lock step from `start`; returns {actor: observation
        to start again from} for the actors restarted meanwhile."""
        live, current, redo = list(columns), stack_obs(start), {}
        for t in range(n_steps):
            for k, v in current.items():
                buf[k][t, live] = v
            t0 = time.perf_counter()
            a, lp, v = policy_step(policy, current, device, generator)
            t1 = time.perf_counter()
            results = actors.step(a, which=live)
            t2 = time.perf_counter()
            timing["env"] += t2 - t1
            actions[t, live], log_probs[t, live], values[t, live] = a, lp, v
            timing["policy"] += t1 - t0
            truncated, kept = [], []
            for i, r in zip(live, results):
                if r.restarted is not None:  # its half segment goes: it starts again from r.observation
                    redo[i] = r.observation
                    restarts.append(r.restarted)
                    episodes[i] = []
                    rewards[:, i], dones[:, i], trunc_values[:, i] = 0.0, False, 0.0
                    continue
                kept.append((i, r))
                rewards[t, i] = r.reward
                dones[t, i] = r.terminated or r.truncated
                if r.truncated:
                    truncated.append(i)
                if r.episode is not None:
                    episodes[i].append({**r.episode, "actor": i, "step": t})
            if truncated:
                trunc_values[t, truncated] = values_of(policy, stack_obs([r.final_observation for i, r in kept
                                                                          if i in truncated]), device)
            live = [i for i, _ in kept]
            for i, r in kept:
                end_obs[i] = r.observation
            timing["inference"] += (t1 - t0) + (time.perf_counter() - t2)
            if on_steps is not None:
                on_steps(len(live))
            if not live:
                return redo
            current = stack_obs([r.observation for _, r in kept])
        t0 = time.perf_counter()
        last_values[live] = values_of(policy, current, device)
        timing["inference"] += time.perf_counter() - t0
        return redo

    redo = segment(list(range(n)), list(obs))
    while redo:  # an actor restarted during a re-collection starts its column once more
        columns = sorted(redo)
        recollected += columns
        redo = segment(columns, [redo[i] for i in columns])
    ordered = sorted((e for per_actor in episodes for e in per_actor), key=lambda e: (e["step"], e["actor"]))
    return Rollout(buf, actions, log_probs, values, rewards, dones, trunc_values, last_values, ordered,
                   timing["env"], timing["inference"], restarts, recollected, timing["policy"]), end_obs


def collect_batched(worlds, policy, obs: dict, n_steps: int, generator: torch.Generator, device="cpu",
                    on_steps=None):
    """collect() for a batched backend (mjdrive.actors.warp.WarpActors): the N worlds step in one
    call and answer as arrays, so the rollout is written a step at a time with no loop over worlds.
    `obs` is a dict of (N, ...) arrays; returns (rollout, observations to continue from). No world
    restarts mid-rollout (none is a process that can die), so each column is collected once."""
    n = len(worlds)
    current = {k: obs[k] for k in OBS_KEYS if k in obs}
    buf = {k: np.empty((n_steps, n) + v.shape[1:], dtype=v.dtype) for k, v in current.items()}
    actions = np.empty((n_steps, n, 2), dtype=np.float32)
    log_probs, values, rewards, trunc_values = (np.zeros((n_steps, n), dtype=np.float32) for _ in range(4))
    dones = np.zeros((n_steps, n), dtype=bool)
    episodes, timing = [], {"env": 0.0, "inference": 0.0, "policy": 0.0}
    policy.eval()
    for t in range(n_steps):
        for k, v in current.items():
            buf[k][t] = v
        t0 = time.perf_counter()
        actions[t], log_probs[t], values[t] = policy_step(policy, current, device, generator)
        t1 = time.perf_counter()
        r = worlds.step(actions[t])
        t2 = time.perf_counter()
        rewards[t], dones[t] = r.reward, r.terminated | r.truncated
        cut = np.flatnonzero(r.truncated)
        if len(cut):
            trunc_values[t, cut] = values_of(policy, {k: r.final_observation[k][cut] for k in current}, device)
        episodes += [{**e, "actor": i, "step": t} for i, e in sorted(r.episodes.items())]
        current = {k: r.observation[k] for k in current}
        timing["env"] += t2 - t1
        timing["policy"] += t1 - t0
        timing["inference"] += (t1 - t0) + (time.perf_counter() - t2)
        if on_steps is not None:
            on_steps(n)
    t0 = time.perf_counter()
    last_values = values_of(policy, current, device)
    timing["inference"] += time.perf_counter() - t0
    return Rollout(buf, actions, log_probs, values, rewards, dones, trunc_values, last_values, episodes,
                   timing["env"], timing["inference"], policy_time=timing["policy"]), r.observation


def end_as_terminal(rollout: Rollout, statuses: tuple) -> int:
    """Take the truncated episodes of `rollout` that ended with one of these statuses as terminal: their
    final state's value is no longer bootstrapped. Returns how many there were."""
    ended = [(e["step"], e["actor"]) for e in rollout.episodes if e["status"] in statuses]
    for t, i in ended:
        rollout.trunc_values[t, i] = 0.0
    return len(ended)


def gae(rewards, values, dones, trunc_values, last_values, gamma: float, lam: float):
    """Generalised advantage estimation over (T, N) arrays. Returns (advantages, returns).

    At an episode's end (dones[t]) nothing flows back from step t + 1 (another episode); a
    truncated end still gets gamma * V(s_final) through `trunc_values`."""
    T = rewards.shape[0]
    adv = np.zeros_like(rewards, dtype=np.float32)
    last = np.zeros(rewards.shape[1], dtype=np.float32)
    for t in reversed(range(T)):
        not_done = 1.0 - dones[t].astype(np.float32)
        next_values = last_values if t == T - 1 else values[t + 1]
        delta = rewards[t] + gamma * (not_done * next_values + trunc_values[t]) - values[t]
        last = delta + gamma * lam * not_done * last
        adv[t] = last
    return adv, adv + values


class ReturnNormaliser:
    """Divides rewards by a running std of the discounted return (as in SB3's VecNormalize and
    the BC-regularised GAIL code), per actor; its state goes into checkpoints."""

    def __init__(self, n_actors: int, gamma: float, eps: float = 1e-8):
        self.gamma, self.eps = gamma, eps
        self.returns = np.zeros(n_actors, dtype=np.float64)
        self.count, self.mean, self.var = 1e-4, 0.0, 1.0

    def _update(self, x: np.ndarray):
        batch_mean, batch_var, n = float(x.mean()), float(x.var()), len(x)
        delta, total = batch_mean - self.mean, self.count + n
        self.mean += delta * n / total
        m2 = self.var * self.count + batch_var * n + delta**2 * self.count * n / total
        self.var, self.count = m2 / total, total

    def __call__(self, rewards: np.ndarray, dones: np.ndarray) -> np.ndarray:
        """Normalise (T, N) rewards in time order, updating the statistics."""
        for t in range(rewards.shape[0]):
            self.returns = self.returns * self.gamma + rewards[t]
            self._update(self.returns)
            self.returns[dones[t]] = 0.0
        return (rewards / np.sqrt(self.var + self.eps)).astype(np.float32)

    def state_dict(self) -> dict:
        return {"returns": self.returns.copy(), "count": self.count, "mean": self.mean, "var": self.var}

    def load_state_dict(self, state: dict):
        self.returns = np.array(state["returns"], dtype=np.float64)
        self.count, self.mean, self.var = state["count"], state["mean"], state["var"]

"""The training loop of PPO, GAIL and BC-GAIL, read top to bottom.

    actors (N task processes, or N worlds on MuJoCo Warp; training mode) -> rollout (T x N) -> [GAIL: the critic's estimate
    on the new rollout -> critic epochs over rollout + expert minibatches -> rewards from D] ->
    return normalisation -> GAE -> PPO epochs [BC-GAIL: + alpha * BC loss on an expert
    minibatch] -> new weights -> actors.
    Every `eval_every` updates: one deterministic episode (and one stochastic, with
    `eval_stochastic`) from the route start on a separate evaluator process -> log.jsonl, curve.png, train.rrd, best.pt.
    With `overlap`, the next rollout is collected in a thread while this one's update runs, by the
    policy as it was before the update (one update of lag); last.pt then holds where that rollout
    started and those weights, and a resumed run collects it again. Torch's threads: one for the
    policy's inference, every core for the update (agents/threads.py).

The learner owns all randomness under one seed: torch (weights, action sampling, the gradient
penalty's mixes, the critic's dropout masks from torch's global generator, which checkpoints carry
too) and numpy (minibatches, expert batches); actor k's task is seeded with
seed * 1000 + k. After every update it writes last.pt atomically: weights, optimisers, critic,
normaliser, rng states, counters, the log and every actor's episode snapshot, so a run killed at
any point and started again with the same command continues exactly where last.pt was written.

log.jsonl, one JSON object per update:
    update, interactions (cumulative env steps), wall_time (s since the run began, resumed runs
    included), train_score (mean paper score of the stochastic training episodes that ended in
    this rollout, or null), train_episodes, eval_score / eval_route_completion /
    eval_driving_score / eval_status (deterministic evaluation from the route start, when run,
    else null), eval_stochastic_score (one episode of the stochastic policy from the route start,
    with eval_stochastic), policy_loss, value_loss, bc_loss, alpha (BC-GAIL), policy_std_steer /
    policy_std_throttle (the policy's std after this update: fixed, or learned), critic_loss, wasserstein,
    gradient_penalty, consistency_term, d_expert / d_policy (mean critic output on expert and policy
    samples, over the critic's steps), critic_steps (critic minibatch steps this update),
    w_estimate and critic_accuracy (the critic before this update's steps, on this rollout, which it
    has not trained on, against as many expert samples: the bounded Wasserstein estimate
    E_expert[b(D)] - E_policy[b(D)] and P(D_expert > D_policy)), reward_raw_mean / reward_raw_std
    (the critic's reward on the rollout before normalisation; for PPO the task's), reward_mean (the
    reward PPO saw, after normalisation), start_hist (training episodes that ended in this rollout by
    where they started: counts in 10 equal bins of the route, its start in the first), progress_hist (the
    rollout's samples by where they lie, in the same bins; steps of episodes still running at its end are not
    counted), stalled (with --stall-time: the training episodes that ended standing still, taken as terminal),
    interactions_per_s (this update, the
    whole loop) and its split: env_s, inference_s (of which policy_s in the policy's own sampling steps),
    update_s, eval_s, other_s (seconds), collect_wait_s (the
    loop's wait for its rollout: env and inference, or with --overlap what was left of collecting it beside the
    update before, whose env_s and inference_s it then reports);
    actor_restarts: the actors restarted during this update (Ray backend), each {actor, update,
    command, episode_step, cause, pid, new_pid}; a restarted actor's whole rollout segment was
    collected again from the segment's start, its half segment unused (agents/rollout.collect).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import copy
import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from mjdrive.utils import atomic
from mjdrive.actors.local import ActorFailure, ActorGroup, Actors, ActorSpec
from mjdrive.agents.augment import shift_images
from mjdrive.agents.bcgail import BCGAILConfig, alpha_at
from mjdrive.agents.checkpoint import load_checkpoint, save_checkpoint, settings_difference, write_log
from mjdrive.agents.device import resolve_device
from mjdrive.agents.critic import Critic
from mjdrive.agents.gail import CAMERA_FREE_CRITIC_INPUTS, GAILConfig, critic_epochs_at
from mjdrive.agents.networks import PolicyNetwork, to_tensors
from mjdrive.agents.ppo import (LOG_STD_UNBOUNDED, PPOConfig, frozen_tail_note, log_std_bound, lr_at,
                                normalise_advantages, ppo_loss)
from mjdrive.agents.progress import expert_progress, matched_expert_weights, progress_histogram, rollout_progress
from mjdrive.agents.rollout import ReturnNormaliser, collect, collect_batched, end_as_terminal, gae, stack_obs
from mjdrive.agents.threads import inference_threads, torch_threads, update_threads
from mjdrive.rules.infractions import AGENT_BLOCKED, InfractionConfig, failed_status
from mjdrive.utils.errors import MjdriveError, UsageError

# What may differ between a run and its resumption: the budget, and where the learner runs.
# Where the actors run may change too between local and ray (the same seeds give the same rollouts on
# both); not to or from warp, whose physics and snapshots are its own.
# So may the paths of the run and of its dataset, so that a run moved to another folder or machine
# resumes there: the dataset's content is checked by its fingerprint instead.
RESUMABLE_CHANGES = ("interactions", "device", "backend", "ray_address", "actor_cpus", "actor_gpus", "warp_device", "out",
                     "dataset", "readout",  # readout: what evaluations drive, not how the policy learns
                     "threads", "inference_threads", "stop_score")  # where it runs (float sums may differ in their last bits)
# settings added after checkpoints were written, with the value under which those trained
ADDED_SINCE = {"log_std_max": LOG_STD_UNBOUNDED, "critic_input": "cameras", "threads": 0, "inference_threads": 0,
               "overlap": False, "log_std_anneal": 0, "log_std_max_final": LOG_STD_UNBOUNDED, "lr_anneal": 0,
               "warp_device": "", "stop_score": 0.0, "recipe": "paper",
               "critic_precision": "float32", "measurement_embed": 0, "augment_shift": 0,
               "critic_expert_sampling": "uniform", "stall_time": 0.0, "stall_speed": 0.5,
               "route_start_share": 0.0}
STALLED = (failed_status(AGENT_BLOCKED),)  # the training episodes that --stall-time ends as terminal
NAMES = {"ppo": "PPO", "gail": "GAIL", "bcgail": "BC-GAIL"}


class TrainingDiverged(MjdriveError, RuntimeError):
    """A loss became non-finite; last.pt still holds the last good update."""


# -- inputs ------------------------------------------------------------------------------------
def camera_dict(config: PPOConfig) -> dict | None:
    from mjdrive.sim.sensors import CameraConfig

    size = config.camera_size
    return None if size is None else CameraConfig(width=size[0], height=size[1]).to_dict()


class ExpertData:
    """Expert (observation, action) samples for the critic and the BC loss: the whole file in
    memory when it fits in `memory_limit` bytes, else read from disk batch by batch. Actions are
    "labels" (the expert's clean action, for BC) or "executed" (what drove the car during recording,
    noise included: what the critic compares with the policy's sampled actions). `camera` None: no
    image is read (a camera-free critic without a BC term), and the file need store none."""

    def __init__(self, path: str, camera: dict | None, memory_limit: float = 4e9, need_executed: bool = False,
                 need_privileged: bool = False, need_progress: bool = False):
        from mjdrive.data.dataset import DemoDataset

        self.ds = DemoDataset(path)
        have = self.ds.camera_config
        if camera is not None:
            if have is None or _as_json(have) != _as_json(camera):
                stored = "stores no cameras" if have is None else f"has cameras {have['width']}x{have['height']}"
                raise UsageError(f"{path} {stored}, the policy reads {camera['width']}x{camera['height']}: "
                                 f"record the dataset with --width {camera['width']} --height {camera['height']} "
                                 f"or pick the matching --preset")
        if need_privileged and "privileged" not in self.ds.keys():
            raise UsageError(f"{path} stores no privileged state (recorded by an older mjdrive), which the state critic "
                             "reads: record it again with `mjdrive record`, or train with --critic-input cameras or measurements")
        self.keys = [k for k in self.ds.keys() if (camera is not None or k != "cameras")
                     and (need_privileged or k != "privileged")]
        self.n = self.ds.n_samples
        self.fingerprint = getattr(self.ds, "fingerprint", None) or str(Path(path).resolve())
        # decoded bytes, not the stored shape: a JPEG-coded file stores one entry per 8 samples
        per_sample = self.ds.sample_nbytes(self.keys)
        if need_executed and "executed_actions" not in self.ds.f:
            raise UsageError(f"{path} stores no executed actions (recorded by an older mjdrive): record it again, "
                             "or compare the critic with the labels (--critic-actions labels)")
        self.progress = None  # (N,) dense points crossed by each sample's step (agents/progress.py)
        if need_progress:
            if "rewards" not in self.ds.f:
                raise UsageError(f"{path} stores no rewards, from which --critic-expert-sampling matched reads where "
                                 "each sample lies on the route: record it again, or sample uniformly")
            f = self.ds.f
            self.progress = expert_progress(f["rewards"][:], f["episodes/start"][:], f["episodes/length"][:])
        self.memory = None
        if per_sample * self.n <= memory_limit:
            obs, labels = self.ds.get(np.arange(self.n), keys=self.keys)
            executed = self.ds.get(np.arange(self.n), "executed_actions", keys=())[1] if need_executed else None
            self.memory = (obs, {"labels": labels, "executed": executed})

    def take(self, idx: np.ndarray, actions: str = "labels") -> tuple[dict, np.ndarray]:
        """Samples at sorted indices, with the labels or the executed actions."""
        if self.memory is not None:
            obs, acts = self.memory
            return {k: v[idx] for k, v in obs.items()}, acts[actions][idx]
        return self.ds.get(idx, "actions" if actions == "labels" else "executed_actions", keys=self.keys)

    def sample(self, n: int, rng: np.random.Generator, actions: str = "labels") -> tuple[dict, np.ndarray]:
        return self.take(np.sort(rng.integers(0, self.n, size=n)), actions)


def _as_json(value):
    """Configs as they come back from a file (tuples as lists), for comparing."""
    return json.loads(json.dumps(value))


def actor_specs(config: PPOConfig) -> tuple[list[ActorSpec], ActorSpec]:
    size = config.camera_size
    cams = dict(cameras=size is not None, camera_size=size)
    restarts = dict(restart_back_off=config.restart_back_off, restart_after_completion=config.restart_after_completion)
    if privileged_critic(config):  # the state critic reads it on the rollouts; the evaluator's policy does not
        restarts["privileged"] = True
    if config.route_start_share:
        restarts["route_start_share"] = config.route_start_share
    if config.stall_time:
        restarts["infraction_config"] = InfractionConfig(blocked_speed=config.stall_speed,
                                                         blocked_time=config.stall_time)
    train = [ActorSpec(config.task, config.seed * 1000 + k, dict(cams, mode="training", protocol="paper", **restarts))
             for k in range(config.actors)]
    kw = dict(cams, mode="evaluation", protocol=config.eval_protocol)
    if config.task == "random_route":
        kw["split"] = "eval"
    return train, ActorSpec(config.task, config.seed * 1000 + 999, kw)


def make_actors(config: PPOConfig, specs: list[ActorSpec]) -> ActorGroup:
    """The training actors on the chosen backend: the only place that tells the two apart. Ray
    is imported only for --backend ray. The evaluator stays a local process beside the learner
    on either backend: one actor, run between updates."""
    if config.backend == "warp":
        from mjdrive.actors.warp import WarpActors

        return WarpActors(specs, device=config.warp_device or None)
    if config.backend == "ray":
        from mjdrive.actors.ray import RayActors

        return RayActors(specs, timeout=config.actor_timeout, address=config.ray_address,
                         num_cpus=config.actor_cpus, num_gpus=config.actor_gpus)
    return Actors(specs, timeout=config.actor_timeout)


def make_policy(config: PPOConfig, height, width) -> PolicyNetwork:
    policy = PolicyNetwork(height, width, config.hidden, config.log_std, learn_log_std=config.learn_log_std,
                           value_head=config.value_head, target_encoding=config.target_encoding,
                           readout=config.readout, measurement_embed=config.measurement_embed)
    policy.bound_log_std(config.log_std_max)
    return policy


def privileged_critic(config: PPOConfig) -> bool:
    """Whether the run's critic reads the privileged state (--critic-input state)."""
    return getattr(config, "critic_input", "cameras") == "state"


def camera_free_critic(config: PPOConfig) -> bool:
    """Whether the run's critic reads no camera (--critic-input state or measurements)."""
    return getattr(config, "critic_input", "cameras") in CAMERA_FREE_CRITIC_INPUTS


def make_critic(config: GAILConfig, height, width, device="cpu") -> Critic:
    if camera_free_critic(config):
        height = width = None  # no camera: the measurements (and for a state critic the privileged state)
    return Critic(height, width, config.critic_hidden, config.critic_lr, config.critic_betas, config.gp_weight,
                  config.reward, device, eps=config.critic_eps, bound=config.critic_bound,
                  dropout=config.critic_dropout, ct_weight=config.critic_ct_weight,
                  max_grad_norm=config.critic_max_grad_norm, target_encoding=config.target_encoding,
                  privileged=privileged_critic(config), precision=config.critic_precision)


def init_policy(policy: PolicyNetwork, state: dict) -> list[str]:
    """Start `policy` from another policy's weights (e.g. BC's). Parts the two share are copied; a
    shared head's mean rows go to a policy with a separate value head, whose value layers then start
    fresh; a learned log-std starts from this run's --log-std. Returns what was not copied."""
    own = policy.state_dict()
    take = {}
    for k, v in state.items():
        if k not in own or (k == "log_std" and isinstance(policy.log_std, torch.nn.Parameter)):
            continue
        if own[k].shape == v.shape:
            take[k] = v
        elif k.startswith("fc.2.") and policy.separate_value and v.shape[0] == 3:
            take[k] = v[:2]  # steer and throttle; the shared head's value row is dropped
        else:
            raise UsageError(f"the checkpoint's {k} has shape {tuple(v.shape)}, this policy's {tuple(own[k].shape)}: "
                             "pick the matching --hidden and --measurement-embed")
    policy.load_state_dict(take, strict=False)
    return sorted(k for k in own if k not in take)


# -- one PPO update ------------------------------------------------------------------------------
def augmented(obs: dict, config: PPOConfig, rng: np.random.Generator) -> dict:
    """A minibatch's observations with --augment-shift applied to its images (none: as they are)."""
    if not config.augment_shift or "cameras" not in obs:
        return obs
    return {**obs, "cameras": shift_images(obs["cameras"], config.augment_shift, rng)}


def ppo_update(policy, optimizer, rollout, advantages, returns, config, rng, expert=None, alpha=0.0,
               bound: float | None = None) -> dict:
    """`epochs` passes over the rollout in minibatches; with `expert`, each minibatch's policy
    loss is alpha * BC + (1 - alpha) * clipped surrogate (BC-GAIL). A learned log-std is projected
    onto (-inf, bound] after every step (default: --log-std-max)."""
    bound = config.log_std_max if bound is None else bound
    n = rollout.n_steps
    flat = lambda a: a.reshape(n)  # noqa: E731
    per_rollout = config.advantage_norm == "rollout"
    if per_rollout:
        advantages = normalise_advantages(advantages)
    old_lp, adv, ret, old_v = (torch.from_numpy(np.ascontiguousarray(flat(x), dtype=np.float32))
                               for x in (rollout.log_probs, advantages, returns, rollout.values))
    actions = torch.from_numpy(rollout.actions.reshape(n, -1))
    device = config.device
    stats = {"policy_loss": [], "value_loss": [], "bc_loss": []}
    policy.train()
    for _ in range(config.epochs):
        order = rng.permutation(n)
        for start in range(0, n, config.minibatch_size):
            idx = np.sort(order[start:start + config.minibatch_size])
            obs = to_tensors(augmented(rollout.flat_obs(idx), config, rng), device)
            log_prob, value = policy.log_prob_and_value(obs, actions[idx].to(device))
            surrogate, value_loss = ppo_loss(log_prob, old_lp[idx].to(device), adv[idx].to(device), value,
                                             ret[idx].to(device), config.clip, config.value_coef,
                                             old_v[idx].to(device), config.value_clip, normalise=not per_rollout)
            policy_loss = surrogate
            if expert is not None:
                e_obs, e_act = expert.sample(config.bc_batch, rng)
                bc = -policy.log_prob(to_tensors(augmented(e_obs, config, rng), device),
                                      torch.from_numpy(e_act).to(device)).mean()
                policy_loss = alpha * bc + (1 - alpha) * surrogate
                stats["bc_loss"].append(bc.item())
            loss = policy_loss + value_loss
            if not torch.isfinite(loss):
                raise TrainingDiverged(f"the PPO loss became {loss.item()} (policy {surrogate.item()}, value "
                                       f"{value_loss.item()}); lower --lr, or resume from last.pt")
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), config.max_grad_norm)
            optimizer.step()
            policy.bound_log_std(bound)
            stats["policy_loss"].append(surrogate.item())
            stats["value_loss"].append(value_loss.item())
    return {k: (float(np.mean(v)) if v else None) for k, v in stats.items()}


def critic_batches(config: GAILConfig, update: int, n_policy: int, n_expert: int, rng, expert_p=None) -> list:
    """(policy indices, expert indices) of every critic step in update `update` (0-based).

    The authors' schedule: `critic_epochs_at(update)` epochs, each a shuffled pass over the rollout
    in minibatches of `critic_batch` zipped with a shuffled pass over the expert samples, so an
    epoch has min(n_policy, n_expert) // critic_batch steps (incomplete minibatches dropped). With
    `critic_updates` > 0 instead: that many steps on random batches (the first version here). With `expert_p`
    (--critic-expert-sampling matched), each epoch's expert samples are n_expert draws with those probabilities."""
    b = config.critic_batch
    if config.critic_updates:
        size = min(b, n_policy)
        return [(np.sort(rng.choice(n_policy, size=size, replace=False)), np.sort(rng.integers(0, n_expert, size)))
                for _ in range(config.critic_updates)]
    steps = []
    for _ in range(critic_epochs_at(config, update)):
        p = rng.permutation(n_policy)
        e = rng.permutation(n_expert) if expert_p is None else rng.choice(n_expert, size=n_expert, p=expert_p)
        steps += [(np.sort(p[i:i + b]), np.sort(e[i:i + b])) for i in range(0, min(n_policy, n_expert) - b + 1, b)]
    return steps


def critic_update(critic, rollout, expert, config, rng, generator, update: int, progress=None) -> dict:
    """The critic's steps of this update; returns their mean losses and outputs. `progress`: the rollout's
    rollout_progress, if the caller has it, which --critic-expert-sampling matched reads."""
    stats = []
    actions = rollout.actions.reshape(rollout.n_steps, -1)
    expert_p = None
    if config.critic_expert_sampling == "matched":
        if progress is None:
            progress = rollout_progress(rollout.env_rewards, rollout.dones, rollout.episodes)
        expert_p = matched_expert_weights(expert.progress, progress, route_points(rollout))
    for p_idx, e_idx in critic_batches(config, update, rollout.n_steps, expert.n, rng, expert_p):
        e_obs, e_act = expert.take(e_idx, config.critic_actions)
        s = critic.update(rollout.flat_obs(p_idx), actions[p_idx], e_obs, e_act, generator)
        if not math.isfinite(s["critic_loss"]):
            raise TrainingDiverged(f"the critic loss became {s['critic_loss']}; lower --critic-lr, or resume "
                                   "from last.pt")
        stats.append(s)
    out = {k: float(np.mean([s[k] for s in stats])) for k in stats[0]} if stats else {}
    return {**out, "critic_steps": len(stats)}


def critic_estimate(critic, rollout, expert, config, update: int) -> dict:
    """The critic as it is, on the new rollout (unseen) against as many expert samples. Its expert
    samples come from a stream of their own, so that measuring changes nothing in training."""
    rng = np.random.default_rng([config.seed, update, 7919])
    e_obs, e_act = expert.sample(min(rollout.n_steps, expert.n), rng, config.critic_actions)
    return critic.estimate(rollout.flat_obs(slice(None)), rollout.actions.reshape(rollout.n_steps, -1), e_obs, e_act)


def route_points(rollout) -> int:
    """The route's dense points, from the rollout's ended episodes (0 if none ended)."""
    return max((e["paper_score_max"] + e["start_index"] for e in rollout.episodes), default=0)


def start_histogram(episodes: list[dict], bins: int = 10) -> list[int]:
    """Training episodes by where on the route they started: counts in `bins` equal parts."""
    counts = [0] * bins
    for e in episodes:
        n_dense = e["paper_score_max"] + e["start_index"]
        counts[min(bins - 1, int(bins * e["start_index"] / max(1, n_dense)))] += 1
    return counts


def critic_rewards(critic, rollout) -> np.ndarray:
    """The critic's reward for every (s, a) of a rollout, as (T, N)."""
    flat = critic.rewards(rollout.flat_obs(slice(None)), rollout.actions.reshape(rollout.n_steps, -1))
    return flat.reshape(rollout.dones.shape)


@torch.no_grad()
def evaluation_episode(evaluator: Actors, policy, device, generator=None) -> dict:
    """One episode from the route start: of the deterministic policy (the Gaussian's mean), or
    of the stochastic one when a torch generator is given to sample with."""
    policy.eval()
    obs = evaluator.reset()
    while True:
        action = policy.act(to_tensors(stack_obs(obs), device), generator is not None, generator)
        r = evaluator.step(action.cpu().numpy())[0]
        if r.episode is not None:
            return r.episode
        obs = [r.observation]


def behaviour_policy(policy: PolicyNetwork, weights: dict | None = None) -> PolicyNetwork:
    """A frozen copy of `policy`, with `weights` where given (the policy of an update before, which
    --overlap collects with)."""
    frozen = copy.deepcopy(policy)
    if weights is not None:
        frozen.load_state_dict(weights)
    return frozen.eval().requires_grad_(False)


def policy_std(policy) -> dict:
    """The policy's std per action (fixed, or where a learned one stands), for log.jsonl."""
    steer, throttle = map(float, policy.log_std.detach().exp())
    return {"policy_std_steer": steer, "policy_std_throttle": throttle}


# -- checkpoints -----------------------------------------------------------------------------------
def _config_dict(config) -> dict:
    return {"algorithm": config.algorithm, **dataclasses.asdict(config)}


def _check_resume(ck: dict, config, fingerprint) -> None:
    now = _config_dict(config)
    saved = {**ADDED_SINCE, **ck["config"]}
    diff = settings_difference(saved, now, [k for k in now if k not in RESUMABLE_CHANGES])
    if (saved.get("backend") == "warp") != (config.backend == "warp"):  # other physics, another snapshot format
        diff += settings_difference(saved, now, ["backend"])
    if diff:
        named = "; ".join(diff)
        raise UsageError(f"{config.out}/last.pt was trained with other settings ({named}); resume with the "
                         f"same settings, or train into another --out")
    if ck.get("dataset_fingerprint") != fingerprint:
        raise UsageError(f"{config.dataset} is not the dataset {config.out}/last.pt was trained on (its content "
                         "differs); use the original file or another --out")


# -- the run -------------------------------------------------------------------------------------
def train(config: PPOConfig, progress: bool = True) -> dict:
    """Train; resumes from out/last.pt when it exists. Returns a summary. The run's folder is held
    while it trains: a second process training into it is refused."""
    with contextlib.ExitStack() as held:
        return _train(config.resolved(), progress, held)


def _train(config: PPOConfig, progress: bool, held: contextlib.ExitStack) -> dict:
    from mjdrive.agents.report import plot_curve, write_training_rrd

    device = resolve_device(config.device)
    gail = isinstance(config, GAILConfig)
    bcgail = isinstance(config, BCGAILConfig)
    camera = camera_dict(config)
    height, width = (camera["height"], camera["width"]) if camera else (None, None)
    # GAIL's camera-free critic is the expert's only reader without BC-GAIL's BC term: then no image of it is read
    expert_camera = camera if bcgail or not camera_free_critic(config) else None
    expert = ExpertData(config.dataset, expert_camera, need_executed=gail and config.critic_actions == "executed",
                        need_privileged=privileged_critic(config),
                        need_progress=gail and config.critic_expert_sampling == "matched") if gail else None
    out = held.enter_context(atomic.exclusive(atomic.check_output_dir(config.out), "training run"))
    print(f"{config.algorithm} config: {json.dumps(_config_dict(config))}", flush=True)
    if note := frozen_tail_note(config):
        print(note, flush=True)

    # networks, optimisers, normaliser, randomness
    torch.manual_seed(config.seed)
    policy = make_policy(config, height, width).to(device)
    optimizer = torch.optim.Adam(policy.parameters(), lr=config.lr, eps=config.adam_eps, betas=config.adam_betas)
    critic = make_critic(config, height, width, device) if gail else None
    normaliser = ReturnNormaliser(config.actors, config.gamma)
    rng = np.random.default_rng(config.seed)
    generator = torch.Generator().manual_seed(config.seed)  # action sampling (and the critic's mixes)
    # with --overlap the rollout is sampled in a thread beside the critic's steps: each its own stream
    critic_generator = torch.Generator().manual_seed(config.seed + 1) if config.overlap else generator
    updates, interactions, wall, best, log, evals, actor_states = 0, 0, 0.0, -math.inf, [], [], None
    next_behaviour = None  # --overlap: the weights the next rollout is collected with (one update behind)

    last = out / "last.pt"
    if last.exists():
        ck = load_checkpoint(last, device)
        _check_resume(ck, config, expert.fingerprint if expert else None)
        policy.load_state_dict(ck["policy"])
        optimizer.load_state_dict(ck["optimizer"])
        if critic is not None:
            critic.load_state_dict(ck["critic"])
        normaliser.load_state_dict(ck["normaliser"])
        rng.bit_generator.state = ck["numpy_rng"]
        generator.set_state(ck["torch_rng"])
        if config.overlap:
            critic_generator.set_state(ck["critic_torch_rng"])
            next_behaviour = ck["next_behaviour"]
        if ck.get("torch_global_rng") is not None:
            torch.set_rng_state(ck["torch_global_rng"])
        updates, interactions, wall, best = ck["updates"], ck["interactions"], ck["wall_time"], ck["best_eval"]
        log, evals, actor_states = ck["log"], ck["evals"], ck["actors"]
        print(f"resuming from {last} at update {updates} ({interactions} interactions)", flush=True)
    elif config.init:
        init = load_checkpoint(config.init, device)
        if _as_json(init.get("camera")) != _as_json(camera):
            raise UsageError(f"{config.init} reads cameras {init.get('camera')}, this run {camera}: pick the "
                             "matching --preset")
        encoding = init["config"].get("target_encoding", "linear")
        if encoding != config.target_encoding:
            raise UsageError(f"{config.init} reads the target with the {encoding} encoding, this run with "
                             f"{config.target_encoding}: add --target-encoding {encoding}")
        # checked by name: at width 9 the module's output has the raw measurements' shape, and the copy would not fail
        embed = int(init["config"].get("measurement_embed", 0))
        if embed != config.measurement_embed:
            raise UsageError(f"{config.init} was trained with --measurement-embed {embed}, this run with "
                             f"{config.measurement_embed}: add --measurement-embed {embed}")
        fresh = init_policy(policy, init["policy"])
        print(f"initialised the policy from {config.init}" + (f" (new: {', '.join(fresh)})" if fresh else ""),
              flush=True)
    write_log(out / "log.jsonl", log)  # the log agrees with the checkpoint, whatever happened after it

    def payload(best_only=False) -> dict:
        data = {"kind": config.algorithm, "config": _config_dict(config), "camera": camera, "task": config.task,
                "observation_spec": {**({"cameras": [3, height, width, 3]} if camera else {}), "speed": [1],
                                     "target": [2], "command": [6]},
                "policy": policy.state_dict(), "updates": updates, "interactions": interactions,
                "best_eval": best, "eval": evals[-1] if evals else None}
        if best_only:
            return data
        return {**data, "optimizer": optimizer.state_dict(), "critic": critic.state_dict() if critic else None,
                "normaliser": normaliser.state_dict(), "numpy_rng": rng.bit_generator.state,
                "torch_rng": sampling_state if config.overlap else generator.get_state(),
                "torch_global_rng": torch.get_rng_state(), "wall_time": wall, "log": log, "evals": evals,
                "actors": actor_states, "dataset_fingerprint": expert.fingerprint if expert else None,
                **({"critic_torch_rng": critic_generator.get_state(), "next_behaviour": next_behaviour}
                   if config.overlap else {})}

    train_specs, eval_spec = actor_specs(config)
    title = (f"{NAMES[config.algorithm]} on {config.task} ({config.preset} preset, {config.actors} actors, "
             f"seed {config.seed})")
    steps_per_actor = config.timesteps_per_update // config.actors
    bar = tqdm(total=config.interactions, initial=min(interactions, config.interactions), unit="step",
               desc=f"train {config.algorithm} {config.task}", disable=not progress, smoothing=0.3)
    t_start = time.perf_counter() - wall
    saved = updates  # the update last.pt holds (named if an actor fails)
    n_update_threads, n_inference_threads = update_threads(config), inference_threads(config)
    sampling_state = generator.get_state()  # --overlap: the sampling stream where the next rollout starts

    def gather(behaviour, start_obs):
        with torch_threads(n_inference_threads):
            how = collect_batched if getattr(actors, "batched", False) else collect
            return how(actors, behaviour, start_obs, steps_per_actor, generator, device, bar.update)

    try:
        with make_actors(config, train_specs) as actors, \
                Actors([eval_spec], timeout=config.actor_timeout) as evaluator, \
                concurrent.futures.ThreadPoolExecutor(1, "mjdrive-collect") as background:
            obs = actors.set_state(actor_states) if actor_states else actors.reset()
            if actor_states is None:
                actor_states = actors.get_state()
                wall = time.perf_counter() - t_start
                save_checkpoint(last, payload())  # a failure before the first update resumes from here
            pending = None  # --overlap: the next rollout, being collected
            held.enter_context(torch_threads(n_update_threads))  # the main thread's, set back when the run ends
            while interactions < config.interactions and not _reached(config, evals):
                t0 = time.perf_counter()
                if pending is not None:
                    rollout, obs = pending.result()
                    pending = None
                else:  # a resumed --overlap run collects its next rollout with the policy it was due to
                    rollout, obs = gather(policy if next_behaviour is None else behaviour_policy(policy, next_behaviour),
                                          obs)
                if config.overlap:
                    # the next rollout starts here and drives the policy as it is before this update; last.pt
                    # holds where it starts, so a resume collects it again exactly (this one is not stored)
                    actor_states, sampling_state = actors.get_state(), generator.get_state()
                    restarts = actors.pop_restarts()  # before the next rollout starts using the actors
                    behaviour = behaviour_policy(policy)  # its weights stay as they are: last.pt stores them
                    next_behaviour = behaviour.state_dict()
                    if interactions + rollout.n_steps < config.interactions:
                        pending = background.submit(gather, behaviour, obs)
                t1 = time.perf_counter()
                entry = {}
                if config.stall_time:
                    entry["stalled"] = end_as_terminal(rollout, STALLED)
                progress = rollout_progress(rollout.env_rewards, rollout.dones, rollout.episodes)
                if gail:  # the critic learns first; its rewards then drive PPO
                    entry.update(critic_estimate(critic, rollout, expert, config, updates))
                    entry.update(critic_update(critic, rollout, expert, config, rng, critic_generator, updates,
                                               progress))
                    rewards = critic_rewards(critic, rollout)
                else:
                    rewards = rollout.env_rewards
                entry.update(reward_raw_mean=float(rewards.mean()), reward_raw_std=float(rewards.std()))
                if config.normalize_reward:
                    rewards = normaliser(rewards, rollout.dones)
                advantages, returns = gae(rewards, rollout.values, rollout.dones, rollout.trunc_values,
                                          rollout.last_values, config.gamma, config.gae_lambda)
                alpha = alpha_at(config, updates) if bcgail else None
                lr, bound = lr_at(config, interactions), log_std_bound(config, interactions + rollout.n_steps)
                for group in optimizer.param_groups:
                    group["lr"] = lr
                entry.update(lr=lr, log_std_bound=bound)
                entry.update(ppo_update(policy, optimizer, rollout, advantages, returns, config, rng,
                                        expert if bcgail else None, alpha or 0.0, bound))
                updates += 1
                interactions += rollout.n_steps
                t2 = time.perf_counter()

                evaluation = stochastic = None
                if config.eval_every and updates % config.eval_every == 0:
                    with torch_threads(n_inference_threads):
                        evaluation = evaluation_episode(evaluator, policy, device)
                        evals.append(_eval_entry(evaluation, updates, interactions))
                        if config.eval_stochastic:  # its own stream, seeded per update: training's is untouched
                            sampler = torch.Generator(device=device).manual_seed(config.seed * 1_000_003 + updates)
                            stochastic = evaluation_episode(evaluator, policy, device, sampler)
                t3 = time.perf_counter()
                scores = [e["paper_score"] for e in rollout.episodes]
                entry = {"update": updates, "interactions": interactions, "wall_time": None,
                         "train_score": float(np.mean(scores)) if scores else None, "train_episodes": len(scores),
                         "eval_score": evaluation["paper_score"] if evaluation else None,
                         "eval_route_completion": evaluation["route_completion"] if evaluation else None,
                         "eval_driving_score": evaluation["driving_score"] if evaluation else None,
                         "eval_status": evaluation["status"] if evaluation else None,
                         "eval_stochastic_score": stochastic["paper_score"] if stochastic else None,
                         "alpha": alpha, **policy_std(policy),
                         "reward_mean": float(rewards.mean()), **entry,
                         "start_hist": start_histogram(rollout.episodes),
                         "progress_hist": progress_histogram(progress, route_points(rollout)),
                         "env_s": rollout.env_time, "inference_s": rollout.inference_time,
                         "policy_s": rollout.policy_time, "update_s": t2 - t1,
                         "eval_s": t3 - t2}
                if evaluation and evaluation["paper_score"] > best:
                    best = evaluation["paper_score"]
                    save_checkpoint(out / "best.pt", payload(best_only=True))
                if not config.overlap:  # (with --overlap it was taken where the next rollout started)
                    actor_states = actors.get_state()
                # this update's restarts: those in its rollout (their columns re-collected) and one in
                # the snapshot just taken (re-collected in the next rollout); with --overlap, those of
                # the next rollout are counted with it
                entry["actor_restarts"] = [{**r, "update": updates} for r in
                                           (restarts if config.overlap else actors.pop_restarts())]
                if evaluation:
                    plot_curve(log + [entry], out / "curve.png", title, evals[-1]["paper_score_max"])
                    write_training_rrd(out / "train.rrd", config.task, evals)
                t4 = time.perf_counter()
                entry["collect_wait_s"] = t1 - t0  # with --overlap, what the collection beside the last update left
                entry["other_s"] = (t4 - t3) if config.overlap else \
                    (t4 - t0) - (rollout.env_time + rollout.inference_time) - (t2 - t1) - (t3 - t2)
                entry["interactions_per_s"] = rollout.n_steps / (t4 - t0)
                wall = t4 - t_start
                entry["wall_time"] = wall
                log.append(_finite(entry))
                save_checkpoint(last, payload())
                saved = updates
                _append_log(out / "log.jsonl", log[-1])
                bar.n = min(interactions, config.interactions)  # exact again after any re-collection
                last_eval = evals[-1]["paper_score"] if evals else None
                bar.set_postfix(eval="-" if last_eval is None else f"{last_eval}/{evals[-1]['paper_score_max']}",
                                train=f"{entry['train_score']:.1f}" if scores else "-",
                                ips=f"{entry['interactions_per_s']:.0f}")
    except ActorFailure as exc:
        raise ActorFailure(exc.actor_id, exc.what, exc.state,
                           f"{exc.detail}\nthe run stopped; {last} (update {saved}) resumes it with the same "
                           "command").with_traceback(exc.__traceback__) from None
    finally:
        bar.close()
    if log:
        plot_curve(log, out / "curve.png", title, evals[-1]["paper_score_max"] if evals else None)
    return {"updates": updates, "interactions": interactions, "best_eval": best, "wall_time": wall,
            "stopped_at_score": _reached(config, evals) and interactions < config.interactions,
            "last": str(last), "best": str(out / "best.pt"), "log": str(out / "log.jsonl"),
            "curve": str(out / "curve.png"), "rrd": str(out / "train.rrd")}


def _reached(config: PPOConfig, evals: list) -> bool:
    """Whether the last deterministic evaluation met --stop-score."""
    return bool(config.stop_score and evals and evals[-1]["paper_score"] >= config.stop_score)


def _eval_entry(evaluation: dict, updates: int, interactions: int) -> dict:
    keep = ("paper_score", "paper_score_max", "route_completion", "driving_score", "status", "trajectory",
            "infractions")
    return {"update": updates, "interactions": interactions, "route": evaluation["route"].name,
            **{k: evaluation[k] for k in keep}}


def _finite(entry: dict) -> dict:
    """Strict JSON: non-finite numbers become null."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in entry.items()}


def _append_log(path: Path, entry: dict):
    try:
        with open(path, "a") as f:
            f.write(atomic.dumps_strict(entry) + "\n")
    except OSError as exc:
        if atomic.is_disk_full(exc):  # last.pt already holds this update; a resume rewrites the log from it
            raise atomic.disk_full(path, kept="last.pt holds this update (a resume rewrites the log from it)") from exc
        raise

"""Training throughput: the whole loop against the sum of its parts, measured in one run.

For each actor count N (and the chosen preset and algorithm), on the same machine:
  env        bare lock-step env steps of N actor processes replaying a rollout's actions (no policy
             in the loop): aggregate steps/s
  inference  one batched policy step over N observations (to tensors, forward, sampling, log-prob,
             as the loop runs it): ms (and a forward pass of a single observation, what each actor
             would pay if it ran the policy itself)
  update     the learner's update on one stored rollout of T steps (critic steps, critic rewards,
             GAE, PPO epochs, BC term): s
  loop       `mjdrive train` itself for a few updates (evaluation off): interactions/s, and the
             policy's inference per step inside it against `inference` alone (target <= 1.5)
  ratio      loop time per interaction / (env + inference + update per interaction); target <= 1.15,
             and below 1 with --overlap (collection beside the update)

`--critic-input cameras state` measures the paper's camera critic and the privileged state critic
(the dataset must hold the privileged state: record it with this mjdrive), `--critic-precision
float32 bfloat16` each critic in both arithmetics (GAILConfig.critic_precision); `--overlap` adds a loop
with --overlap to each row. Threads are the learner's defaults (agents/threads.py) unless
`--threads` / `--inference-threads` are given.

Usage: python benchmarks/train_throughput.py --dataset data/short_fast.h5 [--preset fast|paper|state]
           [--algorithm ppo|gail|bcgail] [--actors 1 2 10] [--critic-input cameras state]
           [--critic-precision float32 bfloat16] [--overlap]
           [--updates 2] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import mjdrive  # noqa: F401  (GL backend first)
import numpy as np
import torch

from mjdrive.actors.local import Actors
from mjdrive.agents.bcgail import BCGAILConfig
from mjdrive.agents.gail import CRITIC_INPUTS, CRITIC_PRECISIONS, GAILConfig
from mjdrive.agents.learner import (ExpertData, actor_specs, camera_dict, critic_rewards, critic_update, make_critic,
                                    make_policy, ppo_update, train)
from mjdrive.agents.networks import to_tensors
from mjdrive.agents.ppo import PPOConfig
from mjdrive.agents.rollout import collect, gae, policy_step, stack_obs
from mjdrive.agents.threads import inference_threads, torch_threads, update_threads

CONFIGS = {"ppo": PPOConfig, "gail": GAILConfig, "bcgail": BCGAILConfig}


def measure(cls, n: int, args, critic_input: str | None, precision: str = "float32") -> dict:
    extra = dict(threads=args.threads, inference_threads=args.inference_threads)
    if critic_input is not None:
        extra.update(critic_input=critic_input, critic_precision=precision)
    config = cls(dataset=args.dataset, preset=args.preset, actors=n, eval_every=0,
                 timesteps_per_update=args.timesteps, out="", **extra).resolved()
    camera = camera_dict(config)
    h, w = (camera["height"], camera["width"]) if camera else (None, None)
    torch.manual_seed(0)
    policy = make_policy(config, h, w)
    specs, _ = actor_specs(config)
    steps = config.timesteps_per_update // n
    with Actors(specs) as actors, torch_threads(inference_threads(config)):
        obs = actors.reset()
        rollout, _ = collect(actors, policy, obs, steps, torch.Generator().manual_seed(0))
        # the bare env replays the policy's own actions, so episodes end (and reset) as often
        # as in training
        actors.reset()
        t0 = time.perf_counter()
        for t in range(steps):
            actors.step(rollout.actions[t])
        env_step = (time.perf_counter() - t0) / steps
        batch = stack_obs(obs)
        with torch.no_grad():
            sampler = torch.Generator().manual_seed(1)
            policy_step(policy, batch, "cpu", sampler)
            t0 = time.perf_counter()
            for _ in range(20):  # what the loop's policy step does: to tensors, forward, sample, log-prob
                policy_step(policy, batch, "cpu", sampler)
            inference = (time.perf_counter() - t0) / 20
            single = to_tensors(obs[0])
            t0 = time.perf_counter()
            for _ in range(20):
                policy(single)
            inference_one = (time.perf_counter() - t0) / 20  # what one actor would pay per step
    optimizer = torch.optim.Adam(policy.parameters(), lr=config.lr, eps=config.adam_eps, betas=config.adam_betas)
    rng = np.random.default_rng(0)
    expert = None
    rewards = rollout.env_rewards
    critic_s = 0.0
    with torch_threads(update_threads(config)):
        t0 = time.perf_counter()
        if isinstance(config, GAILConfig):
            expert = ExpertData(config.dataset, camera, need_executed=config.critic_actions == "executed",
                                need_privileged=config.critic_input == "state")
            t0 = time.perf_counter()
            critic = make_critic(config, h, w)
            # an update after the warm-up: the critic's steady-state cost
            critic_update(critic, rollout, expert, config, rng, None, update=config.critic_warmup_updates)
            rewards = critic_rewards(critic, rollout)
            critic_s = time.perf_counter() - t0
        adv, ret = gae(rewards, rollout.values, rollout.dones, rollout.trunc_values, rollout.last_values, 0.99, 0.95)
        ppo_update(policy, optimizer, rollout, adv, ret, config, rng,
                   expert if isinstance(config, BCGAILConfig) else None, 0.5)
        update = time.perf_counter() - t0
    parts_s = steps * (env_step + inference) + update
    row = {"actors": n, "preset": args.preset, "algorithm": args.algorithm, "critic_input": critic_input,
           "critic_precision": precision if critic_input is not None else None,
           "T": config.timesteps_per_update, "env_steps_per_s": n / env_step, "inference_ms": 1e3 * inference,
           "inference_one_ms": 1e3 * inference_one, "update_s": update, "critic_s": critic_s, "parts_s": parts_s}
    for overlap in (False, True) if args.overlap else (False,):
        loop = run_loop(cls, config, args, extra, overlap)
        key = "overlap_" if overlap else ""
        row.update({f"{key}loop_interactions_per_s": config.timesteps_per_update / loop["s"],
                    f"{key}loop_split_s": loop["split"], f"{key}ratio_loop_to_parts": loop["s"] / parts_s,
                    f"{key}loop_inference_ms": 1e3 * loop["split"]["inference_s"] / steps,
                    f"{key}loop_policy_ms": 1e3 * loop["split"]["policy_s"] / steps})
    row["inference_in_loop_vs_alone"] = row["loop_policy_ms"] / row["inference_ms"]
    return row


def run_loop(cls, config, args, extra: dict, overlap: bool) -> dict:
    """`mjdrive train` for `args.updates` updates; the time per update and its split, averaged
    over the updates after the first (which, with --overlap, has nothing to overlap with). GAIL's
    critic runs its steady-state schedule from the first update (no warm-up), as in the parts."""
    if issubclass(cls, GAILConfig):
        extra = {**extra, "critic_warmup_updates": 0}
    with tempfile.TemporaryDirectory() as out:
        loop_config = cls(dataset=args.dataset, preset=args.preset, actors=config.actors, eval_every=0, out=out,
                          timesteps_per_update=config.timesteps_per_update,
                          interactions=config.timesteps_per_update * args.updates, overlap=overlap, **extra)
        train(loop_config, progress=False)
        log = [json.loads(line) for line in open(f"{out}/log.jsonl")]
    log = log[1:] if len(log) > 1 else log
    return {"s": float(np.mean([config.timesteps_per_update / e["interactions_per_s"] for e in log])),
            "split": {k: float(np.mean([e[k] for e in log]))
                      for k in ("env_s", "inference_s", "policy_s", "update_s", "other_s", "collect_wait_s")}}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="")
    ap.add_argument("--preset", default="fast", choices=("fast", "paper", "state"))
    ap.add_argument("--algorithm", default="gail", choices=tuple(CONFIGS))
    ap.add_argument("--actors", type=int, nargs="+", default=[1, 2, 10])
    ap.add_argument("--timesteps", type=int, default=2400)
    ap.add_argument("--updates", type=int, default=3, help="updates per loop; the first is not averaged")
    ap.add_argument("--critic-input", nargs="+", default=["cameras"], choices=CRITIC_INPUTS)
    ap.add_argument("--critic-precision", nargs="+", default=["float32"], choices=CRITIC_PRECISIONS,
                    help="each critic's arithmetic (float32 bfloat16: both, in one run)")
    ap.add_argument("--overlap", action="store_true", help="also time each loop with --overlap")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--inference-threads", type=int, default=0)
    ap.add_argument("--json")
    args = ap.parse_args()
    rows = []
    critics = [(c, p) for c in args.critic_input for p in args.critic_precision] if args.algorithm != "ppo" \
        else [(None, "float32")]
    for n in args.actors:
        for critic_input, precision in critics:
            r = measure(CONFIGS[args.algorithm], n, args, critic_input, precision)
            rows.append(r)
            s = r["loop_split_s"]
            named = "" if critic_input is None else f", {critic_input} critic" + (
                f" ({precision})" if len(args.critic_precision) > 1 else "")
            print(f"{n:3d} actors{named} | "
                  f"env {r['env_steps_per_s']:7.1f} steps/s | inference {r['inference_ms']:6.2f} ms "
                  f"(batch of 1: {r['inference_one_ms']:.2f} ms; in the loop {r['loop_policy_ms']:.2f} ms, "
                  f"{r['inference_in_loop_vs_alone']:.2f}x, {r['loop_inference_ms']:.2f} ms with its bookkeeping) | update {r['update_s']:6.1f} s "
                  f"(critic {r['critic_s']:.1f} s) | loop {r['loop_interactions_per_s']:6.1f} interactions/s "
                  f"(env {s['env_s']:.1f} s, inference {s['inference_s']:.1f} s, update {s['update_s']:.1f} s, "
                  f"other {s['other_s']:.2f} s) | loop/parts {r['ratio_loop_to_parts']:.3f}", flush=True)
            if args.overlap:
                o = r["overlap_loop_split_s"]
                print(f"{'':13s}--overlap: loop {r['overlap_loop_interactions_per_s']:6.1f} interactions/s "
                      f"(waited {o['collect_wait_s']:.1f} s for its rollout, update {o['update_s']:.1f} s) | "
                      f"loop/parts {r['overlap_ratio_loop_to_parts']:.3f}", flush=True)
    one, two = ([r for r in rows if r["actors"] == k] for k in (1, 2))
    if one and two:
        print(f"bare env steps/s, 2 actors / 1 actor: {two[0]['env_steps_per_s'] / one[0]['env_steps_per_s']:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1, allow_nan=False)


if __name__ == "__main__":
    main()

"""Training throughput: the whole loop against the sum of its parts, measured in one run.

For each actor count N (and the chosen preset and algorithm), on the same machine:
  env        bare lock-step env steps of N actor processes replaying a rollout's actions (no policy
             in the loop): aggregate steps/s
  inference  one batched policy forward pass over N observations: ms (and one of a single
             observation, what each actor would pay if it ran the policy itself)
  update     the learner's update on one stored rollout of T steps (critic steps, critic rewards,
             GAE, PPO epochs, BC term): s
  loop       `mjdrive train` itself for a few updates (evaluation off): interactions/s
  ratio      loop time per interaction / (env + inference + update per interaction); target <= 1.15

Usage: python benchmarks/train_throughput.py --dataset data/short_fast.h5 [--preset fast|paper|state]
           [--algorithm ppo|gail|bcgail] [--actors 1 2 10] [--updates 2] [--json out.json]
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
from mjdrive.agents.gail import GAILConfig
from mjdrive.agents.learner import (ExpertData, actor_specs, camera_dict, critic_rewards, critic_update, make_critic,
                                    make_policy, ppo_update, train)
from mjdrive.agents.networks import to_tensors
from mjdrive.agents.ppo import PPOConfig
from mjdrive.agents.rollout import collect, gae, stack_obs

CONFIGS = {"ppo": PPOConfig, "gail": GAILConfig, "bcgail": BCGAILConfig}


def measure(cls, n: int, args) -> dict:
    config = cls(dataset=args.dataset, preset=args.preset, actors=n, eval_every=0,
                 timesteps_per_update=args.timesteps, out="").resolved()
    camera = camera_dict(config)
    h, w = (camera["height"], camera["width"]) if camera else (None, None)
    torch.manual_seed(0)
    policy = make_policy(config, h, w)
    specs, _ = actor_specs(config)
    steps = config.timesteps_per_update // n
    with Actors(specs) as actors:
        obs = actors.reset()
        rollout, _ = collect(actors, policy, obs, steps, torch.Generator().manual_seed(0))
        # the bare env replays the policy's own actions, so episodes end (and reset) as often
        # as in training
        actors.reset()
        t0 = time.perf_counter()
        for t in range(steps):
            actors.step(rollout.actions[t])
        env_step = (time.perf_counter() - t0) / steps
        batch = to_tensors(stack_obs(obs))
        with torch.no_grad():
            policy(batch)
            t0 = time.perf_counter()
            for _ in range(20):
                policy(batch)
            inference = (time.perf_counter() - t0) / 20
            single = to_tensors(obs[0])
            t0 = time.perf_counter()
            for _ in range(20):
                policy(single)
            inference_one = (time.perf_counter() - t0) / 20  # what one actor would pay per step
    optimizer = torch.optim.Adam(policy.parameters(), lr=config.lr, eps=config.adam_eps, betas=config.adam_betas)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    expert = None
    rewards = rollout.env_rewards
    if isinstance(config, GAILConfig):
        expert = ExpertData(config.dataset, camera, need_executed=config.critic_actions == "executed")
        t0 = time.perf_counter()
        critic = make_critic(config, h, w)
        # an update after the warm-up: the critic's steady-state cost
        critic_update(critic, rollout, expert, config, rng, None, update=config.critic_warmup_updates)
        rewards = critic_rewards(critic, rollout)
    adv, ret = gae(rewards, rollout.values, rollout.dones, rollout.trunc_values, rollout.last_values, 0.99, 0.95)
    ppo_update(policy, optimizer, rollout, adv, ret, config, rng, expert if isinstance(config, BCGAILConfig) else None,
               0.5)
    update = time.perf_counter() - t0

    with tempfile.TemporaryDirectory() as out:
        loop_config = cls(dataset=args.dataset, preset=args.preset, actors=n, eval_every=0, out=out,
                          timesteps_per_update=config.timesteps_per_update,
                          interactions=config.timesteps_per_update * args.updates)
        train(loop_config, progress=False)
        log = [json.loads(line) for line in open(f"{out}/log.jsonl")]
    loop_s = float(np.mean([config.timesteps_per_update / e["interactions_per_s"] for e in log]))
    parts_s = steps * (env_step + inference) + update
    split = {k: float(np.mean([e[k] for e in log])) for k in ("env_s", "inference_s", "update_s", "other_s")}
    return {"actors": n, "preset": args.preset, "algorithm": args.algorithm, "T": config.timesteps_per_update,
            "env_steps_per_s": n / env_step, "inference_ms": 1e3 * inference,
            "inference_one_ms": 1e3 * inference_one, "update_s": update,
            "loop_interactions_per_s": config.timesteps_per_update / loop_s,
            "loop_split_s": split, "ratio_loop_to_parts": loop_s / parts_s}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="")
    ap.add_argument("--preset", default="fast", choices=("fast", "paper", "state"))
    ap.add_argument("--algorithm", default="gail", choices=tuple(CONFIGS))
    ap.add_argument("--actors", type=int, nargs="+", default=[1, 2, 10])
    ap.add_argument("--timesteps", type=int, default=2400)
    ap.add_argument("--updates", type=int, default=2)
    ap.add_argument("--json")
    args = ap.parse_args()
    rows = []
    for n in args.actors:
        r = measure(CONFIGS[args.algorithm], n, args)
        rows.append(r)
        s = r["loop_split_s"]
        print(f"{n:3d} actors | env {r['env_steps_per_s']:7.1f} steps/s | inference {r['inference_ms']:6.2f} ms "
              f"(batch of 1: {r['inference_one_ms']:.2f} ms) | "
              f"update {r['update_s']:6.1f} s | loop {r['loop_interactions_per_s']:6.1f} interactions/s "
              f"(env {s['env_s']:.1f} s, inference {s['inference_s']:.1f} s, update {s['update_s']:.1f} s, "
              f"other {s['other_s']:.2f} s) | loop/parts {r['ratio_loop_to_parts']:.3f}", flush=True)
    if len(rows) > 1 and rows[0]["actors"] == 1 and rows[1]["actors"] == 2:
        print(f"bare env steps/s, 2 actors / 1 actor: {rows[1]['env_steps_per_s'] / rows[0]['env_steps_per_s']:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1, allow_nan=False)


if __name__ == "__main__":
    main()

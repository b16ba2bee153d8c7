"""Torch threads for the policy's inference while actors collect: in the loop against alone.

For each thread count, in one run and alternating (so that a machine's drift hits every count
alike): N actor processes collect a rollout in lock step with the learner's policy (the real
`agents/rollout.collect`), timing
  env        the learner's wait on the actors per step (ms)
  policy     the policy's step in the loop: to tensors, the forward pass over N observations,
             sampling, log-probs (ms), and `inference`, that with the loop's bookkeeping
  alone      the same policy step with no actor running (ms)
and the ratio policy / alone (the issue's target: <= 1.5). The learner's default is one
thread (agents/threads.py); this is the measurement behind it.

Usage: python benchmarks/learner_threads.py [--preset fast] [--actors 2] [--threads 1 2]
           [--steps 300] [--rounds 2] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time

import mjdrive  # noqa: F401  (GL backend first)
import numpy as np
import torch

from mjdrive.actors.local import Actors
from mjdrive.agents.learner import actor_specs, camera_dict, make_policy
from mjdrive.agents.ppo import PPOConfig
from mjdrive.agents.rollout import collect, policy_step, stack_obs


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="fast", choices=("fast", "paper", "state"))
    ap.add_argument("--actors", type=int, default=2)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--steps", type=int, default=300, help="lock steps per measurement")
    ap.add_argument("--rounds", type=int, default=2, help="passes over the thread counts")
    ap.add_argument("--json")
    args = ap.parse_args()
    config = PPOConfig(preset=args.preset, actors=args.actors, eval_every=0, out="").resolved()
    camera = camera_dict(config)
    h, w = (camera["height"], camera["width"]) if camera else (None, None)
    torch.manual_seed(0)
    policy = make_policy(config, h, w)
    results = {n: [] for n in args.threads}
    with Actors(actor_specs(config)[0]) as actors:
        obs = actors.reset()
        collect(actors, policy, obs, 20, torch.Generator().manual_seed(0))  # warm the actors and the caches
        for _ in range(args.rounds):
            for n in args.threads:
                torch.set_num_threads(n)
                rollout, obs = collect(actors, policy, obs, args.steps, torch.Generator().manual_seed(0))
                batch, sampler = stack_obs(obs), torch.Generator().manual_seed(1)
                for _ in range(5):
                    policy_step(policy, batch, "cpu", sampler)
                t0 = time.perf_counter()
                for _ in range(50):
                    policy_step(policy, batch, "cpu", sampler)
                alone = (time.perf_counter() - t0) / 50
                results[n].append({"env_ms": 1e3 * rollout.env_time / args.steps,
                                   "policy_ms": 1e3 * rollout.policy_time / args.steps,
                                   "inference_ms": 1e3 * rollout.inference_time / args.steps, "alone_ms": 1e3 * alone})
    rows = []
    for n, runs in results.items():
        row = {"threads": n, "preset": args.preset, "actors": args.actors,
               **{k: float(np.median([r[k] for r in runs])) for k in runs[0]}}
        row["policy_vs_alone"] = row["policy_ms"] / row["alone_ms"]
        row["step_ms"] = row["env_ms"] + row["inference_ms"]
        rows.append(row)
        print(f"{n} thread(s), {args.actors} actors, {args.preset}: env {row['env_ms']:.2f} ms/step | policy step in the "
              f"loop {row['policy_ms']:.2f} ms, alone {row['alone_ms']:.2f} ms ({row['policy_vs_alone']:.2f}x; with the "
              f"loop's bookkeeping {row['inference_ms']:.2f} ms) | "
              f"a lock step {row['step_ms']:.2f} ms", flush=True)
    base = rows[0]
    for row in rows[1:]:
        print(f"a lock step with {row['threads']} threads / with {base['threads']}: "
              f"{row['step_ms'] / base['step_ms']:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1, allow_nan=False)


if __name__ == "__main__":
    main()

"""One GAIL critic step and its parts, with this project's dropout against torch's, in one run.

The critic is built as the learner builds it (agents/learner.make_critic with GAILConfig's defaults:
hidden 100, dropout 0.5, consistency weight 2, gradient clip 0.5) for the chosen preset and critic
input, on real frames: the first `--batch` samples of a recorded dataset as the expert batch and
the next ones as the policy batch. Reported per step (s), median of `--repeats`:
  step         a full Critic.update (Wasserstein terms, gradient penalty, consistency term, Adam)
  wasserstein  the forward and backward passes of the two batches alone
  penalty      the gradient penalty: a forward pass on the mixes and its double backward
  consistency  the consistency term: two dropout passes over the expert batch and their backward
for agents/networks.Dropout (the learner's) and for torch.nn.Dropout (the baseline), and the
ratio of their steps; then the learner's critic with --critic-precision bfloat16 (torch's
autocast) against float32: the ratio of their steps and how far its D moves from
float32's after the same steps on the same batches.

Usage: python benchmarks/critic_step.py --dataset data/short_fast.h5 [--preset fast]
           [--critic-input cameras|state] [--batch 128] [--repeats 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np
import torch

from mjdrive.agents.critic import consistency_term, gradient_penalty
from mjdrive.agents.gail import CRITIC_INPUTS, GAILConfig
from mjdrive.agents.learner import ExpertData, camera_dict, make_critic
from mjdrive.agents.networks import Dropout


def with_torch_dropout(critic) -> None:
    """Swap the critic's dropout layers for torch.nn.Dropout of the same p (the baseline)."""
    for module in list(critic.net.modules()):
        for name, child in list(module.named_children()):
            if isinstance(child, Dropout):
                setattr(module, name, torch.nn.Dropout(child.p))


def timed(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def measure(critic, e_obs, e_act, p_obs, p_act, repeats: int) -> dict:
    def wasserstein():
        critic.net.train()
        ei, pi = critic._inputs(e_obs, e_act), critic._inputs(p_obs, p_act)
        with critic._autocast():
            (critic.net.score(*ei).mean() - critic.net.score(*pi).mean()).backward()

    def penalty():
        with critic._autocast():
            gradient_penalty(critic.net.score, critic._inputs(e_obs, e_act), critic._inputs(p_obs, p_act)).backward()

    def consistency():
        with critic._autocast():
            consistency_term(critic.net, critic._inputs(e_obs, e_act)).backward()

    return {"step_s": timed(lambda: critic.update(p_obs, p_act, e_obs, e_act), repeats),
            "wasserstein_s": timed(wasserstein, repeats), "penalty_s": timed(penalty, repeats),
            "consistency_s": timed(consistency, repeats)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--preset", default="fast", choices=("fast", "paper", "state"))
    ap.add_argument("--critic-input", default="cameras", choices=CRITIC_INPUTS)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json")
    args = ap.parse_args()
    config = GAILConfig(dataset=args.dataset, preset=args.preset, critic_input=args.critic_input).resolved()
    camera = camera_dict(config)
    h, w = (camera["height"], camera["width"]) if camera else (None, None)
    expert = ExpertData(args.dataset, camera, need_executed=True, need_privileged=args.critic_input == "state")
    if expert.n < 2 * args.batch:
        raise SystemExit(f"{args.dataset} has {expert.n} samples; --batch {args.batch} needs {2 * args.batch}")
    e_obs, e_act = expert.take(np.arange(args.batch), "executed")
    p_obs, p_act = expert.take(np.arange(args.batch, 2 * args.batch), "executed")
    rows, critics = {}, {}
    for kind in ("mjdrive", "torch", "bfloat16"):
        torch.manual_seed(0)
        critic = critics[kind] = make_critic(dataclasses.replace(
            config, critic_precision="bfloat16" if kind == "bfloat16" else "float32"), h, w)
        if kind == "torch":
            with_torch_dropout(critic)
        rows[kind] = measure(critic, e_obs, e_act, p_obs, p_act, args.repeats)
        r = rows[kind]
        label = "mjdrive dropout, bfloat16" if kind == "bfloat16" else f"{kind} dropout"
        print(f"{label:25s} | step {r['step_s']:.3f} s | wasserstein {r['wasserstein_s']:.3f} s | "
              f"penalty {r['penalty_s']:.3f} s | consistency {r['consistency_s']:.3f} s", flush=True)
    speedup = rows["torch"]["step_s"] / rows["mjdrive"]["step_s"]
    print(f"critic step, torch.nn.Dropout / agents.networks.Dropout: {speedup:.2f}x "
          f"({args.preset} preset, {args.critic_input} critic, batch {args.batch} + {args.batch})")
    bf16_speedup = rows["mjdrive"]["step_s"] / rows["bfloat16"]["step_s"]
    # the same initial weights, dropout masks and penalty mixes (the same global-seed draws in the same order) and
    # measure's 1 + repeats updates each; D compared on the policy batch
    d32 = critics["mjdrive"].scores(p_obs, p_act)
    d16 = critics["bfloat16"].scores(p_obs, p_act)
    d_error = float(np.abs(d16 - d32).max() / max(np.abs(d32).mean(), 1e-12))
    print(f"critic step, float32 / bfloat16: {bf16_speedup:.2f}x; after the same steps bfloat16's D differs from "
          f"float32's by at most {d_error:.1%} of its mean size")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"preset": args.preset, "critic_input": args.critic_input, "batch": args.batch, **rows,
                       "speedup": speedup, "bfloat16_speedup": bf16_speedup, "bfloat16_d_error": d_error},
                      f, indent=1, allow_nan=False)


if __name__ == "__main__":
    main()

"""The learner's gradient step: channels-last convolutions against the NCHW baseline, one run.

One minibatch gradient step (forward, backward, Adam) of the paper's policy network, with a
squared-error loss (the cost is the network's, whatever the loss), on random camera
stacks of the chosen preset, in the layout the network uses (channels-last) and, as the baseline
measured in the same run, the same network converted back to NCHW. The update of a long-route
BC-GAIL iteration is 64 such steps of 900 samples (32 PPO + 32 BC) plus the critic's.

Usage: python benchmarks/learner_update.py [--preset fast|paper] [--batch 900] [--repeats 5] [--json out.json]
Prints seconds per step for each layout and the ratio baseline / channels-last.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from mjdrive.agents.networks import PolicyNetwork
from mjdrive.agents.ppo import PRESETS


def step_seconds(net: PolicyNetwork, obs: dict, actions: torch.Tensor, repeats: int, nchw: bool) -> float:
    net.encoder.conv.to(memory_format=torch.contiguous_format if nchw else torch.channels_last)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-4)

    def step():
        images, meas = net.encoder.normalise(obs)
        if nchw:
            images = images.contiguous()
        mean, value = net.fc(net.encoder.features(images, meas)).split([2, 1], dim=-1)
        loss = (mean - actions).pow(2).mean() + value.pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    step()  # warm-up: oneDNN picks its kernels on the first call
    t = time.perf_counter()
    for _ in range(repeats):
        step()
    return (time.perf_counter() - t) / repeats


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="fast", choices=("fast", "paper"))
    ap.add_argument("--batch", type=int, default=900)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json")
    args = ap.parse_args()
    width, height = PRESETS[args.preset]
    torch.manual_seed(0)
    b = args.batch
    obs = {"cameras": torch.randint(0, 256, (b, 3, height, width, 3), dtype=torch.uint8),
           "speed": torch.rand(b, 1) * 10, "target": torch.randn(b, 2) * 20,
           "command": torch.eye(6)[torch.randint(0, 6, (b,))]}
    actions = torch.rand(b, 2)
    net = PolicyNetwork(height, width)
    # alternate the layouts so a change in the machine's load hits both alike
    nchw, nhwc = [], []
    for _ in range(2):
        nchw.append(step_seconds(net, obs, actions, args.repeats, nchw=True))
        nhwc.append(step_seconds(net, obs, actions, args.repeats, nchw=False))
    result = {"preset": args.preset, "batch": b, "threads": torch.get_num_threads(), "torch": torch.__version__,
              "nchw_s": min(nchw), "channels_last_s": min(nhwc), "speedup": min(nchw) / min(nhwc)}
    print(f"{args.preset} preset, batch {b}, {result['threads']} threads: NCHW {result['nchw_s']:.3f} s/step, "
          f"channels-last {result['channels_last_s']:.3f} s/step, speed-up {result['speedup']:.2f}x")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()

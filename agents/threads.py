"""Torch's threads in the learner, chosen for the cores there are.

The learner and its actors take turns: while the actors step and render, the learner waits for
them; while it runs the policy or an update, they wait for it (or, with --overlap, they collect the
next rollout beside the update). So the two phases want different thread counts:

- collection: the policy's forward pass over N small observations. One thread (measured in
  docs/learner_speed.md: on 2 cores a second thread made it slower with the actors running, as
  torch's idle OpenMP workers spin on the cores the actors step on);
- the update: every core this process may run on. The actors are idle then, or with --overlap
  step beside it; there too every core won (measured: 111 against 97 interactions/s with one
  thread fewer, state critic, 2 actors on 2 cores), the OS sharing the cores between them.

`--threads` and `--inference-threads` override both; 0 means the rule above.
"""

from __future__ import annotations

import contextlib
import os

import torch


def available_cores() -> int:
    """The cores this process may run on (its affinity mask where the OS has one, else all)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def update_threads(config) -> int:
    """Torch threads for the critic's and PPO's steps: --threads, else every core."""
    return config.threads or available_cores()


def inference_threads(config) -> int:
    """Torch threads for the policy's forward passes while collecting: --inference-threads, else 1."""
    return config.inference_threads or 1


@contextlib.contextmanager
def torch_threads(n: int):
    """Run a block with torch's intra-op threads set to `n`, and set them back after."""
    before = torch.get_num_threads()
    if n != before:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)

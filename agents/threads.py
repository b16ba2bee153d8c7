"""Torch's threads in the learner, chosen for the cores there are.

The learner and its actors take turns: while the actors step and render, the learner waits for
them; while it runs the policy or an update, they wait for it (or, with --overlap, they collect the
next rollout beside the update). So the two phases want different thread counts:

- collection: the policy's forward pass over N small observations. One thread (measured in
  docs/learner_speed.md: on 2 cores a second thread made it slower with the actors running, as
  torch's idle OpenMP workers spin on the cores the actors step on);
- the update: every core this process may run on, the actors being idle then (fewer with
  --overlap, where the actors step beside it).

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
    """Torch threads for the critic's and PPO's steps: --threads, else every core, less one per
    actor stepping beside the update with --overlap (at least one)."""
    if config.threads:
        return config.threads
    cores = available_cores()
    if config.overlap:
        return max(1, cores - min(config.actors, cores - 1))
    return cores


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

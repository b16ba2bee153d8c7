"""Where on the route each sample lies, and expert samples drawn to lie where the policy's do.

A sample's progress is the number of the route's dense points crossed by the end of its step. The
expert's episodes start at the route start, so theirs is the running sum of the dataset's rewards
(the points each step crossed). A training episode starts wherever the task restarted it; its
summary, when it ends, says where (`start_index`) and how many points it crossed (`paper_score`),
so the progress of its steps in a rollout is counted back from its end. Steps of an episode still
running when the rollout ends have no known progress (NaN).

`critic_expert_sampling="matched"` (beyond the paper) draws the critic's expert samples so that
their progress has the rollout's distribution. The training restarts put the policy's samples where
it fails (20 m before the last mistake, 90% of the time), while the expert's lie along the whole
route; a critic trained on both then marks the stretch where the policy fails as the policy's,
whoever drives it, and its reward there says nothing about how to drive it (docs/reproduction/
ablation.md, "The critic's inputs and the policy's measurements"). Matched, the critic compares the
expert's drive with the policy's at the same places. Torch-free.
"""

from __future__ import annotations

import numpy as np

PROGRESS_BINS = 20  # equal parts of the route: 4 dense points on the short route, 38 on the long one


def expert_progress(rewards: np.ndarray, starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """(N,) points crossed by the end of each sample's step, for demonstrations that start at the route start."""
    out = np.empty(len(rewards), dtype=np.float64)
    for start, length in zip(np.asarray(starts, dtype=np.int64), np.asarray(lengths, dtype=np.int64)):
        out[start:start + length] = np.cumsum(rewards[start:start + length])
    return out


def rollout_progress(rewards: np.ndarray, dones: np.ndarray, episodes: list[dict]) -> np.ndarray:
    """(T, N) progress of a rollout's steps; NaN where the step's episode had not ended by the rollout's end."""
    out = np.full(rewards.shape, np.nan)
    for e in episodes:
        i, end = e["actor"], e["step"]
        first = end
        while first > 0 and not dones[first - 1, i]:
            first -= 1
        r = rewards[first:end + 1, i].astype(np.float64)
        after = np.cumsum(r[::-1])[::-1] - r  # the points its later steps crossed
        out[first:end + 1, i] = e["start_index"] + e["paper_score"] - after
    return out


def route_part(progress: np.ndarray, n_points: int, bins: int) -> np.ndarray:
    """Which of `bins` equal parts of a route of n_points each (finite) progress lies in."""
    return np.clip((bins * progress / max(1, n_points)).astype(int), 0, bins - 1)


def progress_histogram(progress: np.ndarray, n_points: int, bins: int = 10) -> list[int]:
    """Samples of known progress by where on the route they lie: counts in `bins` equal parts of n_points."""
    return np.bincount(route_part(progress[np.isfinite(progress)], n_points, bins), minlength=bins).tolist()


def matched_expert_weights(expert: np.ndarray, policy: np.ndarray, n_points: int,
                           bins: int = PROGRESS_BINS) -> np.ndarray | None:
    """Sampling probabilities over the expert's samples that give their progress the policy's distribution
    over `bins` equal parts of the route: each part gets the policy's share of it, spread evenly over the
    expert's samples there. Parts where the expert has no sample drop out (the rest is rescaled). None when
    no policy sample has a known progress, or none lies where the expert's do (then: sample uniformly)."""
    known = policy[np.isfinite(policy)]
    if not len(known):
        return None
    e_part = route_part(expert, n_points, bins)
    n_expert = np.bincount(e_part, minlength=bins)
    share = np.bincount(route_part(known, n_points, bins), minlength=bins).astype(np.float64)
    share[n_expert == 0] = 0.0
    if share.sum() == 0:
        return None
    share /= share.sum()
    weights = share[e_part] / n_expert[e_part]
    return weights / weights.sum()

"""The training actors as the worlds of one batched environment on MuJoCo Warp (`--backend warp`).

Where `Actors` runs N task processes, `WarpActors` runs the N episodes as the worlds of one
`mjdrive.tasks.batched.BatchedRouteEnv` in training mode, stepped in one call; its answers are
arrays over worlds (`BatchStep`), which `agents.rollout.collect_batched` writes into the rollout
without a loop over worlds. As an actor does, a world whose episode ended starts its next one at
once (the training restarts of RouteTask), and a truncated episode's last observation comes with
the step for the learner to bootstrap its value. Nothing here imports torch.

What it runs: the fixed routes of the empty town (short_route, long_route), the cameras through
warp's ray tracer (no fog, the default lighting: docs/warp.md). The evaluator stays a MuJoCo
process, so a policy trained on warp is scored on the reference backend.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjdrive.utils.errors import UsageError

# the task options of the training actors (learner.actor_specs) that BatchedRouteEnv takes as they are
TASK_OPTIONS = ("mode", "protocol", "restart_back_off", "restart_after_completion", "privileged", "route_start_share")


@dataclasses.dataclass
class BatchStep:
    """Every world's answer to one step, as arrays over worlds. `observation` is the next one to act on:
    where an episode ended, the first of its next episode; `final_observation` holds, in the rows
    of the truncated worlds, the observation their episode ended in (None when none was)."""

    observation: dict
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    final_observation: dict | None
    episodes: dict  # {world: summary} of the episodes that ended at this step


class WarpActors:
    """N training episodes of one task as the worlds of a BatchedRouteEnv: the ActorGroup interface
    (len, reset, get_state / set_state, pop_restarts, close) with `step` answering a BatchStep."""

    batched = True  # the rollout takes its answers as arrays (agents.rollout.collect_batched)

    def __init__(self, specs: list, device: str | None = None):
        from mjdrive.tasks.batched import BatchedRouteEnv

        if not specs:
            raise UsageError("the warp backend needs at least one world")
        task, kwargs = specs[0].task, dict(specs[0].task_kwargs)
        if any(s.task != task or dict(s.task_kwargs) != kwargs for s in specs):
            raise UsageError("the warp backend steps worlds of one task with the same options; these specs differ")
        cameras, size = kwargs.pop("cameras", False), kwargs.pop("camera_size", None)
        if cameras and size is None:
            from mjdrive.sim.sensors import CameraConfig

            size = (CameraConfig().width, CameraConfig().height)
        unknown = sorted(set(kwargs) - set(TASK_OPTIONS))
        if unknown:
            raise UsageError(f"the warp backend does not take the task options {', '.join(unknown)} (docs/warp.md)")
        # one generator for the worlds' restarts, seeded as the first actor would be
        self.env = BatchedRouteEnv(task, nworld=len(specs), camera_size=tuple(size) if cameras else None,
                                   device=device, seed=specs[0].seed, **kwargs)
        self.pids = []  # no processes: the worlds run in the learner's

    def __len__(self):
        return self.env.n

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def reset(self) -> dict:
        return self.env.reset()

    def step(self, actions) -> BatchStep:
        env = self.env
        _, reward, terminated, truncated, episodes = env.step(actions, observe=False)
        final = env.observe() if truncated.any() else None
        done = terminated | truncated
        if done.any():
            env.reset(done, observe=False)
        return BatchStep(env.observe(), reward, terminated, truncated, final, episodes)

    def get_state(self) -> dict:
        return self.env.get_state()

    def set_state(self, state: dict) -> dict:
        return self.env.set_state(state)

    def pop_restarts(self) -> list[dict]:
        """Restarts since the last call: none, the worlds are not processes that can die."""
        return []

    def close(self):
        pass

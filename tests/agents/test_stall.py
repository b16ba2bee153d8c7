"""--stall-time: a training car that stands still is blocked sooner, and the learner takes that ending
as terminal (real actors, a real rollout); evaluations keep the task's rule."""

import numpy as np
import pytest
import torch

from mjdrive.actors.local import Actors
from mjdrive.agents.learner import STALLED, actor_specs, make_policy
from mjdrive.agents.ppo import PPOConfig
from mjdrive.agents.rollout import collect, end_as_terminal
from mjdrive.utils.errors import UsageError


def _standing_rollout(config: PPOConfig, n_steps: int):
    """A rollout of a policy that never presses the throttle, from the config's training actors."""
    train_specs, _ = actor_specs(config)
    policy = make_policy(config, None, None)
    with torch.no_grad():
        policy.fc[-1].bias[1] = -30.0  # throttle mean sigmoid(-30) = 0
        policy.log_std.fill_(-12.0)
    with Actors(train_specs) as actors:
        rollout, _ = collect(actors, policy, actors.reset(), n_steps, torch.Generator().manual_seed(0))
    return rollout


def test_a_car_that_stands_still_is_blocked_after_stall_time_and_the_ending_is_terminal():
    config = PPOConfig(preset="state", actors=1, stall_time=1.0, stall_speed=0.5)
    rollout = _standing_rollout(config, 60)
    blocked = [e for e in rollout.episodes if e["status"] in STALLED]
    assert len(blocked) == len(rollout.episodes) >= 4, [e["status"] for e in rollout.episodes]
    assert all(e["steps"] <= 15 for e in blocked), [e["steps"] for e in blocked]  # 1 s, not the task's 30 s
    cut = tuple(np.array([(e["step"], e["actor"]) for e in blocked]).T)
    assert rollout.dones[cut].all()
    assert np.all(rollout.trunc_values[cut] != 0)  # the task truncates it: its value is bootstrapped...
    assert end_as_terminal(rollout, STALLED) == len(blocked)
    assert np.all(rollout.trunc_values[cut] == 0)  # ...until the learner takes it as terminal
    assert not rollout.trunc_values.any()


def test_without_stall_time_the_standing_car_runs_on_and_the_evaluator_keeps_the_tasks_rule():
    config = PPOConfig(preset="state", actors=1)
    assert not _standing_rollout(config, 30).episodes  # the task's rule: 30 s below 0.1 m/s
    train, evaluation = actor_specs(PPOConfig(preset="state", actors=1, stall_time=1.0))
    assert train[0].task_kwargs["infraction_config"].blocked_time == 1.0
    assert "infraction_config" not in evaluation.task_kwargs


@pytest.mark.parametrize("fields, named", [(dict(stall_time=-1.0), "stall_time"),
                                           (dict(stall_time=float("nan")), "stall_time"),
                                           (dict(stall_time=2.0, stall_speed=0.0), "stall_speed"),
                                           (dict(stall_time=2.0, backend="warp"), "--stall-time")])
def test_bad_stall_settings_are_refused_by_name(fields, named):
    with pytest.raises(UsageError, match=named):
        PPOConfig(preset="state", **fields).resolved()

"""--route-start-share: a share of the training episodes starts at the route start whatever ended the one
before, on the MuJoCo tasks and the warp worlds alike; 0 leaves the paper's restarts as they were."""

import numpy as np
import pytest

import mjdrive.tasks
from mjdrive.agents.learner import actor_specs
from mjdrive.agents.ppo import PPOConfig
from mjdrive.utils.errors import UsageError

MISTAKE = 50  # a dense point of the short route past the first 20 m, where a restart would go


def _starts_after_a_mistake(share: float, n: int = 40) -> np.ndarray:
    """Where n training episodes start, each after one whose last infraction was at dense point MISTAKE."""
    env = mjdrive.tasks.load("short_route", cameras=False, mode="training", seed=4, route_start_share=share)
    starts = []
    for _ in range(n):
        env.task._restart_index = MISTAKE  # what an episode ended by an infraction there leaves behind
        env.reset()
        starts.append(env.task.start_index)
    return np.array(starts)


def test_a_share_of_training_episodes_starts_at_the_route_start_after_a_mistake():
    paper = _starts_after_a_mistake(0.0)
    assert (paper == MISTAKE).mean() >= 0.75 and not (paper == 0).any()  # 90% at the mistake, the rest anywhere
    half = _starts_after_a_mistake(0.5)
    assert 0.25 <= (half == 0).mean() <= 0.75 and (half == MISTAKE).any()
    assert (_starts_after_a_mistake(1.0) == 0).all()


def test_evaluation_episodes_ignore_the_share():
    env = mjdrive.tasks.load("short_route", cameras=False, mode="evaluation", seed=0, route_start_share=0.0)
    env.task._restart_index = MISTAKE
    env.reset()
    assert env.task.start_index == 0


def test_the_learner_gives_the_share_to_its_training_actors_only():
    train, evaluation = actor_specs(PPOConfig(preset="state", actors=2, route_start_share=0.25))
    assert [s.task_kwargs["route_start_share"] for s in train] == [0.25, 0.25]
    assert "route_start_share" not in evaluation.task_kwargs
    default, _ = actor_specs(PPOConfig(preset="state", actors=1))
    assert "route_start_share" not in default[0].task_kwargs  # the paper's restarts, specs as before


@pytest.mark.parametrize("share", [-0.1, 1.5, float("nan"), True])
def test_a_share_outside_zero_to_one_is_refused_by_name(share):
    with pytest.raises(UsageError, match="route_start_share"):
        PPOConfig(preset="state", route_start_share=share).resolved()
    with pytest.raises(UsageError, match="route_start_share"):
        mjdrive.tasks.load("short_route", cameras=False, mode="training", route_start_share=share)


def test_the_warp_worlds_start_the_same_share_at_the_route_start():
    pytest.importorskip("mujoco_warp", reason='pip install "mjdrive[warp]" (setup.sh installs it)')
    from mjdrive.tasks.batched import BatchedRouteEnv

    def starts(share):
        env = BatchedRouteEnv("short_route", nworld=64, mode="training", seed=2, device="cpu", route_start_share=share)
        env.reset(observe=False)
        env.restart_index[:] = MISTAKE
        env.reset(observe=False)
        return env.start_index.copy()

    paper, half = starts(0.0), starts(0.5)
    assert (paper == MISTAKE).mean() >= 0.75 and not (paper == 0).any()
    assert 0.25 <= (half == 0).mean() <= 0.75 and (half == MISTAKE).any()

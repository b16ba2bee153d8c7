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
    # share 0 draws what the paper's restarts drew before the option: per episode one uniform (90% at the
    # mistake), and for the rest one random dense point
    rng = np.random.RandomState(4)
    assert paper.tolist() == [MISTAKE if rng.uniform() < 0.9 else rng.randint(0, 79) for _ in paper]
    quarter = _starts_after_a_mistake(0.25, n=80)
    assert 0.12 <= (quarter == 0).mean() <= 0.4 and 0.5 <= (quarter == MISTAKE).mean() <= 0.8
    assert (_starts_after_a_mistake(1.0) == 0).all()


def test_a_share_at_the_start_of_a_drawn_route_draws_a_new_route():
    env = mjdrive.tasks.load("random_route", cameras=False, mode="training", seed=1, route_start_share=1.0)
    routes = set()
    for _ in range(4):
        env.task._restart_index = 30
        env.reset()
        assert env.task.start_index == 0
        routes.add(tuple(env.task.route.dense_s[:3].round(3)) + (round(float(env.task.route.dense_s[-1]), 3),))
    assert len(routes) > 1


def test_evaluation_episodes_ignore_the_share_and_draw_nothing():
    env = mjdrive.tasks.load("short_route", cameras=False, mode="evaluation", seed=0, route_start_share=1.0)
    state = env.task.random.get_state()[1].copy()
    env.task._restart_index = MISTAKE
    env.reset()
    assert env.task.start_index == 0 and (env.task.random.get_state()[1] == state).all()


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

    paper, quarter = starts(0.0), starts(0.25)
    rng = np.random.default_rng(2)  # share 0: the draws of the paper's restarts alone, as before the option
    rng.uniform(size=64), rng.integers(0, 79, size=64)  # the first reset's
    at_mistake, anywhere = rng.uniform(size=64) < 0.9, rng.integers(0, 79, size=64)
    assert (paper == np.where(at_mistake, MISTAKE, anywhere)).all()
    assert 0.12 <= (quarter == 0).mean() <= 0.4 and 0.5 <= (quarter == MISTAKE).mean() <= 0.8
    assert (starts(1.0) == 0).all()


def test_the_train_command_refuses_a_share_above_one_before_any_work(tmp_path):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "mjdrive.cli", "train", "gail", "--out", str(tmp_path / "run"),
                        "--route-start-share", "1.5"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--route-start-share" in r.stderr and "between 0 and 1" in r.stderr, r.stderr
    assert not (tmp_path / "run").exists()

import pytest

import mjdrive.tasks
from mjdrive.expert import Expert, ExpertConfig, run_expert_episode
from mjdrive.route import EVAL_SEEDS
from mjdrive.scoring import score_episode

NOISY = ExpertConfig(steer_noise=0.01)  # the authors' noise: seeds then vary the drive


def drive(env, seed):
    run_expert_episode(env, Expert(env, NOISY, seed=seed))
    return env.task


@pytest.mark.parametrize("task_name", ["short_route", pytest.param("long_route", marks=pytest.mark.slow)])
def test_expert_completes_the_paper_routes_on_ten_seeds(task_name):
    env = mjdrive.tasks.load(task_name, cameras=False)
    paths = set()
    for seed in range(10):
        task = drive(env, seed)
        assert task.status == "completed" and not task.infractions, (seed, task.infractions[:1])
        scores = score_episode(task.record)
        assert scores["paper_score"] == task.route.n_dense
        assert scores["route_completion"] == 100.0 and scores["driving_score"] == 100.0
        paths.add(round(float(task.record.positions[-1][0]), 4))
    assert len(paths) > 1  # the noise seeds give different drives


def test_expert_completes_held_out_random_routes():
    env = mjdrive.tasks.load("random_route", cameras=False, split="eval")
    completed = sum(drive(env, k).status == "completed" for k in range(len(EVAL_SEEDS)))
    assert completed >= 0.95 * len(EVAL_SEEDS)

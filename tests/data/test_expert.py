import numpy as np
import pytest

import mjdrive.tasks
from mjdrive.data.expert import Expert, ExpertConfig, run_expert_episode
from mjdrive.rules.route import EVAL_SEEDS
from mjdrive.rules.scoring import score_episode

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


def test_the_expert_stops_at_red_lights_in_a_town_given_traffic_without_naming_the_brake():
    """traffic=20 alone used to keep brake=False: the expert, unable to stop in time by coasting,
    ran a red light on 2 of these 3 seeds. Traffic (or lights) now brings the brake action."""
    from mjdrive.rules.infractions import RED_LIGHT

    for seed in range(3):
        env = mjdrive.tasks.load("short_route", seed=seed, cameras=False, traffic=20)
        assert env.task.brake
        run_expert_episode(env, Expert(env, seed=seed))
        assert not [f for f in env.task.infractions if f.kind == RED_LIGHT], (seed, env.task.infractions)
        assert env.task.status == "completed", (seed, env.task.status)


def test_executed_steering_noise_raises_the_throttle_labels_at_cruising_speed():
    """The expert's throttle PID has an integral term, so its label is not a function of the
    observation: under DART's executed noise (0.2) the car weaves, loses speed and the integral winds
    up, and the labels at cruising speed come out higher than a near-clean drive's (0.01). Policies
    trained on DART data cruise faster than their data (docs/reproduction/ablation.md, session 19;
    docs/reproduction/label_bias.py measures it on a dataset)."""
    env = mjdrive.tasks.load("short_route", cameras=False)

    def cruising_labels(noise):
        labels = []
        for seed in range(2):
            expert = Expert(env, ExpertConfig(steer_noise=noise), seed=seed)
            ts = env.reset()
            expert.reset()
            while not ts.last():
                speed = float(ts.observation["speed"][0])
                executed = expert.act(ts.observation)
                if 4.8 <= speed < 5.2:
                    labels.append(expert.clean_action[1])
                ts = env.step(executed)
        return np.array(labels)

    clean, dart = cruising_labels(0.01), cruising_labels(0.2)
    assert len(clean) > 100 and len(dart) > 100
    assert dart.mean() > 1.5 * clean.mean(), (dart.mean(), clean.mean())

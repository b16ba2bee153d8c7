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


def test_executed_steering_noise_winds_up_the_throttle_integral_at_cruising_speed():
    """The expert's throttle PID has an integral term, so its label is not a function of the
    observation alone: under DART's executed noise (0.2) the weaving car needs more throttle to hold
    its speed and the integral winds up, so at the same cruising speed its labels are higher than a
    near-clean drive's (0.01). A policy trained on DART data then drives straight with too much
    throttle and cruises faster than any sample (docs/reproduction/ablation.md, session 19). With ki 0
    (`mjdrive record --speed-pid 0.5 0 0`) the label is a function of the speed and the target speed."""
    env = mjdrive.tasks.load("short_route", cameras=False)

    def cruising(noise):
        labels, integrals = [], []
        for seed in range(3):
            expert = Expert(env, ExpertConfig(steer_noise=noise), seed=seed)
            ts = env.reset()
            expert.reset()
            while not ts.last():
                speed = float(ts.observation["speed"][0])
                executed = expert.act(ts.observation)
                if 5.0 <= speed < 5.1 and env.task.tracker.crossed < 35:  # before the turn slows it
                    labels.append(expert.clean_action[1])
                    integrals.append(expert._i_speed)
                ts = env.step(executed)
            assert env.task.status == "completed", (noise, seed, env.task.infractions[:1])
        return np.mean(labels), np.mean(integrals), len(labels)

    (clean, i_clean, n_clean), (dart, i_dart, n_dart) = cruising(0.01), cruising(0.2)
    assert n_clean >= 20 and n_dart >= 20
    # measured: labels 0.075 against 0.028, integrals 1.9 against 1.1
    assert i_dart > i_clean + 0.3 and dart > clean + 0.02, (dart, clean, i_dart, i_clean)


def test_record_takes_the_speed_pid_and_stores_it_with_the_dataset(tmp_path):
    """`mjdrive record --speed-pid 0.5 0 0`: the recording's expert drives with those gains (ki 0: a
    label that is a function of speed and target speed), and the file says so."""
    from mjdrive.cli.main import main
    from mjdrive.data.dataset import DemoDataset

    out = tmp_path / "p_only.h5"
    assert main(["record", "--task", "short_route", "--episodes", "1", "--no-cameras", "--noise", "0.2",
                 "--speed-pid", "0.5", "0", "0", "--out", str(out)]) == 0
    ds = DemoDataset(out)
    try:
        assert tuple(ds.expert_config["speed_pid"]) == (0.5, 0.0, 0.0)
        obs, labels = ds.get(np.arange(ds.n_samples))
    finally:
        ds.close()
    speed, throttle = obs["speed"][:, 0].astype(np.float64), labels[:, 1]
    cruising = (throttle > 0) & (throttle < ExpertConfig().max_throttle) & (speed > 4.0)
    assert cruising.sum() > 50
    # ki 0: every unclipped label is kp times the error to the cruise speed, whatever the history
    assert np.allclose(throttle[cruising], 0.5 * (ExpertConfig().cruise_speed - speed[cruising]), atol=1e-4)
    from mjdrive.data.dataset import record
    from mjdrive.utils.errors import UsageError

    with pytest.raises(UsageError, match="speed_pid must be three finite gains"):

        record("short_route", 1, tmp_path / "bad.h5", cameras=False, speed_pid=(0.5, -1.0, 0.0))
    assert not (tmp_path / "bad.h5").exists()

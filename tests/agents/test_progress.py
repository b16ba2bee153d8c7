"""Where samples lie on the route (agents/progress.py): a real training-mode drive, a real dataset, the
matched expert weights, and a GAIL run that samples its critic's expert batches that way."""

import json

import numpy as np
import pytest

import mjdrive.tasks
from mjdrive.actors.local import episode_summary
from mjdrive.agents.gail import GAILConfig
from mjdrive.agents.learner import ExpertData, critic_batches, train
from mjdrive.agents.progress import (expert_progress, matched_expert_weights, progress_histogram,
                                     rollout_progress)
from mjdrive.data.expert import Expert, ExpertConfig
from mjdrive.utils.errors import UsageError


def _training_drive(n_steps: int, seed: int = 0):
    """The expert with a steering bias in training mode, as an actor steps it (its mistakes restart it 20 m back):
    the (T, 1) rewards and dones, the episodes' summaries, and the tracker's count of crossed points after every step."""
    env = mjdrive.tasks.load("short_route", cameras=False, mode="training", restart_back_off=20.0, seed=seed)
    expert = Expert(env, ExpertConfig(steer_noise=0.0), seed=seed)
    ts, expert_episode = env.reset(), 0
    rewards, dones, crossed, episodes = (np.zeros((n_steps, 1)), np.zeros((n_steps, 1), bool),
                                         np.zeros((n_steps, 1)), [])
    for t in range(n_steps):
        ts = env.step(np.asarray(expert.act(ts.observation)) + [0.8 if t % 60 < 6 else 0.0, 0.0])  # a swerve a 6 s
        rewards[t, 0], crossed[t, 0] = ts.reward, env.task.tracker.crossed
        if ts.last():
            dones[t, 0] = True
            episodes.append({**episode_summary(env), "actor": 0, "step": t})
            expert_episode += 1
            expert = Expert(env, ExpertConfig(steer_noise=0.0), seed=seed + expert_episode)
            ts = env.reset()
    return rewards, dones, episodes, crossed


def test_the_progress_of_a_training_rollout_is_the_trackers_count_of_crossed_points():
    rewards, dones, episodes, crossed = _training_drive(600)
    mistakes = [e["step"] for e in episodes if e["status"].startswith("failed")]
    assert len(mistakes) >= 3 and any(e["start_index"] > 0 for e in episodes), episodes  # restarts mid-route
    progress = rollout_progress(rewards, dones, episodes)
    last_end = episodes[-1]["step"]
    known = np.isfinite(progress[:, 0])
    assert known[:last_end + 1].all() and not known[last_end + 1:].any()  # the running episode's steps are unknown
    # the mistake's own step crosses nothing that counts (its points are not scored)
    ok = np.ones(len(progress), bool)
    ok[mistakes] = False
    np.testing.assert_array_equal(progress[:last_end + 1][ok[:last_end + 1], 0], crossed[:last_end + 1][ok[:last_end + 1], 0])
    assert np.abs(progress[mistakes, 0] - crossed[mistakes, 0]).max() <= 1


def test_an_expert_datasets_progress_runs_from_its_first_point_to_the_routes_end(tmp_path):
    from mjdrive.data.dataset import DemoDataset, record

    path = tmp_path / "demos.h5"
    record("short_route", 2, path, cameras=False, steer_noise=0.2, progress=False)
    f = DemoDataset(path).f
    p = expert_progress(f["rewards"][:], f["episodes/start"][:], f["episodes/length"][:])
    for start, length in zip(f["episodes/start"][:], f["episodes/length"][:]):
        ep = p[start:start + length]
        assert (np.diff(ep) >= 0).all() and ep[0] <= 1 and ep[-1] == 80  # the expert completes the 80 points
    assert ExpertData(str(path), None, need_progress=True).progress.tolist() == p.tolist()


def test_matched_weights_give_the_expert_samples_the_policys_places():
    expert = np.repeat(np.arange(80.0), 10)  # 10 samples at every point
    policy = np.concatenate([np.full(300, 42.0), np.full(100, 10.0), np.full(50, np.nan)])
    w = matched_expert_weights(expert, policy, 80)
    assert w.sum() == pytest.approx(1.0)
    part = (20 * expert / 80).astype(int)
    assert w[part == 10].sum() == pytest.approx(0.75) and w[part == 2].sum() == pytest.approx(0.25)
    assert w[(part != 10) & (part != 2)].sum() == 0
    # where the expert has no sample, the policy's share drops out; with no known place: uniform (None)
    assert matched_expert_weights(expert[expert < 40], policy, 80)[(20 * expert[expert < 40] / 80).astype(int) == 2].sum() \
        == pytest.approx(1.0)
    assert matched_expert_weights(expert, np.full(5, np.nan), 80) is None
    assert progress_histogram(policy, 80) == [0, 100, 0, 0, 0, 300, 0, 0, 0, 0]


def test_matched_critic_batches_draw_the_expert_samples_by_their_weights():
    config = GAILConfig(dataset="x.h5", critic_expert_sampling="matched").resolved()
    p = np.zeros(1000)
    p[100:200] = 0.01  # only samples 100-199
    steps = critic_batches(config, 10, 2400, 1000, np.random.default_rng(0), p)
    assert len(steps) == config.critic_epochs * (1000 // 128)
    drawn = np.concatenate([e for _, e in steps])
    assert drawn.min() >= 100 and drawn.max() < 200
    uniform = critic_batches(config, 10, 2400, 1000, np.random.default_rng(0))
    assert len(np.unique(np.concatenate([e for _, e in uniform]))) > 800


def test_an_unknown_expert_sampling_is_refused_with_the_choices():
    with pytest.raises(UsageError, match="critic_expert_sampling must be one of uniform, matched"):
        GAILConfig(dataset="x.h5", critic_expert_sampling="nearest").resolved()


def test_a_dataset_without_rewards_is_refused_for_matched_sampling(tmp_path):
    import h5py

    from mjdrive.data.dataset import record

    path = tmp_path / "demos.h5"  # the unverified layout of older files, which may lack the rewards
    record("short_route", 1, path, cameras=False, steer_noise=0.2, progress=False, checksums=False)
    with h5py.File(path, "a") as f:
        del f["rewards"]
    with pytest.raises(UsageError, match="stores no rewards.*record it again, or sample uniformly"):
        ExpertData(str(path), None, need_progress=True)


def test_gail_with_matched_expert_sampling_trains_and_logs_where_its_samples_lie(tmp_path):
    from mjdrive.data.dataset import record

    demos = tmp_path / "demos.h5"
    record("short_route", 2, demos, cameras=False, steer_noise=0.2, progress=False)
    config = GAILConfig(out=str(tmp_path / "run"), dataset=str(demos), preset="state", actors=2, seed=0,
                        interactions=1600, timesteps_per_update=800, critic_expert_sampling="matched",
                        eval_stochastic=False)
    train(config, progress=False)
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert len(log) == 2 and all(e["critic_steps"] > 0 for e in log)
    for e in log:
        assert len(e["progress_hist"]) == 10 and 0 < sum(e["progress_hist"]) <= 800
    with pytest.raises(UsageError, match="critic_expert_sampling"):  # a resume with the other sampling is refused
        train(GAILConfig(**{**config.__dict__, "interactions": 2400, "critic_expert_sampling": "uniform"}),
              progress=False)

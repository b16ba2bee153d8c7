"""The batched route task on MuJoCo Warp (its CPU device here) against the MuJoCo task."""

import math

import numpy as np
import pytest

import mjdrive.tasks
from mjdrive.data.expert import Expert, ExpertConfig
from mjdrive.utils.errors import StateError, UsageError

pytest.importorskip("mujoco_warp", reason='pip install "mjdrive[warp]" (setup.sh installs it)')

from mjdrive.tasks.batched import BatchedRouteEnv  # noqa: E402


def _mujoco_episode(policy, protocol="paper"):
    """(actions, observations after each step, rewards, episode summary) of one MuJoCo episode."""
    from mjdrive.actors.local import episode_summary

    env = mjdrive.tasks.load("short_route", seed=0, cameras=False, protocol=protocol)
    expert = Expert(env, ExpertConfig(steer_noise=0.0), seed=0)
    ts = env.reset()
    actions, observations, rewards = [], [ts.observation], []
    while not ts.last():
        actions.append(expert.act(ts.observation) if policy == "expert" else policy(len(actions)))
        ts = env.step(actions[-1])
        observations.append(ts.observation)
        rewards.append(ts.reward)
    return np.array(actions), observations, np.array(rewards), episode_summary(env), ts.discount


@pytest.fixture(scope="module")
def batched():
    return BatchedRouteEnv("short_route", nworld=2, device="cpu")


@pytest.mark.slow
def test_the_experts_actions_complete_the_route_with_the_same_scores(batched):
    actions, observations, rewards, summary, _ = _mujoco_episode("expert")
    obs = batched.reset()
    got_rewards, ended = [], {}
    for k, a in enumerate(actions):
        for key in ("speed", "target"):
            np.testing.assert_allclose(obs[key][0], observations[k][key], atol=0.05, err_msg=f"{key} at step {k}")
        assert (obs["command"] == observations[k]["command"]).all(), k
        obs, reward, terminated, truncated, ended = batched.step(np.tile(a, (2, 1)))
        got_rewards.append(reward)
        assert not truncated.any()
        if k < len(actions) - 1:
            assert not terminated.any() and not ended, (k, ended)
    assert terminated.all() and set(ended) == {0, 1}
    got = np.array(got_rewards)
    assert (got[:, 0] == got[:, 1]).all() and got[:, 0].sum() == rewards.sum() == 80
    # a dense point may be crossed a step earlier or later than on MuJoCo (the poses differ by < 2 cm)
    assert np.abs(np.cumsum(got[:, 0]) - np.cumsum(rewards)).max() <= 1
    for key in ("status", "steps", "paper_score", "route_completion", "infraction_penalty", "driving_score"):
        assert ended[0][key] == pytest.approx(summary[key]), key
    assert ended[0]["distance_driven"] == pytest.approx(summary["distance_driven"], abs=0.05)
    with pytest.raises(UsageError, match="reset"):
        batched.step(np.zeros((2, 2)))


def test_a_mistake_ends_the_episode_as_on_the_mujoco_task(batched):
    weave = lambda k: np.array([0.7 * math.sin(k / 6.0), 0.6])  # noqa: E731
    actions, _, _, summary, discount = _mujoco_episode(weave)
    assert summary["status"] == "failed: lane_invasion" and discount == 0.0
    batched.reset()
    for k, a in enumerate(actions):
        _, _, terminated, truncated, ended = batched.step(np.array([a, [0.0, 0.3]]))  # world 1 drives straight on
        if ended:
            break
    assert set(ended) == {0} and terminated[0] and not truncated[0]
    assert ended[0]["status"] == summary["status"] and abs(ended[0]["steps"] - summary["steps"]) <= 1
    assert [i["kind"] for i in ended[0]["infractions"]] == ["lane_invasion"]
    assert batched.status(1) == "running"
    batched.step(np.array([[np.nan, np.nan], [0.0, 0.3]]))  # an ended world's row is not read
    batched.reset(worlds=np.array([True, False]))  # the ended world starts again, the other drives on
    assert batched.status(0) == "running" and batched.steps.tolist() == [0, k + 2]
    while 1 not in ended:
        _, _, _, _, ended = batched.step(np.array([[0.0, 0.3], [0.0, 0.3]]))
    # world 1's episode ran on across world 0's end and reset: scored as the same drive alone on MuJoCo
    _, _, _, alone, _ = _mujoco_episode(lambda k: np.array([0.0, 0.3]))
    assert ended[1]["status"] == alone["status"] and abs(ended[1]["steps"] - alone["steps"]) <= 1
    assert abs(ended[1]["paper_score"] - alone["paper_score"]) <= 1
    assert ended[1]["duration"] == pytest.approx(alone["duration"], abs=0.11)


def test_only_the_fixed_routes_and_known_protocols_are_offered():
    with pytest.raises(UsageError, match="fixed routes"):
        BatchedRouteEnv("random_route", nworld=1, device="cpu")
    with pytest.raises(UsageError, match="protocol"):
        BatchedRouteEnv("short_route", nworld=1, protocol="nocrash", device="cpu")


def test_gymnasium_make_vec_gives_the_warp_worlds():
    import gymnasium

    from mjdrive.gym import MjDriveVectorEnv

    with pytest.raises(UsageError, match="lighting.*sync"):  # an option of the MuJoCo tasks only
        gymnasium.make_vec("mjdrive/ShortRoute-v0", num_envs=2, vectorization_mode="vector_entry_point",
                           lighting="random")
    envs = gymnasium.make_vec("mjdrive/ShortRoute-v0", num_envs=3, vectorization_mode="vector_entry_point",
                              cameras=False, device="cpu")
    assert isinstance(envs, MjDriveVectorEnv) and envs.num_envs == 3
    obs, _ = envs.reset(seed=0)
    assert envs.observation_space.contains(obs)
    assert obs["command"].shape == (3, 6) and set(obs) == {"speed", "target", "command"}
    full_throttle_then_off = np.array([[0.0, 1.0], [1.0, 1.0], [-1.0, 1.0]])  # worlds 1 and 2 leave the lane
    for k in range(200):
        obs, reward, terminated, truncated, info = envs.step(full_throttle_then_off)
        if info:
            break
    assert info["_paper_score"].any() and (terminated | truncated)[info["_paper_score"]].all()
    ended = np.flatnonzero(info["_paper_score"])
    obs, reward, terminated, truncated, _ = envs.step(full_throttle_then_off)  # next-step autoreset
    assert (reward[ended] == 0).all() and not (terminated | truncated)[ended].any()
    assert (obs["speed"][ended] == 0).all()  # standing at the route start again
    assert envs.observation_space.contains(obs)


def test_training_restarts_follow_the_tasks_rule():
    env = BatchedRouteEnv("short_route", nworld=48, mode="training", seed=3, restart_back_off=10.0, device="cpu")
    reference = mjdrive.tasks.load("short_route", seed=0, cameras=False, mode="training", restart_back_off=10.0).task
    n_dense = env.route.n_dense
    env.reset()
    first = env.start_index.copy()
    assert first.min() >= 0 and first.max() <= n_dense - 2 and len(set(first.tolist())) > 10  # anywhere on the route
    steer = np.where(np.arange(48) % 2, 1.0, -1.0)  # full lock: every car leaves its lane
    ended = {}
    for _ in range(400):  # (a car circling inside a junction leaves the road later)
        _, _, _, _, now = env.step(np.column_stack([steer, np.full(48, 0.8)]), observe=False)
        ended.update(now)
        if env.over.all():
            break
    assert env.over.all() and all(e["start_index"] == first[i] for i, e in ended.items())
    failed = np.array([e["status"].startswith("failed") for e in ended.values()])
    assert failed.all()
    mistakes = env.restart_index.copy()
    assert (mistakes >= first).all()  # the points crossed before the mistake
    env.reset()
    again = env.start_index
    at_mistake = again == reference.backed_off(mistakes)
    assert 0.75 <= at_mistake.mean() < 1.0  # 90% where it went wrong, less 10 m; the rest anywhere
    assert (reference.backed_off(mistakes) <= mistakes).all()
    # a world whose route was completed starts again at the route start
    env.progress.crossed[5] = n_dense
    env.over[5], env.ended_by[5] = True, -1
    env.restart_index[5] = -1
    env.reset(worlds=[5])
    assert env.start_index[5] == 0


def test_the_privileged_state_is_the_mujoco_tasks():
    env = mjdrive.tasks.load("short_route", seed=0, cameras=False, privileged=True)
    expert = Expert(env, ExpertConfig(steer_noise=0.0), seed=0)
    batched = BatchedRouteEnv("short_route", nworld=1, privileged=True, device="cpu")
    assert batched.state_spec["privileged"].shape == (3,)
    ts, obs = env.reset(), batched.reset()
    for k in range(120):  # through the turn's junction
        np.testing.assert_allclose(obs["privileged"][0], ts.observation["privileged"], atol=0.05, err_msg=str(k))
        a = expert.act(ts.observation)
        ts = env.step(a)
        obs = batched.step(a[None])[0]
    assert ts.observation["privileged"][2] == 0.0  # inside the junction: measured on both


def test_a_snapshot_restores_every_worlds_episode():
    def drive(env, steps):
        out = []
        for k in range(steps):
            a = np.column_stack([0.4 * np.sin(k / 5.0 + np.arange(3)), np.full(3, 0.7)])
            obs, reward, terminated, truncated, ended = env.step(a)
            out.append((obs["target"].copy(), reward.copy(), terminated | truncated, sorted(ended)))
            if ended:
                env.reset(worlds=list(ended))
        return out

    env = BatchedRouteEnv("short_route", nworld=3, mode="training", seed=1, restart_back_off=5.0, device="cpu")
    env.reset()
    drive(env, 30)
    snapshot = env.get_state()
    ahead = drive(env, 40)
    other = BatchedRouteEnv("short_route", nworld=3, mode="training", seed=99, restart_back_off=5.0, device="cpu")
    obs = other.set_state(snapshot)
    assert obs["speed"].shape == (3, 1)
    again = drive(other, 40)
    assert any(e for *_, e in ahead)  # episodes ended and restarted after the snapshot, drawn as before
    for (t1, r1, d1, e1), (t2, r2, d2, e2) in zip(ahead, again):
        np.testing.assert_array_equal(t1, t2)
        assert (r1 == r2).all() and (d1 == d2).all() and e1 == e2
    with pytest.raises(StateError, match="same task, nworld"):
        BatchedRouteEnv("short_route", nworld=2, mode="training", device="cpu").set_state(snapshot)


def test_gymnasium_make_vec_trains_from_anywhere_on_the_route():
    import gymnasium

    def starts(seed):
        envs = gymnasium.make_vec("mjdrive/ShortRoute-v0", num_envs=8, vectorization_mode="vector_entry_point",
                                  cameras=False, device="cpu", mode="training", restart_back_off=10.0, privileged=True)
        obs, _ = envs.reset(seed=seed)
        assert envs.observation_space.contains(obs) and obs["privileged"].shape == (8, 3)
        return envs.unwrapped.env.start_index.copy()

    a, b = starts(4), starts(4)
    assert (a == b).all() and len(set(a.tolist())) > 1  # random dense points, the same under a seed

"""Properties every registered task must have (dm_control style: one parametrized suite)."""

import numpy as np
import pytest
from dm_env import test_utils

import mjdrive.tasks
from mjdrive.tasks import ALL_TASKS, TASK_NAMES

SMALL = dict(camera_size=(64, 36))


def rollout(env, actions):
    obs, rewards = [env.reset().observation], []
    for a in actions:
        ts = env.step(a)
        obs.append(ts.observation)
        rewards.append(ts.reward)
        if ts.last():
            break
    return obs, rewards


@pytest.mark.parametrize("name", TASK_NAMES)
def test_specs_match_observations(name):
    env = mjdrive.tasks.load(name, seed=0, **SMALL)
    spec = env.observation_spec()
    ts = env.reset()
    assert set(ts.observation) == set(spec) == {"cameras", "speed", "target", "command"}
    for _ in range(3):
        for k, s in spec.items():
            s.validate(ts.observation[k])
        ts = env.step(np.array([0.0, 0.5]))
    assert ts.observation["cameras"].shape == (3, 36, 64, 3)
    assert ts.observation["command"].sum() == 1.0


@pytest.mark.parametrize("name", ["short_route", "random_route_traffic"])
def test_the_privileged_state_is_observed_when_asked_and_follows_the_car(name):
    env = mjdrive.tasks.load(name, seed=0, cameras=False, privileged=True)
    spec = env.observation_spec()
    assert spec["privileged"].shape == (3,) and "privileged" not in mjdrive.tasks.load(name, seed=0, cameras=False)\
        .observation_spec()
    ts = env.reset()
    start = ts.observation["privileged"].copy()
    assert abs(start[0]) < 0.1 and abs(start[1]) < 0.05  # an episode starts on the route, along it
    for _ in range(20):  # steer left: the car drifts left of the route (positive offset) and turns from it
        spec["privileged"].validate(ts.observation["privileged"])
        ts = env.step(np.array([0.6, 0.6]))
        if ts.last():
            break
    offset, heading_error, to_junction = ts.observation["privileged"]
    assert offset > 0.2 and heading_error > 0.05 and to_junction >= 0


@pytest.mark.parametrize("name", TASK_NAMES)
def test_same_seed_same_actions_same_observations(name):
    actions = np.random.default_rng(1).uniform([-0.3, 0.2], [0.3, 0.8], (25, 2))
    a_obs, a_rew = rollout(mjdrive.tasks.load(name, seed=3, **SMALL), actions)
    b_obs, b_rew = rollout(mjdrive.tasks.load(name, seed=3, **SMALL), actions)
    assert a_rew == b_rew
    for x, y in zip(a_obs, b_obs):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])


@pytest.mark.parametrize("name", TASK_NAMES)
def test_seeds_change_the_training_start(name):
    starts = set()
    for seed in range(4):
        env = mjdrive.tasks.load(name, seed=seed, cameras=False, mode="training")
        env.reset()
        starts.add(tuple(np.round(env.task.world.position[:2], 3)))
    assert len(starts) > 1


@pytest.mark.parametrize("name", TASK_NAMES)
def test_bad_actions_raise_clear_errors(name):
    env = mjdrive.tasks.load(name, seed=0, cameras=False)
    env.reset()
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([np.nan, 0.5]))
    with pytest.raises(ValueError, match="steer, throttle"):
        env.step(np.zeros(5))


def test_wrong_task_name_lists_the_valid_ones():
    with pytest.raises(KeyError, match="short_route.*long_route.*random_route"):
        mjdrive.tasks.load("shortroute")


@pytest.mark.parametrize("name", TASK_NAMES)
def test_long_random_driving_never_crashes(name):
    env = mjdrive.tasks.load(name, seed=0, cameras=False, mode="training")
    rng = np.random.default_rng(0)
    episodes = 0
    ts = env.reset()
    for _ in range(1500):
        ts = env.step(rng.uniform([-1, 0], [1, 1]))
        if ts.last():
            episodes += 1
            assert env.task.status.startswith("failed") or env.task.status == "completed"
    assert episodes >= 1


def test_reward_is_the_paper_score_increment():
    env = mjdrive.tasks.load("short_route", cameras=False)
    ts, total = env.reset(), 0.0
    while not ts.last():
        ts = env.step(np.array([0.0, 0.6]))
        total += ts.reward
    assert ts.discount == 0.0 and env.task.infractions
    from mjdrive.rules.scoring import paper_score

    assert total == paper_score(env.task.record) > 0


def test_training_restarts_where_the_infraction_happened():
    env = mjdrive.tasks.load("short_route", seed=0, cameras=False, mode="training")
    restarts_near = failures = 0
    for _ in range(10):
        ts = env.reset()
        while not ts.last():
            ts = env.step(np.array([0.0, 0.6]))
        where = env.task._restart_index
        if where is None:  # completed from a start near the end
            continue
        failures += 1
        env.reset()
        restarts_near += env.task.tracker.crossed == where
    assert failures >= 4
    assert restarts_near >= failures // 2  # 90% chance each


# dm_env's own conformance suite, one test class per registered task (generated, not listed)
import unittest  # noqa: E402


def _dm_env_test(domain: str, task: str) -> type:
    def make_object_under_test(self):
        return mjdrive.tasks.load(domain, task, seed=0, **SMALL)

    town = "" if domain == mjdrive.tasks.DOMAIN else domain.capitalize()
    name = town + "".join(part.capitalize() for part in task.split("_")) + "DmEnvTest"
    return type(name, (test_utils.EnvironmentTestMixin, unittest.TestCase),
                {"make_object_under_test": make_object_under_test})


for _domain, _task in ALL_TASKS:
    _cls = _dm_env_test(_domain, _task)
    globals()[_cls.__name__] = _cls
del _cls  # collected under its own name only


def test_the_suite_is_tagged_and_loads_as_dm_control_does():
    assert set(mjdrive.tasks.SUITE.tagged("paper")) == {"short_route", "long_route"}
    assert set(mjdrive.tasks.SUITE.tagged("generalisation")) == {"random_route", "random_route_traffic"}
    assert set(mjdrive.tasks.SUITE.tagged("traffic")) == {"short_route_traffic", "long_route_traffic",
                                                          "random_route_traffic"}
    assert ALL_TASKS == tuple(("town01", t) for t in TASK_NAMES) + (("town02", "random_route"),
                                                                  ("town02", "random_route_traffic"))
    a = mjdrive.tasks.load("town01", "short_route", seed=0, cameras=False)
    b = mjdrive.tasks.load("short_route", seed=0, config=mjdrive.tasks.TaskConfig(cameras=False))
    c = mjdrive.tasks.short_route(seed=0, cameras=False)
    assert a.task.route.name == b.task.route.name == c.task.route.name
    for env in (a, b, c):
        assert "cameras" not in env.reset().observation
    with pytest.raises(KeyError, match="domains: town01"):
        mjdrive.tasks.load("town09", "short_route")
    with pytest.raises(TypeError, match="TaskConfig's options"):
        mjdrive.tasks.load("short_route", camera_sise=(64, 36))
    with pytest.raises(TypeError, match="seed is a keyword"):
        mjdrive.tasks.load("short_route", 3)
    with pytest.raises(ValueError, match="protocol must be one of"):
        mjdrive.tasks.TaskConfig(protocol="carla")


def test_gymnasium_ids_come_from_the_registry():
    from mjdrive.gym import IDS

    assert IDS == {"mjdrive/ShortRoute-v0": "short_route", "mjdrive/LongRoute-v0": "long_route",
                   "mjdrive/RandomRoute-v0": "random_route", "mjdrive/ShortRouteTraffic-v0": "short_route_traffic",
                   "mjdrive/LongRouteTraffic-v0": "long_route_traffic",
                   "mjdrive/RandomRouteTraffic-v0": "random_route_traffic"}
    assert sorted(IDS.values()) == sorted(TASK_NAMES)


def test_physics_divergence_ends_the_episode_with_a_reason():
    env = mjdrive.tasks.load("short_route", seed=0, **SMALL)
    env.reset()
    env.task.world.data.qvel[:] = 1e12  # a blown-up state, as after a bad contact
    ts = env.step(np.array([0.0, 0.5]))
    assert ts.last() and ts.discount == 0.0
    assert env.task.infractions[-1].kind == "physics_divergence"
    assert set(ts.observation) == {"cameras", "speed", "target", "command"}
    assert env.step(np.array([0.0, 0.5])).first()  # and the next step starts a new episode


def _same(a, b):
    return all(x.step_type == y.step_type and x.reward == y.reward and x.discount == y.discount
               and all(np.array_equal(x.observation[k], y.observation[k]) for k in x.observation)
               for x, y in zip(a, b))


@pytest.mark.parametrize("name", TASK_NAMES)
@pytest.mark.parametrize("cameras", [False, True])
def test_a_snapshot_restores_the_episode_bit_for_bit(name, cameras):
    """get_state in one env, set_state in another (other seed): the same actions then give the
    same time steps, across the episode ends and training-mode restarts that follow."""
    import pickle

    kw = dict(SMALL, cameras=cameras, mode="training")
    rng = np.random.default_rng(0)
    actions = rng.uniform([-0.4, 0.3], [0.4, 1.0], (160, 2))
    env = mjdrive.tasks.load(name, seed=3, **kw)
    env.reset()
    for a in actions[:30]:
        env.step(a)
    state = pickle.loads(pickle.dumps(env.get_state()))
    first = [env.step(a) for a in actions[30:]]
    assert sum(ts.last() for ts in first) >= 1  # the check spans an episode end
    other = mjdrive.tasks.load(name, seed=99, **kw)
    other.set_state(state)
    assert _same(first, [other.step(a) for a in actions[30:]])


def test_a_snapshot_from_before_vehicles_and_red_lights_still_resumes_on_a_route_without_them():
    """Runs checkpointed before vehicles and red lights hold the older task state: a 2-entry
    monitor state (start time, still since) and the last layout collision alone (None or one
    (time, position)). On the paper's routes, which have neither, they resume to the same steps."""
    kw = dict(SMALL, cameras=False, mode="training")
    env = mjdrive.tasks.load("short_route", seed=3, **kw)
    env.reset()
    for _ in range(20):
        env.step(np.array([0.0, 0.6]))
    state = env.get_state()
    assert len(state["task"]["monitor"]) == 5 and state["task"]["_last_collision"] == {}
    old = {**state, "task": {**state["task"], "monitor": state["task"]["monitor"][:2], "_last_collision": None}}
    actions = np.random.default_rng(1).uniform([-0.5, 0.3], [0.5, 1.0], (120, 2))
    first = [env.step(a) for a in actions]
    assert any(ts.last() for ts in first)  # spans an infraction and a training-mode restart
    other = mjdrive.tasks.load("short_route", seed=99, **kw)
    other.set_state(old)
    assert _same(first, [other.step(a) for a in actions])


def test_timeout_and_blocked_are_truncations_collisions_and_invasions_terminations():
    from mjdrive.rules.infractions import InfractionConfig

    quick = InfractionConfig(timeout_per_metre=0.0, timeout_offset=1.0)  # 1 s to drive the route
    env = mjdrive.tasks.load("short_route", cameras=False, infraction_config=quick)
    ts = env.reset()
    while not ts.last():
        ts = env.step(np.array([0.0, 0.3]))
    assert env.task.status == "failed: route_timeout" and ts.discount == 1.0  # cut, not finished
    blocked = mjdrive.tasks.load("short_route", cameras=False,
                                 infraction_config=InfractionConfig(blocked_time=2.0))
    ts = blocked.reset()
    while not ts.last():
        ts = blocked.step(np.array([0.0, 0.0]))
    assert blocked.task.status == "failed: agent_blocked" and ts.discount == 1.0
    crash = mjdrive.tasks.load("short_route", cameras=False)
    ts = crash.reset()
    while not ts.last():
        ts = crash.step(np.array([0.6, 0.8]))
    assert crash.task.status.startswith("failed:") and ts.discount == 0.0
    assert crash.task.infractions[0].kind in ("lane_invasion", "collision_layout", "off_road")


def test_a_snapshot_of_another_task_or_town_is_refused_naming_both():
    """A short-route snapshot used to turn a town02 environment into a car outside the town."""
    from mjdrive.utils.errors import StateError

    short = mjdrive.tasks.load("short_route", seed=0, cameras=False)
    short.reset()
    short.step(np.array([0.0, 0.5]))
    state = short.get_state()
    assert (state["task"]["task_name"], state["task"]["town"]) == ("short_route", "town01")
    town02 = mjdrive.tasks.load("town02", "random_route", seed=0, cameras=False)
    town02.reset()
    before = town02.get_state()
    with pytest.raises(StateError, match=r"task 'short_route' in town01.*task 'random_route' in town02"):
        town02.set_state(state)
    assert np.array_equal(town02.get_state()["physics"], before["physics"])  # refused before any change
    with pytest.raises(StateError, match="'short_route' in town01.*'long_route' in town01"):
        mjdrive.tasks.load("long_route", cameras=False).set_state(state)
    with pytest.raises(StateError, match="'short_route_traffic' in town01"):
        mjdrive.tasks.load("short_route", cameras=False).set_state(_snapshot("short_route_traffic"))
    # a snapshot from before the name and town were recorded (saved checkpoints) still loads
    old = {**state, "task": {k: v for k, v in state["task"].items() if k not in ("task_name", "town")}}
    again = mjdrive.tasks.load("short_route", seed=5, cameras=False)
    again.set_state(old)
    a = np.array([0.1, 0.6])
    assert np.array_equal(again.step(a).observation["target"], short.step(a).observation["target"])


def _snapshot(name):
    env = mjdrive.tasks.load(name, seed=0, cameras=False)
    env.reset()
    return env.get_state()


@pytest.mark.parametrize("seed", ["abc", 1.5, True, -1, 2**32])
def test_a_bad_seed_is_refused_with_one_clear_message(seed):
    from mjdrive.utils.errors import UsageError

    with pytest.raises(UsageError, match=r"seed must be a whole number from 0 to 2\*\*32 - 1, or None.*got"):
        mjdrive.tasks.load("short_route", seed=seed, cameras=False)
    with pytest.raises(UsageError, match="seed must be"):
        mjdrive.tasks.short_route(seed=seed, cameras=False)  # the factories check it too


def test_traffic_or_lights_bring_the_brake_unless_told_otherwise():
    def actions(**kw):
        return mjdrive.tasks.load("short_route", cameras=False, **kw).action_spec().shape[0]

    assert actions() == 2  # the paper's empty town: [steer, throttle]
    assert actions(traffic=20) == actions(lights=True) == actions(traffic=3, lights=False) == 3
    assert actions(traffic=20, brake=False) == 2
    assert mjdrive.tasks.load("short_route_traffic", cameras=False, brake=False).action_spec().shape[0] == 2
    with pytest.raises(ValueError, match="brake must be True, False or None"):
        mjdrive.tasks.load("short_route", brake="yes")

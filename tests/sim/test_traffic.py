"""Traffic: IDM against its closed form, the lights, collisions with vehicles, the expert in traffic."""

import json
import math

import numpy as np
import pytest

import mjdrive.tasks
from mjdrive.sim.car import LENGTH as EGO_LENGTH
from mjdrive.data.expert import Expert, run_expert_episode
from mjdrive.rules.infractions import COLLISION_VEHICLE, RED_LIGHT
from mjdrive.sim.traffic import (AMBER, GREEN, RED, VEHICLE_LENGTH, IDMConfig, SignalTiming, Traffic, TrafficConfig,
                             TrafficLights, Vehicle, idm_acceleration, idm_equilibrium_gap)


def test_idm_equilibrium_is_the_closed_form_gap():
    p = IDMConfig()
    for v in (2.0, 5.0, 7.0):
        gap = idm_equilibrium_gap(v, p)
        assert abs(float(idm_acceleration(v, p.desired_speed, gap, 0.0, p))) < 1e-9
        # closer than that it brakes, further it accelerates
        assert idm_acceleration(v, p.desired_speed, gap * 0.8, 0.0, p) < 0 < idm_acceleration(v, p.desired_speed,
                                                                                               gap * 1.2, 0.0, p)
    assert float(idm_acceleration(0.0, p.desired_speed, np.inf, 0.0, p)) == pytest.approx(p.max_acceleration)
    assert math.isclose(idm_equilibrium_gap(5.0, p), (2.0 + 5.0 * 1.5) / math.sqrt(1 - (5 / 8) ** 4))


def test_a_vehicle_settles_at_the_idm_gap_behind_a_car_at_constant_speed(town01):
    """The traffic's own stepping: a vehicle behind the ego car (driving at 5 m/s along a
    straight lane) ends at the closed-form equilibrium gap, at the ego's speed."""
    lane = town01.road_lanes()[0]
    traffic = Traffic(town01, 0, lights=False)
    traffic.reset(0, (0.0, 0.0, 0.0))
    traffic.vehicles = [Vehicle(lane=lane.id, s=5.0, speed=5.0)]
    ego_s, v = 5.0 + 30.0, 5.0
    for _ in range(600):  # 60 s
        p = lane.polyline.point_at(ego_s)
        traffic.step(0.1, p, lane.polyline.heading_at(ego_s), v)
        ego_s += v * 0.1
        if ego_s > lane.length - 30:
            break
    follower = traffic.vehicles[0]
    gap = ego_s - follower.s - (VEHICLE_LENGTH + EGO_LENGTH) / 2
    assert follower.speed == pytest.approx(v, abs=0.05)
    assert gap == pytest.approx(idm_equilibrium_gap(v), abs=0.25)


def test_signals_cycle_one_approach_at_a_time(town01):
    lights = TrafficLights(town01)
    lights.reset(np.random.default_rng(0))
    four_way = [n for n in lights.junctions if len(town01.neighbours(n)) == 4][0]
    j = lights.junctions.index(four_way)
    lanes = [lane for lane, (jj, _, _) in lights.approach.items() if jj == j]
    assert len(lanes) == 4 and lights.cycle(j) == 4 * 15.0
    times = np.arange(0.0, 60.0, 0.25)
    states = np.array([[lights.state(lane, t) for lane in lanes] for t in times])
    assert ((states == GREEN).sum(axis=1) <= 1).all()  # never two approaches green at once
    assert (((states == GREEN) | (states == AMBER)).sum(axis=1) <= 1).all()
    for k in range(4):  # each approach: 10 s green, 3 s amber per cycle
        assert (states[:, k] == GREEN).sum() * 0.25 == pytest.approx(10.0)
        assert (states[:, k] == AMBER).sum() * 0.25 == pytest.approx(3.0)
    corners = [n for n in town01.nodes if len(town01.neighbours(n)) == 2]
    assert corners and not set(corners) & set(lights.junctions)


def _signalled_approach(env):
    """The short route's approach lane to its (signalled) junction, and where it ends."""
    task = env.task
    lights = task.traffic.lights
    lane = next(lid for lid in task.route.lane_ids if lights.controls(lid))
    return lane, task.network.lanes[lane]


def _set_signal(traffic, lane, state, t0=0.0):
    """Shift the junction's cycle so that `lane` shows `state` for the next 6 s."""
    lights = traffic.lights
    j = lights.approach[lane][0]
    for offset in np.linspace(0.0, lights.cycle(j), 241):
        lights.offsets[j] = offset
        if all(lights.state(lane, t0 + dt) == state for dt in np.arange(0.0, 6.0, 0.1)):
            return
    raise AssertionError(f"no offset gives {state} for 6 s")


@pytest.mark.parametrize("state, expected", [(RED, 1), (GREEN, 0), (AMBER, 0)])
def test_crossing_a_stop_line_on_red_is_an_infraction_once(state, expected):
    """A hand-made trajectory through the stop line of the short route's junction (a long amber
    phase for the amber case: entering on amber is allowed)."""
    env = mjdrive.tasks.load("short_route", cameras=False, lights=True)
    env.reset()
    task = env.task
    if state == AMBER:
        task.traffic.lights.timing = SignalTiming(green=1.0, amber=10.0, all_red=1.0)
    lane_id, lane = _signalled_approach(env)
    _set_signal(task.traffic, lane_id, state)
    found = []
    for k, s in enumerate(np.arange(lane.length - 20.0, lane.length + 2.0, 0.5)):
        x, y = lane.polyline.point_at(min(s, lane.length))
        if s > lane.length:  # on into the junction, straight on
            x, y = np.array([x, y]) + (s - lane.length) * np.array(
                [math.cos(lane.polyline.headings[-1]), math.sin(lane.polyline.headings[-1])])
        env.physics.place_car(x, y, lane.polyline.headings[-1], speed=5.0)
        task.traffic.time = 0.1 * k
        found += [f for f in task.monitor.check(task.world, task.tracker, k, 0.1 * k, task.traffic)
                  if f.kind == RED_LIGHT]
    assert len(found) == expected
    if expected:  # called when the front bumper reaches the junction, not the car's centre
        front = np.array(found[0].position) - lane.polyline.points[-1]
        assert -EGO_LENGTH / 2 - 0.6 < float(front @ lane.polyline.seg_dir[-1]) < -EGO_LENGTH / 2 + 0.6


def test_running_a_red_ends_a_paper_episode_and_the_expert_waits_at_the_line():
    """Signals that never turn green (a real timing: 0 s green, 0 s amber)."""
    forever_red = SignalTiming(green=0.0, amber=0.0, all_red=10.0)
    env = mjdrive.tasks.load("short_route_traffic", seed=0, cameras=False, traffic=0)
    env.task.traffic.lights.timing = forever_red
    ts = env.reset()
    while not ts.last():
        ts = env.step(np.array([0.0, 0.5, 0.0]))
    assert env.task.status == "failed: red_light" and ts.discount == 0.0
    lane_id, lane = _signalled_approach(env)
    expert_env = mjdrive.tasks.load("short_route_traffic", seed=0, cameras=False, traffic=0)
    expert_env.task.traffic.lights.timing = forever_red
    expert = Expert(expert_env)
    ts = expert_env.reset()
    for _ in range(300):
        ts = expert_env.step(expert.act(ts.observation))
    world = expert_env.task.world
    s, _, _ = lane.local_coordinates(world.position[:2])
    assert not expert_env.task.infractions and abs(world.forward_speed) < 0.1
    assert 0.5 < lane.length - (s + EGO_LENGTH / 2) < 4.0  # stopped just before the line


def test_a_rear_end_collision_with_a_stopped_vehicle_is_physical_and_counted_once():
    """The ego car drives into a vehicle standing in its lane: the contact is the infraction
    collision_vehicle (once, like any collision), and the car is stopped by it, not through it."""
    env = mjdrive.tasks.load("short_route", seed=0, cameras=False, traffic=1, lights=False, protocol="leaderboard")
    env.task.traffic.config = TrafficConfig(idm=IDMConfig(desired_speed=1e-3, max_acceleration=1e-3))
    env.reset()
    task = env.task
    route_lane = task.network.lanes[task.route.lane_ids[0]]
    ego_s, _, _ = route_lane.local_coordinates(task.world.position[:2])
    parked = task.traffic.vehicles[0]
    parked.lane, parked.s, parked.speed, parked.hidden = route_lane.id, ego_s + 25.0, 0.0, False
    task.world.set_vehicle_poses(task.traffic.poses())
    furthest = 0.0
    for _ in range(80):
        ts = env.step(np.array([0.0, 0.6]))
        s, _, _ = route_lane.local_coordinates(task.world.position[:2])
        furthest = max(furthest, s)
        if ts.last():
            break
    hits = [f for f in task.infractions if f.kind == COLLISION_VEHICLE]
    assert len(hits) == 1 and hits[0].detail == "vehicle 0"
    rear = parked.s - VEHICLE_LENGTH / 2
    assert furthest + EGO_LENGTH / 2 < rear + 0.5  # the bodies touched; the car did not pass through
    assert abs(task.world.forward_speed) < 3.0


def test_vehicles_and_lit_signals_are_seen_by_the_cameras():
    env = mjdrive.tasks.load("short_route", seed=0, camera_size=(256, 144), traffic=1, lights=True)
    env.reset()
    task = env.task
    lane_id, lane = _signalled_approach(env)
    x, y = lane.polyline.point_at(lane.length - 14.0)
    heading = lane.polyline.headings[-1]
    env.physics.place_car(x, y, heading)
    centre = {}
    for state in (RED, GREEN):
        _set_signal(task.traffic, lane_id, state)
        task.traffic.time = 0.0
        task.traffic.vehicles[0].hidden = True
        task.world.set_vehicle_poses(task.traffic.poses())
        centre[state] = task.get_observation(env.physics)["cameras"][1].astype(int)
    # lamps are in the upper half of the picture (the car's own red bonnet is in the lower one)
    red = lambda im: ((im[:72, :, 0] > 180) & (im[:72, :, 1] < 90) & (im[:72, :, 2] < 90)).sum()  # noqa: E731
    green = lambda im: ((im[:72, :, 1] > 180) & (im[:72, :, 0] < 120) & (im[:72, :, 2] < 220)).sum()  # noqa: E731
    assert red(centre[RED]) >= 3 and red(centre[GREEN]) < red(centre[RED])
    assert green(centre[GREEN]) >= 3 and green(centre[RED]) < green(centre[GREEN])
    # a vehicle 10 m ahead in the lane
    v = task.traffic.vehicles[0]
    v.lane, v.s, v.hidden = lane_id, lane.length - 14.0 + 10.0, False
    task.world.set_vehicle_poses(task.traffic.poses())
    with_car = task.get_observation(env.physics)["cameras"][1].astype(int)
    changed = np.abs(with_car - centre[GREEN]).sum(axis=-1) > 30
    assert changed.mean() > 0.01 and changed[:, 96:160].mean() > 3 * changed.mean()  # ahead, in the middle


def test_same_seed_same_traffic_and_other_seeds_differ():
    def run(seed):
        env = mjdrive.tasks.load("short_route_traffic", seed=seed, cameras=False)
        env.reset()
        out = [env.task.traffic.poses()]
        for _ in range(30):
            env.step(np.array([0.0, 0.4, 0.0]))
            out.append(env.task.traffic.poses())
        return np.array(out), env.task.traffic.snapshot()["lights"]

    a, la = run(5)
    b, lb = run(5)
    c, _ = run(6)
    np.testing.assert_array_equal(a, b)
    assert la == lb
    assert not np.array_equal(a[0], c[0])
    assert np.abs(a[-1] - a[0])[:, :2].max() > 5.0  # they drive


def test_vehicles_spawn_away_from_the_ego_and_apart():
    env = mjdrive.tasks.load("short_route_traffic", seed=1, cameras=False)
    env.reset()
    poses = env.task.traffic.poses()
    visible = poses[poses[:, 2] > -1]
    ego = env.task.world.position[:2]
    assert len(visible) >= 15
    assert np.hypot(*(visible[:, :2] - ego).T).min() >= TrafficConfig().spawn_min_distance
    d = np.hypot(*(visible[:, None, :2] - visible[None, :, :2]).transpose(2, 0, 1))
    assert d[~np.eye(len(visible), dtype=bool)].min() >= TrafficConfig().min_spacing - 1e-6


def test_bad_traffic_options_are_refused():
    with pytest.raises(ValueError, match="traffic must be a number"):
        mjdrive.tasks.load("short_route", traffic=-1)
    with pytest.raises(ValueError, match="lighting must be one of"):
        mjdrive.tasks.load("short_route", lighting="midnight")
    with pytest.raises(KeyError, match="town01 only"):
        mjdrive.tasks.load("town02", "short_route_traffic")


@pytest.mark.slow
@pytest.mark.parametrize("task, seeds", [("short_route_traffic", 10), ("long_route_traffic", 1)])
def test_the_expert_drives_its_route_in_traffic_without_infraction(task, seeds):
    """Ten seeds of the short route; one of the long (~40 s; docs/traffic.md has all ten)."""
    for seed in range(seeds):
        env = mjdrive.tasks.load(task, seed=seed, cameras=False)
        run_expert_episode(env, Expert(env, seed=seed))
        assert env.task.status == "completed" and not env.task.infractions, (seed, env.task.infractions)


def test_the_recording_holds_the_vehicles_and_the_lights_on_the_step_timeline(tmp_path):
    import subprocess
    import sys

    from rrd_read import RERUN, rrd_rows

    res = subprocess.run([sys.executable, "-m", "mjdrive.cli", "evaluate", "--agent", "expert", "--task",
                          "short_route_traffic", "--episodes", "1", "--out", str(tmp_path), "--rrd",
                          str(tmp_path / "ev.rrd")], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    results = json.loads((tmp_path / "results.json").read_text())
    episode = results["episodes"][0]
    assert episode["status"] == "completed" and episode["driving_score"] == 100.0
    verify = subprocess.run([RERUN, "rrd", "verify", str(tmp_path / "ev.rrd")], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr
    rows = rrd_rows(tmp_path / "ev.rrd")
    steps = round(episode["duration"] / 0.1)
    assert rows["/world/short_route_traffic_0/traffic/vehicles"] == steps + 1  # the start, then every step
    assert rows["/world/short_route_traffic_0/traffic/lights"] == steps + 1


def test_stalled_and_far_vehicles_are_respawned_near_the_ego_out_of_its_sight(town01):
    lane = town01.road_lanes()[0]
    config = TrafficConfig(stall_time=5.0)
    traffic = Traffic(town01, 0, lights=False, config=config)
    ego_s = 200.0
    ego = lane.polyline.point_at(ego_s)
    heading = lane.polyline.heading_at(ego_s)
    traffic.reset(0, (*ego, heading))
    far_lane = town01.lanes[town01.road_lane_id((0, 4), (1, 4), 0)]
    traffic.vehicles = [Vehicle(lane=lane.id, s=ego_s - 10.0, speed=0.0),  # stuck behind the standing ego car
                        Vehicle(lane=far_lane.id, s=100.0, speed=5.0)]     # kilometres away
    traffic.step(0.1, ego, heading, 0.0)
    assert [v.respawns for v in traffic.vehicles] == [0, 1]
    for _ in range(150):
        traffic.step(0.1, ego, heading, 0.0)
        if traffic.vehicles[0].respawns:
            break
    assert traffic.vehicles[0].respawns == 1
    fwd = np.array([math.cos(heading), math.sin(heading)])
    for x, y, _, _ in traffic.poses():
        rel = np.array([x, y]) - ego
        d = float(np.hypot(*rel))
        assert config.respawn_min_distance <= d <= config.neighbourhood
        assert rel @ fwd < -0.26 * d or d >= config.respawn_hidden_ahead  # behind it, or beyond the draw distance


def test_a_traffic_task_given_a_config_keeps_its_traffic():
    from mjdrive.tasks import TRAFFIC_DEFAULTS, TaskConfig

    env = mjdrive.tasks.load("random_route_traffic", config=TaskConfig(split="eval", cameras=False))
    assert env.task.traffic is not None and env.task.traffic.n == TRAFFIC_DEFAULTS["traffic"]
    assert env.task.brake and env.action_spec().shape == (3,)
    assert mjdrive.tasks.load("short_route_traffic", cameras=False, traffic=5).task.traffic.n == 5
    with pytest.raises(ValueError, match="lights must be True, False or None"):
        mjdrive.tasks.load("short_route", lights="no")


def test_starting_with_the_bumper_past_a_red_stop_line_is_no_infraction_and_running_it_on_the_left_is():
    env = mjdrive.tasks.load("short_route", cameras=False, lights=True)
    env.reset()
    task = env.task
    lane_id, lane = _signalled_approach(env)
    _set_signal(task.traffic, lane_id, RED)
    u = lane.polyline.seg_dir[-1]
    # placed with the front bumper 0.5 m into the junction, as a training restart may place it
    x, y = lane.polyline.points[-1] + u * (0.5 - EGO_LENGTH / 2)
    env.physics.place_car(x, y, lane.polyline.headings[-1])
    task.monitor.reset(0.0, task.world)
    assert not [f for f in task.monitor.check(task.world, task.tracker, 1, 0.0, task.traffic) if f.kind == RED_LIGHT]
    # the same approach driven on the wrong side of the centre line: still that approach's light
    left = np.array([-u[1], u[0]])
    found = []
    for k, s in enumerate(np.arange(-15.0, 1.0, 0.5)):
        x, y = lane.polyline.points[-1] + u * (s - EGO_LENGTH / 2) + left * 3.0
        env.physics.place_car(x, y, lane.polyline.headings[-1])
        if k == 0:
            task.monitor.reset(0.0, task.world)
        found += [f for f in task.monitor.check(task.world, task.tracker, k, 0.1 * k, task.traffic)
                  if f.kind == RED_LIGHT]
    assert len(found) == 1


def test_idm_slows_for_a_turn_gently(town01):
    """v0 falls to the turn speed along a profile IDM can follow at b, not in one step."""
    road = town01.lanes[town01.road_lane_id((1, 1), (1, 2), 0)]
    turn = next(lid for lid in road.successors if town01.lanes[lid].turn == "left")
    traffic = Traffic(town01, 0, lights=False)
    traffic.reset(0, (0.0, 0.0, 0.0))
    traffic.vehicles = [Vehicle(lane=road.id, s=road.length - 60.0, speed=8.0, plan=[turn])]
    speeds = []
    for _ in range(100):
        traffic.step(0.1, (-1e4, -1e4), 0.0, 0.0)
        speeds.append(traffic.vehicles[0].speed)
        if traffic.vehicles[0].lane != road.id:
            break
    decelerations = -np.diff(speeds) / 0.1
    assert decelerations.max() < 2 * IDMConfig().comfortable_deceleration  # not the 8 m/s² cap
    assert speeds[-1] < 0.75 * IDMConfig().desired_speed  # IDM's free-road term lags v0 a little


def test_without_lights_one_approach_at_a_time_enters_a_free_junction(town01):
    node = next(n for n in town01.nodes if len(town01.neighbours(n)) == 4)
    a, b = town01.neighbours(node)[:2]
    traffic = Traffic(town01, 0, lights=False)
    traffic.reset(0, (0.0, 0.0, 0.0))
    lanes = [town01.lanes[town01.road_lane_id(src, node, 0)] for src in (a, b)]
    traffic.vehicles = [Vehicle(lane=lane.id, s=lane.length - 12.0, speed=4.0) for lane in lanes]
    inside_together = entered = 0
    for _ in range(200):
        traffic.step(0.1, (-1e4, -1e4), 0.0, 0.0)
        inside = [town01.lanes[v.lane].junction == node for v in traffic.vehicles]
        inside_together += all(inside)
        entered = max(entered, sum(inside))
    assert entered == 1 and inside_together == 0
    assert all(town01.lanes[v.lane].kind == "road" and town01.lanes[v.lane].edge[0] == node
               for v in traffic.vehicles)  # both crossed in the end


def test_the_gymnasium_picture_shows_the_task_s_look_and_lamps():
    """render() applies the task's decor: a dusk env drawn after a default one in the same
    process is darker (the render model is shared), and the default one is unchanged by it."""
    import gymnasium

    import mjdrive.gym

    mjdrive.gym.register_envs()
    plain = gymnasium.make("mjdrive/ShortRouteTraffic-v0", render_mode="rgb_array", cameras=False)
    dusk = gymnasium.make("mjdrive/ShortRouteTraffic-v0", render_mode="rgb_array", cameras=False, lighting="dusk")
    plain.reset(seed=0)
    dusk.reset(seed=0)
    before = plain.render().astype(float)
    dark = dusk.render().astype(float)
    after = plain.render().astype(float)
    assert dark.mean() < 0.8 * before.mean()
    np.testing.assert_array_equal(before, after)

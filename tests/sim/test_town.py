import math

import numpy as np
import pytest

from mjdrive.sim.town import RoadNetwork, TownSpec, get_town
from mjdrive.sim.town.mjcf import generate_buildings
from mjdrive.sim.world import World, build_world_xml


def test_same_spec_same_mjcf_and_seed_changes_it():
    spec = get_town("town02")
    assert build_world_xml(spec) == build_world_xml(TownSpec(**spec.to_dict()))
    other = TownSpec(**{**spec.to_dict(), "seed": spec.seed + 1})
    assert build_world_xml(other) != build_world_xml(spec)


def test_bad_spec_is_refused_with_the_fix():
    with pytest.raises(ValueError, match="block_length"):
        TownSpec(block_length=10.0)
    with pytest.raises(KeyError, match="town01"):
        get_town("no_such_town")


def test_intersections_are_four_way_and_t(town01):
    degrees = {n: len(town01.neighbours(n)) for n in town01.nodes}
    assert 4 in degrees.values() and 3 in degrees.values()


def test_lane_local_coordinates(town01):
    lane = town01.lanes[town01.road_lane_id((3, 0), (3, 1), 0)]  # northbound, east half
    x = 1200 + 1.75 + 0.5  # half a metre right of the lane centre
    s, r, err = lane.local_coordinates((x, 100.0), heading=math.pi / 2 + 0.1)
    assert s == pytest.approx(100.0 - town01.spec.junction_half_size)
    assert r == pytest.approx(-0.5)
    assert err == pytest.approx(0.1)


def test_lane_and_drivable_queries(town01):
    assert town01.lane_at((1201.0, 100.0)).id == town01.road_lane_id((3, 0), (3, 1), 0)
    assert town01.lane_at((1199.0, 100.0)).id == town01.road_lane_id((3, 1), (3, 0), 0)
    assert town01.lane_at((1200.0, 400.0)) is None and town01.junction_at((1200.0, 400.0)) == (3, 1)
    assert town01.is_drivable((1201.0, 100.0))
    assert not town01.is_drivable((1210.0, 100.0))  # on the sidewalk
    assert not town01.is_drivable((600.0, 600.0))  # inside a block


def test_junction_connectors_and_successors(town01):
    lane = town01.lanes[town01.road_lane_id((1, 1), (1, 2), 0)]
    turns = sorted(town01.lanes[s].turn for s in lane.successors)
    assert turns == ["left", "right", "straight"]
    path = town01.shortest_path(lane.id, town01.road_lane_id((1, 2), (0, 2), 0))
    assert town01.lanes[path[1]].turn == "left"


def test_two_lane_towns_connect_lanes():
    net = RoadNetwork(TownSpec(seed=3, grid=(3, 3), block_length=150.0, lanes_per_direction=2))
    lane = net.lanes[net.road_lane_id((1, 0), (1, 1), 1)]
    assert lane.left == net.road_lane_id((1, 0), (1, 1), 0)
    assert any(net.lanes[s].turn == "right" for s in lane.successors)


def test_buildings_stay_off_the_roads(town01):
    buildings = generate_buildings(town01)
    assert len(buildings) > 200
    rng = np.random.default_rng(0)
    for b in rng.choice(len(buildings), 100, replace=False):
        lo, hi = buildings[b].lo, buildings[b].hi
        for p in ((lo[0], lo[1]), (hi[0], hi[1]), ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2)):
            assert not town01.is_drivable(p)


def test_static_geometry_is_merged_and_culled():
    import mujoco

    from mjdrive.rules.route import short_route
    from mjdrive.sim.sensors import CameraConfig, CameraRig

    world = World.from_spec("town01")
    m = world.model
    visual = [g for g in range(m.ngeom) if m.geom_contype[g] == 0 and m.geom_group[g] < 3]
    collision = [g for g in range(m.ngeom) if m.geom_group[g] == 3]
    n_buildings = len(generate_buildings(world.network))
    assert len(visual) < n_buildings < len(collision)  # merged visuals, real collision boxes
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MESH, "markings") >= 0
    # what a camera draws stays small whatever the size of the town
    world.place_car(*short_route(world.network).start_pose(0))
    rig = CameraRig(m, CameraConfig(width=64, height=36))
    for cam in rig.camera_ids:
        rig.culler.apply(m, world.data, cam)
        rig.renderer.update_scene(world.data, camera=cam, scene_option=rig._scene_option)
        assert rig.renderer.scene.ngeom < 150
    rig.culler.restore(m)
    rig.close()


def test_town02_is_a_smaller_other_town_that_holds_every_held_out_route(town01):
    from mjdrive.rules.route import EVAL_SEEDS, RANDOM_ROUTE_LENGTH, random_route

    spec = get_town("town02")
    assert spec.grid != town01.spec.grid and spec.seed != town01.spec.seed
    net = RoadNetwork(spec)
    extent = np.ptp([net.node_position(n) for n in net.nodes], axis=0)
    assert np.all(extent <= 200.0) and np.all(extent > 150.0)  # CARLA's Town02 is about 200 x 200 m
    assert np.all(np.ptp([town01.node_position(n) for n in town01.nodes], axis=0) > 1000.0)
    assert len(generate_buildings(net)) != len(generate_buildings(town01))
    routes = [random_route(net, s) for s in EVAL_SEEDS]
    assert all(RANDOM_ROUTE_LENGTH[0] <= r.length <= RANDOM_ROUTE_LENGTH[1] and r.turns for r in routes)
    assert len({round(r.length, 3) for r in routes}) == len(routes)  # twenty different routes
    assert [r.dense.tolist() for r in routes[:3]] != [random_route(town01, s).dense.tolist() for s in EVAL_SEEDS[:3]]


def test_the_expert_drives_town02_held_out_routes_without_infraction():
    import mjdrive.tasks
    from mjdrive.bench.evaluate import ExpertAgent, run_episode
    from mjdrive.rules.scoring import score_episode

    env = mjdrive.tasks.load("town02", "random_route", seed=0, split="eval", cameras=False, protocol="leaderboard")
    agent = ExpertAgent()
    agent.setup({"seed": 0})
    for k in range(4):
        record, status = run_episode(env, agent, seed=k)
        assert record.route.name == f"random_route_{1_000_000 + k}"
        assert status == "completed" and not record.infractions, (k, status, record.infractions[:1])
        assert score_episode(record)["driving_score"] == 100.0


@pytest.mark.parametrize("town", ["town01", "town02"])
def test_the_batched_road_queries_answer_as_the_per_point_ones(town):
    from mjdrive.sim.town.spec import get_town

    net = RoadNetwork(get_town(town))
    xmin, ymin, xmax, ymax = net.bounds
    rng = np.random.default_rng(0)
    scattered = np.column_stack([rng.uniform(xmin - 20, xmax + 20, 20_000), rng.uniform(ymin - 20, ymax + 20, 20_000)])
    B, nx = net.spec.block_length, net.spec.grid[0]
    edges = (0.0, net.spec.junction_half_size, net.spec.road_half_width, 3.5, 12.0)  # on and around the boundaries
    near = np.array([[i * B + sx * dx, j * B + sy * dy] for i in range(-1, nx + 1) for j in range(-1, net.spec.grid[1] + 1)
                     for dx in edges for dy in edges for sx in (-1, 1) for sy in (-1, 1)])
    points = np.concatenate([scattered, near])
    assert (net.in_junctions(points) == [net.junction_at(p) is not None for p in points]).all()
    drivable = net.drivable(points)
    assert (drivable == [net.is_drivable(p) for p in points]).all()
    assert 0.01 < drivable.mean() < 0.9  # both answers occur

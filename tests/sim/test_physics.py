"""DrivingPhysics: dm_control's rendering path shows the whole town; named car methods; divergence."""

import math

import numpy as np
import pytest
from dm_control.mujoco import Physics
from dm_control.mujoco.wrapper import MjvOption

import mjdrive.tasks
from mjdrive.sim.physics import DrivingPhysics
from mjdrive.sim.sensors import CAMERA_NAMES


@pytest.fixture(scope="module")
def env():
    env = mjdrive.tasks.load("short_route", seed=0, camera_size=(96, 54))
    env.reset()
    for _ in range(15):
        env.step(np.array([0.0, 0.6]))
    return env


def test_the_task_steps_a_driving_physics_with_named_car_methods(env):
    physics = env.physics
    assert isinstance(physics, DrivingPhysics) and isinstance(physics, Physics)
    car = physics.model.name2id("car", "body")
    np.testing.assert_array_equal(physics.car_position(), physics.data.xpos[car])
    xmat = physics.data.xmat[car]
    assert physics.car_heading() == pytest.approx(math.atan2(xmat[3], xmat[0]))
    assert physics.car_speed() > 1.0  # 1.5 s of throttle
    other = mjdrive.tasks.load("short_route", seed=0, cameras=False)
    x, y, heading = other.task.route.start_pose(10)  # on the road, clear of the curbs
    other.physics.place_car(x, y, heading, speed=3.0)
    np.testing.assert_allclose(other.physics.car_position()[:2], [x, y])
    assert other.physics.car_heading() == pytest.approx(heading)
    np.testing.assert_allclose(other.physics.car_velocity()[:2], [3 * math.cos(heading), 3 * math.sin(heading)],
                               atol=1e-9)
    assert other.physics.car_corners().shape == (4, 2) and other.physics.static_contacts() == []
    other.physics.place_car(x + 20 * math.sin(heading), y - 20 * math.cos(heading), heading)  # 20 m right: kerb
    assert {kind for kind, _ in other.physics.static_contacts()} <= {"curb", "building"}


def test_physics_render_draws_the_town_and_matches_the_gymnasium_picture(env):
    import gymnasium

    physics = env.physics
    full = physics.render(240, 320, camera_id="chase")
    bare = Physics.render(physics, 240, 320, camera_id="chase")  # the stepped model alone: no town meshes
    assert full.shape == (240, 320, 3) and full.dtype == np.uint8
    differs = np.abs(full.astype(int) - bare.astype(int)).max(-1) > 30
    assert differs.mean() > 0.2, "the town (road, markings, buildings) is missing from physics.render"
    assert physics.render(240, 320, camera_id=physics.model.name2id("chase", "camera")).tobytes() == full.tobytes()

    g = gymnasium.make("mjdrive/ShortRoute-v0", render_mode="rgb_array", render_size=(320, 240),
                       camera_size=(96, 54))
    g.reset(seed=0)
    inner = g.unwrapped.dm_env
    inner.set_state(env.get_state())
    picture = g.render()
    g.close()
    assert picture.shape == full.shape
    assert np.abs(picture.astype(int) - full.astype(int)).mean() < 1.0


def test_depth_and_segmentation_come_from_the_full_model(env):
    physics = env.physics
    depth = physics.render(60, 80, camera_id="cam_center", depth=True)
    seg = physics.render(60, 80, camera_id="cam_center", segmentation=True)
    assert depth.shape == (60, 80) and np.isfinite(depth).all() and depth.min() > 0
    ids = set(np.unique(seg[..., 0]).tolist()) - {-1}
    assert max(ids) >= physics.model.ngeom, "segmentation should see the full model's visual geoms"


def test_task_cameras_equal_a_full_model_render_pixel_for_pixel():
    """The frontal rig (one sized context, chunk culling, wheels hidden) against dm_control's
    own render of the full model with the same visible groups and no culling, along the route:
    identical without the draw distance, and the draw distance leaves out only a few distant
    pixels above the horizon."""
    env = mjdrive.tasks.load("long_route", seed=0, camera_size=(96, 54))
    env.reset()
    physics, culler = env.physics, env.task.rig.culler
    option = MjvOption()
    option.geomgroup[:] = [1, 1, 0, 0, 0, 0]
    draw_distance = culler.max_range
    for index in (0, 150, 300, 450, 600):
        physics.place_car(*env.task.route.start_pose(index))
        for max_range, allowed in ((np.inf, 0.0), (draw_distance, 0.05)):
            culler.max_range = max_range
            images = env.task.get_observation(physics)["cameras"]
            for k, name in enumerate(CAMERA_NAMES):
                reference = physics.render(54, 96, camera_id=name, scene_option=option)
                differs = (images[k] != reference).any(-1)
                assert differs.mean() <= allowed, (index, name, max_range, differs.mean())
                if max_range != np.inf and differs.any():  # only far away: above the horizon
                    rows = np.nonzero(differs)[0]
                    assert 54 // 3 <= rows.min() and rows.max() < 54 // 2 + 2, (index, name, rows)


def test_a_divergence_is_caught_in_the_physics_step_and_ends_the_episode():
    env = mjdrive.tasks.load("short_route", seed=0, cameras=False)
    env.reset()
    env.physics.data.qvel[:] = 1e12
    env.physics.step(10)
    assert env.physics.divergence
    env.reset()
    assert env.physics.divergence is None
    env.physics.data.qacc_warmstart[:] = np.nan  # MuJoCo's own warning path: dm_control's PhysicsError
    env.physics.data.qpos[2] = np.nan
    ts = env.step(np.array([0.0, 0.5]))
    assert ts.last() and ts.discount == 0.0 and env.task.infractions[-1].kind == "physics_divergence"
    assert all(np.isfinite(v).all() for v in ts.observation.values())


def test_the_full_model_option_steps_the_town_for_tools_that_draw_physics_model():
    light = mjdrive.tasks.load("short_route", seed=0, cameras=False)
    full = mjdrive.tasks.load("short_route", seed=0, cameras=False, full_model=True)
    for env in (light, full):
        env.reset()
        for _ in range(5):
            env.step(np.array([0.0, 0.5]))
    assert full.physics.model.ngeom > light.physics.model.ngeom  # the visual meshes are in the stepped model
    np.testing.assert_allclose(full.physics.car_position(), light.physics.car_position(), atol=1e-6)
    picture = full.physics.render(120, 160, camera_id="chase")
    bare = Physics.render(full.physics, 120, 160, camera_id="chase")  # what dm_control.viewer draws
    assert np.array_equal(picture, bare)
    assert np.array_equal(picture, light.physics.render(120, 160, camera_id="chase"))


def test_the_ground_collides_as_a_plane_and_is_drawn_as_a_box():
    import mujoco

    env = mjdrive.tasks.load("short_route", seed=0, cameras=False, full_model=True)
    model = env.physics.model.ptr
    ground, drawn = model.geom("ground"), model.geom("ground_visual")
    assert ground.type[0] == mujoco.mjtGeom.mjGEOM_PLANE and ground.contype[0] and ground.group[0] == 3  # not drawn
    assert drawn.type[0] == mujoco.mjtGeom.mjGEOM_BOX and not drawn.contype[0] and not drawn.conaffinity[0]
    assert drawn.pos[2] + drawn.size[2] == pytest.approx(ground.pos[2]) == 0.0  # the box's top is the plane
    light = mjdrive.tasks.load("short_route", seed=0, cameras=False).physics.model.ptr
    assert light.geom("ground").type[0] == mujoco.mjtGeom.mjGEOM_PLANE
    with pytest.raises(KeyError):
        light.geom("ground_visual")  # the stepped model has no visual geoms
    env.reset()
    for _ in range(10):
        env.step(np.array([0.0, 0.0]))
    wheels = [g for g in range(model.ngeom) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_ELLIPSOID]
    data = env.physics.data.ptr
    on_ground = {g for c in data.contact[:data.ncon] for g in (c.geom1, c.geom2) if ground.id in (c.geom1, c.geom2)}
    assert set(wheels) <= on_ground  # all four wheels stand on it

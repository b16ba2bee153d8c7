"""Lighting presets and random lighting: real renders of the short route's start, small images."""

import dataclasses
import json
import math

import mujoco
import numpy as np
import pytest

from mjdrive.utils.errors import UnknownNameError, UsageError
from mjdrive.sim.lighting import FOG_PROBABILITY, LIGHTINGS, RANDOM_RANGES, Lighting, lighting
from mjdrive.rules.route import short_route
from mjdrive.sim.sensors import CameraConfig, RenderQuality, make_renderer
from mjdrive.sim.world import World, compiled_model, world_xml

W, H = 96, 54


@pytest.fixture(scope="module")
def scene(town01):
    xml = world_xml(town01.spec, CameraConfig(width=W, height=H), RenderQuality(), "town01", True)
    model = compiled_model(xml)
    data = mujoco.MjData(model)
    world = World(model, data, town01)
    world.place_car(*short_route(town01).start_pose(0))
    mujoco.mj_forward(model, data)
    renderer = make_renderer(model, W, H)
    option = mujoco.MjvOption()
    option.geomgroup[:] = [1, 1, 0, 0, 0, 0]  # as the camera rig: no wheels, no collision boxes

    def render(light=None, target=renderer):
        if light is not None:
            light.apply(model, data)
            light.apply_renderer(target)
        target.update_scene(data, camera="cam_center", scene_option=option)
        return target.render().astype(np.int32)

    # the image before any lighting was ever applied, and per-pixel depth and geom ids
    plain = render()
    renderer.enable_depth_rendering()
    renderer.update_scene(data, camera="cam_center", scene_option=option)
    depth = renderer.render().copy()
    renderer.disable_depth_rendering()
    renderer.enable_segmentation_rendering()
    renderer.update_scene(data, camera="cam_center", scene_option=option)
    seg = renderer.render()[..., 0].copy()
    renderer.disable_segmentation_rendering()
    sky = seg == mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "sky_visual")
    yield dict(xml=xml, model=model, data=data, renderer=renderer, option=option, render=render,
               plain=plain, depth=depth, sky=sky)
    lighting("default").apply(model, data)  # the model is shared with later tests
    renderer.close()


def test_scene_has_near_and_far_parts_and_sky(scene):
    assert scene["sky"].mean() > 0.05
    assert (scene["depth"] < 20).mean() > 0.2 and (scene["depth"] > 200).mean() > 0.05


def test_default_equals_the_world_xml_values(town01):
    xml = world_xml(town01.spec, CameraConfig(width=W, height=H), RenderQuality(), "town01", True)
    fresh = mujoco.MjModel.from_xml_string(xml)  # models no lighting has touched
    probe = mujoco.MjModel.from_xml_string(xml)
    lighting("dusk").apply(probe)
    lighting("default").apply(probe)

    def values(m):
        return [m.vis.headlight.ambient, m.vis.headlight.diffuse, m.vis.headlight.specular,
                m.light_diffuse, m.light_dir, m.light_specular, m.mat_rgba, m.mat_emission,
                np.array([m.vis.map.fogstart, m.vis.map.fogend]), m.vis.rgba.fog]

    for a, b in zip(values(fresh), values(probe)):
        np.testing.assert_array_equal(a, b)
    assert fresh.vis.map.fogstart * fresh.stat.extent == Lighting().fog_start_m


def test_default_renders_as_no_lighting_at_all(scene):
    render, plain = scene["render"], scene["plain"]
    np.testing.assert_array_equal(render(lighting("default")), plain)
    for name in ("dusk", "overcast", "noon"):  # idempotent: no trace of what came before
        assert not np.array_equal(render(lighting(name)), plain)
        np.testing.assert_array_equal(render(lighting("default")), plain)
    render(lighting("random", 3))
    np.testing.assert_array_equal(render(lighting("default")), plain)


def test_dusk_is_darker_than_noon(scene):
    noon, dusk = scene["render"](lighting("noon")), scene["render"](lighting("dusk"))
    assert dusk.mean() < 0.75 * noon.mean()
    sky = scene["sky"]
    r, g, b = (dusk[sky][:, k].mean() for k in range(3))
    assert r > g and r > b  # orange-pink sky
    r, g, b = (noon[sky][:, k].mean() for k in range(3))
    assert b > r + 40  # blue sky


def test_overcast_is_flatter_and_greyer_than_noon(scene):
    noon, over = scene["render"](lighting("noon")), scene["render"](lighting("overcast"))

    def contrast(img):  # RMS contrast of the grey image
        grey = img.mean(-1)
        return grey.std() / grey.mean()

    assert contrast(over) < contrast(noon)  # flatter (0.94 of it here)
    sky = scene["sky"]

    def chroma(img):
        px = img[sky]
        return (px.max(-1) - px.min(-1)).mean()

    assert chroma(over) < 0.5 * chroma(noon)  # greyer sky


def test_fog_pulls_far_pixels_towards_the_fog_colour(scene):
    render, depth = scene["render"], scene["depth"]
    foggy = lighting("overcast")
    clear = dataclasses.replace(foggy, fog=False)
    with_fog, without = render(foggy), render(clear)
    colour = np.array(foggy.fog_rgba[:3]) * 255
    far = depth > foggy.fog_end_m
    near = depth < foggy.fog_start_m
    d_with = np.abs(with_fog[far] - colour).sum(-1).mean()
    d_without = np.abs(without[far] - colour).sum(-1).mean()
    assert d_with < 6 < d_without  # fully fogged beyond fog_end_m
    assert np.abs(with_fog[near] - without[near]).max() <= 2  # untouched before fog_start_m


def test_fog_distances_are_metres(scene):
    """A thin fog wall at 50 m: nearer pixels unchanged, farther ones pure fog colour (were the
    distances taken as multiples of the extent, 40 m, the wall would lie 2 km away)."""
    render, depth = scene["render"], scene["depth"]
    wall = Lighting(fog=True, fog_start_m=49.0, fog_end_m=51.0, fog_rgba=(0.2, 0.9, 0.1, 1.0))
    img = render(wall)
    colour = np.array(wall.fog_rgba[:3]) * 255
    assert np.abs(img[depth > 55] - colour).max() <= 3
    near = depth < 45
    assert np.abs(img[near] - scene["plain"][near]).max() <= 2
    render(lighting("default"))


def test_a_renderer_created_later_agrees(scene):
    """Fog distances live in each renderer's context: an existing renderer, once updated by
    apply_renderer, draws what a renderer created after the change draws."""
    light = lighting("dusk")
    old = scene["render"](light)
    late = make_renderer(scene["model"], W, H)
    try:
        new = scene["render"](light, target=late)
    finally:
        late.close()
    np.testing.assert_array_equal(old, new)
    scene["render"](lighting("default"))


def test_scene_flag_survives_update_scene(scene):
    renderer = scene["renderer"]
    lighting("dusk").apply_scene(renderer.scene)
    renderer.update_scene(scene["data"], camera="cam_center", scene_option=scene["option"])
    assert renderer.scene.flags[mujoco.mjtRndFlag.mjRND_FOG] == 1
    lighting("default").apply_scene(renderer.scene)
    assert renderer.scene.flags[mujoco.mjtRndFlag.mjRND_FOG] == 0


def test_sun_direction_reaches_data(scene):
    model, data = scene["model"], scene["data"]
    sun = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_LIGHT, "sun")
    light = lighting("dusk")
    light.apply(model)
    mujoco.mj_camlight(model, data)
    expected = np.array(light.sun_direction) / np.linalg.norm(light.sun_direction)
    np.testing.assert_allclose(data.light_xdir[sun], expected, atol=1e-12)
    lighting("default").apply(model, data)  # with data: written at once, as mj_camlight would
    written = data.light_xdir[sun].copy()
    np.testing.assert_allclose(written, model.light_dir[sun], atol=1e-12)
    mujoco.mj_camlight(model, data)
    np.testing.assert_array_equal(data.light_xdir[sun], written)


def test_random_is_seeded(scene):
    a, b, c = lighting("random", 11), lighting("random", 11), lighting("random", 12)
    assert a == b and a != c
    assert lighting("random", np.random.default_rng(5)) == lighting("random", np.random.default_rng(5))
    assert lighting("random", np.random.RandomState(5)) == lighting("random", np.random.RandomState(5))
    render = scene["render"]
    np.testing.assert_array_equal(render(a), render(b))
    assert not np.array_equal(render(a), render(c))
    render(lighting("default"))


def test_random_values_lie_in_the_documented_ranges():
    rng = np.random.default_rng(0)
    draws = [lighting("random", rng) for _ in range(50)]
    assert len(set(draws)) == 50
    lo, hi = RANDOM_RANGES["ambient"]
    eps = 1e-5
    fogs = 0
    for d in draws:
        assert d.name == "random"
        assert lo - eps <= d.headlight_ambient[0] <= hi + eps and len(set(d.headlight_ambient)) == 1
        h_lo, h_hi = RANDOM_RANGES["headlight"]
        assert h_lo - eps <= d.headlight_diffuse[0] <= h_hi + eps
        s_lo, s_hi = RANDOM_RANGES["sun_intensity"]
        assert 0.30 * s_lo - eps <= min(d.sun_diffuse) and max(d.sun_diffuse) <= s_hi + eps
        x, y, z = d.sun_direction
        elevation = math.degrees(math.asin(-z / math.sqrt(x * x + y * y + z * z)))
        e_lo, e_hi = RANDOM_RANGES["sun_elevation_deg"]
        assert e_lo - 1e-3 <= elevation <= e_hi + 1e-3
        assert all(0 <= v <= 1 for v in d.sky_rgba) and d.sky_rgba[3] == 1.0
        m_lo, m_hi = RANDOM_RANGES["sky_emission"]
        assert m_lo - eps <= d.sky_emission <= m_hi + eps
        f_lo, f_hi = RANDOM_RANGES["fog_start_m"]
        assert f_lo - 1e-3 <= d.fog_start_m <= f_hi + 1e-3
        depth_lo, depth_hi = RANDOM_RANGES["fog_depth_m"]
        assert depth_lo - 1e-2 <= d.fog_end_m - d.fog_start_m <= depth_hi + 1e-2
        assert all(0 <= v <= 1 for v in d.fog_rgba)
        fogs += d.fog
    assert 0.2 * 50 < fogs < 0.8 * 50  # FOG_PROBABILITY of 0.5
    assert FOG_PROBABILITY == 0.5


def test_unknown_name_lists_the_valid_ones():
    with pytest.raises(UnknownNameError) as err:
        lighting("midnight")
    message = str(err.value)
    assert "midnight" in message and all(name in message for name in LIGHTINGS)
    assert isinstance(err.value, KeyError)
    with pytest.raises(UsageError):
        lighting("random", rng="seven")


def test_presets_and_records():
    assert set(LIGHTINGS) == {"default", "noon", "dusk", "overcast", "random"}
    for name in LIGHTINGS:
        light = lighting(name, rng=0)
        assert light.name == name
        record = light.to_dict()
        text = json.dumps(record, allow_nan=False)
        assert Lighting.from_dict(json.loads(text)) == light
    assert lighting("default") == Lighting()
    assert lighting("noon").fog is False and lighting("dusk").fog and lighting("overcast").fog
    assert lighting(lighting("dusk")) == lighting("dusk")


def test_invalid_values_are_refused():
    with pytest.raises(UsageError):
        Lighting(headlight_ambient=(-0.1, 0.2, 0.2))
    with pytest.raises(UsageError):
        Lighting(sky_rgba=(0.5, 0.5, 0.5))
    with pytest.raises(UsageError):
        Lighting(fog_start_m=100.0, fog_end_m=50.0)
    with pytest.raises(UsageError):
        Lighting(sun_direction=(0.0, 0.0, 0.0))
    with pytest.raises(UsageError):
        Lighting.from_dict({"colour": 1})

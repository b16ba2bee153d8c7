import os
import subprocess
import sys

import numpy as np
import pytest

from mjdrive.rules.route import short_route
from mjdrive.sim.sensors import CameraConfig, CameraRig
from mjdrive.sim.world import World


@pytest.fixture(scope="module")
def images(town01):
    world = World.from_spec("town01")
    world.place_car(*short_route(town01).start_pose(0))
    rig = CameraRig(world.model, CameraConfig())
    out = rig.render(world.data)
    rig.close()
    return out


def test_three_cameras_with_the_town_in_view(images):
    assert images.shape == (3, 144, 256, 3) and images.dtype == np.uint8
    for img in images:
        assert img.std() > 20  # not a blank frame
    assert not np.array_equal(images[0], images[2])


def test_markings_visible_in_the_centre_camera(images):
    road = images[1, 100:, 60:200].astype(int)
    white = (road.min(axis=-1) > 200).mean()
    dark = (road.max(axis=-1) < 90).mean()
    assert dark > 0.3  # asphalt
    assert white > 0.005  # lane markings


def test_sky_and_buildings_above_the_horizon(images):
    upper = images[1, :50].astype(int)
    bluish = ((upper[..., 2] > upper[..., 0] + 20)).mean()
    assert bluish > 0.05
    assert upper.std() > 15  # buildings break the sky


def test_missing_backend_gives_one_clear_error():
    code = ("import mjdrive, mujoco\n"
            "from mjdrive.sim.sensors import CameraRig, CameraConfig\n"
            "m = mujoco.MjModel.from_xml_string('<mujoco><worldbody/></mujoco>')\n"
            "CameraRig(m, CameraConfig())\n")
    env = {**os.environ, "MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"}
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    if res.returncode == 0:
        pytest.skip("OSMesa is installed here: the fallback renders")
    assert "RenderingUnavailable" in res.stderr or "libosmesa6" in res.stderr, res.stderr[-2000:]
    assert "apt-get install" in res.stderr

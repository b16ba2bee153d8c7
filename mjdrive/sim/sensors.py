"""Sensors: the frontal camera rig and its off-screen renderer, speed and GPS."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mjdrive.sim import glcheck
from mjdrive.sim.gl import check_rendering_possible, rendering_error
from mjdrive.utils.errors import UsageError

CAMERA_NAMES = ("cam_left", "cam_center", "cam_right")
# Draw distance of the other vehicles and the signal heads, metres: a car at 150 m is about two
# pixels wide in a 256-pixel image, and every drawn geom costs a CPU rasteriser its vertices
# (see ChunkCuller).
SMALL_RANGE = 150.0


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """The three frontal cameras (left, centre, right), as in the paper's authors' code."""

    width: int = 256
    """Image width in pixels (the paper: 256)."""
    height: int = 144
    """Image height in pixels (the paper: 144)."""
    yaws_deg: tuple[float, float, float] = (45.0, 0.0, -45.0)
    """Yaw of the left, centre and right camera, degrees, positive to the left (CARLA's
    -45/0/+45 with its clockwise-positive yaw)."""
    fov_deg: float = 90.0
    """Horizontal field of view, degrees (CARLA's convention; MuJoCo's fovy is derived)."""
    mount: tuple[float, float, float] = (1.0, 0.0, 1.25)
    """Camera position in the car frame (x forward, z up from axle height), near the windscreen."""
    pitch_deg: float = -2.0
    """Downward tilt of every camera, degrees (negative looks down)."""

    def __post_init__(self):
        if self.width < 8 or self.height < 8:
            raise UsageError(f"camera size must be at least 8x8, got {self.width}x{self.height}")
        if not 1.0 < self.fov_deg < 179.0:
            raise UsageError(f"fov_deg must be in (1, 179), got {self.fov_deg}")

    @property
    def fovy_deg(self) -> float:
        half = math.radians(self.fov_deg) / 2
        return math.degrees(2 * math.atan(math.tan(half) * self.height / self.width))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "CameraConfig":
        data = dict(data)
        data["yaws_deg"] = tuple(data["yaws_deg"])
        data["mount"] = tuple(data["mount"])
        return cls(**data)


@dataclasses.dataclass(frozen=True)
class RenderQuality:
    """Visual quality. The defaults are chosen for speed on a CPU rasteriser (llvmpipe):
    shadows and multisampling multiply frame cost by ~40 there."""

    shadow_size: int = 0
    """Shadow map size; 0 disables shadows. 4096 is MuJoCo's default."""
    multisamples: int = 0
    """Off-screen MSAA samples; 0 disables. 4 is MuJoCo's default."""

    @classmethod
    def pretty(cls) -> "RenderQuality":
        """MuJoCo's default look, for pictures rather than training."""
        return cls(shadow_size=4096, multisamples=4)


def camera_xml(config: CameraConfig) -> list[str]:
    """MJCF <camera> elements for the rig, to be placed in the car body."""
    out = []
    px, py, pz = config.mount
    pitch = math.radians(config.pitch_deg)
    for name, yaw_deg in zip(CAMERA_NAMES, config.yaws_deg):
        yaw = math.radians(yaw_deg)
        fwd = np.array([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch), math.sin(pitch)])
        right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
        up = np.cross(right, fwd)
        out.append(
            f'<camera name="{name}" pos="{px:.3f} {py:.3f} {pz:.3f}" fovy="{config.fovy_deg:.4f}" '
            f'xyaxes="{right[0]:.6f} {right[1]:.6f} {right[2]:.6f} {up[0]:.6f} {up[1]:.6f} {up[2]:.6f}"/>'
        )
    # chase camera, for pictures and rerun (not part of the observation)
    out.append('<camera name="chase" pos="-9 0 4.5" xyaxes="0 -1 0 0.42 0 0.91" fovy="60"/>')
    return out


def make_renderer(model, width: int, height: int):
    """A mujoco.Renderer whose off-screen buffer is exactly width x height.

    MuJoCo allocates the buffer at the model's offwidth x offheight; clearing a buffer larger
    than the image costs real time on a CPU rasteriser, so it is sized to the image here.
    """
    import mujoco

    check_rendering_possible()
    glcheck.check_can_create_context()  # a forked child would deadlock in mjr_makeContext
    g = model.vis.global_
    saved = (g.offwidth, g.offheight)
    g.offwidth, g.offheight = width, height
    glcheck.note_gl_context()
    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as exc:  # any backend failure: missing library, no device, too large...
        raise rendering_error(exc, width, height) from exc
    finally:
        g.offwidth, g.offheight = saved


class StateMirror:
    """Keeps a render model's data in step with a physics model's state.

    The tasks step a model without the town's visual meshes; rendering copies the (identical)
    joint state into the full model and recomputes poses there, once per frame instead of once
    per physics substep.
    """

    def __init__(self, render_model):
        import mujoco

        self.model = render_model
        self.data = mujoco.MjData(render_model)

    def update(self, src_data):
        import mujoco

        if src_data.qpos.shape != self.data.qpos.shape:
            raise UsageError("render and physics models differ in their joints")
        self.data.qpos[:] = src_data.qpos
        self.data.qvel[:] = src_data.qvel
        self.data.time = src_data.time
        if self.model.nmocap:  # the other vehicles
            self.data.mocap_pos[:] = src_data.mocap_pos
            self.data.mocap_quat[:] = src_data.mocap_quat
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        return self.data


class CameraRig:
    """Renders the three frontal cameras with one off-screen context.

    One mujoco.Renderer serves all three views: the scene is rebuilt per camera (cheap, few
    geoms thanks to merged meshes) and the pixels are read into a preallocated array. `model` is
    the full (visual) model; `render(data)` takes the state of any model with the same joints.
    """

    def __init__(self, model, config: CameraConfig):
        import mujoco

        self.config = config
        self.renderer = make_renderer(model, config.width, config.height)
        self.mirror = StateMirror(model)
        self.model = model
        self.camera_ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, n) for n in CAMERA_NAMES]
        self._scene_option = mujoco.MjvOption()
        # group 2 = wheels (hidden under the hood), group 3 = collision boxes
        self._scene_option.geomgroup[:] = [1, 1, 0, 0, 0, 0]
        self.culler = ChunkCuller(model, config)

    def render(self, data, decor=()) -> np.ndarray:
        """(3, H, W, 3) uint8: left, centre, right. `decor`: objects whose `apply(model)` sets
        what changes between frames in the render model (signal lamps, lighting) and whose
        `apply_renderer(renderer)` sets what a renderer holds itself (fog)."""
        out = np.empty((3, self.config.height, self.config.width, 3), dtype=np.uint8)
        for item in decor:  # before the mirror's update, which derives the lights' world frame
            item.apply(self.model)
        data = self.mirror.update(data)
        for k, cam in enumerate(self.camera_ids):
            self.culler.apply(self.model, data, cam)
            self.renderer.update_scene(data, camera=cam, scene_option=self._scene_option)
            for item in decor:
                item.apply_renderer(self.renderer)
            self.renderer.render(out=out[k])
        self.culler.restore(self.model)
        return out

    def close(self):
        self.renderer.close()


class ChunkCuller:
    """Hides building chunks outside a camera's horizontal view or beyond `max_range` metres.

    The view-angle test is exact (a chunk is hidden only when its bounding sphere lies outside
    the horizontal field of view plus a margin for pitch and roll: the picture is unchanged,
    pixel for pixel, tested). `max_range` is a draw distance, like a game engine's: buildings
    beyond it on the skyline are left out (under 5% of a frame, in a band at the horizon;
    tested), and it makes a frame 4-7x cheaper on a CPU rasteriser than drawing the whole town.

    On a CPU rasteriser every vertex of every drawn mesh costs time even when it is clipped
    away; a side camera sees about a third of the town. Only visibility groups change (they play
    no part in physics), and they are restored after rendering.
    """

    HIDDEN_GROUP = 5

    def __init__(self, model, config: CameraConfig, max_range: float = 300.0, small_range: float = SMALL_RANGE):
        import mujoco

        from mjdrive.sim.town.mjcf import CHUNK_PREFIX
        from mjdrive.sim.traffic_mjcf import SIGNAL_PREFIX, VEHICLE_PREFIX

        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(model.ngeom)]
        self.ids = np.array([g for g, n in enumerate(names) if n.startswith(CHUNK_PREFIX)], dtype=int)
        self.centres = model.geom_pos[self.ids, :2].copy()  # static world geoms: pos is the pose
        self.radii = model.geom_rbound[self.ids].copy()
        self.groups = model.geom_group[self.ids].copy()
        # the other vehicles' and the signal heads' drawn geoms: small, so drawn to a shorter range
        self.small_ids = np.array([g for g, n in enumerate(names) if n.startswith((VEHICLE_PREFIX, SIGNAL_PREFIX))
                                   and model.geom_group[g] != 3], dtype=int)
        self.small_radii = model.geom_rbound[self.small_ids].copy()
        self.small_groups = model.geom_group[self.small_ids].copy()
        # half of the horizontal field of view, plus a margin for pitch and roll
        self.half_fov = math.radians(config.fov_deg) / 2 + math.radians(8.0)
        self.max_range = max_range
        self.small_range = small_range

    def _visible(self, pos, fwd, centres, radii, max_range):
        v = centres - pos
        dist = np.linalg.norm(v, axis=1)
        angle = np.abs(np.arctan2(fwd[0] * v[:, 1] - fwd[1] * v[:, 0], v @ fwd))
        slack = np.arcsin(np.clip(radii / np.maximum(dist, 1e-6), 0.0, 1.0))
        return (dist <= radii) | ((angle - slack < self.half_fov) & (dist - radii < max_range))

    def apply(self, model, data, camera_id: int):
        pos = data.cam_xpos[camera_id, :2]
        fwd = -data.cam_xmat[camera_id].reshape(3, 3)[:2, 2]  # cameras look along their -z
        if len(self.ids):
            visible = self._visible(pos, fwd, self.centres, self.radii, self.max_range)
            model.geom_group[self.ids] = np.where(visible, self.groups, self.HIDDEN_GROUP)
        if len(self.small_ids):
            xpos = data.geom_xpos[self.small_ids]  # they move: where the last kinematics put them
            visible = self._visible(pos, fwd, xpos[:, :2], self.small_radii, self.small_range) & (xpos[:, 2] > -5.0)
            model.geom_group[self.small_ids] = np.where(visible, self.small_groups, self.HIDDEN_GROUP)

    def restore(self, model):
        model.geom_group[self.ids] = self.groups
        model.geom_group[self.small_ids] = self.small_groups


class ViewRenderer:
    """Pictures for people (chase camera or top-down), from the full model, of any state with
    the same joints. Unlike the frontal rig it shows the wheels (group 2)."""

    def __init__(self, model, width: int, height: int):
        import mujoco

        self.renderer = make_renderer(model, width, height)
        self.mirror = StateMirror(model)
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = [1, 1, 1, 0, 0, 0]

    def render(self, data, camera="chase", top_down=None, decor=()) -> np.ndarray:
        """From a named camera, or looking straight down when `top_down` is
        (centre_x, centre_y, distance); `decor` as CameraRig.render's."""
        import mujoco

        for item in decor:
            item.apply(self.mirror.model)
        data = self.mirror.update(data)
        if top_down is not None:
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            cam.lookat[:] = [top_down[0], top_down[1], 0.0]
            cam.distance, cam.elevation, cam.azimuth = top_down[2], -90.0, 90.0
            camera = cam
        self.renderer.update_scene(data, camera=camera, scene_option=self.option)
        for item in decor:
            item.apply_renderer(self.renderer)
        return self.renderer.render()

    def close(self):
        self.renderer.close()


def render_view(model, data, width: int, height: int, camera="chase", top_down=None, decor=()) -> np.ndarray:
    """A single picture (see ViewRenderer.render). Creates and frees its own context."""
    view = ViewRenderer(model, width, height)
    try:
        return view.render(data, camera, top_down, decor)
    finally:
        view.close()

"""The dm_control Physics of a town with the car: named methods, and pictures of the whole town.

Every mjdrive task steps a `DrivingPhysics`. It is a `dm_control.mujoco.Physics`, so every tool
that takes a Physics (dm_control.viewer, video writers, suite-style scripts, shimmy) works
with it, and it adds what those tools need to know about a car in a town:

    physics.car_position()    (x, y, z) metres: the GPS reading
    physics.car_heading()     yaw, radians counter-clockwise from east
    physics.car_speed()       forward speed, m/s (negative when reversing)
    physics.car_velocity()    world-frame linear velocity (3,)
    physics.car_corners()     the footprint's four corners (4, 2)
    physics.static_contacts() [(kind, position)] of the car against curbs and buildings
    physics.place_car(x, y, heading, speed=0.0)
    physics.render(...)       dm_control's render, of the full town (see below)
    physics.divergence        why the last step blew up, or None

The model it steps leaves out the town's visual meshes (the joints and collision geoms are the
same), which keeps each physics step cheap. `render` copies the state into a mirror Physics of
the full model and draws that, once per picture: `physics.render(240, 320, camera_id="chase")`
shows the town, exactly as the task's cameras see it.

Divergence is caught where dm_control raises it: `step` turns a `PhysicsError` (MuJoCo's
warnings) or a runaway car state into `physics.divergence`, so the stock
`control.Environment.step` runs the task, which ends the episode with the infraction
`physics_divergence`.
"""

from __future__ import annotations

from dm_control import mujoco
from dm_control.rl import control

from mjdrive.sim.world import World, compiled_model


def interpolate_poses(start, end, n: int):
    """Mocap positions (n, N, 3) and quaternions (n, N, 4) from just after `start` to `end`
    (rows x, y, z, heading, as Traffic.poses); a vehicle that jumped more than 5 m (respawned)
    goes straight to its new pose."""
    import numpy as np

    from mjdrive.sim.traffic import yaw_quaternions

    delta = end - start
    delta[:, 3] = (delta[:, 3] + np.pi) % (2 * np.pi) - np.pi
    fractions = np.arange(1, n + 1)[:, None, None] / n
    poses = start[None] + delta[None] * fractions
    jumped = np.hypot(delta[:, 0], delta[:, 1]) > 5.0
    poses[:, jumped] = end[jumped]
    poses[-1] = end  # exactly where the traffic put them (what World.set_vehicle_poses would write)
    return poses[..., :3].copy(), yaw_quaternions(poses[..., 3])


class DrivingPhysics(mujoco.Physics):
    """A Physics of an mjdrive world (`build_world_xml`); see the module docstring."""

    divergence: str | None = None
    vehicle_motion = None  # (start, end) poses of the other vehicles over the next step (Traffic.poses)
    decor: tuple = ()  # per-frame changes to the render model (signal lamps, lighting): .apply(model)
    _town = None  # (network, render_xml)
    _car: World | None = None
    _mirror = None

    @classmethod
    def from_world_xml(cls, xml: str, network, render_xml: str | None = None) -> "DrivingPhysics":
        """The physics of `xml`; `render_xml` (the same world with its visual meshes) is what
        `render` draws (None: `xml` itself)."""
        physics = cls.from_xml_string(xml)
        physics._town = (network, render_xml)
        return physics

    @property
    def network(self):
        return self._town[0] if self._town else None

    # -- the car ----------------------------------------------------------------------------------
    @property
    def car(self) -> World:
        """The raw-MuJoCo accessors over this physics' MjModel / MjData (rebuilt if reloaded)."""
        if self._car is None or self._car.model is not self.model.ptr or self._car.data is not self.data.ptr:
            self._car = World(self.model.ptr, self.data.ptr, self.network)
        return self._car

    def car_position(self):
        return self.car.position

    def car_heading(self) -> float:
        return self.car.heading

    def car_speed(self) -> float:
        return self.car.forward_speed

    def car_velocity(self):
        return self.car.velocity

    def car_corners(self):
        return self.car.corners()

    def static_contacts(self):
        return self.car.static_contacts()

    def place_car(self, x: float, y: float, heading: float, speed: float = 0.0) -> None:
        self.car.place_car(x, y, heading, speed)
        self.divergence = None

    # -- stepping ----------------------------------------------------------------------------------
    def step(self, nstep: int = 1) -> None:
        motion, self.vehicle_motion = self.vehicle_motion, None
        try:
            if motion is None:
                super().step(nstep)
            else:
                # the other vehicles move a little every substep: a mocap body that jumped a whole
                # control period (up to a metre) into the car would hit it with a spring's force
                positions, quaternions = interpolate_poses(*motion, nstep)
                rows = self.car.vehicle_mocap[:positions.shape[1]]
                mocap_pos, mocap_quat = self.data.ptr.mocap_pos, self.data.ptr.mocap_quat
                with self.check_invalid_state():
                    for k in range(nstep):
                        mocap_pos[rows], mocap_quat[rows] = positions[k], quaternions[k]
                        self._substep()
        except control.PhysicsError as exc:
            self.divergence = str(exc)
            return
        if self.car.is_unstable():
            self.divergence = "the car's state became non-finite or ran away (|qvel| > 1e3)"

    def _substep(self) -> None:
        """One substep as dm_control's (legacy) `step(1)` takes it: mj_step2, then mj_step1, so
        positions and sensors are up to date after it; without its per-call wrapping."""
        import mujoco as mj

        m, d = self.model.ptr, self.data.ptr
        if not self.legacy_step:
            mj.mj_step(m, d)
        elif m.opt.integrator == mj.mjtIntegrator.mjINT_RK4:
            mj.mj_step(m, d)
            mj.mj_step1(m, d)
        else:
            mj.mj_step2(m, d)
            mj.mj_step1(m, d)

    def reset(self, keyframe_id=None):
        self.divergence = None
        super().reset(keyframe_id)

    # -- pictures ----------------------------------------------------------------------------------
    @property
    def render_physics(self) -> mujoco.Physics:
        """The mirror Physics of the full model, holding this physics' state as of the last render."""
        render_xml = self._town[1] if self._town else None
        if render_xml is None:
            return self
        if self._mirror is None:
            self._mirror = mujoco.Physics.from_model(mujoco.wrapper.MjModel(compiled_model(render_xml)))
        return self._mirror

    def sync_render_physics(self) -> mujoco.Physics:
        """Copy the state into the mirror and recompute the poses there (kinematics only)."""
        import mujoco as mj

        mirror = self.render_physics
        if mirror is self:  # full_model: this model is the one drawn
            for item in self.decor:
                item.apply(self.model.ptr)
            mj.mj_kinematics(self.model.ptr, self.data.ptr)  # the lamps moved
            mj.mj_camlight(self.model.ptr, self.data.ptr)  # the sun turned
            return self
        src, dst = self.data.ptr, mirror.data.ptr
        dst.qpos[:], dst.qvel[:], dst.time = src.qpos, src.qvel, src.time
        if self.model.nmocap:
            dst.mocap_pos[:], dst.mocap_quat[:] = src.mocap_pos, src.mocap_quat
        for item in self.decor:  # signal lamps and lighting (fog is the cameras' only)
            item.apply(mirror.model.ptr)
        mj.mj_kinematics(mirror.model.ptr, dst)
        mj.mj_comPos(mirror.model.ptr, dst)
        mj.mj_camlight(mirror.model.ptr, dst)
        return mirror

    def render(self, height=240, width=320, camera_id=-1, overlays=(), depth=False, segmentation=False,
               scene_option=None, render_flag_overrides=None, scene_callback=None):
        """dm_control's `Physics.render` (same arguments: camera by name or id, size, scene option,
        depth, segmentation), drawn from the full town. Segmentation ids are the full model's."""
        mirror = self.sync_render_physics()
        gl = mirror.contexts.gl
        with gl.make_current() as ctx:
            # the cameras' mujoco.Renderer makes its own context current without telling
            # dm_control, whose bookkeeping would then skip switching back: switch explicitly
            ctx.call(gl._platform_make_current)
        return mujoco.Physics.render(mirror, height, width, camera_id, overlays, depth, segmentation, scene_option,
                                     render_flag_overrides, scene_callback)

"""Many copies of one world stepped in one call, on MuJoCo Warp (pip install "mjdrive[warp]").

`BatchedWorlds(model, nworld)` puts a compiled mjdrive world (the physics model a task steps,
`physics.model.ptr`) on a warp device N times. Every call acts on all N worlds at once, with
array operations over worlds and no per-world Python loop:

    worlds.place(poses)                  rows (x, y, heading, speed), as World.place_car, per world
    worlds.step(actions)                 (N, 2) or (N, 3) [steer, throttle(, brake)]: one control
                                         period, the car's actuation then SUBSTEPS physics steps
    worlds.positions()                   (N, 3) car centres, metres: the GPS readings
    worlds.headings()                    (N,) yaw, radians counter-clockwise from east
    worlds.forward_speeds()              (N,) m/s along the car's axis
    BatchedCameras(worlds, render_model, w, h).render()   (N, 3, h, w, 3) uint8: the three cameras

The actuation is the MuJoCo backend's (`mjdrive.sim.car`): Ackermann wheel angles, throttle under
the constant-power limit above BASE_SPEED, brake. Warp runs its kernels on the CPU when there is no
GPU (compiled on first use, ~35-100 s a model, cached in ~/.cache/warp); the same controls give
the car's trajectory of the MuJoCo backend within centimetres over a whole route
(tests/sim/test_batched.py, docs/warp.md).
"""

from __future__ import annotations

import numpy as np

from mjdrive.sim import car as car_lib
from mjdrive.sim.world import SUBSTEPS, World
from mjdrive.utils.errors import StateError, UsageError


# what a world's next step reads (MuJoCo's mjSTATE_INTEGRATION less what mjdrive's models lack)
STATE_FIELDS = ("qpos", "qvel", "act", "qacc_warmstart", "ctrl", "time")


def import_warp():
    """(warp, mujoco_warp), or a UsageError that names the extra to install."""
    try:
        import warp

        warp.config.quiet = True  # no banner
        warp.config.log_level = warp.LOG_WARNING  # no line per kernel module loaded (~100 a model)
        import mujoco_warp
    except ImportError as exc:
        raise UsageError(f"the warp backend needs MuJoCo Warp ({exc}): pip install \"mjdrive[warp]\"") from exc
    return warp, mujoco_warp


def world_index(worlds, nworld: int) -> np.ndarray:
    """Indices of the worlds named by `worlds`: None (all), indices, or a boolean mask over worlds."""
    if worlds is None:
        return np.arange(nworld)
    w = np.asarray(worlds).ravel()
    if w.dtype == bool:
        if len(w) != nworld:
            raise UsageError(f"a mask of worlds needs {nworld} entries, got {len(w)}")
        return np.flatnonzero(w)
    return w.astype(int)


def ackermann_batch(steer: np.ndarray) -> np.ndarray:
    """(N, 2) left and right wheel angles for steering commands (N,), as car.ackermann_angles."""
    delta = np.asarray(steer, dtype=np.float64) * car_lib.MAX_STEER
    turning = np.abs(delta) >= 1e-6
    radius = car_lib.WHEELBASE / np.tan(np.where(turning, np.abs(delta), 1.0))
    inner = np.minimum(np.arctan(car_lib.WHEELBASE / (radius - car_lib.TRACK / 2)), car_lib.MAX_STEER)
    outer = np.arctan(car_lib.WHEELBASE / (radius + car_lib.TRACK / 2))
    left = np.where(delta > 0, inner, -outer)  # turning left: the left wheel is the inner one
    right = np.where(delta > 0, outer, -inner)
    return np.where(turning[:, None], np.stack([left, right], axis=1), 0.0)


def check_actions(actions, nworld: int, allow_brake: bool) -> np.ndarray:
    """(N, 3) [steer, throttle, brake] from (N, 2) or (N, 3) actions: non-finite rows raise, naming the
    worlds; values outside the ranges are clipped (as car.Controls.from_array)."""
    a = np.asarray(actions, dtype=np.float64)
    widths = (2, 3) if allow_brake else (2,)
    if a.ndim != 2 or a.shape[0] != nworld or a.shape[1] not in widths:
        raise UsageError(f"actions must have shape ({nworld}, {' or '.join(map(str, widths))}): one row "
                         f"[steer, throttle{', brake' if allow_brake else ''}] per world, got {a.shape}")
    bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
    if len(bad):
        raise UsageError(f"actions of worlds {bad[:10].tolist()} contain non-finite values: the policy produced "
                         "NaN or inf")
    out = np.zeros((nworld, 3))
    out[:, 0] = np.clip(a[:, 0], -1, 1)
    out[:, 1] = np.clip(a[:, 1], 0, 1)
    if a.shape[1] == 3:
        out[:, 2] = np.clip(a[:, 2], 0, 1)
    return out


class BatchedWorlds:
    """`nworld` copies of one compiled mjdrive world (`mujoco.MjModel`) on a warp device."""

    def __init__(self, model, nworld: int, device: str | None = None, allow_brake: bool = False,
                 nconmax: int = 128, njmax: int = 512):
        import mujoco

        if not isinstance(nworld, (int, np.integer)) or nworld < 1:
            raise UsageError(f"nworld must be a whole number >= 1, got {nworld!r}")
        self.wp, self.mjw = import_warp()
        self.nworld, self.allow_brake = int(nworld), allow_brake
        self.device = self.wp.get_device(device)  # None: warp's default (the first GPU, else the CPU)
        self.host_model = model
        names = World(model, mujoco.MjData(model), None)
        self.car_body, self.velocimeter = names.car_body, names.velocimeter_adr
        self.qpos_adr, self.qvel_adr = names.qpos_adr, names.qvel_adr
        self.spin_dofs = np.array([model.jnt_dofadr[model.joint(f"spin_{w}").id] for w in car_lib.WHEELS])
        # contact classes: the car's colliding geoms, and the static ones an infraction names (curbs, buildings)
        self.car_geom, self.geom_kind = names.car_geom, names.geom_kind
        self.static_geom = np.isin(names.geom_kind, (1, 2))
        self.timestep = float(model.opt.timestep)
        self.time = np.zeros(self.nworld)  # float64 on the host, as MuJoCo's (warp's own clock is float32)
        act = names.actuators
        self.nu = model.nu
        self.steer_ids, self.drive_ids, self.brake_ids = act.steer, act.drive, act.brake
        self._graph = None  # on a GPU: (substeps, the captured CUDA graph of a control period's physics)
        with self.wp.ScopedDevice(self.device):
            self.m = self.mjw.put_model(model)
            # stable contact and constraint order and reductions: a world's steps do not depend on
            # the thread schedule (without it, runs and batch sizes differ in the last bits, then more)
            self.m.opt.deterministic = self.mjw.DeterminismType.ALL
            # contact and constraint buffers per world: the defaults from an empty MjData (48, 64) are
            # short of a car against a curb; an overflow drops contacts, so step() refuses to go on
            self.d = self.mjw.put_data(model, mujoco.MjData(model), nworld=self.nworld, nconmax=nconmax, njmax=njmax)
        # (an empty field, e.g. act without activations, would pickle as a call to bytes(), which the
        # checkpoint loader refuses)
        self._state_fields = [k for k in STATE_FIELDS if getattr(self.d, k).size]

    # -- state ---------------------------------------------------------------------------------
    def place(self, poses, worlds=None) -> None:
        """Reset worlds to rows (x, y, heading, speed), as World.place_car: every world, or those
        indexed by `worlds` (one row each); the others keep their state."""
        poses = np.asarray(poses, dtype=np.float64)
        index = world_index(worlds, self.nworld)
        if poses.shape != (len(index), 4) or not np.isfinite(poses).all():
            raise UsageError(f"poses must be {len(index)} finite rows (x, y, heading, speed), got shape {poses.shape}")
        if len(index) and (index.min() < 0 or index.max() >= self.nworld or len(set(index)) != len(index)):
            raise UsageError(f"worlds must be distinct indices below {self.nworld}, got {index.tolist()}")
        mask = np.zeros(self.nworld, dtype=bool)
        mask[index] = True
        with self.wp.ScopedDevice(self.device):
            self.mjw.reset_data(self.m, self.d, reset=self.wp.array(mask, dtype=bool))
            qpos, qvel = self.d.qpos.numpy(), self.d.qvel.numpy()  # (copies on a GPU)
            x, y, heading, speed = poses.T
            q, v = self.qpos_adr, self.qvel_adr
            qpos[index, q:q + 3] = np.stack([x, y, np.full_like(x, car_lib.WHEEL_RADIUS + 0.01)], axis=1)
            qpos[index, q + 3:q + 7] = np.stack([np.cos(heading / 2), 0 * x, 0 * x, np.sin(heading / 2)], axis=1)
            qvel[index, v:v + 3] = np.stack([speed * np.cos(heading), speed * np.sin(heading), 0 * x], axis=1)
            qvel[np.ix_(index, self.spin_dofs)] = (speed / car_lib.WHEEL_RADIUS)[:, None]
            self.d.qpos.assign(qpos)
            self.d.qvel.assign(qvel)
            self.mjw.forward(self.m, self.d)
        self.time[index] = 0.0

    def get_state(self) -> dict:
        """Every world's state as host arrays: what the next step reads (MuJoCo's integration state:
        positions, velocities, the solver's warm start, controls, warp's clock) and the float64 clock."""
        state = {k: getattr(self.d, k).numpy().copy() for k in self._state_fields}
        state["host_time"] = self.time.copy()
        return state

    def set_state(self, state: dict) -> None:
        """Put every world back to a get_state() snapshot: the steps that follow are those that followed
        it (tests/sim/test_batched.py)."""
        missing = [k for k in (*self._state_fields, "host_time") if k not in state]
        if missing:
            raise StateError(f"a BatchedWorlds snapshot lacks {', '.join(missing)}: pass one from get_state()")
        for k in self._state_fields:
            have, want = np.shape(state[k]), tuple(getattr(self.d, k).shape)
            if have != want:
                raise StateError(f"this snapshot's {k} has shape {have}, these worlds' {want}: restore it into "
                                 "BatchedWorlds of the same model and nworld")
        with self.wp.ScopedDevice(self.device):
            for k in self._state_fields:
                getattr(self.d, k).assign(np.asarray(state[k], dtype=np.float32))
            self.mjw.forward(self.m, self.d)  # positions, contacts and sensors of the restored state
        self.time = np.array(state["host_time"], dtype=np.float64)

    def positions(self) -> np.ndarray:
        return self.d.xpos.numpy()[:, self.car_body].astype(np.float64)

    def headings(self) -> np.ndarray:
        w, x, y, z = self.d.xquat.numpy()[:, self.car_body].astype(np.float64).T
        return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))  # atan2(xmat[3], xmat[0]), as World

    def forward_speeds(self) -> np.ndarray:
        return self.d.sensordata.numpy()[:, self.velocimeter].astype(np.float64)

    def times(self) -> np.ndarray:
        """(N,) simulated seconds since each world was placed (summed in float64, as MuJoCo's data.time)."""
        return self.time.copy()

    def static_contacts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each car's contact with a curb or a building, as World.static_contacts()[0]: (N,) whether it
        touches one, (N, 2) where (the first such contact; nan where none), (N,) its kind (1 curb,
        2 building, 0 none)."""
        n = int(self.d.nacon.numpy()[0])
        geom, world = self.d.contact.geom.numpy()[:n], self.d.contact.worldid.numpy()[:n]
        car_first = self.car_geom[geom[:, 0]] & self.static_geom[geom[:, 1]]
        car_second = self.car_geom[geom[:, 1]] & self.static_geom[geom[:, 0]]
        hit = np.flatnonzero(car_first | car_second)
        touching, where, kind = np.zeros(self.nworld, bool), np.full((self.nworld, 2), np.nan), np.zeros(self.nworld, int)
        worlds, first = np.unique(world[hit], return_index=True)
        if len(worlds):
            c = hit[first]
            touching[worlds] = True
            where[worlds] = self.d.contact.pos.numpy()[c, :2]
            kind[worlds] = self.geom_kind[np.where(car_first[c], geom[c, 1], geom[c, 0])]
        return touching, where, kind

    def is_unstable(self) -> np.ndarray:
        """(N,) worlds whose state became non-finite or ran away (|qvel| > 1e3), as World.is_unstable."""
        qpos, qvel = self.d.qpos.numpy(), self.d.qvel.numpy()
        return ~np.isfinite(qpos).all(axis=1) | ~np.isfinite(qvel).all(axis=1) | (np.abs(qvel).max(axis=1) > 1e3)

    # -- control -------------------------------------------------------------------------------
    def controls(self, actions) -> np.ndarray:
        """(N, nu) actuator values for the actions at the worlds' present speeds."""
        a = check_actions(actions, self.nworld, self.allow_brake)
        speed = np.abs(self.forward_speeds())
        ctrl = np.zeros((self.nworld, self.nu))
        ctrl[:, self.steer_ids] = ackermann_batch(a[:, 0])
        power_limit = np.minimum(1.0, car_lib.BASE_SPEED / np.maximum(speed, 1e-6))
        ctrl[:, self.drive_ids] = (a[:, 1] * power_limit)[:, None]
        ctrl[:, self.brake_ids] = a[:, 2:3]
        return ctrl

    def step(self, actions, substeps: int = SUBSTEPS) -> None:
        """One control period of every world: the actuators from `actions`, then `substeps` physics steps.
        On a GPU the substeps run as one captured CUDA graph (not measured here: no GPU was lent)."""
        ctrl = self.controls(actions)
        with self.wp.ScopedDevice(self.device):
            self.d.ctrl.assign(ctrl.astype(np.float32))
            if not self.device.is_cuda:
                self._substeps(substeps)
            else:
                if self._graph is None or self._graph[0] != substeps:
                    with self.wp.ScopedCapture() as capture:
                        self._substeps(substeps)
                    self._graph = (substeps, capture.graph)
                self.wp.capture_launch(self._graph[1])
        for _ in range(substeps):  # as mj_step advances data.time, one timestep at a time
            self.time += self.timestep
        overflow = self.d.overflow.numpy()
        if overflow.any():
            raise StateError(f"MuJoCo Warp ran out of contact or constraint room in worlds "
                             f"{np.flatnonzero(overflow)[:10].tolist()} (OverflowType bits {int(overflow.max())}) and "
                             "dropped some: build BatchedWorlds with a larger nconmax / njmax")

    def _substeps(self, n: int) -> None:
        # as dm_control's (legacy) step, which the tasks take: step2 then step1, so positions and
        # sensors describe the state after the substep (mj_step's are from before it)
        for _ in range(n):
            self.mjw.step2(self.m, self.d)
            self.mjw.step1(self.m, self.d)


class BatchedCameras:
    """The three frontal cameras of every world of a BatchedWorlds, through one warp render context
    over the render model (the town's meshes and textures): `render()` gives (N, 3, H, W, 3) uint8,
    as the tasks' observation "cameras" per world. Warp's ray tracer draws without fog and with
    the model's own lights (no lighting variants); frames differ from the rasteriser's by ~10 / 255
    on average (tests/sim/test_batched.py, docs/warp.md)."""

    def __init__(self, worlds: BatchedWorlds, render_model, width: int, height: int):
        import mujoco

        from mjdrive.sim.sensors import CAMERA_NAMES

        if render_model.nq != worlds.host_model.nq:
            raise UsageError(f"the render model has {render_model.nq} position coordinates, the worlds' model "
                             f"{worlds.host_model.nq}: pass the render model of the same task")
        if width < 1 or height < 1:
            raise UsageError(f"camera size must be positive, got {width}x{height}")
        self.worlds, self.width, self.height = worlds, int(width), int(height)
        wp, mjw = worlds.wp, worlds.mjw
        with wp.ScopedDevice(worlds.device):
            self.m = mjw.put_model(render_model)
            self.d = mjw.put_data(render_model, mujoco.MjData(render_model), nworld=worlds.nworld)
            # the rig's visibility: groups 0 and 1 (the town and the car), not the collision boxes
            self.rc = mjw.create_render_context(
                render_model, worlds.nworld, cam_res=(self.width, self.height), render_rgb=True, render_depth=False,
                use_textures=True, use_shadows=False, enabled_geom_groups=[0, 1], cam_active=list(CAMERA_NAMES))
            self._rgb = wp.zeros((worlds.nworld, self.height, self.width), dtype=wp.vec3f)
        self.n_cameras = len(CAMERA_NAMES)

    def render(self) -> np.ndarray:
        """(N, 3, H, W, 3) uint8: the cameras of every world as the worlds stand now."""
        wp, mjw = self.worlds.wp, self.worlds.mjw
        out = np.empty((self.worlds.nworld, self.n_cameras, self.height, self.width, 3), dtype=np.uint8)
        with wp.ScopedDevice(self.worlds.device):
            wp.copy(self.d.qpos, self.worlds.d.qpos)
            mjw.kinematics(self.m, self.d)
            mjw.camlight(self.m, self.d)
            mjw.refit_bvh(self.m, self.d, self.rc)
            mjw.render(self.m, self.d, self.rc)
            for k in range(self.n_cameras):
                mjw.get_rgb(self.rc, k, self._rgb)
                out[:, k] = np.clip(self._rgb.numpy() * 255.0 + 0.5, 0, 255).astype(np.uint8)
        return out


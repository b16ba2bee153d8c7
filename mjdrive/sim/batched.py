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
from mjdrive.utils.errors import UsageError


def import_warp():
    """(warp, mujoco_warp), or a UsageError that names the extra to install."""
    try:
        import mujoco_warp
        import warp
    except ImportError as exc:
        raise UsageError(f"the warp backend needs MuJoCo Warp ({exc}): pip install \"mjdrive[warp]\"") from exc
    return warp, mujoco_warp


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

    def __init__(self, model, nworld: int, device: str | None = None, allow_brake: bool = False):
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
        act = names.actuators
        self.nu = model.nu
        self.steer_ids, self.drive_ids, self.brake_ids = act.steer, act.drive, act.brake
        with self.wp.ScopedDevice(self.device):
            self.m = self.mjw.put_model(model)
            # stable contact and constraint order and reductions: a world's steps do not depend on
            # the thread schedule (without it, runs and batch sizes differ in the last bits, then more)
            self.m.opt.deterministic = self.mjw.DeterminismType.ALL
            self.d = self.mjw.put_data(model, mujoco.MjData(model), nworld=self.nworld)

    # -- state ---------------------------------------------------------------------------------
    def place(self, poses, worlds=None) -> None:
        """Reset worlds to rows (x, y, heading, speed), as World.place_car: every world, or those
        indexed by `worlds` (one row each); the others keep their state."""
        poses = np.asarray(poses, dtype=np.float64)
        index = np.arange(self.nworld) if worlds is None else np.asarray(worlds, dtype=int).ravel()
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

    def positions(self) -> np.ndarray:
        return self.d.xpos.numpy()[:, self.car_body].astype(np.float64)

    def headings(self) -> np.ndarray:
        w, x, y, z = self.d.xquat.numpy()[:, self.car_body].astype(np.float64).T
        return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))  # atan2(xmat[3], xmat[0]), as World

    def forward_speeds(self) -> np.ndarray:
        return self.d.sensordata.numpy()[:, self.velocimeter].astype(np.float64)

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
        """One control period of every world: the actuators from `actions`, then `substeps` physics steps."""
        ctrl = self.controls(actions)
        with self.wp.ScopedDevice(self.device):
            self.d.ctrl.assign(ctrl.astype(np.float32))
            # as dm_control's (legacy) step, which the tasks take: step2 then step1, so positions
            # and sensors describe the state after the substep (mj_step's are from before it)
            for _ in range(substeps):
                self.mjw.step2(self.m, self.d)
                self.mjw.step1(self.m, self.d)


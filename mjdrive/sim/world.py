"""The drivable world: a town's MJCF plus the car, compiled, with named accessors."""

from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ET

import numpy as np

from mjdrive.sim import car as car_lib
from mjdrive.sim.sensors import CameraConfig, RenderQuality, camera_xml
from mjdrive.sim.town.mjcf import build_town_mjcf
from mjdrive.sim.town.network import RoadNetwork
from mjdrive.sim.town.spec import TownSpec, get_town
from mjdrive.sim.traffic import yaw_quaternions
from mjdrive.sim.traffic_mjcf import VEHICLE_PREFIX

CONTROL_HZ = 10
# 10 ms with the implicit-fast integrator is stable for the car's contacts and stiff steering
# servos (see the 10-minute random-driving test); 10 substeps give the 10 Hz control period.
TIMESTEP = 0.01
SUBSTEPS = round(1.0 / (CONTROL_HZ * TIMESTEP))

# contact classes of static geoms, by name prefix
STATIC_KINDS = {"curb": "curb", "building": "building"}


def _inner(element: ET.Element) -> str:
    return "\n    ".join(ET.tostring(child, encoding="unicode").strip() for child in element)


def build_world_xml(spec: TownSpec, cameras: CameraConfig = CameraConfig(),
                    quality: RenderQuality = RenderQuality(), name: str = "town", visuals: bool = True,
                    traffic: int = 0, lights: bool = False) -> str:
    """The complete MJCF document: town, car and cameras. Deterministic in its arguments.

    visuals=False leaves out the town's visual meshes: the model the tasks step (its joints and
    collision geoms are the same, so a state copies over to the full model for rendering).
    traffic: the number of other vehicles (mocap bodies); lights: signal heads at the signalled
    stop lines (drawn only, so only with visuals). With neither, the document is the paper's
    empty town, byte for byte."""
    from mjdrive.sim.traffic import TrafficLights
    from mjdrive.sim.traffic_mjcf import signal_heads, vehicle_bodies, vehicle_meshes

    net = RoadNetwork(spec)
    town = build_town_mjcf(net, visuals)
    signal_assets, signal_geoms = signal_heads(TrafficLights(net)) if lights and visuals else ("", "")
    vehicles = vehicle_bodies(traffic, visuals)
    if traffic and visuals:
        signal_assets = "\n    ".join(a for a in (signal_assets, vehicle_meshes()) if a)
    car = car_lib.car_xml()
    car_body = car.find("worldbody/body")
    for cam in camera_xml(cameras):
        car_body.append(ET.fromstring(cam))
    xmin, ymin, xmax, ymax = net.bounds
    # MuJoCo scales the clip planes by the model extent; keep the extent at street scale so the
    # near plane stays centimetres from the camera (the town itself is kilometres wide).
    extent = 40.0
    return f"""<mujoco model="mjdrive_{name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP}" integrator="implicitfast" cone="elliptic" impratio="5"/>
  <statistic extent="{extent}" center="{(xmin + xmax) / 2:.1f} {(ymin + ymax) / 2:.1f} 0"/>
  <visual>
    <global offwidth="1280" offheight="960"/>
    <quality shadowsize="{quality.shadow_size}" offsamples="{quality.multisamples}"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
    <map znear="0.002" zfar="80"/>
  </visual>
  <default>
    {_inner(car.find("default"))}
  </default>
  <asset>
    {town.assets}
    {_inner(car.find("asset"))}{signal_assets and chr(10) + "    " + signal_assets}
  </asset>
  <worldbody>
    {town.worldbody}
    {ET.tostring(car_body, encoding="unicode").strip()}{signal_geoms and chr(10) + "    " + signal_geoms}{vehicles and chr(10) + "    " + vehicles}
  </worldbody>
  <actuator>
    {_inner(car.find("actuator"))}
  </actuator>
  <sensor>
    {_inner(car.find("sensor"))}
  </sensor>
</mujoco>
"""


@functools.lru_cache(maxsize=8)
def world_xml(spec: TownSpec, cameras: CameraConfig, quality: RenderQuality, name: str,
              visuals: bool = True, traffic: int = 0, lights: bool = False) -> str:
    """build_world_xml, built once per process for each set of arguments."""
    return build_world_xml(spec, cameras, quality, name, visuals, traffic, lights)



@functools.lru_cache(maxsize=4)
def compiled_model(xml: str):
    """A compiled model per XML, shared by the renderers of a process. They change only what they
    set again before every frame: visibility groups (restored after it), and the signal lamps and
    lighting of a task (`RouteTask.decor`)."""
    import mujoco

    return mujoco.MjModel.from_xml_string(xml)


class World:
    """Named accessors over a compiled town + car (raw mujoco MjModel / MjData).

    Works on any MjModel/MjData pair built from `build_world_xml`, including the ones inside a
    dm_control Physics (physics.model.ptr, physics.data.ptr).
    """

    def __init__(self, model, data, network: RoadNetwork):
        import mujoco

        self.model, self.data, self.network = model, data, network
        self.actuators = car_lib.CarActuators(model)
        self.car_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "car")
        self.root_joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "car_root")
        self.qpos_adr = int(model.jnt_qposadr[self.root_joint])
        self.qvel_adr = int(model.jnt_dofadr[self.root_joint])
        self.velocimeter_adr = int(model.sensor_adr[
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, "car_velocity")])
        # geom classes for contact classification: which body a geom belongs to and its kind
        self.geom_kind = np.zeros(model.ngeom, dtype=np.int8)  # 0 other, 1 curb, 2 building, 3 vehicle
        self.geom_vehicle = np.full(model.ngeom, -1, dtype=np.int32)
        vehicle_mocap = []
        for g in range(model.ngeom):
            gname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
            if gname.startswith("curb_"):
                self.geom_kind[g] = 1
            elif gname.startswith("building_"):
                self.geom_kind[g] = 2
            elif gname.startswith(VEHICLE_PREFIX) and model.geom_contype[g]:
                self.geom_kind[g] = 3
                self.geom_vehicle[g] = int(gname[len(VEHICLE_PREFIX):])
        for i in range(model.nbody):
            bname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, i) or ""
            if bname.startswith(VEHICLE_PREFIX):
                vehicle_mocap.append((int(bname[len(VEHICLE_PREFIX):]), int(model.body_mocapid[i])))
        # mocap row of vehicle k
        self.vehicle_mocap = np.array([m for _, m in sorted(vehicle_mocap)], dtype=int)
        self.car_geom = np.zeros(model.ngeom, dtype=bool)
        for g in range(model.ngeom):
            body = model.geom_bodyid[g]
            while body != 0 and body != self.car_body:
                body = model.body_parentid[body]
            self.car_geom[g] = body == self.car_body and model.geom_contype[g] != 0

    @classmethod
    def from_spec(cls, spec: TownSpec | str = "town01", cameras: CameraConfig = CameraConfig(),
                  quality: RenderQuality = RenderQuality()):
        import mujoco

        name = spec if isinstance(spec, str) else "town"
        spec = get_town(spec) if isinstance(spec, str) else spec
        model = mujoco.MjModel.from_xml_string(world_xml(spec, cameras, quality, name))
        return cls(model, mujoco.MjData(model), RoadNetwork(spec))

    # -- state ---------------------------------------------------------------------------------
    def place_car(self, x: float, y: float, heading: float, speed: float = 0.0):
        """Reset the car to a pose on the ground, moving forward at `speed`."""
        import mujoco

        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        q = self.qpos_adr
        d.qpos[q:q + 3] = [x, y, car_lib.WHEEL_RADIUS + 0.01]
        d.qpos[q + 3:q + 7] = [math.cos(heading / 2), 0, 0, math.sin(heading / 2)]
        v = self.qvel_adr
        d.qvel[v:v + 3] = [speed * math.cos(heading), speed * math.sin(heading), 0]
        for w in car_lib.WHEELS:
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"spin_{w}")
            d.qvel[m.jnt_dofadr[jid]] = speed / car_lib.WHEEL_RADIUS
        mujoco.mj_forward(m, d)

    @property
    def position(self) -> np.ndarray:
        """Car centre (x, y, z), metres: the GPS reading."""
        return self.data.xpos[self.car_body].copy()

    @property
    def heading(self) -> float:
        """Yaw of the car, radians counter-clockwise from east."""
        xmat = self.data.xmat[self.car_body]
        return math.atan2(xmat[3], xmat[0])

    @property
    def forward_speed(self) -> float:
        """Speed along the car's x axis, m/s (negative when reversing)."""
        return float(self.data.sensordata[self.velocimeter_adr])

    @property
    def velocity(self) -> np.ndarray:
        return self.data.qvel[self.qvel_adr:self.qvel_adr + 3].copy()

    def corners(self) -> np.ndarray:
        """The car footprint's four corners in the world (x, y), front-left first, ccw."""
        c, h = self.position[:2], self.heading
        f = np.array([math.cos(h), math.sin(h)])
        left = np.array([-f[1], f[0]])
        hl, hw = car_lib.LENGTH / 2, car_lib.WIDTH / 2
        return np.array([c + f * hl + left * hw, c - f * hl + left * hw,
                         c - f * hl - left * hw, c + f * hl - left * hw])

    def _car_contacts(self, kinds):
        """(other geom, position) of each contact between the car and a geom of `kinds`."""
        d = self.data
        for i in range(d.ncon):
            g1, g2 = d.contact.geom1[i], d.contact.geom2[i]
            for a, b in ((g1, g2), (g2, g1)):
                if self.car_geom[a] and self.geom_kind[b] in kinds:
                    yield b, d.contact.pos[i].copy()

    def static_contacts(self) -> list[tuple[str, np.ndarray]]:
        """(kind, position) of each contact between the car and a curb or building."""
        return [("curb" if self.geom_kind[b] == 1 else "building", pos) for b, pos in self._car_contacts((1, 2))]

    def vehicle_contacts(self) -> list[tuple[int, np.ndarray]]:
        """(vehicle index, position) of each contact between the car and another vehicle."""
        if not len(self.vehicle_mocap):
            return []
        return [(int(self.geom_vehicle[b]), pos) for b, pos in self._car_contacts((3,))]

    def set_vehicle_poses(self, poses: np.ndarray) -> None:
        """Move the other vehicles: rows (x, y, z, heading) as Traffic.poses gives them."""
        rows = self.vehicle_mocap[:len(poses)]
        self.data.mocap_pos[rows, 0] = poses[:, 0]
        self.data.mocap_pos[rows, 1] = poses[:, 1]
        self.data.mocap_pos[rows, 2] = poses[:, 2]
        self.data.mocap_quat[rows] = yaw_quaternions(poses[:, 3])

    def is_unstable(self) -> bool:
        d = self.data
        return (not np.all(np.isfinite(d.qpos)) or not np.all(np.isfinite(d.qvel))
                or float(np.max(np.abs(d.qvel))) > 1e3)

    # -- control ---------------------------------------------------------------------------------
    def apply(self, controls: car_lib.Controls):
        self.actuators.apply(self.data, controls, self.forward_speed)

    def step(self, controls: car_lib.Controls, substeps: int = SUBSTEPS):
        """One control period: set the actuators, then `substeps` physics steps."""
        import mujoco

        self.apply(controls)
        mujoco.mj_step(self.model, self.data, nstep=substeps)

"""What traffic costs, in one run: the env step with traffic against the empty town, and
kinematic (mocap) vehicles against fully simulated ones.

(a) empty     = short_route env.step with the three cameras (the paper's setting)
(b) traffic   = short_route_traffic env.step (20 vehicles, traffic lights), same cameras
(c) physics, mocap     = one control period of physics (10 substeps) with N mocap vehicles
(d) physics, simulated = the same with N copies of the ego car's body (free joint, four wheels
    with their contacts, steering hinges): what fully simulated traffic would cost before any
    controller runs

Both env steps replay the same throttle-only actions along the route start (the expert's would
stop for lights and change the work). Timings are the best of `--repeats` runs.

Usage: python benchmarks/traffic_cost.py [--steps 150] [--width 256 --height 144] [--vehicles 20]
Prints ms per step and the ratios (b)/(a) (target <= 1.25) and (d)/(c).
"""

from __future__ import annotations

import argparse
import json
import xml.etree.ElementTree as ET

import mjdrive  # noqa: F401  (GL backend first)
import mujoco
import numpy as np

import mjdrive.tasks
from mjdrive.sim import car as car_lib
from mjdrive.sim.sensors import CameraConfig, RenderQuality
from mjdrive.sim.world import SUBSTEPS, build_world_xml
from step_throughput import timed  # benchmarks/ is on the path when this file runs


def env_stepper(name: str, size, vehicles: int):
    kwargs = dict(camera_size=size)
    if name.endswith("traffic"):
        kwargs["traffic"] = vehicles
    env = mjdrive.tasks.load(name, seed=0, **kwargs)
    action = np.array([0.0, 0.35, 0.0]) if env.action_spec().shape[0] == 3 else np.array([0.0, 0.35])
    env.reset()
    count = {"n": 0}

    def step():
        count["n"] += 1
        if env.step(action).last() or count["n"] % 120 == 0:
            env.reset()
    return step


def simulated_cars_xml(n: int) -> str:
    """The physics-only world plus n free-moving copies of the car (renamed, no cameras)."""
    xml = build_world_xml(mjdrive.tasks.road_network().spec, CameraConfig(), RenderQuality(), "town01", False)
    root = ET.fromstring(xml)
    world = root.find("worldbody")
    template = car_lib.car_xml().find("worldbody/body")
    lane = mjdrive.tasks.road_network().road_lanes()[0]
    for i in range(n):
        body = ET.fromstring(ET.tostring(template))
        for el in body.iter():
            for attr in ("name", "joint"):
                if attr in el.attrib:
                    el.set(attr, f"sim{i}_{el.get(attr)}")
        for cam in body.findall("camera"):
            body.remove(cam)
        x, y = lane.polyline.point_at(10.0 + 12.0 * i)
        body.set("pos", f"{x:.2f} {y:.2f} 0.36")
        world.append(body)
    return ET.tostring(root, encoding="unicode")


def physics_stepper(xml: str, mocap: bool):
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    lane = mjdrive.tasks.road_network().road_lanes()[1]
    if mocap:
        for i in range(model.nmocap):
            x, y = lane.polyline.point_at(10.0 + 12.0 * i)
            data.mocap_pos[i] = (x, y, 0.0)

    def step():
        if mocap:
            for _ in range(SUBSTEPS):  # as DrivingPhysics moves them: a little every substep
                data.mocap_pos[:, 0] += 0.08
                mujoco.mj_step(model, data)
        else:
            mujoco.mj_step(model, data, nstep=SUBSTEPS)
    return step


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--height", type=int, default=144)
    ap.add_argument("--vehicles", type=int, default=20)
    args = ap.parse_args()
    size = (args.width, args.height)

    empty = env_stepper("short_route", size, args.vehicles)
    traffic = env_stepper("short_route_traffic", size, args.vehicles)
    mocap = physics_stepper(build_world_xml(mjdrive.tasks.road_network().spec, CameraConfig(), RenderQuality(),
                                            "town01", False, args.vehicles), mocap=True)
    simulated = physics_stepper(simulated_cars_xml(args.vehicles), mocap=False)
    # interleave the measurements so that machine noise hits all of them alike
    best = {k: np.inf for k in ("empty", "traffic", "mocap", "simulated")}
    for _ in range(args.repeats):
        for key, fn in (("empty", empty), ("traffic", traffic), ("mocap", mocap), ("simulated", simulated)):
            best[key] = min(best[key], timed(fn, args.steps, 1))
    ms = {k: round(v * 1e3, 3) for k, v in best.items()}
    result = {"camera_size": list(size), "vehicles": args.vehicles, "ms_per_step": ms,
              "traffic_over_empty": round(best["traffic"] / best["empty"], 3),
              "simulated_over_mocap_physics": round(best["simulated"] / best["mocap"], 2)}
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()

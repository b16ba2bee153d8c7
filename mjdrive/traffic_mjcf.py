"""MJCF of the traffic: the other vehicles (mocap bodies) and the signal heads at stop lines.

Vehicles: one mocap body each, `traffic_<i>`, with a collision box (the static world's contact
bits, so it touches the ego car but not the ground, the town or the other vehicles) and a
visual body, cabin and wheels. Signal heads: a pole on the sidewalk at each signalled stop line,
a housing, and three lamps facing the approaching traffic; a lamp is lit by giving its geom a
bright colour under an emissive material (`SignalLamps.apply`), dark otherwise. Heads are
visual only and exist only in the render model.
"""

from __future__ import annotations

import math

import numpy as np

from mjdrive.traffic import AMBER, GREEN, HIDDEN_Z, RED, VEHICLE_HEIGHT, VEHICLE_LENGTH, VEHICLE_WIDTH, TrafficLights

VEHICLE_PREFIX = "traffic_"
PALETTE = ["0.62 0.10 0.10", "0.12 0.25 0.55", "0.85 0.85 0.82", "0.10 0.10 0.11", "0.55 0.57 0.60",
           "0.15 0.40 0.22", "0.80 0.62 0.15", "0.35 0.20 0.40"]
LIT = {RED: (1.0, 0.12, 0.08, 1.0), AMBER: (1.0, 0.65, 0.05, 1.0), GREEN: (0.15, 1.0, 0.35, 1.0)}
DARK = (0.07, 0.07, 0.07, 1.0)
LAMP_ORDER = (RED, AMBER, GREEN)  # top to bottom
POLE_HEIGHT = 3.6
HEAD_Z = 3.1
VISUAL = 'contype="0" conaffinity="0" group="1"'


def vehicle_bodies(n: int) -> str:
    """`n` mocap vehicles, parked under the ground until the traffic places them."""
    hl, hw, hh = VEHICLE_LENGTH / 2, VEHICLE_WIDTH / 2, VEHICLE_HEIGHT / 2
    out = []
    for i in range(n):
        colour = PALETTE[i % len(PALETTE)]
        wheels = "".join(
            f'<geom name="{VEHICLE_PREFIX}{i}_wheel{k}_visual" type="cylinder" size="0.33 0.11" '
            f'pos="{sx * (hl - 0.85):.2f} {sy * (hw - 0.05):.2f} 0.33" euler="1.5708 0 0" '
            f'rgba="0.08 0.08 0.08 1" {VISUAL}/>'
            for k, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))))
        out.append(
            f'<body name="{VEHICLE_PREFIX}{i}" mocap="true" pos="0 0 {HIDDEN_Z}">'
            f'<geom name="{VEHICLE_PREFIX}{i}" type="box" size="{hl:.2f} {hw:.2f} {hh - 0.1:.2f}" '
            f'pos="0 0 {hh + 0.1:.2f}" contype="1" conaffinity="2" group="3"/>'
            f'<geom name="{VEHICLE_PREFIX}{i}_body_visual" type="box" size="{hl:.2f} {hw:.2f} 0.36" pos="0 0 0.68" '
            f'rgba="{colour} 1" {VISUAL}/>'
            f'<geom name="{VEHICLE_PREFIX}{i}_cabin_visual" type="box" size="{hl * 0.5:.2f} {hw - 0.08:.2f} 0.27" '
            f'pos="-0.25 0 1.3" rgba="0.16 0.19 0.23 1" {VISUAL}/>'
            f'{wheels}</body>')
    return "\n    ".join(out)


def signal_heads(lights: TrafficLights) -> tuple[str, str]:
    """(assets, worldbody) of every signal head of `lights`."""
    net = lights.network
    geoms = []
    for h, (lane_id, _) in enumerate(lights.heads):
        lane = net.lanes[lane_id]
        end = lane.polyline.points[-1]
        heading = lane.polyline.headings[-1]
        u = np.array([math.cos(heading), math.sin(heading)])
        right = np.array([u[1], -u[0]])
        pole = end - u * 1.5 + right * (lane.width / 2 + 1.0)
        head = pole - right * 0.35
        yaw = heading
        geoms.append(f'<geom name="signal_{h}_pole_visual" type="cylinder" size="0.07 {POLE_HEIGHT / 2:.2f}" '
                     f'pos="{pole[0]:.3f} {pole[1]:.3f} {POLE_HEIGHT / 2 + 0.15:.2f}" rgba="0.25 0.26 0.27 1" {VISUAL}/>')
        geoms.append(f'<geom name="signal_{h}_housing_visual" type="box" size="0.13 0.22 0.58" '
                     f'pos="{head[0]:.3f} {head[1]:.3f} {HEAD_Z:.2f}" euler="0 0 {yaw:.4f}" '
                     f'rgba="0.12 0.12 0.12 1" {VISUAL}/>')
        face = head - u * 0.14
        for k, colour in enumerate(LAMP_ORDER):
            z = HEAD_Z + 0.36 * (1 - k)
            geoms.append(f'<geom name="signal_{h}_{colour}_visual" type="sphere" size="0.15" '
                         f'pos="{face[0]:.3f} {face[1]:.3f} {z:.2f}" material="signal_lamp" '
                         f'rgba="{" ".join(map(str, DARK))}" {VISUAL}/>')
    assets = '<material name="signal_lamp" emission="1" specular="0.3" rgba="1 1 1 1"/>'
    return assets, "\n    ".join(geoms)


class SignalLamps:
    """Lights the lamps of a render model's signal heads for a list of head states."""

    def __init__(self, model, n_heads: int):
        import mujoco

        def gid(name):
            return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)

        self.ids = np.array([[gid(f"signal_{h}_{c}_visual") for c in LAMP_ORDER] for h in range(n_heads)],
                            dtype=int).reshape(n_heads, 3)
        self.present = bool(n_heads) and bool((self.ids >= 0).all())
        self._lit = np.array([LIT[c] for c in LAMP_ORDER])

    def apply(self, model, states) -> None:
        if not self.present:
            return
        on = np.array([[s == c for c in LAMP_ORDER] for s in states])
        model.geom_rgba[self.ids] = np.where(on[..., None], self._lit[None], np.array(DARK))

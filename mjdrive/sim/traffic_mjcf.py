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

from mjdrive.sim.town.meshes import MeshBuilder
from mjdrive.sim.traffic import AMBER, GREEN, HIDDEN_Z, RED, SIGNAL_STATES, VEHICLE_HEIGHT, VEHICLE_LENGTH, VEHICLE_WIDTH, TrafficLights

VEHICLE_PREFIX = "traffic_"
SIGNAL_PREFIX = "signal_"
PALETTE = ["0.62 0.10 0.10", "0.12 0.25 0.55", "0.85 0.85 0.82", "0.10 0.10 0.11", "0.55 0.57 0.60",
           "0.15 0.40 0.22", "0.80 0.62 0.15", "0.35 0.20 0.40"]
LIT = {RED: (1.0, 0.12, 0.08, 1.0), AMBER: (1.0, 0.65, 0.05, 1.0), GREEN: (0.15, 1.0, 0.35, 1.0)}
LAMP_ORDER = (RED, AMBER, GREEN)  # top to bottom
POLE_HEIGHT = 3.6
HEAD_Z = 3.1
VISUAL = 'contype="0" conaffinity="0" group="1"'


def vehicle_meshes() -> str:
    """Two meshes every vehicle shares: its painted body, and its dark trim (cabin glass and
    wheels as boxes). Two draw calls a vehicle, of 12 triangles a box: on a CPU rasteriser
    every drawn geom and every vertex costs (see sensors.ChunkCuller)."""
    hl, hw = VEHICLE_LENGTH / 2, VEHICLE_WIDTH / 2
    body = MeshBuilder()
    body.box((-hl, -hw, 0.32), (hl, hw, 1.04), bottom=True)
    trim = MeshBuilder()
    trim.box((-hl * 0.5 - 0.25, -hw + 0.08, 1.04), (hl * 0.5 - 0.25, hw - 0.08, VEHICLE_HEIGHT + 0.12))
    for sx in (1, -1):
        for sy in (1, -1):
            x, y = sx * (hl - 0.85), sy * (hw - 0.06)
            trim.box((x - 0.33, y - 0.11, 0.0), (x + 0.33, y + 0.11, 0.66), bottom=True)
    return "\n    ".join([body.to_xml(f"{VEHICLE_PREFIX}body", False), trim.to_xml(f"{VEHICLE_PREFIX}trim", False)])


def vehicle_bodies(n: int, visuals: bool = True) -> str:
    """`n` mocap vehicles, parked under the ground until the traffic places them. visuals=False:
    the collision boxes only (the physics model; the bodies, and so the mocap rows, are the same)."""
    hl, hw, hh = VEHICLE_LENGTH / 2, VEHICLE_WIDTH / 2, VEHICLE_HEIGHT / 2
    out = []
    for i in range(n):
        colour = PALETTE[i % len(PALETTE)]
        out.append(
            f'<body name="{VEHICLE_PREFIX}{i}" mocap="true" pos="0 0 {HIDDEN_Z}">'
            f'<geom name="{VEHICLE_PREFIX}{i}" type="box" size="{hl:.2f} {hw:.2f} {hh - 0.1:.2f}" '
            f'pos="0 0 {hh + 0.1:.2f}" contype="1" conaffinity="2" group="3"/>'
            + (f'<geom name="{VEHICLE_PREFIX}{i}_body_visual" type="mesh" mesh="{VEHICLE_PREFIX}body" '
               f'rgba="{colour} 1" {VISUAL}/>'
               f'<geom name="{VEHICLE_PREFIX}{i}_trim_visual" type="mesh" mesh="{VEHICLE_PREFIX}trim" '
               f'rgba="0.12 0.13 0.15 1" {VISUAL}/>' if visuals else "")
            + '</body>')
    return "\n    ".join(out)


def _head_frame(net, lane_id):
    """(lamp face centre at the middle lamp's height, lane direction u, pole position) of the head
    at the end of a lane."""
    lane = net.lanes[lane_id]
    end = lane.polyline.points[-1]
    heading = lane.polyline.headings[-1]
    u = np.array([math.cos(heading), math.sin(heading)])
    right = np.array([u[1], -u[0]])
    pole = end - u * 1.5 + right * (lane.width / 2 + 1.0)
    head = pole - right * 0.35
    return head - u * 0.14, u, pole, head


def lamp_positions(lights: TrafficLights) -> np.ndarray:
    """(heads, 3 lamps, xyz): where each head's red, amber and green lamp is."""
    out = np.zeros((len(lights.heads), 3, 3))
    for h, (lane_id, _) in enumerate(lights.heads):
        face, _, _, _ = _head_frame(lights.network, lane_id)
        for k in range(3):
            out[h, k] = (face[0], face[1], HEAD_Z + 0.36 * (1 - k))
    return out


def signal_heads(lights: TrafficLights) -> tuple[str, str]:
    """(assets, worldbody) of every signal head of `lights`: the poles and housings merged into
    one mesh (one draw call for the whole town), and one lamp geom per head that `SignalLamps`
    moves to the lit lamp's place and colours."""
    net = lights.network
    posts = MeshBuilder()
    geoms = []
    lamps = lamp_positions(lights)
    for h, (lane_id, _) in enumerate(lights.heads):
        face, u, pole, head = _head_frame(net, lane_id)
        along, across = (0, 1) if abs(u[0]) > 0.5 else (1, 0)  # the grid's lanes run along x or y
        half = np.zeros(2)
        half[along], half[across] = 0.13, 0.22
        posts.box((pole[0] - 0.07, pole[1] - 0.07, 0.15), (pole[0] + 0.07, pole[1] + 0.07, POLE_HEIGHT + 0.15))
        posts.box((head[0] - half[0], head[1] - half[1], HEAD_Z - 0.58), (head[0] + half[0], head[1] + half[1],
                                                                           HEAD_Z + 0.58))
        size = np.zeros(3)
        size[along], size[across], size[2] = 0.03, 0.14, 0.14
        x, y, z = lamps[h, 0]
        geoms.append(f'<geom name="{SIGNAL_PREFIX}{h}_lamp_visual" type="box" size="{size[0]:.2f} {size[1]:.2f} '
                     f'{size[2]:.2f}" pos="{x:.3f} {y:.3f} {z:.2f}" material="signal_lamp" '
                     f'rgba="{" ".join(map(str, LIT[RED]))}" {VISUAL}/>')
    assets = ['<material name="signal_lamp" emission="1" specular="0.3" rgba="1 1 1 1"/>',
              posts.to_xml(f"{SIGNAL_PREFIX}posts", False)]
    geoms.insert(0, f'<geom name="{SIGNAL_PREFIX}posts_visual" type="mesh" mesh="{SIGNAL_PREFIX}posts" '
                    f'rgba="0.16 0.17 0.18 1" {VISUAL}/>')
    return "\n    ".join(assets), "\n    ".join(geoms)


class SignalLamps:
    """Lights each signal head's lamp of a render model for a list of head states: the head's
    lamp geom moves to the red, amber or green place and takes that colour."""

    def __init__(self, model, lights: TrafficLights):
        import mujoco

        n = len(lights.heads)
        self.ids = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{SIGNAL_PREFIX}{h}_lamp_visual")
                             for h in range(n)], dtype=int)
        self.present = bool(n) and bool((self.ids >= 0).all())
        # columns in SIGNAL_STATES order, the order of TrafficLights.head_codes
        self.places = lamp_positions(lights)[:, [LAMP_ORDER.index(c) for c in SIGNAL_STATES]]
        self._lit = np.array([LIT[c] for c in SIGNAL_STATES], dtype=np.float32)
        self._rows = np.arange(n)

    def apply(self, model, codes) -> None:
        """codes: each head's state as an index into SIGNAL_STATES (TrafficLights.head_codes)."""
        if not self.present:
            return
        model.geom_pos[self.ids] = self.places[self._rows, codes]
        model.geom_rgba[self.ids] = self._lit[codes]

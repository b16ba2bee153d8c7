"""RoadNetwork -> MJCF: merged visual meshes plus primitive collision boxes.

Visual geometry is merged per material (roads, markings, sidewalks, a few building colours) so a
frame costs a handful of draw calls whatever the size of the town. Collision geometry is real
boxes (curbs/sidewalk platforms and buildings) in geom group 3, which cameras do not draw.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjdrive.sim.town.meshes import MeshBuilder
from mjdrive.sim.town.network import RoadNetwork

ROAD_Z = 0.002
MARKING_Z = 0.004
MARKING_WIDTH = 0.15
DASH, GAP = 3.0, 5.0
SOLID_BEFORE_JUNCTION = 20.0
STOP_LINE_WIDTH = 0.4
BUILDING_COLOURS = 5
COLLISION_GROUP = 3
# Static geoms collide only with the car (contype 2 / conaffinity 1 on the car side).
STATIC_COLLISION = 'contype="1" conaffinity="2" group="3"'
VISUAL_ONLY = 'contype="0" conaffinity="0"'
CHUNK_PREFIX = "buildings_"  # visual mesh chunks that cameras may cull
CHUNK_TILE = 80.0  # metres: side of the square tiles building meshes are merged over


@dataclasses.dataclass
class Building:
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    colour: int
    block: int


@dataclasses.dataclass
class TownMJCF:
    assets: str
    worldbody: str
    buildings: list[Building]


def _box_geom(name, lo, hi, extra):
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    c, h = (lo + hi) / 2, (hi - lo) / 2
    return (
        f'<geom name="{name}" type="box" pos="{c[0]:.3f} {c[1]:.3f} {c[2]:.3f}" '
        f'size="{h[0]:.3f} {h[1]:.3f} {h[2]:.3f}" {extra}/>'
    )


def block_platform_boxes(net: RoadNetwork, block) -> list[tuple[tuple, tuple]]:
    """The sidewalk platform of a block as two overlapping boxes (a cross), leaving the
    junction squares' corners paved so that turns have room."""
    s = net.spec
    r, h = s.corner_radius, s.curb_height
    return [
        ((block.x0, block.y0 + r, 0.0), (block.x1, block.y1 - r, h)),
        ((block.x0 + r, block.y0, 0.0), (block.x1 - r, block.y1, h)),
    ]


def generate_buildings(net: RoadNetwork) -> list[Building]:
    """Buildings along the four edges of every block, drawn from the town seed."""
    s = net.spec
    rng = np.random.default_rng(s.seed)
    out = []
    for block_index, block in enumerate(net.blocks):
        inset = s.sidewalk_width + s.corner_radius
        bx0, by0, bx1, by1 = block.x0 + inset, block.y0 + inset, block.x1 - inset, block.y1 - inset
        if bx1 - bx0 < 12 or by1 - by0 < 12:
            continue
        max_depth = min(25.0, (min(bx1 - bx0, by1 - by0) - 2) / 2)
        for side in range(4):
            start, end = (bx0, bx1) if side in (0, 2) else (by0, by1)
            t = start
            while t < end - 6:
                width = float(min(rng.uniform(14, 40), end - t))
                depth = float(rng.uniform(min(8.0, max_depth), max_depth))
                height = float(rng.uniform(6, 30))
                colour = int(rng.integers(BUILDING_COLOURS))
                place = rng.random() < s.building_density
                if place and width >= 6:
                    if side == 0:  # south edge, facing south
                        lo, hi = (t, by0), (t + width, by0 + depth)
                    elif side == 2:  # north edge
                        lo, hi = (t, by1 - depth), (t + width, by1)
                    elif side == 1:  # east edge
                        lo, hi = (bx1 - depth, t), (bx1, t + width)
                    else:  # west edge
                        lo, hi = (bx0, t), (bx0 + depth, t + width)
                    z0 = s.curb_height
                    out.append(Building((lo[0], lo[1], z0), (hi[0], hi[1], z0 + height), colour, block_index))
                t += width + float(rng.uniform(1.0, 5.0))
    return out


def _road_surface(net: RoadNetwork) -> MeshBuilder:
    s = net.spec
    hw, jh = s.road_half_width, s.junction_half_size
    mb = MeshBuilder(uv_scale=8.0)
    for a, b in net.edges:
        pa, pb = net.node_position(a), net.node_position(b)
        if a[0] == b[0]:  # north-south
            mb.flat_rect(pa[0] - hw, pa[1] + jh, pa[0] + hw, pb[1] - jh, ROAD_Z)
        else:
            mb.flat_rect(pa[0] + jh, pa[1] - hw, pb[0] - jh, pa[1] + hw, ROAD_Z)
    for node in net.nodes:
        p = net.node_position(node)
        mb.flat_rect(p[0] - jh, p[1] - jh, p[0] + jh, p[1] + jh, ROAD_Z)
    return mb


def _dashed(mb: MeshBuilder, start, end, solid_ends: float):
    """A centre-type line: solid within `solid_ends` of either end, dashed in between."""
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    length = float(np.linalg.norm(end - start))
    d = (end - start) / length
    pieces = []
    if solid_ends > 0:
        pieces += [(0.0, solid_ends), (length - solid_ends, length)]
    t = solid_ends + GAP / 2
    while t + DASH < length - solid_ends:
        pieces.append((t, t + DASH))
        t += DASH + GAP
    for t0, t1 in pieces:
        mb.oriented_rect(start + d * (t0 + t1) / 2, d, t1 - t0, MARKING_WIDTH, MARKING_Z)


def _markings(net: RoadNetwork) -> MeshBuilder:
    s = net.spec
    hw, jh, w = s.road_half_width, s.junction_half_size, s.lane_width
    mb = MeshBuilder()
    for a, b in net.edges:
        pa, pb = net.node_position(a), net.node_position(b)
        u = (pb - pa) / np.linalg.norm(pb - pa)
        n = np.array([-u[1], u[0]])
        p0, p1 = pa + u * jh, pb - u * jh
        length = float(np.linalg.norm(p1 - p0))
        # centre line: crossing forbidden (solid) near junctions, allowed (dashed) between
        _dashed(mb, p0, p1, SOLID_BEFORE_JUNCTION)
        for k in range(1, s.lanes_per_direction):  # separators between same-direction lanes
            for side in (-1, 1):
                _dashed(mb, p0 + n * side * k * w, p1 + n * side * k * w, 0.0)
        for side in (-1, 1):  # edge lines
            c = (p0 + p1) / 2 + n * side * (hw - 0.3)
            mb.oriented_rect(c, u, length, MARKING_WIDTH, MARKING_Z)
        # stop lines across the incoming half of the road, just before each junction
        for end, inward, right_sign in ((p1, u, -1), (p0, -u, 1)):
            c = end - inward * (STOP_LINE_WIDTH / 2 + 0.5) + n * right_sign * hw / 2
            mb.oriented_rect(c, n, hw - 0.2, STOP_LINE_WIDTH, MARKING_Z)
    return mb


def build_town_mjcf(net: RoadNetwork, visuals: bool = True) -> TownMJCF:
    """The town's MJCF fragments. visuals=False gives the physics-only town (ground and collision
    boxes): every static geom costs kinematics time in every physics substep, drawn or not."""
    s = net.spec
    xmin, ymin, xmax, ymax = net.bounds
    margin = 300.0
    cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
    gx, gy = (xmax - xmin) / 2 + margin, (ymax - ymin) / 2 + margin

    roads = _road_surface(net)
    markings = _markings(net)
    sidewalks = MeshBuilder(uv_scale=2.0)
    parks = MeshBuilder(uv_scale=10.0)
    collision = []
    for bi, block in enumerate(net.blocks):
        for k, (lo, hi) in enumerate(block_platform_boxes(net, block)):
            sidewalks.box(lo, hi, uv_scale=2.0)
            collision.append(_box_geom(f"curb_{bi}_{k}", lo, hi, STATIC_COLLISION))
        inset = s.sidewalk_width + s.corner_radius + 30.0
        if block.x1 - block.x0 > 2 * inset + 10 and block.y1 - block.y0 > 2 * inset + 10:
            z = s.curb_height + 0.002
            parks.flat_rect(block.x0 + inset, block.y0 + inset, block.x1 - inset, block.y1 - inset, z)
    buildings = generate_buildings(net)
    # one mesh per (tile, colour): few draw calls, yet chunks small enough for the camera rig
    # to skip the ones outside its view or range (see sensors.ChunkCuller)
    building_meshes: dict[tuple[int, int, int], MeshBuilder] = {}
    for i, bld in enumerate(buildings):
        tile = (int((bld.lo[0] - xmin) // CHUNK_TILE), int((bld.lo[1] - ymin) // CHUNK_TILE), bld.colour)
        building_meshes.setdefault(tile, MeshBuilder(uv_scale=3.5)).box(bld.lo, bld.hi)
        collision.append(_box_geom(f"building_{i}", bld.lo, bld.hi, STATIC_COLLISION))

    # The sky is an inward-facing box drawn in flat colour: a skybox texture costs more than
    # the whole town on a CPU rasteriser.
    sky = MeshBuilder()
    sky.box((cx - gx * 1.5, cy - gy * 1.5, -1.0), (cx + gx * 1.5, cy + gy * 1.5, 600.0))
    sky.invert()
    # Draw order is front to back (MuJoCo draws opaque geoms in model order): the rasteriser's
    # depth test then skips shading what nearer buildings hide, and the sky is shaded last.
    meshes = [(f"{CHUNK_PREFIX}{tx}_{ty}_{c}", m, False, f"facade_{c}")
              for (tx, ty, c), m in sorted(building_meshes.items())]
    meshes += [("sidewalks", sidewalks, False, "sidewalk"), ("parks", parks, True, "grass"),
               ("markings", markings, True, "marking"), ("roads", roads, True, "asphalt")]
    meshes = [m for m in meshes if len(m[1])]

    facade_rgb = ["0.72 0.62 0.52", "0.55 0.57 0.62", "0.78 0.74 0.66", "0.60 0.42 0.36",
                  "0.45 0.50 0.48"]
    assets = [
        '<texture name="ground_tex" type="2d" builtin="flat" mark="random" random="0.25" '
        'rgb1="0.36 0.45 0.27" rgb2="0.30 0.38 0.22" markrgb="0.42 0.50 0.30" width="128" height="128"/>',
        '<texture name="asphalt_tex" type="2d" builtin="flat" mark="random" random="0.12" '
        'rgb1="0.23 0.23 0.24" markrgb="0.33 0.33 0.33" width="64" height="64"/>',
        '<texture name="sidewalk_tex" type="2d" builtin="checker" rgb1="0.70 0.70 0.68" '
        'rgb2="0.62 0.62 0.60" width="64" height="64"/>',
        '<material name="sky" rgba="0.50 0.66 0.88 1" emission="0.75" specular="0"/>',
        '<material name="ground" texture="ground_tex" texrepeat="60 60"/>',
        '<material name="asphalt" texture="asphalt_tex" rgba="1 1 1 1"/>',
        '<material name="marking" rgba="0.95 0.95 0.92 1" emission="0.3"/>',
        '<material name="sidewalk" texture="sidewalk_tex"/>',
        '<material name="grass" texture="ground_tex"/>',
    ]
    for c, rgb in enumerate(facade_rgb):
        # windows: a dark checker over the facade colour, one cell per floor
        assets.append(
            f'<texture name="facade_tex_{c}" type="2d" builtin="checker" rgb1="{rgb}" '
            f'rgb2="0.20 0.24 0.30" width="16" height="16"/>'
        )
        assets.append(f'<material name="facade_{c}" texture="facade_tex_{c}"/>')
    assets += [m.to_xml(name, flat) for name, m, flat, _ in meshes + [("sky", sky, False, "sky")]]

    world = [
        '<light name="sun" directional="true" pos="0 0 100" dir="-0.3 -0.4 -1" '
        'diffuse="0.75 0.75 0.72" specular="0.1 0.1 0.1" castshadow="false"/>',
    ]
    world += [
        f'<geom name="{name}_visual" type="mesh" mesh="{name}" material="{mat}" {VISUAL_ONLY} group="1"/>'
        for name, _, _, mat in meshes + [("sky", sky, False, "sky")]
    ]
    # The ground is drawn as a thin box (a drawn plane costs the rasteriser ~3.5 ms a frame) and
    # collides as a plane at the box's top face: MuJoCo Warp drops contacts between the ellipsoid
    # wheels and a 2 km box (docs/warp.md), and a plane is the exact contact either way.
    world.insert(len(world) - 1,
                 f'<geom name="ground_visual" type="box" pos="{cx:.3f} {cy:.3f} -0.05" '
                 f'size="{gx:.3f} {gy:.3f} 0.05" material="ground" {VISUAL_ONLY} group="0"/>')
    world.append(f'<geom name="ground" type="plane" pos="{cx:.3f} {cy:.3f} 0" size="{gx:.3f} {gy:.3f} 1" '
                 f'{STATIC_COLLISION}/>')
    world += collision
    if not visuals:
        world = [g for g in world if "_visual" not in g]
        assets = []
    return TownMJCF(assets="\n    ".join(assets), worldbody="\n    ".join(world), buildings=buildings)

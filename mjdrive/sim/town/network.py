"""The RoadNetwork: lanes, junctions and blocks of a grid town, as pure geometry.

It is the single source of truth: the MJCF world, the route planner, the infraction detectors
and the drawings all derive from it. Coordinates: x east, y north, metres; headings in radians
counter-clockwise from east.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools

import numpy as np

from mjdrive.sim.town.geometry import Polyline, bezier, wrap_angle
from mjdrive.sim.town.spec import TownSpec
from mjdrive.utils.errors import UsageError

Node = tuple[int, int]
OUTER_BLOCK_DEPTH = 45.0  # depth of the built-up ring outside the boundary roads, metres


@dataclasses.dataclass
class Lane:
    """One directed driving lane: a centre polyline of constant width."""

    id: str
    kind: str  # "road" between junctions, "junction" for a connector through one
    polyline: Polyline
    width: float
    index: int  # 0 is the lane next to the centre line, counting outwards
    edge: tuple[Node, Node] | None = None  # for road lanes: (from node, to node)
    junction: Node | None = None  # for junction connectors
    turn: str | None = None  # for junction connectors: "straight", "left" or "right"
    successors: list[str] = dataclasses.field(default_factory=list)
    predecessors: list[str] = dataclasses.field(default_factory=list)
    left: str | None = None  # neighbour lane in the same direction, towards the centre
    right: str | None = None  # neighbour lane in the same direction, towards the curb
    opposite: str | None = None  # lane 0 of the other direction (for index 0 only)

    @property
    def length(self) -> float:
        return self.polyline.length

    def local_coordinates(self, position, heading: float | None = None):
        """(s, r, heading error) of a position: arc length, signed lateral offset (left > 0)
        and, when a heading is given, the wrapped difference to the lane direction."""
        s, r, _ = self.polyline.local_coordinates(position)
        err = 0.0 if heading is None else float(wrap_angle(heading - self.polyline.heading_at(s)))
        return s, r, err


@dataclasses.dataclass(frozen=True)
class Block:
    """The land between four roads: a raised sidewalk platform that carries buildings."""

    node: Node  # south-west intersection
    x0: float
    y0: float
    x1: float
    y1: float  # extent of the platform (curb line)


class RoadNetwork:
    """Lanes, junctions and blocks of a grid town generated from a TownSpec."""

    def __init__(self, spec: TownSpec):
        self.spec = spec
        nx, ny = spec.grid
        self.nodes: list[Node] = [(i, j) for j in range(ny) for i in range(nx)]
        self.edges: list[tuple[Node, Node]] = []
        for j in range(ny):
            for i in range(nx):
                if i + 1 < nx:
                    self.edges.append(((i, j), (i + 1, j)))
                if j + 1 < ny:
                    self.edges.append(((i, j), (i, j + 1)))
        self.lanes: dict[str, Lane] = {}
        self._build_road_lanes()
        self._build_junction_lanes()
        self.blocks = self._build_blocks()

    # -- construction ------------------------------------------------------------------------
    def node_position(self, node: Node) -> np.ndarray:
        return np.array([node[0] * self.spec.block_length, node[1] * self.spec.block_length])

    def neighbours(self, node: Node) -> list[Node]:
        out = []
        for a, b in self.edges:
            if a == node:
                out.append(b)
            elif b == node:
                out.append(a)
        return out

    @staticmethod
    def road_lane_id(a: Node, b: Node, k: int) -> str:
        return f"road_{a[0]}_{a[1]}_to_{b[0]}_{b[1]}_lane{k}"

    def _build_road_lanes(self):
        w, jh = self.spec.lane_width, self.spec.junction_half_size
        n = self.spec.lanes_per_direction
        for a0, b0 in self.edges:
            for a, b in ((a0, b0), (b0, a0)):
                pa, pb = self.node_position(a), self.node_position(b)
                u = (pb - pa) / np.linalg.norm(pb - pa)
                right = np.array([u[1], -u[0]])
                for k in range(n):
                    off = right * (k + 0.5) * w
                    lane = Lane(
                        id=self.road_lane_id(a, b, k),
                        kind="road",
                        polyline=Polyline([pa + u * jh + off, pb - u * jh + off]),
                        width=w,
                        index=k,
                        edge=(a, b),
                    )
                    lane.left = self.road_lane_id(a, b, k - 1) if k > 0 else None
                    lane.right = self.road_lane_id(a, b, k + 1) if k + 1 < n else None
                    lane.opposite = self.road_lane_id(b, a, 0) if k == 0 else None
                    self.lanes[lane.id] = lane

    def _build_junction_lanes(self):
        n = self.spec.lanes_per_direction
        for c in self.nodes:
            for src in self.neighbours(c):
                for dst in self.neighbours(c):
                    if dst == src:
                        continue  # no U-turns
                    pc = self.node_position(c)
                    u_in = (pc - self.node_position(src)) / self.spec.block_length
                    u_out = (self.node_position(dst) - pc) / self.spec.block_length
                    cross = u_in[0] * u_out[1] - u_in[1] * u_out[0]
                    turn = "straight" if abs(cross) < 1e-9 else ("left" if cross > 0 else "right")
                    pairs = {
                        "straight": [(k, k) for k in range(n)],
                        "left": [(0, 0)],
                        "right": [(n - 1, n - 1)],
                    }[turn]
                    for k_in, k_out in pairs:
                        lin = self.lanes[self.road_lane_id(src, c, k_in)]
                        lout = self.lanes[self.road_lane_id(c, dst, k_out)]
                        p, q = lin.polyline.points[-1], lout.polyline.points[0]
                        if turn == "straight":
                            pts = Polyline([p, q]).resample(max(2, int(np.linalg.norm(q - p)) + 1))
                        else:
                            # control point where the two lane lines meet: a near-circular arc
                            pts = bezier(p, p + u_in * np.dot(q - p, u_in), q)
                        lane_id = f"junction_{c[0]}_{c[1]}_{lin.id}_to_{lout.id}"
                        lane = Lane(
                            id=lane_id,
                            kind="junction",
                            polyline=Polyline(pts),
                            width=self.spec.lane_width,
                            index=k_in,
                            junction=c,
                            turn=turn,
                            successors=[lout.id],
                            predecessors=[lin.id],
                        )
                        self.lanes[lane_id] = lane
                        lin.successors.append(lane_id)
                        lout.predecessors.append(lane_id)

    def _build_blocks(self) -> list[Block]:
        """Blocks between the roads, plus a ring of shallow blocks outside the boundary roads so
        that every road has buildings on both sides."""
        hw, B, outer = self.spec.road_half_width, self.spec.block_length, OUTER_BLOCK_DEPTH
        nx, ny = self.spec.grid

        def span(k, n):
            lo = k * B + hw if k >= 0 else -hw - outer
            hi = (k + 1) * B - hw if k + 1 <= n - 1 else (n - 1) * B + hw + outer
            return lo, hi

        blocks = []
        for j, i in itertools.product(range(-1, ny), range(-1, nx)):
            (x0, x1), (y0, y1) = span(i, nx), span(j, ny)
            blocks.append(Block((i, j), x0, y0, x1, y1))
        return blocks

    # -- queries -----------------------------------------------------------------------------
    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the paved area."""
        nx, ny = self.spec.grid
        jh, B = self.spec.junction_half_size, self.spec.block_length
        return (-jh, -jh, (nx - 1) * B + jh, (ny - 1) * B + jh)

    def junction_at(self, position) -> Node | None:
        """The junction whose paved square contains the position, if any."""
        x, y = float(position[0]), float(position[1])
        B, jh = self.spec.block_length, self.spec.junction_half_size
        i, j = int(round(x / B)), int(round(y / B))
        nx, ny = self.spec.grid
        if 0 <= i < nx and 0 <= j < ny and abs(x - i * B) <= jh and abs(y - j * B) <= jh:
            return (i, j)
        return None

    def lane_at(self, position, heading: float | None = None) -> Lane | None:
        """The road lane containing the position (None inside junctions and off the road).

        Without a heading the lane on the side of the road the point lies on is returned,
        which for a two-way road is the lane whose traffic keeps that side on its right.
        """
        x, y = float(position[0]), float(position[1])
        if self.junction_at((x, y)) is not None:
            return None
        B, hw, w = self.spec.block_length, self.spec.road_half_width, self.spec.lane_width
        nx, ny = self.spec.grid
        i, j = round(x / B), round(y / B)
        if 0 <= i < nx and abs(x - i * B) <= hw and 0 <= y / B <= ny - 1:  # north-south road
            j0 = int(np.floor(y / B))
            a, b = (i, j0), (i, min(j0 + 1, ny - 1))
            side = x - i * B  # > 0: east half, traffic heading north
            k = min(int(abs(side) // w), self.spec.lanes_per_direction - 1)
            a, b = (a, b) if side >= 0 else (b, a)
        elif 0 <= j < ny and abs(y - j * B) <= hw and 0 <= x / B <= nx - 1:  # east-west road
            i0 = int(np.floor(x / B))
            a, b = (i0, j), (min(i0 + 1, nx - 1), j)
            side = y - j * B  # > 0: north half, traffic heading west
            k = min(int(abs(side) // w), self.spec.lanes_per_direction - 1)
            a, b = (b, a) if side >= 0 else (a, b)
        else:
            return None
        if a == b:
            return None
        return self.lanes.get(self.road_lane_id(a, b, k))

    def is_drivable(self, position) -> bool:
        """True on the paved road surface (lanes and junction squares)."""
        if self.junction_at(position) is not None:
            return True
        return self.lane_at(position) is not None

    def in_junctions(self, points) -> np.ndarray:
        """(M,) whether each of (M, 2) points lies in a junction's paved square (junction_at, batched)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        B, jh = self.spec.block_length, self.spec.junction_half_size
        nx, ny = self.spec.grid
        i, j = np.round(p[:, 0] / B), np.round(p[:, 1] / B)  # half to even, as Python's round
        return ((0 <= i) & (i < nx) & (0 <= j) & (j < ny) & (np.abs(p[:, 0] - i * B) <= jh)
                & (np.abs(p[:, 1] - j * B) <= jh))

    def drivable(self, points) -> np.ndarray:
        """(M,) is_drivable of each of (M, 2) points: in a junction or on a road lane (every edge of the
        grid has its lanes, so lane_at finds one wherever its road test passes)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        B, hw = self.spec.block_length, self.spec.road_half_width
        nx, ny = self.spec.grid
        x, y = p[:, 0], p[:, 1]
        i, j = np.round(x / B), np.round(y / B)
        north_south = (0 <= i) & (i < nx) & (np.abs(x - i * B) <= hw) & (0 <= y / B) & (y / B <= ny - 1)
        east_west = (0 <= j) & (j < ny) & (np.abs(y - j * B) <= hw) & (0 <= x / B) & (x / B <= nx - 1)
        # lane_at's end of the grid: a road "from" the last node to itself is no lane
        ns_lane = north_south & (np.minimum(np.floor(y / B) + 1, ny - 1) != np.floor(y / B))
        ew_lane = ~north_south & east_west & (np.minimum(np.floor(x / B) + 1, nx - 1) != np.floor(x / B))
        return self.in_junctions(p) | ns_lane | ew_lane

    def shortest_path(self, start_lane: str, goal_lane: str) -> list[str]:
        """Lane ids from start to goal (both included), minimising driven length."""
        if start_lane not in self.lanes or goal_lane not in self.lanes:
            raise KeyError(f"unknown lane id {start_lane!r} or {goal_lane!r}")
        dist = {start_lane: 0.0}
        prev: dict[str, str] = {}
        heap = [(0.0, start_lane)]
        while heap:
            d, lid = heapq.heappop(heap)
            if lid == goal_lane:
                break
            if d > dist.get(lid, np.inf):
                continue
            for nxt in self.lanes[lid].successors:
                nd = d + self.lanes[lid].length
                if nd < dist.get(nxt, np.inf):
                    dist[nxt], prev[nxt] = nd, lid
                    heapq.heappush(heap, (nd, nxt))
        if goal_lane not in dist:
            raise UsageError(f"no path from {start_lane} to {goal_lane}")
        path = [goal_lane]
        while path[-1] != start_lane:
            path.append(prev[path[-1]])
        return path[::-1]

    def road_lanes(self) -> list[Lane]:
        return [lane for lane in self.lanes.values() if lane.kind == "road"]

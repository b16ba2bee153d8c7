"""Global plans over the RoadNetwork: dense and sparse trajectories, commands and progress.

A Route is data: a fine path polyline, `n` dense points with one high-level command each, and a
sparse subset (start, end, every command change, spaced points), as in CARLA's leaderboard.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math

import numpy as np

from mjdrive.sim.town.geometry import Polyline, wrap_angle
from mjdrive.sim.town.network import Node, RoadNetwork
from mjdrive.sim.town.spec import get_town
from mjdrive.utils.errors import UsageError

STRAIGHT_THRESHOLD = math.radians(35.0)  # junction heading change below this is STRAIGHT


class RoadOption(enum.IntEnum):
    """High-level commands, in the order of the observation's one-hot vector."""

    LEFT = 0
    RIGHT = 1
    STRAIGHT = 2
    LANE_FOLLOW = 3
    CHANGE_LANE_LEFT = 4
    CHANGE_LANE_RIGHT = 5


JUNCTION_OPTIONS = (RoadOption.LEFT, RoadOption.RIGHT, RoadOption.STRAIGHT)


@dataclasses.dataclass
class Route:
    name: str
    path: Polyline  # fine centre line of the lanes driven, ~1 m resolution
    dense_s: np.ndarray  # (N,) arc length of each dense point along `path`
    commands: np.ndarray  # (N,) RoadOption of each dense point
    sparse_idx: np.ndarray  # (M,) indices into the dense points
    in_junction: np.ndarray  # (N,) bool
    lane_ids: list[str]

    @functools.cached_property
    def dense(self) -> np.ndarray:
        return self.path.point_at(self.dense_s)

    @functools.cached_property
    def sparse(self) -> np.ndarray:
        return self.dense[self.sparse_idx]

    @property
    def length(self) -> float:
        return float(self.dense_s[-1] - self.dense_s[0])

    @property
    def n_dense(self) -> int:
        return len(self.dense_s)

    @property
    def turns(self) -> list[RoadOption]:
        """The LEFT/RIGHT commands in order of appearance (one per junction turn)."""
        out, prev = [], None
        for c in self.commands:
            if c != prev and c in (RoadOption.LEFT, RoadOption.RIGHT):
                out.append(RoadOption(c))
            prev = c
        return out

    def start_pose(self, index: int = 0) -> tuple[float, float, float]:
        """(x, y, heading) at a dense point."""
        s = float(self.dense_s[index])
        p = self.path.point_at(s)
        return float(p[0]), float(p[1]), self.path.heading_at(s)

    def to_dict(self) -> dict:
        return {"name": self.name, "length_m": round(self.length, 2), "dense": self.dense.round(3).tolist(),
                "commands": [RoadOption(c).name for c in self.commands],
                "sparse_idx": self.sparse_idx.tolist()}


# -- construction -------------------------------------------------------------------------------
def lanes_through(net: RoadNetwork, nodes: list[Node], lane: int = 0) -> list[str]:
    """Lane ids driving through a sequence of neighbouring intersections."""
    ids = []
    for k in range(len(nodes) - 1):
        road = net.road_lane_id(nodes[k], nodes[k + 1], lane)
        if road not in net.lanes:
            raise UsageError(f"no road from {nodes[k]} to {nodes[k + 1]}")
        if ids:
            prev = net.lanes[ids[-1]]
            conn = [s for s in prev.successors if net.lanes[s].successors == [road]]
            if not conn:
                raise UsageError(f"no connection from {prev.id} to {road}")
            ids.append(conn[0])
        ids.append(road)
    return ids


def _junction_command(net: RoadNetwork, lane_id: str) -> RoadOption:
    pl = net.lanes[lane_id].polyline
    change = float(wrap_angle(pl.headings[-1] - pl.headings[0]))
    if abs(change) < STRAIGHT_THRESHOLD:
        return RoadOption.STRAIGHT
    return RoadOption.LEFT if change > 0 else RoadOption.RIGHT


def _sparse_indices(dense_s, commands, n_sparse: int | None, spacing: float) -> np.ndarray:
    keys = {0, len(commands) - 1}
    keys |= {i for i in range(1, len(commands)) if commands[i] != commands[i - 1]}
    idx = sorted(keys)
    if n_sparse is not None:
        if len(idx) > n_sparse:
            raise UsageError(f"route needs {len(idx)} sparse points (start, end, command changes), "
                             f"more than the {n_sparse} asked for")
        while len(idx) < n_sparse:  # split the longest gap, deterministically
            gaps = [dense_s[b] - dense_s[a] for a, b in zip(idx, idx[1:])]
            g = int(np.argmax(gaps))
            mid = int(np.searchsorted(dense_s, (dense_s[idx[g]] + dense_s[idx[g + 1]]) / 2))
            if mid in idx:
                raise UsageError("route too short for the number of sparse points asked for")
            idx.insert(g + 1, mid)
    else:
        out = [idx[0]]
        for a, b in zip(idx, idx[1:]):
            n_extra = int((dense_s[b] - dense_s[a]) // spacing)
            for k in range(1, n_extra + 1):
                m = int(np.searchsorted(dense_s, dense_s[a] + k * spacing))
                if out[-1] < m < b:
                    out.append(m)
            out.append(b)
        idx = out
    return np.array(idx, dtype=int)


def build_route(net: RoadNetwork, name: str, lane_ids: list[str], start_s: float, length: float,
                n_dense: int | None = None, dense_spacing: float = 1.0,
                n_sparse: int | None = None, sparse_spacing: float = 50.0) -> Route:
    """A route along consecutive lanes, from `start_s` on the first lane, `length` metres long.

    Dense points: exactly `n_dense` evenly spaced, or every `dense_spacing` metres. Sparse
    points: start, end and command changes, then exactly `n_sparse` by splitting the longest gaps,
    or a point every `sparse_spacing` metres.
    """
    pieces, owners, commands_of = [], [], {}
    for lid in lane_ids:
        lane = net.lanes[lid]
        pts = lane.polyline.points if lane.kind == "junction" else lane.polyline.resample(
            max(2, int(lane.length) + 1))
        if pieces:
            pts = pts[1:] if np.allclose(pts[0], pieces[-1][-1]) else pts
        pieces.append(pts)
        owners += [lid] * len(pts)
        commands_of[lid] = _junction_command(net, lid) if lane.kind == "junction" else RoadOption.LANE_FOLLOW
    path = Polyline(np.concatenate(pieces))
    if start_s + length > path.length + 1e-6:
        raise UsageError(f"route {name}: {start_s + length:.1f} m asked, lanes give {path.length:.1f} m")
    if n_dense is None:
        n_dense = int(round(length / dense_spacing)) + 1
    dense_s = np.linspace(start_s, start_s + length, n_dense)
    # owner lane of each dense point: the lane owning the path vertex before it
    owners_arr = np.array(owners)
    vert = np.clip(np.searchsorted(path.s, dense_s, side="right") - 1, 0, len(owners_arr) - 1)
    dense_lanes = owners_arr[vert]
    commands = np.array([int(commands_of[lid]) for lid in dense_lanes])
    in_junction = np.array([net.lanes[lid].kind == "junction" for lid in dense_lanes])
    sparse_idx = _sparse_indices(dense_s, commands, n_sparse, sparse_spacing)
    return Route(name, path, dense_s, commands, sparse_idx, in_junction, list(lane_ids))


# -- the paper's routes and random routes ---------------------------------------------------------
# The long route in town01: north on the east edge road, then left, left, right, right, ending
# northbound on the west edge road (the paper's Figure: four turns, 2.5 km).
LONG_ROUTE_NODES = [(3, 2), (3, 3), (2, 3), (1, 3), (1, 2), (1, 1), (0, 1), (0, 2), (0, 3)]
LONG_ROUTE_START_BEFORE_JUNCTION = 50.0  # metres before the first junction: the short route turns


def long_route(net: RoadNetwork | None = None) -> Route:
    net = net or RoadNetwork(get_town("town01"))
    lanes = lanes_through(net, LONG_ROUTE_NODES)
    start = net.lanes[lanes[0]].length - LONG_ROUTE_START_BEFORE_JUNCTION
    return build_route(net, "long_route", lanes, start, 2500.0, n_dense=760, n_sparse=20)


def short_route(net: RoadNetwork | None = None) -> Route:
    """The first 100 m of the long route: one (left) turn."""
    net = net or RoadNetwork(get_town("town01"))
    lanes = lanes_through(net, LONG_ROUTE_NODES[:4])
    start = net.lanes[lanes[0]].length - LONG_ROUTE_START_BEFORE_JUNCTION
    return build_route(net, "short_route", lanes, start, 100.0, n_dense=80, n_sparse=4)


# Random routes: seeds below EVAL_SEED_START are for training; EVAL_SEEDS are held out.
EVAL_SEED_START = 1_000_000
EVAL_SEEDS = tuple(range(EVAL_SEED_START, EVAL_SEED_START + 20))
RANDOM_ROUTE_LENGTH = (200.0, 800.0)


def is_eval_seed(seed: int) -> bool:
    return seed >= EVAL_SEED_START


def random_route(net: RoadNetwork, seed: int, length_range=RANDOM_ROUTE_LENGTH) -> Route:
    """A route between two random road positions with at least one turn, drawn from `seed`."""
    rng = np.random.default_rng(seed)
    roads = sorted(lane.id for lane in net.road_lanes())
    for _ in range(1000):
        a, b = rng.choice(roads, size=2, replace=False)
        path = net.shortest_path(str(a), str(b))
        start = float(rng.uniform(0.2, 0.6) * net.lanes[path[0]].length)
        end = float(rng.uniform(0.3, 0.8) * net.lanes[path[-1]].length)
        total = sum(net.lanes[p].length for p in path[:-1]) - start + end
        if not length_range[0] <= total <= length_range[1]:
            continue
        route = build_route(net, f"random_route_{seed}", path, start, total)
        if route.turns:
            return route
    raise RuntimeError(f"no random route found for seed {seed}")


# -- progress -----------------------------------------------------------------------------------
class ProgressTracker:
    """Counts dense points crossed, in order, along the route.

    A point counts once, when the car's projection on the route passes it while the car is
    within `max_lateral` of the route. The projection is searched in a window around the current
    progress, so a route passing near itself cannot be skipped ahead, and driving backwards never
    counts.
    """

    def __init__(self, route: Route, max_lateral: float = 4.0, window: tuple[float, float] = (15.0, 30.0)):
        self.route = route
        self.max_lateral = max_lateral
        self.window = window
        self.reset(0)

    def reset(self, start_index: int = 0):
        """Start at dense point `start_index` (points before it count as crossed)."""
        self.crossed = start_index
        self.s = float(self.route.dense_s[start_index])
        self.lateral = 0.0

    def _window(self) -> slice:
        return self.route.path.segment_window(self.s - self.window[0], self.s + self.window[1])

    def project(self, position):
        """(s, r) of a position, searched near the current progress."""
        s, r, _ = self.route.path.local_coordinates(position, self._window())
        return s, r

    def lateral_offsets(self, points) -> np.ndarray:
        """Signed lateral offsets of several points from the route near the current progress."""
        return self.route.path.lateral_offsets(points, self._window())

    def update(self, position) -> int:
        """Feed one position; returns the number of dense points newly crossed."""
        s, r = self.project(position)
        self.lateral = r
        if abs(r) > self.max_lateral:
            return 0
        self.s = s
        # a point at exactly the car's arc length is not yet crossed
        n = int(np.sum(self.route.dense_s < s))
        new = max(0, n - self.crossed)
        self.crossed = max(self.crossed, n)
        return new

    @property
    def done(self) -> bool:
        return self.crossed >= self.route.n_dense

    def next_target(self, min_distance: float = 3.0) -> int:
        """Index into route.sparse_idx of the next sparse point ahead."""
        sparse_s = self.route.dense_s[self.route.sparse_idx]
        j = int(np.searchsorted(sparse_s, self.s + min_distance, side="left"))
        return min(j, len(sparse_s) - 1)

    def command(self, target: int | None = None) -> RoadOption:
        """The junction command while inside a junction, else the next sparse point's command
        (`target`: the index next_target() returned, when the caller has it already)."""
        r = self.route
        i = min(max(int(np.searchsorted(r.dense_s, self.s, side="right")) - 1, 0), r.n_dense - 1)
        if r.commands[i] in JUNCTION_OPTIONS:
            return RoadOption(int(r.commands[i]))
        return RoadOption(int(r.commands[r.sparse_idx[self.next_target() if target is None else target]]))


ROUTES = {"short_route": short_route, "long_route": long_route}

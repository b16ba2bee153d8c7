"""Other vehicles and traffic lights: IDM car-following along the RoadNetwork's lanes.

Vehicles are kinematic: each sits on a lane centreline at an arc length `s` (its lane-following
controller is the lane itself: position and heading are the centreline's), and its speed follows
Treiber's Intelligent Driver Model behind whatever is ahead on its path: another vehicle, the ego
car, or a stop line it must not cross (a red or amber light, or a junction still occupied by a
car from another approach). The world carries them as mocap bodies, so they are drawn by the
cameras and the ego car collides with them physically (measured against fully simulated cars in
`benchmarks/traffic_cost.py`: see docs/traffic.md).

Signals: every junction where three or four roads meet has one signal head per approach. The
approaches get green one at a time, in counter-clockwise order (CARLA's traffic-light groups do
the same): green 10 s, amber 3 s, then 2 s all red before the next approach (CARLA's default
green / yellow / red times). Each junction's cycle starts at an offset drawn from the episode's
seed. Corners (two roads) have no signal.

Everything is numpy and deterministic in the seed; a `Traffic` is picklable, so episode
snapshots carry it.
"""

from __future__ import annotations

import bisect
import copy
import dataclasses
import math

import numpy as np

from mjdrive.sim.car import LENGTH as EGO_LENGTH
from mjdrive.sim.car import WIDTH as EGO_WIDTH
from mjdrive.utils.errors import UsageError
from mjdrive.sim.town.geometry import wrap_angle
from mjdrive.sim.town.network import Node, RoadNetwork

GREEN, AMBER, RED = "green", "amber", "red"
SIGNAL_STATES = (GREEN, AMBER, RED)
VEHICLE_LENGTH = 4.4
VEHICLE_WIDTH = 1.8
VEHICLE_HEIGHT = 1.45
HIDDEN_Z = -20.0  # where a vehicle waits when no free spawn spot was found (under the ground)
JUNCTION_CLAIM_DISTANCE = 15.0  # how close to its stop line a vehicle looks at the junction's occupants


@dataclasses.dataclass(frozen=True)
class IDMConfig:
    """Treiber's Intelligent Driver Model (Treiber, Hennecke & Helbing 2000), urban values:

        a_idm = a * (1 - (v / v0)^delta - (s*(v, dv) / gap)^2),
        s*(v, dv) = s0 + max(0, v T + v dv / (2 sqrt(a b))),

    gap: bumper-to-bumper distance to the leader, dv = v - v_leader. At equilibrium behind a
    leader driving at v the gap is (s0 + v T) / sqrt(1 - (v / v0)^delta)."""

    desired_speed: float = 8.0
    """v0, m/s (~30 km/h, a town street)."""
    turn_speed: float = 4.0
    """v0 on a turning junction connector and the last `slow_down_distance` before it, m/s."""
    slow_down_distance: float = 15.0
    """Distance before a turning connector from which `turn_speed` applies, metres."""
    time_headway: float = 1.5
    """T, seconds."""
    max_acceleration: float = 1.0
    """a, m/s^2."""
    comfortable_deceleration: float = 1.5
    """b, m/s^2."""
    exponent: float = 4.0
    """delta."""
    min_gap: float = 2.0
    """s0, metres, standing still."""
    max_deceleration: float = 8.0
    """The strongest braking a vehicle can do, m/s^2 (IDM's own term is unbounded)."""


@dataclasses.dataclass(frozen=True)
class SignalTiming:
    """Signal phases, seconds (CARLA's defaults: green 10, yellow 3, red 2 between groups)."""

    green: float = 10.0
    amber: float = 3.0
    all_red: float = 2.0

    @property
    def slot(self) -> float:
        return self.green + self.amber + self.all_red


@dataclasses.dataclass(frozen=True)
class TrafficConfig:
    """Spawning and respawning of the other vehicles."""

    idm: IDMConfig = IDMConfig()
    signals: SignalTiming = SignalTiming()
    spawn_min_distance: float = 20.0
    """No vehicle starts closer than this to the ego car's start, metres."""
    neighbourhood: float = 250.0
    """Vehicles further than this from the ego car are respawned near it (CARLA's traffic
    manager respawns dormant vehicles the same way); in a small town nothing is that far."""
    respawn_min_distance: float = 60.0
    """A respawned vehicle appears at least this far from the ego car..."""
    respawn_hidden_ahead: float = 160.0
    """...and, unless it is behind the car (more than 105 degrees off its heading), not within
    this distance: the cameras see 90 degrees either side and draw vehicles to 150 m
    (sensors.SMALL_RANGE), so they do not see one appear."""
    min_spacing: float = 12.0
    """Minimum distance between a new vehicle and any other, metres."""
    stall_time: float = 90.0
    """A vehicle standing still this long (longer than any red phase plus its queue) is
    respawned, so that a stopped ego car cannot jam the town."""
    lookahead: float = 60.0
    """How far ahead along its path a vehicle looks for leaders and stop lines, metres."""


def idm_acceleration(v, v0, gap, dv, p: IDMConfig = IDMConfig()):
    """IDM acceleration (vectorised; gap = inf on a free road), clipped to the braking limit."""
    v, v0, gap, dv = (np.asarray(x, dtype=np.float64) for x in (v, v0, gap, dv))
    s_star = p.min_gap + np.maximum(0.0, v * p.time_headway + v * dv / (2 * math.sqrt(
        p.max_acceleration * p.comfortable_deceleration)))
    interaction = np.where(np.isfinite(gap), (s_star / np.maximum(gap, 1e-3)) ** 2, 0.0)
    a = p.max_acceleration * (1 - (v / v0) ** p.exponent - interaction)
    return np.maximum(a, -p.max_deceleration)


def idm_equilibrium_gap(v: float, p: IDMConfig = IDMConfig(), v0: float | None = None) -> float:
    """The steady-state gap behind a leader at the same speed v (closed form)."""
    v0 = p.desired_speed if v0 is None else v0
    return (p.min_gap + v * p.time_headway) / math.sqrt(1 - (v / v0) ** p.exponent)


def holds_at_light(state: str, speed: float, distance: float, deceleration: float) -> bool:
    """Stop at a light: on red, and on amber when the line `distance` metres ahead can still be
    reached braking at `deceleration` (otherwise drive on: entering on amber is allowed)."""
    return state == RED or (state == AMBER and speed ** 2 / (2 * deceleration) < distance)


def yaw_quaternions(headings) -> np.ndarray:
    """(N, 4) MuJoCo quaternions (w, x, y, z) of rotations by `headings` about z."""
    half = np.asarray(headings, dtype=np.float64) / 2
    q = np.zeros(half.shape + (4,))
    q[..., 0], q[..., 3] = np.cos(half), np.sin(half)
    return q


# -- signals -------------------------------------------------------------------------------------
class TrafficLights:
    """Phased signals at every junction of three or more roads (see the module docstring)."""

    def __init__(self, network: RoadNetwork, timing: SignalTiming = SignalTiming()):
        self.network, self.timing = network, timing
        self.junctions: list[Node] = [n for n in network.nodes if len(network.neighbours(n)) >= 3]
        self.offsets = np.zeros(len(self.junctions))
        # incoming road lane -> (junction index, approach index, number of approaches)
        self.approach: dict[str, tuple[int, int, int]] = {}
        self.heads: list[tuple[str, int]] = []  # (one incoming lane per approach, junction index)
        for j, node in enumerate(self.junctions):
            centre = network.node_position(node)
            sources = network.neighbours(node)
            angles = [math.atan2(*(network.node_position(s) - centre)[::-1]) for s in sources]
            order = [sources[k] for k in np.argsort(angles)]
            for a, src in enumerate(order):
                for k in range(network.spec.lanes_per_direction):
                    lane = network.road_lane_id(src, node, k)
                    self.approach[lane] = (j, a, len(order))
                    if k == network.spec.lanes_per_direction - 1:
                        self.heads.append((lane, j))
        # (junction, approach, approaches) of each head, for head_codes
        self._head_rows = np.array([self.approach[lane] for lane, _ in self.heads], dtype=int).reshape(-1, 3)

    def reset(self, rng: np.random.Generator):
        """Draw each junction's cycle offset."""
        cycles = np.array([self.cycle(j) for j in range(len(self.junctions))])
        self.offsets = rng.uniform(0.0, 1.0, len(self.junctions)) * cycles

    def cycle(self, junction: int) -> float:
        n = next(a[2] for a in self.approach.values() if a[0] == junction)
        return n * self.timing.slot

    def controls(self, lane_id: str) -> bool:
        """Whether a signal governs the end of this road lane."""
        return lane_id in self.approach

    def _codes(self, junction, approach, approaches, t: float):
        """Signal states as indices into SIGNAL_STATES (vectorised over the arrays)."""
        slot = self.timing.slot
        tau = (t + self.offsets[junction]) % (approaches * slot) - approach * slot
        green = (tau >= 0.0) & (tau < self.timing.green)
        amber = (tau >= self.timing.green) & (tau < self.timing.green + self.timing.amber)
        return np.where(green, 0, np.where(amber, 1, 2))

    def state(self, lane_id: str, t: float) -> str:
        """The signal facing a road lane at its end (green when no signal governs it)."""
        if lane_id not in self.approach:
            return GREEN
        return SIGNAL_STATES[int(self._codes(*self.approach[lane_id], t))]

    def head_codes(self, t: float) -> np.ndarray:
        """Every signal head's state as an index into SIGNAL_STATES (vectorised `state`)."""
        return self._codes(*self._head_rows.T, t)

    def head_states(self, t: float) -> list[str]:
        """The state of every signal head (in `heads` order)."""
        return [SIGNAL_STATES[k] for k in self.head_codes(t)]


# -- vehicles ------------------------------------------------------------------------------------
@dataclasses.dataclass
class Vehicle:
    lane: str
    s: float
    speed: float = 0.0
    plan: list = dataclasses.field(default_factory=list)  # lanes after `lane`, chosen at junctions
    still_since: float = 0.0
    hidden: bool = False
    respawns: int = 0


class Traffic:
    """N kinematic vehicles driving the town's lanes with IDM, and the traffic lights."""

    def __init__(self, network: RoadNetwork, n: int, lights: bool = True, config: TrafficConfig = TrafficConfig()):
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 0:
            raise UsageError(f"traffic must be a number of vehicles >= 0, got {n!r}")
        self.network, self.n, self.config = network, int(n), config
        self.lights = TrafficLights(network, config.signals) if lights else None
        self.vehicles: list[Vehicle] = []
        self.rng = np.random.default_rng(0)
        self._road_lanes = sorted(lane.id for lane in network.road_lanes())
        lengths = np.array([network.lanes[lid].length for lid in self._road_lanes])
        self._lane_weights = lengths / lengths.sum()
        self.time = 0.0
        self._geometry: dict[str, tuple] = {}

    def __getstate__(self):  # the geometry cache is rebuilt on demand
        return {**self.__dict__, "_geometry": {}}

    # -- poses -------------------------------------------------------------------------------------
    def pose(self, v: Vehicle) -> tuple[float, float, float]:
        """(x, y, heading) on the lane centreline; plain floats and bisect, no numpy: the
        traffic asks for poses ~100 times a step."""
        geometry = self._geometry.get(v.lane)
        if geometry is None:
            pl = self.network.lanes[v.lane].polyline
            geometry = self._geometry[v.lane] = (pl.s.tolist(), pl.points[:, 0].tolist(), pl.points[:, 1].tolist(),
                                                 pl.seg_dir[:, 0].tolist(), pl.seg_dir[:, 1].tolist(),
                                                 pl.headings.tolist())
        s_list, xs, ys, dxs, dys, headings = geometry
        i = min(max(bisect.bisect_right(s_list, v.s) - 1, 0), len(headings) - 1)
        t = min(max(v.s, 0.0), s_list[-1]) - s_list[i]
        return xs[i] + dxs[i] * t, ys[i] + dys[i] * t, headings[i]

    def poses(self) -> np.ndarray:
        """(N, 4) x, y, z, heading of every vehicle (z = HIDDEN_Z for a hidden one)."""
        out = np.zeros((len(self.vehicles), 4))
        for i, v in enumerate(self.vehicles):
            x, y, h = self.pose(v)
            out[i] = (x, y, HIDDEN_Z if v.hidden else 0.0, h)
        return out

    # -- spawning ----------------------------------------------------------------------------------
    def reset(self, seed, ego_pose: tuple[float, float, float], time: float = 0.0):
        """Place the vehicles (and draw the signal offsets) from `seed`, away from the ego car."""
        self.rng = np.random.default_rng(seed)
        self.time = time
        if self.lights is not None:
            self.lights.reset(self.rng)
        self.vehicles = []
        ego = np.asarray(ego_pose[:2], dtype=np.float64)
        for _ in range(self.n):
            v = Vehicle(lane=self._road_lanes[0], s=0.0, still_since=time)
            if not self._place(v, ego, ego_pose[2], initial=True):
                v.hidden = True
            self.vehicles.append(v)

    def _occupied(self, p, skip: Vehicle | None = None) -> bool:
        for other in self.vehicles:
            if other is skip or other.hidden:
                continue
            x, y, _ = self.pose(other)
            if math.hypot(p[0] - x, p[1] - y) < self.config.min_spacing:
                return True
        return False

    def _place(self, v: Vehicle, ego, ego_heading: float, initial: bool, attempts: int = 60) -> bool:
        c = self.config
        fwd = np.array([math.cos(ego_heading), math.sin(ego_heading)])
        for _ in range(attempts):
            lane = self._road_lanes[int(self.rng.choice(len(self._road_lanes), p=self._lane_weights))]
            length = self.network.lanes[lane].length
            if length < 25.0:
                continue
            s = float(self.rng.uniform(2.0, length - 20.0))
            p = self.network.lanes[lane].polyline.point_at(s)
            rel = p - ego
            dist = float(np.hypot(*rel))
            if initial:
                if dist < c.spawn_min_distance or dist > c.neighbourhood:
                    continue
            else:
                seen = float(rel @ fwd) > -0.26 * dist  # within 105 degrees of the heading
                if dist < c.respawn_min_distance or dist > c.neighbourhood or (seen and dist < c.respawn_hidden_ahead):
                    continue
            if self._occupied(p, skip=v):
                continue
            v.lane, v.s, v.speed, v.plan, v.hidden = lane, s, 0.0, [], False
            v.still_since = self.time
            return True
        return False

    # -- paths -------------------------------------------------------------------------------------
    def _path(self, v: Vehicle, distance: float) -> list[str]:
        """The vehicle's lane and the lanes after it, at least `distance` metres (choosing
        junction turns with the traffic's random state as needed)."""
        lanes = self.network.lanes
        total = lanes[v.lane].length - v.s
        last = v.plan[-1] if v.plan else v.lane
        for lid in v.plan:
            total += lanes[lid].length
        while total < distance:
            succ = lanes[last].successors
            last = succ[int(self.rng.integers(len(succ)))] if len(succ) > 1 else succ[0]
            v.plan.append(last)
            total += lanes[last].length
        return [v.lane] + v.plan

    def _desired_speed(self, v: Vehicle, path: list[str]) -> float:
        """v0: the turn speed on a turning connector; before one, the speed from which the vehicle
        reaches it braking at b (a sudden drop of v0 would make IDM brake at its limit)."""
        p, lanes = self.config.idm, self.network.lanes
        ahead = -v.s
        for lid in path:
            lane = lanes[lid]
            if lane.turn in ("left", "right") and ahead < p.slow_down_distance:
                reach = math.sqrt(p.turn_speed ** 2 + 2 * p.comfortable_deceleration * max(ahead, 0.0))
                return min(p.desired_speed, reach)
            ahead += lane.length
            if ahead > p.slow_down_distance:
                break
        return p.desired_speed

    # -- stepping ----------------------------------------------------------------------------------
    def step(self, dt: float, ego_position, ego_heading: float, ego_speed: float) -> None:
        """Advance every vehicle by one control period `dt` (the clock advances with it)."""
        c, lanes = self.config, self.network.lanes
        ego = np.asarray(ego_position[:2], dtype=np.float64)
        ego_junction = self.network.junction_at(ego)
        occupancy: dict[str, list[tuple[float, float]]] = {}
        in_junction: dict[Node, set[Node]] = {}  # junction -> approaches (source nodes) inside it
        claims: dict[Node, tuple[float, Node]] = {}  # free junction -> (distance, approach) nearest it
        for v in self.vehicles:
            if v.hidden:
                continue
            occupancy.setdefault(v.lane, []).append((v.s, v.speed))
            lane = lanes[v.lane]
            if lane.kind == "junction":
                in_junction.setdefault(lane.junction, set()).add(lanes[lane.predecessors[0]].edge[0])
            elif lane.length - v.s < JUNCTION_CLAIM_DISTANCE and not self._held_by_light(v, lane):
                claim = (lane.length - v.s, lane.edge[0])
                claims[lane.edge[1]] = min(claims.get(lane.edge[1], claim), claim)
        n = len(self.vehicles)
        speeds, desired, gaps, leads = np.zeros(n), np.ones(n), np.full(n, np.inf), np.zeros(n)
        for i, v in enumerate(self.vehicles):
            if v.hidden:
                continue
            path = self._path(v, c.lookahead)
            gaps[i], leads[i] = self._leader(v, path, occupancy, in_junction, claims, ego, ego_heading, ego_speed,
                                             ego_junction)
            speeds[i], desired[i] = v.speed, self._desired_speed(v, path)
        accel = idm_acceleration(speeds, desired, gaps, speeds - leads, c.idm) if n else np.zeros(0)
        self.time += dt
        for i, v in enumerate(self.vehicles):
            if v.hidden:  # retried every step, a few draws at a time
                if not self._place(v, ego, ego_heading, initial=False, attempts=8):
                    continue
                v.respawns += 1
                continue
            new_speed = max(0.0, v.speed + accel[i] * dt)
            # distance: exact under constant acceleration, stopping where the speed reaches 0
            travel = (v.speed + new_speed) / 2 * dt if new_speed > 0 else v.speed ** 2 / (2 * max(-accel[i], 1e-6))
            v.speed = new_speed
            self._advance(v, travel)
            if v.speed >= 0.1:
                v.still_since = self.time
            x, y, _ = self.pose(v)
            far = math.hypot(x - ego[0], y - ego[1]) > c.neighbourhood
            if far or self.time - v.still_since >= c.stall_time:
                if self._place(v, ego, ego_heading, initial=False):
                    v.respawns += 1

    def _advance(self, v: Vehicle, distance: float):
        lanes = self.network.lanes
        v.s += max(distance, 0.0)
        while v.s > lanes[v.lane].length:
            if not v.plan:
                self._path(v, lanes[v.lane].length - v.s + 1.0)
            v.s -= lanes[v.lane].length
            v.lane = v.plan.pop(0)

    def _leader(self, v: Vehicle, path, occupancy, in_junction, claims, ego, ego_heading, ego_speed,
                ego_junction):
        """(bumper gap, speed) of the nearest obstacle along the path: vehicle, ego car or a stop line."""
        c, lanes = self.config, self.network.lanes
        best_gap, best_speed = math.inf, 0.0
        offset = -v.s  # arc length of the current lane's start, from the vehicle
        for k, lid in enumerate(path):
            lane = lanes[lid]
            if offset > c.lookahead:
                break
            for s, speed in occupancy.get(lid, ()):
                d = offset + s
                if d > 1e-6 and d - VEHICLE_LENGTH < best_gap:
                    best_gap, best_speed = d - VEHICLE_LENGTH, speed
            end = offset + lane.length
            if lane.kind == "road" and k + 1 < len(path) and end < c.lookahead:
                if self._must_stop(lane.id, lanes[path[k + 1]].junction, v, end, in_junction, claims, ego_junction):
                    gap = end - VEHICLE_LENGTH / 2 - 1.0  # front bumper a metre before the line
                    if gap < best_gap:
                        best_gap, best_speed = max(gap, 0.0), 0.0
            offset = end
            if best_gap < offset:
                break
        ego_gap = self._ego_gap(v, path, ego, ego_heading, ego_speed)
        if ego_gap is not None and ego_gap[0] < best_gap:
            best_gap, best_speed = ego_gap
        return best_gap, best_speed

    def _held_by_light(self, v: Vehicle, lane, distance: float | None = None) -> bool:
        """Whether the light at the end of road `lane` holds vehicle `v` (`distance` from the
        vehicle's centre to the lane's end; default: from its arc length)."""
        if self.lights is None or not self.lights.controls(lane.id):
            return False
        distance = lane.length - v.s if distance is None else distance
        return holds_at_light(self.lights.state(lane.id, self.time), v.speed, distance - VEHICLE_LENGTH / 2,
                              self.config.idm.comfortable_deceleration)

    def _must_stop(self, lane_id, junction, v: Vehicle, distance, in_junction, claims, ego_junction) -> bool:
        """Whether to hold at the end of road lane `lane_id` before `junction`: on red, on amber
        when it can stop, while the junction is crossed by a car from another approach or by the
        ego car, and (without lights to order them) when a car of another approach is nearer to
        the free junction."""
        if self._held_by_light(v, self.network.lanes[lane_id], distance):
            return True
        if distance >= JUNCTION_CLAIM_DISTANCE:
            return False
        approach = self.network.lanes[lane_id].edge[0]
        if in_junction.get(junction, set()) - {approach} or ego_junction == junction:
            return True
        claim = claims.get(junction)
        return junction not in in_junction and claim is not None and claim[1] != approach

    def _ego_gap(self, v: Vehicle, path, ego, ego_heading, ego_speed):
        """The ego car as an obstacle when it is on this vehicle's path ahead (within the lane
        width plus half the ego's width of the centreline)."""
        x, y, h = self.pose(v)
        dx, dy = ego[0] - x, ego[1] - y
        if dx * dx + dy * dy > self.config.lookahead ** 2:
            return None
        lane = self.network.lanes[v.lane]
        if lane.kind == "road" and dx * math.cos(h) + dy * math.sin(h) < 0.0:
            return None  # behind the vehicle, on a straight road
        lanes = self.network.lanes
        offset = -v.s
        half = lane.width / 2 + EGO_WIDTH / 2 - 0.3
        for lid in path:
            lane = lanes[lid]
            s, r, _ = lane.polyline.local_coordinates(ego)
            d = offset + s
            if abs(r) < half and d > 0 and not (s >= lane.length - 1e-6 or (s <= 1e-6 and offset > 0)):
                heading_error = float(wrap_angle(ego_heading - lane.polyline.heading_at(s)))
                along = max(0.0, ego_speed * math.cos(heading_error))
                return d - VEHICLE_LENGTH / 2 - EGO_LENGTH / 2, along
            offset += lane.length
            if offset > self.config.lookahead:
                break
        return None

    # -- what the ego car needs to know -----------------------------------------------------------
    def obstacles(self) -> np.ndarray:
        """(K, 4) x, y, speed, heading of the visible vehicles."""
        rows = []
        for v in self.vehicles:
            if not v.hidden:
                x, y, h = self.pose(v)
                rows.append((x, y, v.speed, h))
        return np.array(rows).reshape(-1, 4)

    def signal(self, lane_id: str) -> str:
        """The signal state facing a road lane now (green where none governs it)."""
        return GREEN if self.lights is None else self.lights.state(lane_id, self.time)

    def get_state(self) -> dict:
        """Everything an episode changes (vehicles, random state, clock, signal offsets)."""
        return {"vehicles": copy.deepcopy(self.vehicles), "rng": copy.deepcopy(self.rng.bit_generator.state),
                "time": self.time, "offsets": None if self.lights is None else self.lights.offsets.copy()}

    def set_state(self, state: dict) -> None:
        self.vehicles = copy.deepcopy(state["vehicles"])
        self.rng.bit_generator.state = copy.deepcopy(state["rng"])
        self.time = state["time"]
        if self.lights is not None:
            self.lights.offsets = np.array(state["offsets"])

    def snapshot(self) -> dict:
        """Poses and signal states, for logs and recordings."""
        out = {"time": self.time, "vehicles": self.poses().tolist()}
        if self.lights is not None:
            out["lights"] = self.lights.head_states(self.time)
        return out

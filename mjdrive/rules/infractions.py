"""Infraction detectors: collisions, red lights, lane invasion, off-road, route deviation,
blocked, timeout.

Each detector reads the world (car pose, contacts) and the route progress, and reports
Infraction records with kind, time and position. All geometry comes from the RoadNetwork.
Physics divergence is detected by the environment (tasks.route_following.RouteEnvironment)
before any detector reads the broken state.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjdrive.sim import car
from mjdrive.sim.traffic import RED
from mjdrive.rules.route import ProgressTracker, Route

COLLISION_LAYOUT = "collision_layout"  # buildings, curbs, anything static
COLLISION_VEHICLE = "collision_vehicle"  # another vehicle (traffic)
RED_LIGHT = "red_light"  # the front of the car crossed a stop line on red (CARLA's rule)
LANE_INVASION = "lane_invasion"
OFF_ROAD = "off_road"
ROUTE_DEVIATION = "route_deviation"
AGENT_BLOCKED = "agent_blocked"
ROUTE_TIMEOUT = "route_timeout"
PHYSICS_DIVERGENCE = "physics_divergence"
KINDS = (COLLISION_LAYOUT, COLLISION_VEHICLE, RED_LIGHT, LANE_INVASION, OFF_ROAD, ROUTE_DEVIATION,
         AGENT_BLOCKED, ROUTE_TIMEOUT, PHYSICS_DIVERGENCE)
COLLISIONS = (COLLISION_LAYOUT, COLLISION_VEHICLE)


def failed_status(kind: str) -> str:
    """The status of an episode that the infraction `kind` ended (RouteTask.status, the evaluator's reports)."""
    return "failed: " + kind


@dataclasses.dataclass
class Infraction:
    kind: str
    step: int
    time: float
    position: tuple[float, float]
    detail: str = ""

    def to_dict(self) -> dict:
        return {"kind": self.kind, "step": self.step, "time": round(self.time, 3),
                "position": [round(float(self.position[0]), 3), round(float(self.position[1]), 3)],
                "detail": self.detail}


@dataclasses.dataclass(frozen=True)
class InfractionConfig:
    """Thresholds of the detectors (CARLA leaderboard values where one exists)."""

    max_deviation: float = 30.0
    """Distance from the route, metres, beyond which the route is failed (CARLA: 30 m)."""
    blocked_speed: float = 0.1
    """Speed, m/s, under which the agent counts as standing still (CARLA: 0.1 m/s)."""
    blocked_time: float = 30.0
    """Seconds standing still before the agent is blocked (CARLA: 180 s, for minutes-long
    routes; the paper's short route takes ~25 s)."""
    timeout_per_metre: float = 0.8
    """Route time limit: this many seconds per metre of route... (CARLA 1.0: 0.8 s/m)"""
    timeout_offset: float = 5.0
    """...plus this many seconds (CARLA 1.0: 5 s)."""
    lane_margin: float = 0.0
    """Extra lateral slack, metres, beyond the lane edge before a lane invasion is called."""

    def time_limit(self, route: Route) -> float:
        return self.timeout_per_metre * route.length + self.timeout_offset


class InfractionMonitor:
    def __init__(self, route: Route, network, config: InfractionConfig = InfractionConfig()):
        self.route, self.network, self.config = route, network, config
        self.lane_half_width = network.spec.lane_width / 2 + config.lane_margin
        self.time_limit = config.time_limit(route)
        self.reset(0.0)

    def reset(self, start_time: float, world=None):
        """A new episode at `start_time`, with the car placed in `world` (its front bumper may
        start inside a junction: that is not entering it)."""
        self.start_time = start_time
        self.still_since = start_time
        self.last_lane: str | None = None  # the road lane the car was last on
        self.front_junction = None  # the junction the car's front bumper is in, if any
        self.flagged_lane: str | None = None  # the approach whose red light was last run
        if world is not None:
            pos = world.position[:2]
            lane = self.network.lane_at(pos)
            self.last_lane = lane.id if lane is not None else None
            self.front_junction = self.network.junction_at(self._front(world, pos))

    @staticmethod
    def _front(world, pos):
        heading = world.heading
        return pos + car.LENGTH / 2 * np.array([np.cos(heading), np.sin(heading)])

    @property
    def state(self) -> tuple:
        """What check() remembers between steps (for episode snapshots)."""
        return self.start_time, self.still_since, self.last_lane, self.front_junction, self.flagged_lane

    @state.setter
    def state(self, value: tuple):
        if len(value) == 2:  # a snapshot from before red lights were judged: no lane or junction yet
            value = (*value, None, None, None)
        self.start_time, self.still_since, self.last_lane, self.front_junction, self.flagged_lane = value

    def _lane_invasion(self, corners, tracker: ProgressTracker) -> bool:
        # Inside junctions there are no markings: turning along the route is no invasion.
        outside = [c for c in corners if self.network.junction_at(c) is None]
        if not outside:
            return False
        return bool(np.any(np.abs(tracker.lateral_offsets(outside)) > self.lane_half_width))

    def _red_light(self, world, traffic, pos) -> str | None:
        """CARLA's rule: the front of the car enters a signalled junction while the light of the
        approach it comes from is red (whichever side of the centre line the car is on). Once per
        approach: a bumper that rocks over the edge while stopped is not a second run. Returns
        the detail of the infraction, if one happened this step."""
        net = self.network
        lane = net.lane_at(pos)
        if lane is not None:
            if lane.id != self.last_lane:
                self.flagged_lane = None
            self.last_lane = lane.id
        junction = net.junction_at(self._front(world, pos))
        entered = junction is not None and junction != self.front_junction
        self.front_junction = junction
        if not entered or self.last_lane is None or traffic.lights is None:
            return None
        a, b = net.lanes[self.last_lane].edge
        if junction not in (a, b):
            return None
        approach = net.road_lane_id(a if b == junction else b, junction, net.lanes[self.last_lane].index)
        if approach == self.flagged_lane or not traffic.lights.controls(approach):
            return None
        if traffic.signal(approach) == RED:
            self.flagged_lane = approach
            return f"entered junction {junction} on red"
        return None

    def check(self, world, tracker: ProgressTracker, step: int, time: float, traffic=None) -> list[Infraction]:
        pos = world.position[:2]
        here = (float(pos[0]), float(pos[1]))
        found = []

        def add(kind, where=here, detail=""):
            found.append(Infraction(kind, step, time, (float(where[0]), float(where[1])), detail))

        contacts = world.static_contacts()
        if contacts:
            kind, where = contacts[0]
            add(COLLISION_LAYOUT, where[:2], detail=kind)
        if traffic is not None:
            hits = world.vehicle_contacts()
            if hits:
                add(COLLISION_VEHICLE, hits[0][1][:2], detail=f"vehicle {hits[0][0]}")
            red = self._red_light(world, traffic, pos)
            if red:
                add(RED_LIGHT, detail=red)
        corners = world.corners()
        in_junction = self.network.junction_at(pos) is not None
        invaded = not in_junction and self._lane_invasion(corners, tracker)
        if invaded:
            add(LANE_INVASION)
        # a footprint inside the route lane is on the road: only look further when it is not
        if (in_junction or invaded) and not all(self.network.is_drivable(c) for c in corners):
            add(OFF_ROAD)
        if abs(tracker.lateral) > self.config.max_deviation:
            add(ROUTE_DEVIATION, detail=f"{abs(tracker.lateral):.1f} m from the route")
        if abs(world.forward_speed) >= self.config.blocked_speed:
            self.still_since = time
        elif time - self.still_since >= self.config.blocked_time:
            add(AGENT_BLOCKED, detail=f"below {self.config.blocked_speed} m/s for {self.config.blocked_time} s")
        if time - self.start_time >= self.time_limit:
            add(ROUTE_TIMEOUT, detail=f"limit {self.time_limit:.0f} s")
        return found

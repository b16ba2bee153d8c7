"""Scores as pure functions over episode records (positions + infractions along a route).

- paper score: dense points crossed, in order, before the first mistake (max 80 / 760);
- route completion R (%): route length up to the last dense point passed; 100 when more than
  99% is done and the car ended within 10 m of the goal (CARLA leaderboard);
- infraction penalty P = prod p_j^n_j with the CARLA leaderboard 2.0 coefficients;
- driving score = R * P; infractions per km of route completed, with the distance floored at
  MIN_KM (1 m, as the CARLA leaderboard does) so that an agent that never moves gets a large
  finite number, never infinity. The episode and the per-task summary use the same function.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjdrive.rules.route import ProgressTracker, Route

# CARLA leaderboard 2.0 penalty coefficients by infraction kind. Lane invasion and off-road are
# CARLA's "outside route lanes": they scale P by (1 - fraction of the route driven outside).
PENALTY = {
    "collision_pedestrian": 0.50,
    "collision_vehicle": 0.60,
    "collision_layout": 0.65,
    "red_light": 0.70,
    "stop_sign": 0.80,
    "route_timeout": 0.70,
    "min_speed": 0.70,
}
OUTSIDE_LANES = ("lane_invasion", "off_road")
# Mistakes that stop the paper's count: every infraction the episode ends with.
GOAL_DISTANCE = 10.0


@dataclasses.dataclass
class EpisodeRecord:
    """What an episode leaves behind, enough to score it and to draw it."""

    route: Route
    positions: np.ndarray  # (T, 2) car position after each control step
    times: np.ndarray  # (T,) simulation time, seconds
    infractions: list  # of mjdrive.rules.infractions.Infraction or dicts with kind/step/position
    start_index: int = 0  # dense point the episode started at
    outside_lanes_m: float = 0.0  # metres driven outside the route lanes

    @property
    def distance_driven(self) -> float:
        if len(self.positions) < 2:
            return 0.0
        return float(np.sum(np.linalg.norm(np.diff(self.positions, axis=0), axis=1)))


def _kind(inf) -> str:
    return inf["kind"] if isinstance(inf, dict) else inf.kind


def _step(inf) -> int:
    return inf["step"] if isinstance(inf, dict) else inf.step


def crossed_per_step(route: Route, positions, start_index: int = 0) -> np.ndarray:
    """Cumulative number of dense points crossed after each position."""
    tracker = ProgressTracker(route)
    tracker.reset(start_index)
    out = np.empty(len(positions), dtype=int)
    for t, p in enumerate(positions):
        tracker.update(p)
        out[t] = tracker.crossed
    return out


def paper_score(record: EpisodeRecord, crossed: np.ndarray | None = None) -> int:
    """Dense points crossed without a mistake: progress just before the first infraction
    (points credited on the step of the mistake do not count). `crossed`: crossed_per_step
    of the record, when the caller has it already."""
    if crossed is None:
        crossed = crossed_per_step(record.route, record.positions, record.start_index)
    if not len(crossed):
        return 0
    first = min((_step(i) for i in record.infractions), default=None)
    if first is None:
        return int(crossed[-1] - record.start_index)
    before = crossed[first - 1] if first >= 1 else record.start_index
    return int(before - record.start_index)


def route_completion(record: EpisodeRecord, crossed: np.ndarray | None = None) -> float:
    """Percent of the route up to the last dense point passed (CARLA leaderboard)."""
    route = record.route
    if crossed is None:
        crossed = crossed_per_step(route, record.positions, record.start_index)
    if not len(crossed) or crossed[-1] == 0:
        return 0.0
    last = int(crossed[-1]) - 1
    done = (route.dense_s[last] - route.dense_s[0]) / route.length
    goal = route.dense[-1]
    if done > 0.99 and np.linalg.norm(record.positions[-1] - goal) <= GOAL_DISTANCE:
        return 100.0
    return float(100.0 * min(done, 1.0))


def infraction_penalty(infractions, route_length: float = 0.0, outside_lanes_m: float = 0.0) -> float:
    """P = prod p_j^n_j, times (1 - fraction of the route driven outside the route lanes)."""
    p = 1.0
    for inf in infractions:
        p *= PENALTY.get(_kind(inf), 1.0)
    if route_length > 0 and outside_lanes_m > 0:
        p *= max(0.0, 1.0 - outside_lanes_m / route_length)
    return p


def driving_score(completion: float, penalty: float) -> float:
    return completion * penalty


MIN_KM = 0.001


def km_completed(route_length: float, completion: float) -> float:
    """Kilometres of the route completed (route length in metres, completion in %)."""
    return max(0.0, route_length / 1000.0 * completion / 100.0)


def infractions_per_km(n_infractions: int, route_length: float, completion: float) -> float:
    """Infractions per km of route completed; always finite (see MIN_KM)."""
    return infractions_per_km_of(n_infractions, km_completed(route_length, completion))


def infractions_per_km_of(n_infractions: int, km: float) -> float:
    """n / max(km, MIN_KM): one definition for an episode and for a sum of episodes."""
    return n_infractions / max(float(km), MIN_KM)


def score_episode(record: EpisodeRecord) -> dict:
    """All scores of one episode."""
    crossed = crossed_per_step(record.route, record.positions, record.start_index)
    completion = route_completion(record, crossed)
    penalty = infraction_penalty(record.infractions, record.route.length, record.outside_lanes_m)
    return {
        "paper_score": paper_score(record, crossed),
        "paper_score_max": record.route.n_dense - record.start_index,
        "route_completion": completion,
        "infraction_penalty": penalty,
        "driving_score": driving_score(completion, penalty),
        "infractions_per_km": infractions_per_km(len(record.infractions), record.route.length, completion),
        "km_completed": km_completed(record.route.length, completion),
        "distance_driven": record.distance_driven,
        "duration": float(record.times[-1] - record.times[0]) if len(record.times) else 0.0,
    }

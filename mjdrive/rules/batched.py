"""The rules over many worlds at once: route progress and the infraction detectors as array operations.

`BatchedProgress` is `ProgressTracker` for N cars on one route, and `BatchedInfractions` is
`InfractionMonitor` for them (the empty town: no other vehicles, no traffic lights). They take
the cars' poses, speeds and contacts as arrays, from any backend (mjdrive.sim.batched steps them
on MuJoCo Warp), and give what the per-world versions give: tests/rules/test_batched_rules.py
drives both on the same poses and compares them step by step.
"""

from __future__ import annotations

import numpy as np

from mjdrive.rules.infractions import (AGENT_BLOCKED, COLLISION_LAYOUT, KINDS, LANE_INVASION, OFF_ROAD,
                                       ROUTE_DEVIATION, ROUTE_TIMEOUT, InfractionConfig)
from mjdrive.rules.route import JUNCTION_OPTIONS, Route
from mjdrive.sim import car

KIND_INDEX = {k: i for i, k in enumerate(KINDS)}


def footprints(positions, headings) -> np.ndarray:
    """(N, 4, 2) corners of the cars' footprints, front-left first, counter-clockwise (World.corners)."""
    f = np.stack([np.cos(headings), np.sin(headings)], axis=-1)
    left = np.stack([-f[:, 1], f[:, 0]], axis=-1)
    hl, hw = car.LENGTH / 2, car.WIDTH / 2
    c = np.asarray(positions, dtype=np.float64)[:, :2]
    return np.stack([c + f * hl + left * hw, c - f * hl + left * hw, c - f * hl - left * hw, c + f * hl - left * hw],
                    axis=1)


class BatchedProgress:
    """Dense points crossed, in order, by N cars on one route (ProgressTracker, batched)."""

    def __init__(self, route: Route, n: int, max_lateral: float = 4.0, window: tuple[float, float] = (15.0, 30.0)):
        self.route, self.n, self.max_lateral, self.window = route, n, max_lateral, window
        path = route.path
        self._a, self._d, self._len, self._s0 = path.points[:-1], path.seg_dir, path.seg_len, path.s
        self._sparse_s = route.dense_s[route.sparse_idx]
        self.crossed = np.zeros(n, dtype=np.int64)
        self.s = np.full(n, float(route.dense_s[0]))
        self.lateral = np.zeros(n)

    def reset(self, start_index, worlds=None) -> None:
        """Worlds (all, or those indexed) start at dense point(s) `start_index`."""
        index = slice(None) if worlds is None else worlds
        self.crossed[index] = start_index
        self.s[index] = self.route.dense_s[start_index]
        self.lateral[index] = 0.0

    def _windows(self) -> tuple[np.ndarray, np.ndarray]:
        """(N, W) segment indices of each car's window (Polyline.segment_window) and which are in it."""
        s, last = self._s0, len(self._s0) - 1
        lo = np.maximum(0, np.searchsorted(s, self.s - self.window[0]) - 1)
        hi = np.minimum(last, np.searchsorted(s, self.s + self.window[1]) + 1)
        hi = np.maximum(hi, lo + 1)
        idx = lo[:, None] + np.arange(int((hi - lo).max()))[None]
        return np.minimum(idx, last - 1), idx < hi[:, None]

    def _closest(self, points):
        """For (N, K, 2) points: (segment, t, distance, side) of each point's closest segment in its car's window."""
        idx, valid = self._windows()
        a, d, ln = self._a[idx], self._d[idx], self._len[idx]  # (N, W, ...)
        rel = points[:, :, None, :] - a[:, None]  # (N, K, W, 2)
        t = np.clip(rel[..., 0] * d[:, None, :, 0] + rel[..., 1] * d[:, None, :, 1], 0.0, ln[:, None])
        closest = a[:, None] + d[:, None] * t[..., None]
        dist2 = np.sum((points[:, :, None, :] - closest) ** 2, axis=-1)
        dist2 = np.where(valid[:, None], dist2, np.inf)
        best = np.argmin(dist2, axis=-1)  # the first of equals, as np.argmin over the window
        pick = lambda x: np.take_along_axis(x, best[..., None], axis=-1)[..., 0]  # noqa: E731
        dd = d[:, None].repeat(points.shape[1], axis=1)
        dx, dy = pick(dd[..., 0]), pick(dd[..., 1])
        cross = dx * pick(rel[..., 1]) - dy * pick(rel[..., 0])
        return np.take_along_axis(idx, best, axis=1), pick(t), np.sqrt(pick(dist2)), np.where(cross >= 0, 1.0, -1.0)

    def project(self, positions) -> tuple[np.ndarray, np.ndarray]:
        """(s, r) of each car's position, searched near its progress."""
        seg, t, dist, side = self._closest(np.asarray(positions, dtype=np.float64)[:, None, :2])
        return self._s0[seg[:, 0]] + t[:, 0], dist[:, 0] * side[:, 0]

    def lateral_offsets(self, points) -> np.ndarray:
        """(N, K) signed lateral offsets of K points per car from the route near its progress."""
        _, _, dist, side = self._closest(np.asarray(points, dtype=np.float64))
        return dist * side

    def update(self, positions, active=None) -> np.ndarray:
        """Feed one position per car (those where `active`); returns the dense points each newly crossed."""
        s, r = self.project(positions)
        on = np.ones(self.n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        self.lateral = np.where(on, r, self.lateral)
        near = on & (np.abs(r) <= self.max_lateral)
        self.s = np.where(near, s, self.s)
        n = np.searchsorted(self.route.dense_s, self.s, side="left")  # points strictly behind the car
        new = np.where(near, np.maximum(0, n - self.crossed), 0)
        self.crossed = np.where(near, np.maximum(self.crossed, n), self.crossed)
        return new

    @property
    def done(self) -> np.ndarray:
        return self.crossed >= self.route.n_dense

    def next_target(self, min_distance: float = 3.0) -> np.ndarray:
        """(N,) index into route.sparse_idx of each car's next sparse point ahead."""
        j = np.searchsorted(self._sparse_s, self.s + min_distance, side="left")
        return np.minimum(j, len(self._sparse_s) - 1)

    def command(self, target=None) -> np.ndarray:
        """(N,) RoadOption values: the junction's command inside one, else the next sparse point's."""
        r = self.route
        i = np.clip(np.searchsorted(r.dense_s, self.s, side="right") - 1, 0, r.n_dense - 1)
        here = r.commands[i]
        target = self.next_target() if target is None else target
        junction = np.isin(here, [int(o) for o in JUNCTION_OPTIONS])
        return np.where(junction, here, r.commands[r.sparse_idx[target]]).astype(np.int64)


class BatchedInfractions:
    """The infraction detectors of the empty town for N cars (InfractionMonitor, batched): collisions
    with curbs and buildings, lane invasion, off-road, route deviation, blocked, timeout."""

    def __init__(self, route: Route, network, n: int, config: InfractionConfig = InfractionConfig()):
        self.route, self.network, self.config, self.n = route, network, config, n
        self.lane_half_width = network.spec.lane_width / 2 + config.lane_margin
        self.time_limit = config.time_limit(route)
        self.start_time = np.zeros(n)
        self.still_since = np.zeros(n)

    def reset(self, start_time: float = 0.0, worlds=None) -> None:
        index = slice(None) if worlds is None else worlds
        self.start_time[index] = start_time
        self.still_since[index] = start_time

    def check(self, positions, headings, speeds, times, progress: BatchedProgress, static_contact,
              active=None) -> np.ndarray:
        """(N, len(KINDS)) the kinds each car (where `active`) commits this step, in InfractionMonitor.check's
        order of tests; `static_contact` (N,) whether the car touches a curb or a building."""
        on = np.ones(self.n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        found = np.zeros((self.n, len(KINDS)), dtype=bool)
        pos = np.asarray(positions, dtype=np.float64)[:, :2]
        found[:, KIND_INDEX[COLLISION_LAYOUT]] = np.asarray(static_contact, dtype=bool)
        corners = footprints(pos, headings)
        in_junction = self.network.in_junctions(pos)
        outside = ~self.network.in_junctions(corners.reshape(-1, 2)).reshape(self.n, 4)
        offsets = progress.lateral_offsets(corners)
        invaded = ~in_junction & (outside & (np.abs(offsets) > self.lane_half_width)).any(axis=1)
        found[:, KIND_INDEX[LANE_INVASION]] = invaded
        on_road = self.network.drivable(corners.reshape(-1, 2)).reshape(self.n, 4).all(axis=1)
        found[:, KIND_INDEX[OFF_ROAD]] = (in_junction | invaded) & ~on_road
        found[:, KIND_INDEX[ROUTE_DEVIATION]] = np.abs(progress.lateral) > self.config.max_deviation
        moving = np.abs(speeds) >= self.config.blocked_speed
        self.still_since = np.where(on & moving, times, self.still_since)
        found[:, KIND_INDEX[AGENT_BLOCKED]] = ~moving & (times - self.still_since >= self.config.blocked_time)
        found[:, KIND_INDEX[ROUTE_TIMEOUT]] = times - self.start_time >= self.time_limit
        return found & on[:, None]

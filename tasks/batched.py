"""N episodes of a route task at once, on MuJoCo Warp: `BatchedRouteEnv("short_route", nworld=N)`.

The worlds step in one call (mjdrive.sim.batched) and the task's per-step logic runs as array
operations over them (mjdrive.rules.batched): route progress, the infraction detectors, each
infraction kept once as RouteTask keeps it, the end of an episode under the paper's or the
leaderboard's protocol, the reward (dense points crossed) and the observation (speed, target,
command, and the three cameras when asked). An episode's scores are those of `score_episode`,
computed when it ends.

What it covers: the paper's empty town (no traffic, no traffic lights, the default lighting; no
fog on warp), the fixed routes (short_route, long_route), every episode from the route start
(the tasks' evaluation mode). Training-mode restarts are not built yet. docs/warp.md.

    env = BatchedRouteEnv("short_route", nworld=64, camera_size=(96, 54))
    obs = env.reset()                                  # {"cameras": (64, 3, 54, 96, 3), "speed": (64, 1), ...}
    obs, reward, terminated, truncated, ended = env.step(actions)   # actions (64, 2)
    # ended: {world: episode summary} of the episodes that ended at this step; reset(worlds=[...]) restarts them
"""

from __future__ import annotations

import numpy as np

from mjdrive.rules.batched import KIND_INDEX, BatchedInfractions, BatchedProgress
from mjdrive.rules.infractions import (AGENT_BLOCKED, COLLISION_LAYOUT, KINDS, LANE_INVASION, OFF_ROAD,
                                       PHYSICS_DIVERGENCE, ROUTE_DEVIATION, ROUTE_TIMEOUT, Infraction)
from mjdrive.rules.route import RoadOption
from mjdrive.rules.scoring import EpisodeRecord, score_episode
from mjdrive.sim.batched import world_index
from mjdrive.utils.errors import UsageError

SUPPORTED = ("short_route", "long_route")
NO_KIND = -1
STATIC_KINDS = {1: "curb", 2: "building"}  # World.geom_kind: what a collision_layout's detail names


class BatchedRouteEnv:
    """`nworld` episodes of one fixed route task, stepped together on a warp device."""

    def __init__(self, task: str = "short_route", nworld: int = 16, camera_size: tuple[int, int] | None = None,
                 protocol: str = "paper", device: str | None = None):
        import mjdrive.tasks
        from mjdrive.sim.batched import BatchedCameras, BatchedWorlds
        from mjdrive.tasks.route_following import PROTOCOLS, TRUNCATIONS

        if task not in SUPPORTED:
            raise UsageError(f"the warp backend runs the fixed routes {', '.join(SUPPORTED)}, not {task!r} "
                             "(random routes and traffic are not built on it yet: docs/warp.md)")
        if protocol not in PROTOCOLS:
            raise UsageError(f"protocol must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")
        reference = mjdrive.tasks.load(task, seed=0, cameras=False, protocol=protocol)
        rt = reference.task
        self.task_name, self.protocol, self.n = task, protocol, int(nworld)
        self.route, self.network = rt.route, rt.network
        self.state_spec = reference.observation_spec()  # the state observations' dm_env specs, per world
        self.worlds = BatchedWorlds(reference.physics.model.ptr, nworld, device=device)
        self.cameras = BatchedCameras(self.worlds, rt.render_model, *camera_size) if camera_size else None
        self.progress = BatchedProgress(self.route, self.n)
        self.monitor = BatchedInfractions(self.route, self.network, self.n, rt.infraction_config)
        self.end_on = np.array([k in PROTOCOLS[protocol] for k in KINDS])
        self.truncations = np.array([k in TRUNCATIONS for k in KINDS])
        self._start = np.array([*self.route.start_pose(0), 0.0])
        # per world: the episode so far
        self.ended_by = np.full(self.n, NO_KIND)  # index into KINDS of what ended the episode
        self.over = np.ones(self.n, dtype=bool)  # ended or completed: ignored until reset
        self.active_kinds = np.zeros((self.n, len(KINDS)), dtype=bool)  # the state that persists is one event
        self.last_collision = np.full((self.n, 3), np.nan)  # time, x, y of the last collision kept
        self.outside_lanes_m = np.zeros(self.n)
        self.steps = np.zeros(self.n, dtype=np.int64)
        self.infractions: list[list[Infraction]] = [[] for _ in range(self.n)]
        # (N, 3) x, y, time of every world: row k of an episode is its pose after its step k (row 0: placed)
        self._history: list[np.ndarray] = []
        self._first = np.zeros(self.n, dtype=np.int64)  # where each world's episode starts in _history
        self._diverged = np.zeros(self.n, dtype=bool)  # its physics blew up: its last finite observation stays
        self._last_obs = None

    # -- episodes ------------------------------------------------------------------------------
    def reset(self, worlds=None) -> dict:
        """Start new episodes at the route start: in every world, or those `worlds` names (indices or a
        boolean mask). Returns the observation of every world."""
        index = world_index(worlds, self.n)
        self.worlds.place(np.tile(self._start, (len(index), 1)), worlds=index)
        self.progress.reset(0, index)
        self.monitor.reset(0.0, index)
        self.ended_by[index] = NO_KIND
        self.over[index] = False
        self.active_kinds[index] = False
        self.last_collision[index] = np.nan
        self.outside_lanes_m[index] = 0.0
        self.steps[index] = 0
        self._diverged[index] = False
        for i in index:
            self.infractions[i] = []
        placed = np.column_stack([self.worlds.positions()[:, :2], self.worlds.times()])
        if self._history:  # the others' rows stay as they are: only the placed worlds' last row changes
            last = self._history[-1].copy()
            last[index] = placed[index]
            self._history[-1] = last
        else:
            self._history.append(placed)
        self._first[index] = len(self._history) - 1
        oldest = int(self._first.min())
        if oldest:  # rows no episode needs any more
            del self._history[:oldest]
            self._first -= oldest
        return self._observe()

    def step(self, actions, observe: bool = True):
        """One control period of every world. Returns (observation, reward, terminated, truncated, ended):
        arrays over worlds, and {world: summary} of the episodes that ended at this step (observation
        None with observe=False). Worlds whose episode has ended take no action (they coast, their
        rows of `actions` unread) until reset(worlds=...)."""
        running = ~self.over
        if not running.any():
            raise UsageError("every episode has ended: call reset() (or reset(worlds=[...])) first")
        actions = np.array(actions, dtype=np.float64)
        if actions.ndim == 2 and actions.shape[0] == self.n:
            actions[self.over] = 0.0
        self.worlds.step(actions)
        positions, headings = self.worlds.positions()[:, :2], self.worlds.headings()
        speeds, times = self.worlds.forward_speeds(), self.worlds.times()
        diverged = running & self.worlds.is_unstable()
        judged = running & ~diverged
        self.steps += running
        touching, contact_at, contact_kind = self.worlds.static_contacts()
        lateral = self.progress.lateral.copy()  # what route_deviation was judged on
        found = self.monitor.check(positions, headings, speeds, times, self.progress, touching, judged)
        new = self._keep_once(found, positions, contact_at, times, judged)
        ending = judged & (new & self.end_on).any(axis=1)
        reward = self.progress.update(positions, judged & ~ending).astype(np.float64)
        first_end = np.argmax(new & self.end_on, axis=1)
        self.ended_by = np.where(ending, first_end, self.ended_by)
        self.ended_by = np.where(diverged, KIND_INDEX[PHYSICS_DIVERGENCE], self.ended_by)
        previous = self._history[-1]
        here = np.column_stack([positions, times])
        self._history.append(np.where(diverged[:, None], previous, here))  # the last finite pose stays
        self._diverged |= diverged
        self._log_new(new, diverged, here, contact_at, contact_kind, lateral)
        done = self.progress.done
        over = running & ((self.ended_by != NO_KIND) | done)
        # as RouteTask.get_termination: blocked or out of time before the end is a truncation
        truncated = over & ~done & (self.ended_by != NO_KIND) & self.truncations[np.maximum(self.ended_by, 0)]
        terminated = over & ~truncated
        self.over |= over
        ended = {int(i): self._summary(int(i)) for i in np.flatnonzero(over)}
        return self._observe() if observe else None, reward, terminated, truncated, ended

    def _keep_once(self, found, positions, contact_at, times, judged) -> np.ndarray:
        """The infractions of `found` that are new events (RouteTask._new_events): a state that persists
        is one, and a collision within 5 m / 5 s of the last one kept is the same."""
        outside = found[:, KIND_INDEX[LANE_INVASION]] | found[:, KIND_INDEX[OFF_ROAD]]
        moved = np.hypot(*(positions - self._history[-1][:, :2]).T)
        self.outside_lanes_m += np.where(judged & outside, moved, 0.0)
        new = found & ~self.active_kinds
        c = KIND_INDEX[COLLISION_LAYOUT]
        t0, p0 = self.last_collision[:, 0], self.last_collision[:, 1:]
        same = (times - t0 < 5.0) & (np.hypot(*(contact_at - p0).T) < 5.0)  # nan (none yet): False
        new[:, c] &= ~same
        self.last_collision = np.where(new[:, c:c + 1], np.column_stack([times, contact_at]), self.last_collision)
        self.active_kinds = np.where(judged[:, None], found, self.active_kinds)
        return new

    def _log_new(self, new, diverged, here, contact_at, contact_kind, lateral) -> None:
        """The Infraction records of this step's new events, as InfractionMonitor.check writes them."""
        cfg = self.monitor.config
        for i, k in zip(*np.nonzero(new)):  # rare: a loop over new events, not over worlds
            kind, where, detail = KINDS[k], here[i, :2], ""
            if kind == COLLISION_LAYOUT:
                where, detail = contact_at[i], STATIC_KINDS[int(contact_kind[i])]
            elif kind == ROUTE_DEVIATION:
                detail = f"{abs(lateral[i]):.1f} m from the route"
            elif kind == AGENT_BLOCKED:
                detail = f"below {cfg.blocked_speed} m/s for {cfg.blocked_time} s"
            elif kind == ROUTE_TIMEOUT:
                detail = f"limit {self.monitor.time_limit:.0f} s"
            self.infractions[i].append(Infraction(kind, int(self.steps[i]), float(here[i, 2]),
                                                  (float(where[0]), float(where[1])), detail))
        for i in np.flatnonzero(diverged):
            last = self._history[-1][i]
            self.infractions[i].append(Infraction(PHYSICS_DIVERGENCE, int(self.steps[i]), float(last[2]),
                                                  (float(last[0]), float(last[1])),
                                                  "the car's state became non-finite or ran away (|qvel| > 1e3)"))

    def status(self, i: int) -> str:
        """RouteTask.status of world i's episode."""
        if self.ended_by[i] != NO_KIND:
            return "failed: " + KINDS[int(self.ended_by[i])]
        return "completed" if self.progress.done[i] else "running"

    def _summary(self, i: int) -> dict:
        track = np.stack([h[i] for h in self._history[self._first[i]:]])
        record = EpisodeRecord(self.route, track[:, :2], track[:, 2], list(self.infractions[i]), start_index=0,
                               outside_lanes_m=float(self.outside_lanes_m[i]))
        return {"status": self.status(i), "start_index": 0, "steps": int(self.steps[i]), **score_episode(record),
                "infractions": [f.to_dict() for f in self.infractions[i]]}

    # -- observations --------------------------------------------------------------------------
    def _observe(self) -> dict:
        positions, headings = self.worlds.positions()[:, :2], self.worlds.headings()
        target_index = self.progress.next_target()
        d = self.route.sparse[target_index] - positions
        c, s = np.cos(headings), np.sin(headings)
        obs = {"speed": self.worlds.forward_speeds()[:, None].astype(np.float32),
               "target": np.column_stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c]).astype(np.float32),
               "command": np.eye(len(RoadOption), dtype=np.float32)[self.progress.command(target_index)]}
        if self.cameras is not None:
            obs = {"cameras": self.cameras.render(), **obs}
        if self._diverged.any() and self._last_obs is not None:
            for k in obs:  # a world whose physics blew up shows its last finite observation
                obs[k][self._diverged] = self._last_obs[k][self._diverged]
        self._last_obs = obs
        return obs


"""N episodes of a route task at once, on MuJoCo Warp: `BatchedRouteEnv("short_route", nworld=N)`.

The worlds step in one call (mjdrive.sim.batched) and the task's per-step logic runs as array
operations over them (mjdrive.rules.batched): route progress, the infraction detectors, each
infraction kept once as RouteTask keeps it, the end of an episode under the paper's or the
leaderboard's protocol, the reward (dense points crossed) and the observation (speed, target,
command, and the three cameras when asked). An episode's scores are those of `score_episode`,
computed when it ends.

What it covers: the paper's empty town (no traffic, no traffic lights, the default lighting; no
fog on warp), the fixed routes (short_route, long_route), in both of the tasks' modes: evaluation
(every episode from the route start) and training (RouteTask's restarts: where the last episode's
mistake was, less `restart_back_off` metres, 90% of the time; after a completed route at its start
or at random, per `restart_after_completion`; else at a random dense point; and a share
`route_start_share` at the route start whatever came before, drawn from one numpy
generator seeded with `seed`). `get_state()` / `set_state()` snapshot and restore every world's
episode exactly. docs/warp.md.

    env = BatchedRouteEnv("short_route", nworld=64, camera_size=(96, 54))
    obs = env.reset()                                  # {"cameras": (64, 3, 54, 96, 3), "speed": (64, 1), ...}
    obs, reward, terminated, truncated, ended = env.step(actions)   # actions (64, 2)
    # ended: {world: episode summary} of the episodes that ended at this step; reset(worlds=[...]) restarts them
"""

from __future__ import annotations

import numpy as np

from mjdrive.rules.batched import KIND_INDEX, BatchedInfractions, BatchedProgress
from mjdrive.rules.infractions import (AGENT_BLOCKED, COLLISION_LAYOUT, KINDS, LANE_INVASION, OFF_ROAD,
                                       PHYSICS_DIVERGENCE, ROUTE_DEVIATION, ROUTE_TIMEOUT, Infraction, failed_status)
from mjdrive.rules.route import RoadOption
from mjdrive.rules.scoring import EpisodeRecord, score_episode
from mjdrive.sim.batched import world_index
from mjdrive.sim.town.geometry import wrap_angle
from mjdrive.utils.errors import StateError, UsageError

SUPPORTED = ("short_route", "long_route")
NO_KIND = -1
# the per-world arrays of the episodes in progress that a snapshot holds
_EPISODE_ARRAYS = ("ended_by", "over", "active_kinds", "last_collision", "outside_lanes_m", "steps", "start_index",
                   "restart_index", "_diverged")
STATIC_KINDS = {1: "curb", 2: "building"}  # World.geom_kind: what a collision_layout's detail names


class BatchedRouteEnv:
    """`nworld` episodes of one fixed route task, stepped together on a warp device."""

    def __init__(self, task: str = "short_route", nworld: int = 16, camera_size: tuple[int, int] | None = None,
                 protocol: str = "paper", device: str | None = None, mode: str = "evaluation", seed: int = 0,
                 restart_back_off: float = 0.0, restart_after_completion: str = "start", privileged: bool = False,
                 route_start_share: float = 0.0):
        import mjdrive.tasks
        from mjdrive.sim.batched import BatchedCameras, BatchedWorlds
        from mjdrive.tasks.route_following import PROTOCOLS, TRAINING, TRUNCATIONS

        if task not in SUPPORTED:
            raise UsageError(f"the warp backend runs the fixed routes {', '.join(SUPPORTED)}, not {task!r} "
                             "(random routes and traffic are not built on it yet: docs/warp.md)")
        if protocol not in PROTOCOLS:
            raise UsageError(f"protocol must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")
        if restart_after_completion not in ("start", "random"):
            raise UsageError(f"restart_after_completion must be start or random, got {restart_after_completion!r}")
        if not np.isfinite(restart_back_off) or restart_back_off < 0:
            raise UsageError(f"restart_back_off must be a finite number of metres >= 0, got {restart_back_off!r}")
        # the task as the MuJoCo backend builds it (and checks `mode`): its model, route, rules and specs
        reference = mjdrive.tasks.load(task, seed=0, cameras=False, protocol=protocol, privileged=privileged,
                                       mode=mode, restart_back_off=restart_back_off,
                                       restart_after_completion=restart_after_completion,
                                       route_start_share=route_start_share)
        rt = reference.task
        self.task_name, self.protocol, self.n, self.mode, self.privileged = task, protocol, int(nworld), mode, privileged
        self.training, self.restart_after_completion = mode == TRAINING, restart_after_completion
        self.route_start_share = rt.route_start_share
        self.backed_off = rt.backed_off  # RouteTask's back-off, which takes arrays of dense points too
        self.reseed(seed)
        self.route, self.network = rt.route, rt.network
        self.state_spec = reference.observation_spec()  # the state observations' dm_env specs, per world
        self.worlds = BatchedWorlds(reference.physics.model.ptr, nworld, device=device)
        self.cameras = BatchedCameras(self.worlds, rt.render_model, *camera_size) if camera_size else None
        self.progress = BatchedProgress(self.route, self.n)
        self.monitor = BatchedInfractions(self.route, self.network, self.n, rt.infraction_config)
        self.end_on = np.array([k in PROTOCOLS[protocol] for k in KINDS])
        self.truncations = np.array([k in TRUNCATIONS for k in KINDS])
        in_junction = np.flatnonzero(self.route.in_junction)
        ahead = np.searchsorted(in_junction, np.arange(self.route.n_dense))  # the first junction point at or after each
        self._junction_ahead_s = np.where(ahead < len(in_junction),
                                          self.route.dense_s[in_junction[np.minimum(ahead, len(in_junction) - 1)]],
                                          self.route.dense_s[-1])
        # per world: the episode so far
        self.ended_by = np.full(self.n, NO_KIND)  # index into KINDS of what ended the episode
        self.over = np.ones(self.n, dtype=bool)  # ended or completed: ignored until reset
        self.active_kinds = np.zeros((self.n, len(KINDS)), dtype=bool)  # the state that persists is one event
        self.last_collision = np.full((self.n, 3), np.nan)  # time, x, y of the last collision kept
        self.outside_lanes_m = np.zeros(self.n)
        self.steps = np.zeros(self.n, dtype=np.int64)
        self.start_index = np.zeros(self.n, dtype=np.int64)  # the dense point each episode started at
        self.restart_index = np.full(self.n, -1)  # training: the dense point of the mistake that ended it (-1: none)
        self.infractions: list[list[Infraction]] = [[] for _ in range(self.n)]
        # (N, 3) x, y, time of every world: row k of an episode is its pose after its step k (row 0: placed)
        self._history: list[np.ndarray] = []
        self._first = np.zeros(self.n, dtype=np.int64)  # where each world's episode starts in _history
        self._diverged = np.zeros(self.n, dtype=bool)  # its physics blew up: its last finite observation stays
        self._last_obs = None

    # -- episodes ------------------------------------------------------------------------------
    def reset(self, worlds=None, observe: bool = True) -> dict | None:
        """Start new episodes: in every world, or those `worlds` names (indices or a boolean mask); at
        the route start in evaluation, where the training restarts say in training. Returns the
        observation of every world (None with observe=False)."""
        index = world_index(worlds, self.n)
        starts = self._starts(index)
        s = self.route.dense_s[starts]
        x, y = self.route.path.point_at(s).T
        self.worlds.place(np.column_stack([x, y, self.route.path.headings_at(s), np.zeros(len(index))]), worlds=index)
        self.progress.reset(starts, index)
        self.start_index[index] = starts
        self.restart_index[index] = -1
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
        return self.observe() if observe else None

    def reseed(self, seed) -> None:
        """A new random state for the training starts (RouteTask.reseed, one for all worlds)."""
        self.random = np.random.default_rng(seed)

    def _starts(self, index: np.ndarray) -> np.ndarray:
        """The dense points the episodes of worlds `index` start at (RouteTask.initialize_episode, batched)."""
        from mjdrive.tasks.route_following import RESTART_AT_INFRACTION

        if not self.training:
            return np.zeros(len(index), dtype=np.int64)
        at_mistake = (self.restart_index[index] >= 0) & (self.random.uniform(size=len(index)) < RESTART_AT_INFRACTION)
        anywhere = self.random.integers(0, self.route.n_dense - 1, size=len(index))
        completed = (self.ended_by[index] == NO_KIND) & self.progress.done[index]
        if self.restart_after_completion == "start":
            anywhere = np.where(completed, 0, anywhere)
        starts = np.where(at_mistake, self.backed_off(np.maximum(self.restart_index[index], 0)), anywhere)
        if self.route_start_share:  # no draw at 0, so the paper's restarts draw as before the option
            starts = np.where(self.random.uniform(size=len(index)) < self.route_start_share, 0, starts)
        return starts.astype(np.int64)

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
        # where a training episode that ends in a mistake restarts: the points crossed before it
        self.restart_index = np.where(ending | diverged, np.minimum(self.progress.crossed, self.route.n_dense - 1),
                                      self.restart_index)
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
        return self.observe() if observe else None, reward, terminated, truncated, ended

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
            return failed_status(KINDS[int(self.ended_by[i])])
        return "completed" if self.progress.done[i] else "running"

    def _summary(self, i: int) -> dict:
        track = np.stack([h[i] for h in self._history[self._first[i]:]])
        start = int(self.start_index[i])
        record = EpisodeRecord(self.route, track[:, :2], track[:, 2], list(self.infractions[i]), start_index=start,
                               outside_lanes_m=float(self.outside_lanes_m[i]))
        return {"status": self.status(i), "start_index": start, "steps": int(self.steps[i]), **score_episode(record),
                "infractions": [f.to_dict() for f in self.infractions[i]]}

    # -- observations --------------------------------------------------------------------------
    def observe(self) -> dict:
        """The observation of every world as it stands (the cameras drawn again)."""
        positions, headings = self.worlds.positions()[:, :2], self.worlds.headings()
        target_index = self.progress.next_target()
        d = self.route.sparse[target_index] - positions
        c, s = np.cos(headings), np.sin(headings)
        obs = {"speed": self.worlds.forward_speeds()[:, None].astype(np.float32),
               "target": np.column_stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c]).astype(np.float32),
               "command": np.eye(len(RoadOption), dtype=np.float32)[self.progress.command(target_index)]}
        if self.privileged:
            obs["privileged"] = self._privileged_state(positions, headings)
        if self.cameras is not None:
            obs = {"cameras": self.cameras.render(), **obs}
        if self._diverged.any() and self._last_obs is not None:
            for k in obs:  # a world whose physics blew up shows its last finite observation
                obs[k][self._diverged] = self._last_obs[k][self._diverged]
        self._last_obs = obs
        return obs

    def _privileged_state(self, positions, headings) -> np.ndarray:
        """(N, 3) RouteTask._privileged_state of every car: lateral offset m (left +), heading error rad,
        route distance to the next junction m."""
        route = self.route
        s, r = self.progress.project(positions)
        heading_error = wrap_angle(headings - route.path.headings_at(s))
        i = np.searchsorted(route.dense_s, s, side="right") - 1
        inside = (i >= 0) & route.in_junction[np.maximum(i, 0)]
        to_junction = np.where(inside, 0.0, np.maximum(0.0, self._junction_ahead_s[np.maximum(i, 0)] - s))
        return np.column_stack([r, heading_error, to_junction]).astype(np.float32)

    # -- snapshots -----------------------------------------------------------------------------
    def get_state(self) -> dict:
        """Every world's episode as plain values and arrays (a training checkpoint stores it): the physics,
        the rules' state, the episodes so far and the restarts' random generator."""
        return {"task_name": self.task_name, "nworld": self.n, "mode": self.mode, "protocol": self.protocol,
                "worlds": self.worlds.get_state(),
                "progress": {k: getattr(self.progress, k).copy() for k in ("crossed", "s", "lateral")},
                "monitor": {k: getattr(self.monitor, k).copy() for k in ("start_time", "still_since")},
                **{k: getattr(self, k).copy() for k in _EPISODE_ARRAYS},
                "infractions": [[(f.kind, f.step, f.time, tuple(f.position), f.detail) for f in per_world]
                                for per_world in self.infractions],
                "history": np.stack(self._history), "first": self._first.copy(),
                "last_obs": None if self._last_obs is None else {k: v.copy() for k, v in self._last_obs.items()},
                "random": self.random.bit_generator.state}

    def set_state(self, state: dict) -> dict:
        """Restore a get_state() snapshot (of this task, mode and number of worlds); returns the
        observation of every world as it was then."""
        ours = {"task_name": self.task_name, "nworld": self.n, "mode": self.mode, "protocol": self.protocol}
        theirs = {k: state.get(k) for k in ours}
        if theirs != ours:
            raise StateError(f"this snapshot is of {theirs}, this environment {ours}: restore it into a "
                             "BatchedRouteEnv made with the same task, nworld, mode and protocol")
        self.worlds.set_state(state["worlds"])
        for k, v in state["progress"].items():
            setattr(self.progress, k, np.array(v))
        for k, v in state["monitor"].items():
            setattr(self.monitor, k, np.array(v))
        for k in _EPISODE_ARRAYS:
            setattr(self, k, np.array(state[k]))
        self.infractions = [[Infraction(kind, step, time, tuple(where), detail)
                             for kind, step, time, where, detail in per_world] for per_world in state["infractions"]]
        self._history, self._first = list(np.array(state["history"])), np.array(state["first"])
        self.random.bit_generator.state = state["random"]
        self._last_obs = None if state["last_obs"] is None else {k: np.array(v) for k, v in state["last_obs"].items()}
        return self.observe()  # a diverged world's rows come from the snapshot's last observation


"""The route-following task: drive a route through the town without a mistake.

Observation (dict): `cameras` uint8 (3, H, W, 3) left/centre/right, `speed` (1,) m/s, `target`
(2,) next sparse point in the car frame (x forward, y left, metres), `command` (6,) one-hot
RoadOption. Action: [steer in [-1, 1], throttle in [0, 1]] (+ brake in [0, 1] with
`brake=True`); out-of-range values are clipped, non-finite ones raise ValueError.
Reward: dense points newly crossed this step (the paper's score increment). The episode ends
with discount 0 (gymnasium `terminated`) at a collision, lane invasion, off-road, deviation,
physics divergence or route completion; the route timeout and the agent-blocked ending are
truncations (discount 1, gymnasium `truncated`): the state is not terminal, so a learner
bootstraps its value there. Both still count as infractions for scoring.

`env.get_state()` / `env.set_state(state)` snapshot and restore an episode exactly (physics
integration state, route progress, infraction monitor, the task's random state), so a training
run resumed from a checkpoint continues bit-identically.
"""

from __future__ import annotations

import collections
import copy
import math

import dm_env
import numpy as np
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs

from mjdrive.sim.car import Controls
from mjdrive.sim.physics import DrivingPhysics
from mjdrive.rules.infractions import (COLLISION_LAYOUT, COLLISIONS, KINDS, LANE_INVASION, OFF_ROAD, PHYSICS_DIVERGENCE,
                                 ROUTE_DEVIATION, AGENT_BLOCKED, ROUTE_TIMEOUT, Infraction, InfractionConfig,
                                 InfractionMonitor, failed_status)
from mjdrive.sim.lighting import lighting as named_lighting
from mjdrive.rules.route import ProgressTracker, RoadOption, Route
from mjdrive.rules.scoring import EpisodeRecord
from mjdrive.sim.sensors import CameraConfig, CameraRig
from mjdrive.sim.town.geometry import wrap_angle
from mjdrive.sim.world import SUBSTEPS, World, compiled_model
from mjdrive.utils.errors import StateError, UsageError

EVALUATION = "evaluation"
TRAINING = "training"
RESTART_AT_INFRACTION = 0.9  # training mode: chance to restart where the last infraction was
# Which infractions end an episode. The paper ends at every mistake; the CARLA leaderboard only
# at route deviation, blocking and timeouts, and penalises the rest (one run gives both scores:
# the paper score counts points up to the first infraction whatever the protocol).
END_ON_ANY = KINDS
END_ON_LEADERBOARD = (ROUTE_DEVIATION, AGENT_BLOCKED, ROUTE_TIMEOUT, PHYSICS_DIVERGENCE)
PROTOCOLS = {"paper": END_ON_ANY, "leaderboard": END_ON_LEADERBOARD}
# Endings imposed by a clock, not by the state: the episode is cut, not finished (discount 1).
TRUNCATIONS = (AGENT_BLOCKED, ROUTE_TIMEOUT)
# The per-episode attributes of RouteTask that get_state/set_state carry (everything an episode
# changes besides the physics).
_EPISODE_FIELDS = ("route", "_restart_index", "step_count", "infractions", "new_points", "outside_lanes_m",
                   "_active", "_last_collision", "_ended_by", "_positions", "_times", "_start_index", "look")


def _from_older_snapshot(state: dict) -> dict:
    """A task snapshot written before vehicles and red lights (training checkpoints of longer
    runs hold them) in today's form: the last collision was the layout's alone (the monitor reads
    its own older state). On the routes of that time, which had no lights or vehicles, the
    episode then continues exactly as it would have."""
    last = state.get("_last_collision")
    if isinstance(last, dict):
        return state
    return {**state, "_last_collision": {} if last is None else {COLLISION_LAYOUT: last}}


class RouteTask(base.Task):
    """Follow one route, or a route drawn per episode by `route_fn(random_state)`."""

    def __init__(self, network, route: Route | None = None, route_fn=None, cameras: CameraConfig | None = CameraConfig(),
                 mode: str = EVALUATION, brake: bool = False,
                 infraction_config: InfractionConfig = InfractionConfig(), end_on=END_ON_ANY, random=None,
                 render_xml: str | None = None, full_model: bool = False, traffic=None, lighting=None,
                 restart_back_off: float = 0.0, restart_after_completion: str = "random", name: str | None = None,
                 town: str | None = None, privileged: bool = False, route_start_share: float = 0.0):
        if mode not in (EVALUATION, TRAINING):
            raise UsageError(f"mode must be {EVALUATION!r} or {TRAINING!r}, got {mode!r}")
        if (route is None) == (route_fn is None):
            raise UsageError("give exactly one of route and route_fn")
        super().__init__(random=random)
        self.name = name  # the registered task name and the town, recorded in snapshots (None: unnamed)
        self.town = town
        self.network = network
        self.render_xml = render_xml
        self.full_model = full_model  # the stepped model is the render model: no mirror needed
        self.route = route
        self._route_fn = route_fn
        self.cameras = cameras
        self.mode = mode
        self.restart_back_off = float(restart_back_off)  # metres of route before the infraction point
        self.restart_after_completion = restart_after_completion
        self.route_start_share = float(route_start_share)  # training: episodes from the route start (TaskConfig checks)
        self.brake = brake
        self.privileged = bool(privileged)  # the `privileged` observation (TaskConfig.privileged)
        self.infraction_config = infraction_config
        unknown = set(end_on) - set(KINDS)
        if unknown:
            raise UsageError(f"end_on has unknown infraction kinds {sorted(unknown)}; kinds: {', '.join(KINDS)}")
        self.end_on = tuple(end_on)
        self.traffic = traffic  # mjdrive.sim.traffic.Traffic, or None: the paper's empty town
        self.lighting = lighting or "default"  # a name of mjdrive.sim.lighting.LIGHTINGS
        # the look of this episode ("random": drawn at each reset); applied before every frame,
        # since the render model is shared by the environments of a process
        self.look = named_lighting("default" if self.lighting == "random" else self.lighting)
        self.world: World | None = None
        self.rig: CameraRig | None = None
        self.decor: tuple = ()
        self._restart_index: int | None = None
        self._last_obs = None
        if route is not None:
            self._set_route(route)

    # -- episode set-up ------------------------------------------------------------------------
    def _set_route(self, route: Route):
        self.route = route
        self.tracker = ProgressTracker(route)
        self.monitor = InfractionMonitor(route, self.network, self.infraction_config)

    @property
    def render_model(self):
        """The full model (town meshes included) that cameras and pictures are drawn from."""
        if self.render_xml is None:
            raise UsageError("this task was built without a render model")
        return compiled_model(self.render_xml)

    def _bind(self, physics):
        if self.world is not physics.car:
            self.world = physics.car
            if self.cameras is not None:
                if self.rig is not None:
                    self.rig.close()
                self.rig = CameraRig(self.render_model, self.cameras)
            self.decor = (LightingDecor(self),)
            if self.traffic is not None and self.traffic.lights is not None:
                self.decor += (TrafficDecor(self.traffic),)
            physics.decor = self.decor

    def initialize_episode(self, physics):
        """Place the car: at the route start in evaluation; in training where the last
        infraction happened, less `restart_back_off` metres of route (90%, on the same route), or
        at a random dense point (10%, on a newly drawn route for random_route); after a completed
        route at the route start when `restart_after_completion` is "start". Before all that, a share
        `route_start_share` of the training episodes starts at the route start, whatever ended the last
        (on a newly drawn route for random_route)."""
        self._bind(physics)
        completed = hasattr(self, "_ended_by") and self.status == "completed"
        # no draw at share 0, so the paper's restarts draw the same numbers as before the option
        at_start = (self.mode == TRAINING and self.route_start_share > 0
                    and self.random.uniform() < self.route_start_share)
        restart = (not at_start and self.mode == TRAINING and self._restart_index is not None
                   and self.random.uniform() < RESTART_AT_INFRACTION)
        if restart:  # same route, a little before where the mistake was
            start = self.backed_off(self._restart_index)
        elif self.mode == TRAINING and (at_start or completed and self.restart_after_completion == "start"):
            if self._route_fn is not None:
                self._set_route(self._route_fn(self.random))
            start = 0
        else:
            if self._route_fn is not None:
                self._set_route(self._route_fn(self.random))
            start = int(self.random.randint(0, self.route.n_dense - 1)) if self.mode == TRAINING else 0
        self._restart_index = None
        x, y, heading = self.route.start_pose(start)
        physics.place_car(x, y, heading)
        physics.data.time = 0.0
        if self.lighting == "random":
            self.look = named_lighting("random", rng=int(self.random.randint(2**31 - 1)))
        if self.traffic is not None:
            # drawn from the task's random state: the same seed gives the same traffic
            self.traffic.reset(int(self.random.randint(2**31 - 1)), (x, y, heading), 0.0)
            self.world.set_vehicle_poses(self.traffic.poses())
            physics.forward()
        self.tracker.reset(start)
        self.monitor.reset(0.0, self.world)
        self.step_count = 0
        self.infractions: list[Infraction] = []
        self.new_points = 0
        self.outside_lanes_m = 0.0
        self._active: set[str] = set()
        self._last_collision: dict = {}
        self._ended_by: str | None = None
        self._positions = [self.world.position[:2].copy()]
        self._times = [0.0]
        self._start_index = start

    @property
    def repeats_exactly(self) -> bool:
        """Whether every evaluation episode starts from the same state: a fixed route, no traffic and
        fixed lighting, so a deterministic agent drives the same episode every time."""
        return self._route_fn is None and self.traffic is None and self.lighting != "random"

    def backed_off(self, index):
        """The dense point `restart_back_off` metres of route before dense point `index` (or the start);
        for an array of points, an array (the warp backend restarts many worlds at once)."""
        if not self.restart_back_off:
            return index
        s = self.route.dense_s
        before = np.searchsorted(s, s[index] - self.restart_back_off, side="left")
        return int(before) if np.ndim(before) == 0 else before

    # -- specs ---------------------------------------------------------------------------------
    def action_spec(self, physics):
        if self.brake:
            return specs.BoundedArray((3,), np.float64, [-1, 0, 0], [1, 1, 1], name="steer_throttle_brake")
        return specs.BoundedArray((2,), np.float64, [-1, 0], [1, 1], name="steer_throttle")

    def observation_spec(self, physics):
        obs = collections.OrderedDict()
        if self.cameras is not None:
            c = self.cameras
            obs["cameras"] = specs.Array((3, c.height, c.width, 3), np.uint8, name="cameras")
        obs["speed"] = specs.Array((1,), np.float32, name="speed")
        obs["target"] = specs.Array((2,), np.float32, name="target")
        obs["command"] = specs.BoundedArray((len(RoadOption),), np.float32, 0.0, 1.0, name="command")
        if self.privileged:
            obs["privileged"] = specs.Array((3,), np.float32, name="privileged")
        return obs

    # -- stepping ------------------------------------------------------------------------------
    def before_step(self, action, physics):
        self.world.apply(Controls.from_array(action, allow_brake=self.brake))
        if self.traffic is not None:
            w = self.world
            start = self.traffic.poses()
            self.traffic.step(SUBSTEPS * physics.model.opt.timestep, w.position, w.heading, w.forward_speed)
            physics.vehicle_motion = (start, self.traffic.poses())  # moved a little every substep

    def after_step(self, physics):
        if physics.divergence:
            self.diverged(physics)
            return
        self.step_count += 1
        pos = self.world.position[:2].copy()
        t = float(physics.data.time)
        found = self._new_events(self.monitor.check(self.world, self.tracker, self.step_count, t, self.traffic), pos, t)
        if any(f.kind in self.end_on for f in found):
            self.new_points = 0  # points reached by the step of an episode-ending mistake do not count
            self.tracker.project(pos)
        else:
            self.new_points = self.tracker.update(pos)
        self._log_step(pos, t, found)

    def _new_events(self, found, pos, t):
        """Keep each infraction once: a state that persists (still over the line, still touching
        the curb) is one event, and a collision within 5 m / 5 s of the last one of its kind is the same."""
        kinds = {f.kind for f in found}
        outside = kinds & {LANE_INVASION, OFF_ROAD}
        if outside and len(self._positions):
            self.outside_lanes_m += float(np.linalg.norm(pos - self._positions[-1]))
        new = []
        for f in found:
            if f.kind in self._active:
                continue
            if f.kind in COLLISIONS and f.kind in self._last_collision:
                t0, p0 = self._last_collision[f.kind]
                if t - t0 < 5.0 and np.linalg.norm(np.asarray(f.position) - p0) < 5.0:
                    continue
            if f.kind in COLLISIONS:
                self._last_collision[f.kind] = (t, np.asarray(f.position))
            new.append(f)
        self._active = kinds
        return new

    def _log_step(self, pos, t, found):
        self.infractions.extend(found)
        ending = [f.kind for f in found if f.kind in self.end_on]
        if ending:
            self._restart_index = min(self.tracker.crossed, self.route.n_dense - 1)
            self._ended_by = self._ended_by or ending[0]
        self._positions.append(pos)
        self._times.append(t)

    def reseed(self, seed) -> None:
        """A new random state (training starts, random route draws), as dm_control's `random=`."""
        self._random = np.random.RandomState(seed)

    @property
    def start_index(self) -> int:
        """The dense point this episode started at."""
        return self._start_index

    @property
    def record(self) -> EpisodeRecord | None:
        """The episode so far: route, positions (row k after step k), times, infractions."""
        if not hasattr(self, "_positions"):
            return None
        return EpisodeRecord(self.route, np.array(self._positions), np.array(self._times),
                             list(self.infractions), start_index=self._start_index,
                             outside_lanes_m=self.outside_lanes_m)

    def diverged(self, physics):
        """The physics blew up this step: end the episode with a reason instead of raising (the
        observation stays the last finite one)."""
        self.step_count += 1
        inf = Infraction(PHYSICS_DIVERGENCE, self.step_count, float(self._times[-1]),
                         tuple(self._positions[-1]), f"MuJoCo reported an unstable simulation: {physics.divergence}")
        self.new_points = 0
        self._ended_by = PHYSICS_DIVERGENCE
        self._log_step(self._positions[-1], self._times[-1], [inf])

    def get_observation(self, physics):
        if physics.divergence and self._last_obs is not None:
            return self._last_obs
        w = self.world
        obs = collections.OrderedDict()
        if self.rig is not None:
            obs["cameras"] = self.rig.render(physics.data.ptr, self.decor)
        obs["speed"] = np.array([w.forward_speed], dtype=np.float32)
        target_index = self.tracker.next_target()
        target = self.route.sparse[target_index]
        d = target - w.position[:2]
        h = w.heading
        obs["target"] = np.array([d[0] * math.cos(h) + d[1] * math.sin(h),
                                  -d[0] * math.sin(h) + d[1] * math.cos(h)], dtype=np.float32)
        cmd = np.zeros(len(RoadOption), dtype=np.float32)
        cmd[int(self.tracker.command(target_index))] = 1.0
        obs["command"] = cmd
        if self.privileged:
            obs["privileged"] = self._privileged_state(w)
        self._last_obs = obs
        return obs

    def _privileged_state(self, w) -> np.ndarray:
        """[lateral offset m (left +), heading error rad, route distance to the next junction m]."""
        route = self.route
        s, r = self.tracker.project(w.position[:2])
        heading_error = float(wrap_angle(w.heading - route.path.heading_at(s)))
        i = int(np.searchsorted(route.dense_s, s, side="right")) - 1
        if i >= 0 and route.in_junction[i]:
            to_junction = 0.0
        else:
            ahead = np.flatnonzero(route.in_junction[max(i, 0):])
            end = route.dense_s[max(i, 0) + ahead[0]] if len(ahead) else route.dense_s[-1]
            to_junction = max(0.0, float(end - s))
        return np.array([r, heading_error, to_junction], dtype=np.float32)

    def get_reward(self, physics):
        return float(self.new_points)

    def get_termination(self, physics):
        if self._ended_by in TRUNCATIONS and not self.tracker.done:
            return 1.0
        if self._ended_by or self.tracker.done:
            return 0.0
        return None

    # -- snapshots -----------------------------------------------------------------------------
    def get_state(self) -> dict:
        """Everything the current episode changed in the task (picklable; the physics apart), and
        the task's name and town, which set_state checks."""
        state = {k: copy.deepcopy(getattr(self, k)) for k in _EPISODE_FIELDS if hasattr(self, k)}
        state["task_name"], state["town"] = self.name, self.town
        state["tracker"] = (self.tracker.crossed, self.tracker.s, self.tracker.lateral)
        state["monitor"] = self.monitor.state
        state["random"] = self.random.get_state()
        if self.traffic is not None:
            state["traffic"] = self.traffic.get_state()
        return state

    def check_snapshot(self, state: dict) -> None:
        """Refuse a snapshot of another task or town (a snapshot from before these were recorded,
        or of an unnamed task, is taken as it is)."""
        theirs = (state.get("task_name"), state.get("town"))
        ours = (self.name, self.town)
        if None not in theirs and None not in ours and theirs != ours:
            raise StateError(f"this snapshot is of task {theirs[0]!r} in {theirs[1]}, and this environment is "
                             f"task {ours[0]!r} in {ours[1]}; restore it into an environment made with "
                             f"mjdrive.tasks.load({theirs[1]!r}, {theirs[0]!r})")
        if (self.traffic is None) != ("traffic" not in state):
            has = "has" if "traffic" in state else "has no"
            raise StateError(f"this snapshot {has} traffic and this environment {'has none' if self.traffic is None else 'has'}; "
                             f"restore it into an environment of the same task and traffic")

    def set_state(self, state: dict):
        self.check_snapshot(state)
        state = _from_older_snapshot(state)
        if state["route"] is not self.route:
            self._set_route(state["route"])
        for k in _EPISODE_FIELDS:
            if k in state:
                setattr(self, k, copy.deepcopy(state[k]))
        self.tracker.crossed, self.tracker.s, self.tracker.lateral = state["tracker"]
        self.monitor.state = state["monitor"]
        self.random.set_state(state["random"])
        if self.traffic is not None:
            self.traffic.set_state(state["traffic"])
            self.world.set_vehicle_poses(self.traffic.poses())

    @property
    def status(self) -> str:
        if self._ended_by:
            return failed_status(self._ended_by)
        return "completed" if self.tracker.done else "running"


class LightingDecor:
    """Applies the task's current look (mjdrive.sim.lighting) before every frame."""

    def __init__(self, task):
        self.task = task

    def apply(self, model):
        self.task.look.apply(model)

    def apply_renderer(self, renderer):
        self.task.look.apply_renderer(renderer)


class TrafficDecor:
    """Lights the signal lamps of the model drawn, for the traffic's current time (the lamps'
    geoms are looked up in the first model drawn: no model is compiled for a task that draws
    nothing)."""

    def __init__(self, traffic):
        self.traffic = traffic
        self._lamps = None  # (model, SignalLamps)

    def apply(self, model):
        from mjdrive.sim.traffic_mjcf import SignalLamps

        if self._lamps is None or self._lamps[0] is not model:
            self._lamps = (model, SignalLamps(model, self.traffic.lights))
        self._lamps[1].apply(model, self.traffic.lights.head_codes(self.traffic.time))

    def apply_renderer(self, renderer):
        pass


class RouteEnvironment(control.Environment):
    """dm_control's Environment (its own `step`), plus episode snapshots: `get_state` /
    `set_state`. A physics divergence ends the episode with the infraction `physics_divergence`
    (the physics catches it, the task ends the episode) instead of raising PhysicsError."""

    def get_state(self) -> dict:
        """A picklable snapshot of the episode in progress (call after reset or step)."""
        import mujoco

        if self._task.world is None:
            raise StateError("reset the environment before taking a snapshot")
        m, d = self._physics.model.ptr, self._physics.data.ptr
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        physics = np.empty(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, physics, spec)
        return {"physics": physics, "task": self._task.get_state(), "reset_next_step": self._reset_next_step,
                "step_count": self._step_count}

    def set_state(self, state: dict) -> dm_env.TimeStep:
        """Restore a snapshot of get_state (of an environment of the same task and town: another
        is refused with StateError); returns the observation at that state as a MID step (FIRST
        when the snapshot was at a reset)."""
        import mujoco

        if not isinstance(state, dict) or not isinstance(state.get("task"), dict) or "physics" not in state:
            raise StateError("set_state takes a snapshot from env.get_state() (a dict with 'physics' and 'task')")
        self._task.check_snapshot(state["task"])  # before the physics is touched
        if self._task.world is None:
            self.reset()
        m, d = self._physics.model.ptr, self._physics.data.ptr
        mujoco.mj_setState(m, d, np.asarray(state["physics"], dtype=np.float64), mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(m, d)  # derived quantities (positions, sensors) of the restored state
        self._task.set_state(state["task"])
        self._reset_next_step = state["reset_next_step"]
        self._step_count = state["step_count"]
        obs = self._task.get_observation(self._physics)
        kind = dm_env.StepType.FIRST if self._task.step_count == 0 else dm_env.StepType.MID
        return dm_env.TimeStep(kind, None if kind == dm_env.StepType.FIRST else 0.0,
                               None if kind == dm_env.StepType.FIRST else 1.0, obs)


def make_environment(xml: str, task: RouteTask) -> RouteEnvironment:
    physics = DrivingPhysics.from_world_xml(xml, task.network, None if task.full_model else task.render_xml)
    # the task's own route timeout ends episodes; no dm_control step limit on top
    return RouteEnvironment(physics, task, time_limit=float("inf"), n_sub_steps=SUBSTEPS)

"""Rerun recordings of episodes (the matplotlib pictures are in mjdrive/viz/figures.py).

Rerun layout (one explicit RecordingStream): the town as static geometry under `world/town`
(road surfaces, lane markings, buildings), each episode under `world/<episode>` (route dense
and sparse points with commands, the car pose per step, its trajectory in yellow, infractions as
red labelled points; the planned centreline and sparse points; with traffic, the other vehicles'
boxes under `world/<episode>/traffic/vehicles` and the signal heads, coloured by state, under
`.../traffic/lights`, on the same timelines), the three camera images
under `cameras/<agent>_<W>x<H>/<view>` and scalars under `plots/<agent>/<name>`. Each agent
has its own colour. Timelines: `step` (sequence) and `sim_time` (seconds). The default
blueprint frames the routes driven in the 3-D view, the plots beside it, and one tab of three
camera views per agent and image size.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mjdrive.utils.errors import UsageError
from mjdrive.rules.route import RoadOption
from mjdrive.viz.figures import AGENT_COLOURS

YELLOW = (255, 210, 0)
RED = (230, 30, 30)
VIEWS = ("left", "center", "right")


def _blueprint(camera_groups=(), bounds=None, agents=()):
    """The default layout: the 3-D view framing the routes driven (eye high above their bounding
    box, a little south, looking at its centre; the town stays around as context), the signals
    beside it, and one tab per camera group (agent and image size) with its three views in a row."""
    import rerun.blueprint as rrb

    eye = None
    if bounds is not None:
        lo, hi = bounds
        centre = (lo + hi) / 2
        d = max(float(np.max(hi - lo)), 40.0) + 40.0  # a 20 m margin each side
        # nearly top-down: from 45 degrees (seen in the viewer) the buildings beside the road hid
        # most of the route and the car
        eye = rrb.EyeControls3D(position=[centre[0], centre[1] - 0.25 * d, 1.2 * d],
                                look_target=[centre[0], centre[1], 0.0], eye_up=[0, 0, 1])
    top = rrb.Horizontal(rrb.Spatial3DView(origin="world", name="route", eye_controls=eye),
                         rrb.TimeSeriesView(origin="plots", name="signals"), column_shares=[3, 2])
    if not camera_groups:
        return rrb.Blueprint(rrb.Vertical(top), collapse_panels=True)
    tabs = [rrb.Horizontal(*[rrb.Spatial2DView(origin=f"cameras/{g}/{v}", name=f"{g} {v}") for v in VIEWS],
                           name=g) for g in camera_groups]
    return rrb.Blueprint(rrb.Vertical(top, rrb.Tabs(*tabs) if len(tabs) > 1 else tabs[0], row_shares=[3, 1]),
                         collapse_panels=True)


def agent_colour(index: int) -> tuple[int, int, int]:
    """The rerun colour of the index-th agent of a recording (the same palette as the PNGs)."""
    h = AGENT_COLOURS[index % len(AGENT_COLOURS)].lstrip("#")
    return tuple(int(h[i:i + 2], 16) for i in (0, 2, 4))


class RerunLogger:
    """Logs evaluated or replayed episodes into one recording (.rrd file, spawned or connected viewer).

    Each agent (the `agent` of `begin`, else `episode_prefix`, else "agent") gets its trajectory
    colour, and its camera images go to `cameras/<agent>_<W>x<H>/<view>`: rerun's viewer refuses
    images whose size changes on one entity ("video stream codec details changed"), and agents
    often see different sizes (the expert 256x144, BC 96x54). The default blueprint is re-sent
    when a new camera group or route appears."""

    def __init__(self, rrd: str | None = None, spawn: bool = False, connect: str | None = None,
                 application_id: str = "mjdrive", image_every: int = 1):
        import rerun as rr

        self.rr = rr
        self.rec = rr.RecordingStream(application_id)
        self.rrd = Path(rrd) if rrd else None
        self._rrd_partial = None
        if rrd:
            # written under a temporary name and renamed by close(): a killed run leaves
            # NAME.partial.rrd, never a truncated recording (no footer) under the final name
            self.rrd.parent.mkdir(parents=True, exist_ok=True)
            self._rrd_partial = self.rrd.with_name(self.rrd.stem + ".partial" + (self.rrd.suffix or ".rrd"))
            self.rec.save(self._rrd_partial, default_blueprint=_blueprint())
        elif spawn:
            self.rec.spawn(default_blueprint=_blueprint())
        elif connect:
            self.rec.connect_grpc(connect, default_blueprint=_blueprint())
        else:
            raise UsageError("give rrd, spawn or connect")
        self.image_every = image_every
        self._town_logged = False
        self.infractions: list[dict] = []
        self.agents: list[str] = []
        self.camera_groups: list[str] = []
        self._bounds = None  # (lo, hi) of the routes logged, for the 3-D view's framing
        self.agent = "agent"

    def _update_blueprint(self):
        self.rec.send_blueprint(_blueprint(self.camera_groups, self._bounds, self.agents))

    def colour_for(self, agent: str) -> tuple[int, int, int]:
        if agent not in self.agents:
            self.agents.append(agent)
        return agent_colour(self.agents.index(agent))

    # -- static -------------------------------------------------------------------------------
    def log_town(self, network):
        if self._town_logged:
            return
        rr, rec = self.rr, self.rec
        from mjdrive.sim.town.mjcf import generate_buildings

        s = network.spec
        centres, halves = [], []
        for a, b in network.edges:
            pa, pb = network.node_position(a), network.node_position(b)
            c = (pa + pb) / 2
            length = np.linalg.norm(pb - pa) / 2
            hx, hy = (s.road_half_width, length) if a[0] == b[0] else (length, s.road_half_width)
            centres.append([c[0], c[1], 0.0])
            halves.append([hx, hy, 0.01])
        rec.log("world/town/roads", rr.Boxes3D(centers=centres, half_sizes=halves, colors=(60, 60, 65),
                                               fill_mode="solid"), static=True)
        markings = []
        for lane in network.road_lanes():
            pts = lane.polyline.points
            left = np.array([-lane.polyline.seg_dir[0, 1], lane.polyline.seg_dir[0, 0]])
            edges = [pts - left * (lane.width / 2)]  # the lane's right edge
            if lane.index == 0 and lane.edge[0] < lane.edge[1]:  # the centre line, once per road
                edges.append(pts + left * (lane.width / 2))
            markings += [np.c_[e, np.full(len(e), 0.02)] for e in edges]
        rec.log("world/town/markings", rr.LineStrips3D(markings, colors=(240, 240, 240), radii=0.08), static=True)
        b = generate_buildings(network)
        lo = np.array([x.lo for x in b])
        hi = np.array([x.hi for x in b])
        rec.log("world/town/buildings", rr.Boxes3D(centers=(lo + hi) / 2, half_sizes=(hi - lo) / 2,
                                                   colors=(170, 160, 150), fill_mode="solid"), static=True)
        self._town_logged = True

    def log_route(self, prefix: str, route):
        rr, rec = self.rr, self.rec
        lo, hi = route.dense[:, :2].min(0), route.dense[:, :2].max(0)
        if self._bounds is not None:
            lo, hi = np.minimum(lo, self._bounds[0]), np.maximum(hi, self._bounds[1])
        if self._bounds is None or not (np.array_equal(lo, self._bounds[0]) and np.array_equal(hi, self._bounds[1])):
            self._bounds = (lo, hi)
            self._update_blueprint()
        rec.log(f"{prefix}/route/centreline", rr.LineStrips3D([np.c_[route.dense[:, :2], np.full(route.n_dense, 0.1)]],
                                                             colors=(40, 40, 40), radii=0.1), static=True)
        dense = np.c_[route.dense, np.full(route.n_dense, 0.1)]
        rec.log(f"{prefix}/route/dense", rr.Points3D(dense, colors=(80, 160, 255), radii=0.15), static=True)
        sparse = np.c_[route.sparse, np.full(len(route.sparse_idx), 0.3)]
        labels = [RoadOption(int(route.commands[i])).name for i in route.sparse_idx]
        rec.log(f"{prefix}/route/sparse", rr.Points3D(sparse, colors=(0, 90, 255), radii=0.6, labels=labels),
                static=True)

    # -- per episode --------------------------------------------------------------------------
    def begin(self, name: str, network, route=None, agent: str | None = None):
        """Start an episode's entities: the town (once), its route and the car's box. `agent`
        (default: `episode_prefix` if set) picks the colour and the camera entities."""
        self.prefix = f"world/{name}"
        self.name = name
        self.agent = str(agent or getattr(self, "episode_prefix", "") or "agent")
        self._colour = self.colour_for(self.agent)
        self.log_town(network)
        if route is not None:
            self.log_route(self.prefix, route)
        self.rec.log(f"{self.prefix}/car", self.rr.Boxes3D(half_sizes=[[2.25, 0.88, 0.7]], centers=[[0, 0, 0.7]],
                                                           colors=(200, 30, 30), fill_mode="solid"), static=True)
        self._trajectory = []
        self._n_infractions = 0

    def begin_episode(self, name: str, env, agent: str | None = None):
        task = env.task
        self.begin(name, task.network, task.route, agent=agent)
        self._trajectory = [task.world.position.copy()]
        self._log_pose(task.world.position, task.world.heading, 0, 0.0)
        self._log_traffic(getattr(task, "traffic", None))

    def _log_traffic(self, traffic):
        """The other vehicles' boxes and the signal heads' states, at the current time."""
        if traffic is None:
            return
        from mjdrive.sim.traffic import VEHICLE_HEIGHT, VEHICLE_LENGTH, VEHICLE_WIDTH, yaw_quaternions
        from mjdrive.sim.traffic_mjcf import LIT

        rr, rec = self.rr, self.rec
        poses = traffic.poses()
        shown = poses[poses[:, 2] > -1.0]
        wxyz = yaw_quaternions(shown[:, 3])
        rec.log(f"{self.prefix}/traffic/vehicles", rr.Boxes3D(
            centers=np.c_[shown[:, :2], np.full(len(shown), VEHICLE_HEIGHT / 2)],
            half_sizes=[[VEHICLE_LENGTH / 2, VEHICLE_WIDTH / 2, VEHICLE_HEIGHT / 2]] * len(shown),
            quaternions=wxyz[:, [1, 2, 3, 0]],  # rerun wants x, y, z, w
            colors=(90, 110, 140), fill_mode="solid"))
        lights = traffic.lights
        if lights is not None:
            if not hasattr(self, "_head_points") or self._head_points[0] is not lights:
                net = traffic.network
                pts = [[*net.lanes[lane].polyline.points[-1], 3.5] for lane, _ in lights.heads]
                self._head_points = (lights, np.array(pts))
            colours = [tuple(int(255 * c) for c in LIT[s][:3]) for s in lights.head_states(traffic.time)]
            rec.log(f"{self.prefix}/traffic/lights", rr.Points3D(self._head_points[1], colors=colours, radii=1.0))

    def _log_pose(self, position, heading, step, sim_time):
        rr, rec = self.rr, self.rec
        rec.set_time("step", sequence=step)
        rec.set_time("sim_time", duration=float(sim_time))
        half = heading / 2
        rec.log(f"{self.prefix}/car", rr.Transform3D(translation=[position[0], position[1], 0.0],
                                                     quaternion=[0, 0, np.sin(half), np.cos(half)]))

    def log_frame(self, step: int, sim_time: float, position, heading, cameras=None, scalars: dict | None = None):
        """One step: pose, trajectory, optional camera images (3, H, W, 3) and scalars."""
        rr, rec = self.rr, self.rec
        self._log_pose(position, heading, step, sim_time)
        self._trajectory.append(np.asarray(position, dtype=float))
        if step % 10 == 0:
            self._log_trajectory()
        if cameras is not None and step % self.image_every == 0:
            h, w = np.asarray(cameras[0]).shape[:2]
            group = f"{self.agent}_{w}x{h}"
            if group not in self.camera_groups:
                self.camera_groups.append(group)
                self._update_blueprint()
            for v, img in zip(VIEWS, cameras):
                rec.log(f"cameras/{group}/{v}", rr.Image(img).compress(jpeg_quality=85))
        for k, v in (scalars or {}).items():
            rec.log(f"plots/{self.agent}/{k}", rr.Scalars([float(v)]))

    def _log_trajectory(self):
        pts = np.array(self._trajectory)
        pts = np.c_[pts[:, :2], np.full(len(pts), 0.2)]
        self.rec.log(f"{self.prefix}/trajectory", self.rr.LineStrips3D([pts], colors=getattr(self, "_colour", YELLOW),
                                                                      radii=0.25))

    def log_infractions(self, infractions):
        for inf in infractions[self._n_infractions:]:
            d = inf.to_dict() if hasattr(inf, "to_dict") else inf
            self.rec.log(f"{self.prefix}/infractions/{self._n_infractions}",
                         self.rr.Points3D([[*d["position"], 0.5]], colors=RED, radii=1.2, labels=[d["kind"]]))
            self.infractions.append({**d, "episode": self.name})
            self._n_infractions += 1

    def log_step(self, env, timestep, action, step):
        task, world = env.task, env.task.world
        obs = timestep.observation
        self.log_frame(step, float(world.data.time), world.position, world.heading, obs.get("cameras"),
                       {"speed": world.forward_speed, "steer": action[0], "throttle": action[1],
                        "score": task.tracker.crossed - task.start_index})
        self._log_traffic(getattr(task, "traffic", None))
        self.log_infractions(task.infractions)

    def end_episode(self, env=None):
        self._log_trajectory()

    def log_error_map(self):
        """All infractions logged so far, as one static layer over the town."""
        if not self.infractions:
            return
        pts = [[*i["position"], 1.0] for i in self.infractions]
        self.rec.log("world/error_map", self.rr.Points3D(pts, colors=RED, radii=2.0,
                                                         labels=[i["kind"] for i in self.infractions]), static=True)

    def close(self):
        from mjdrive.utils import atomic

        partial, self._rrd_partial = self._rrd_partial, None
        failed = None
        try:
            self.rec.flush()
            self.rec.disconnect()  # drops the file sink: the footer is written and the file closed
        except Exception as exc:  # rerun: "File-writer thread shut down prematurely" after a failed write
            failed = exc
        if partial is not None and partial.exists():
            if atomic.no_space_left(partial):  # the sink dropped what did not fit: never rename a cut file
                partial.unlink()
                raise atomic.disk_full(self.rrd) from failed
            if failed is None:
                partial.replace(self.rrd)
        if failed is not None:
            raise failed

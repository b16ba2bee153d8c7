"""Pictures of episodes: rerun recordings and matplotlib error maps.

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

from mjdrive.errors import UsageError
from mjdrive.route import RoadOption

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
        from mjdrive.town.mjcf import generate_buildings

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
        from mjdrive.traffic import VEHICLE_HEIGHT, VEHICLE_LENGTH, VEHICLE_WIDTH, yaw_quaternions
        from mjdrive.traffic_mjcf import LIT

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
        from mjdrive import atomic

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


# one colour per agent (matplotlib's tab10 without its red, which marks infractions)
AGENT_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"]
ROUTE_COLOUR = "black"


def styled_axes(ax, title: str, xlabel: str, ylabel: str, *, task: str | None = None, agent: str | None = None,
                legend: bool = True):
    """mjdrive's one plotting style, for maps, loss curves and learning curves alike.

    The title reads "TITLE — task, agent" (either left out when None), axis labels carry their
    units ("interactions", "x (m, east)"), a light grid, and a legend when anything is labelled.
    Returns `ax`."""
    context = ", ".join(str(x) for x in (task, agent) if x)
    ax.set_title(f"{title} — {context}" if context else title, fontsize=11)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, color="0.85", lw=0.6, zorder=0)
    ax.set_axisbelow(True)
    if legend and ax.get_legend_handles_labels()[1]:
        ax.legend(fontsize=8, framealpha=0.85, loc="best")
    return ax


def _routes_of(network, episodes, route, routes) -> list:
    """The planned routes to draw: those given, else the paper routes the episodes name."""
    if route is not None:
        routes = [route, *(routes or [])]
    if routes is not None:
        return list(routes)
    from mjdrive.route import ROUTES

    names = sorted({e.get("route") for e in episodes if e.get("route") in ROUTES})
    return [ROUTES[n](network) for n in names]


def _draw_roads(ax, network):
    """Road surfaces as rectangles in metres (a line width in points would not zoom)."""
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Rectangle

    w = network.spec.road_half_width
    boxes = []
    for a, b in network.edges:
        pa, pb = network.node_position(a), network.node_position(b)
        lo, hi = np.minimum(pa, pb) - w, np.maximum(pa, pb) + w  # the town's roads are axis-aligned
        boxes.append(Rectangle(lo[:2], *(hi - lo)[:2]))
    ax.add_collection(PatchCollection(boxes, facecolor="0.82", edgecolor="none", zorder=1))


def error_map_png(network, episodes: list[dict], path, title: str = "", *, route=None, routes=None,
                  margin: float = 30.0, inset: bool = True, task: str | None = None) -> Path:
    """The driven trajectories over the planned route, zoomed to where the cars went.

    `episodes` are results.json episode records (`trajectory`, `infractions`, `route`); an
    "agent" key (any label: "expert", "bc", "update 5") gives each agent its colour and legend
    entry, and episodes without one share a colour. The planned centreline (dashed) and sparse
    points with their commands come from `route` / `routes` (Route objects), or else from the
    paper route each episode names. Infractions are red crosses labelled with their kind. The view
    spans the trajectories and routes plus `margin` metres; `inset` adds the whole town with
    that view outlined."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjdrive.route import RoadOption

    routes = _routes_of(network, episodes, route, routes)
    agents = list(dict.fromkeys(str(e["agent"]) if e.get("agent") is not None else None for e in episodes))
    colour = {a: AGENT_COLOURS[i % len(AGENT_COLOURS)] for i, a in enumerate(agents)}
    points = [np.asarray(e["trajectory"], dtype=float)[:, :2] for e in episodes if len(e.get("trajectory", []))]
    points += [r.dense[:, :2] for r in routes]
    points += [np.array([i["position"][:2] for i in e.get("infractions", [])]) for e in episodes
               if e.get("infractions")]
    if points:
        allp = np.concatenate(points)
        lo, hi = allp.min(0) - margin, allp.max(0) + margin
    else:  # nothing driven: the whole town
        nodes = np.array([network.node_position(n) for e in network.edges for n in e])
        lo, hi = nodes.min(0) - margin, nodes.max(0) + margin
    span = hi - lo
    fig, ax = plt.subplots(figsize=(8, 8 * min(1.6, max(0.6, span[1] / max(span[0], 1e-6)))), dpi=110)
    _draw_roads(ax, network)
    for r in routes:
        ax.plot(r.dense[:, 0], r.dense[:, 1], ls="--", color=ROUTE_COLOUR, lw=1.2, zorder=2,
                label="planned route" if r is routes[0] else None)
        ax.plot(r.sparse[:, 0], r.sparse[:, 1], "o", color=ROUTE_COLOUR, ms=5, mfc="white", zorder=5,
                label="sparse points" if r is routes[0] else None)
        for (x, y), i in zip(r.sparse, r.sparse_idx):
            ax.annotate(RoadOption(int(r.commands[i])).name, (x, y), textcoords="offset points", xytext=(5, 5),
                        fontsize=7, color=ROUTE_COLOUR, zorder=5)
    labelled = set()
    for e in episodes:
        traj = np.asarray(e.get("trajectory", []), dtype=float)
        a = str(e["agent"]) if e.get("agent") is not None else None
        if len(traj):
            ax.plot(traj[:, 0], traj[:, 1], color=colour[a], lw=1.6, alpha=0.8, zorder=3,
                    label=(a or "trajectories") if a not in labelled else None)
            labelled.add(a)
    seen_labels = set()
    n_inf = 0
    for e in episodes:
        for inf in e.get("infractions", []):
            n_inf += 1
            x, y = inf["position"][:2]
            ax.plot(x, y, marker="x", color="red", ms=9, mew=2.5, zorder=6,
                    label="infraction" if n_inf == 1 else None)
            key = (inf["kind"], round(x / 5), round(y / 5))  # one label per kind and 5 m cell
            if key not in seen_labels:
                seen_labels.add(key)
                ax.annotate(inf["kind"], (x, y), textcoords="offset points", xytext=(6, -10), fontsize=8,
                            color="red", zorder=7)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    styled_axes(ax, title or f"{len(episodes)} episodes, {n_inf} infractions", "x (m, east)", "y (m, north)",
                task=task, legend=False)
    ax.legend(fontsize=8, framealpha=0.85, loc="lower left")  # the inset takes the upper right
    if inset:
        sub = ax.inset_axes([0.74, 0.74, 0.25, 0.25])
        _draw_roads(sub, network)
        sub.autoscale_view()
        for r in routes:
            sub.plot(r.dense[:, 0], r.dense[:, 1], color=ROUTE_COLOUR, lw=1.0)
        sub.add_patch(plt.Rectangle(lo, *(hi - lo), fill=False, ec="red", lw=1.2))
        sub.set_aspect("equal")
        sub.set_xticks([])
        sub.set_yticks([])
        sub.set_facecolor("white")
        sub.set_title("town", fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


def save_figure(fig, path) -> Path:
    """Save a matplotlib figure atomically (temp file + rename) and close it."""
    import matplotlib.pyplot as plt

    from mjdrive import atomic

    try:
        return atomic.replace_with(path, lambda tmp: fig.savefig(tmp, format="png"))
    finally:
        plt.close(fig)

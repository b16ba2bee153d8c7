"""Pictures of episodes: rerun recordings and matplotlib error maps.

Rerun layout (one explicit RecordingStream): the town as static geometry under `world/town`
(road surfaces, lane markings, buildings), each episode under `world/<episode>` (route dense
and sparse points with commands, the car pose per step, its trajectory in yellow, infractions as
red labelled points), the three camera images under `cameras/<view>` and scalars under
`plots/<name>`. Timelines: `step` (sequence) and `sim_time` (seconds). A default blueprint shows
the 3-D view above the three cameras in a row and the plots.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mjdrive.route import RoadOption

YELLOW = (255, 210, 0)
RED = (230, 30, 30)
VIEWS = ("left", "center", "right")


def _blueprint():
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(rrb.Spatial3DView(origin="world", name="town"),
                           rrb.TimeSeriesView(origin="plots", name="signals"), column_shares=[3, 2]),
            rrb.Horizontal(*[rrb.Spatial2DView(origin=f"cameras/{v}", name=v) for v in VIEWS]),
            row_shares=[3, 1],
        ),
        collapse_panels=True,
    )


class RerunLogger:
    """Logs evaluated or replayed episodes into one recording (.rrd file, spawned or connected viewer)."""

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
            raise ValueError("give rrd, spawn or connect")
        self.image_every = image_every
        self._town_logged = False
        self.infractions: list[dict] = []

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
        dense = np.c_[route.dense, np.full(route.n_dense, 0.1)]
        rec.log(f"{prefix}/route/dense", rr.Points3D(dense, colors=(80, 160, 255), radii=0.15), static=True)
        sparse = np.c_[route.sparse, np.full(len(route.sparse_idx), 0.3)]
        labels = [RoadOption(int(route.commands[i])).name for i in route.sparse_idx]
        rec.log(f"{prefix}/route/sparse", rr.Points3D(sparse, colors=(0, 90, 255), radii=0.6, labels=labels),
                static=True)

    # -- per episode --------------------------------------------------------------------------
    def begin(self, name: str, network, route=None):
        """Start an episode's entities: the town (once), its route and the car's box."""
        self.prefix = f"world/{name}"
        self.name = name
        self.log_town(network)
        if route is not None:
            self.log_route(self.prefix, route)
        self.rec.log(f"{self.prefix}/car", self.rr.Boxes3D(half_sizes=[[2.25, 0.88, 0.7]], centers=[[0, 0, 0.7]],
                                                           colors=(200, 30, 30), fill_mode="solid"), static=True)
        self._trajectory = []
        self._n_infractions = 0

    def begin_episode(self, name: str, env):
        task = env.task
        self.begin(name, task.network, task.route)
        self._trajectory = [task.world.position.copy()]
        self._log_pose(task.world.position, task.world.heading, 0, 0.0)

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
            for v, img in zip(VIEWS, cameras):
                rec.log(f"cameras/{v}", rr.Image(img).compress(jpeg_quality=85))
        for k, v in (scalars or {}).items():
            rec.log(f"plots/{k}", rr.Scalars([float(v)]))

    def _log_trajectory(self):
        pts = np.array(self._trajectory)
        pts = np.c_[pts[:, :2], np.full(len(pts), 0.2)]
        self.rec.log(f"{self.prefix}/trajectory", self.rr.LineStrips3D([pts], colors=YELLOW, radii=0.25))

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
        self.rec.flush()
        self.rec.disconnect()  # drops the file sink: the footer is written and the file closed
        if self._rrd_partial is not None and self._rrd_partial.exists():
            self._rrd_partial.replace(self.rrd)
            self._rrd_partial = None


def error_map_png(network, episodes: list[dict], path, title: str = "") -> Path:
    """The town map with every driven trajectory (yellow) and every infraction (red)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    s = network.spec
    for a, b in network.edges:
        pa, pb = network.node_position(a), network.node_position(b)
        ax.plot([pa[0], pb[0]], [pa[1], pb[1]], color="0.35", lw=s.road_half_width * 0.9, solid_capstyle="butt",
                zorder=1)
    for e in episodes:
        traj = np.asarray(e.get("trajectory", []))
        if len(traj):
            ax.plot(traj[:, 0], traj[:, 1], color="gold", lw=1.6, zorder=2)
        for inf in e.get("infractions", []):
            ax.plot(*inf["position"], marker="x", color="red", ms=9, mew=2.5, zorder=3)
    n_inf = sum(len(e.get("infractions", [])) for e in episodes)
    ax.set_title(title or f"{len(episodes)} episodes, {n_inf} infractions (red)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, east)")
    ax.set_ylabel("y (m, north)")
    fig.tight_layout()
    return save_figure(fig, path)


def save_figure(fig, path) -> Path:
    """Save a matplotlib figure atomically (temp file + rename) and close it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)
    return path

"""dm_control tasks of mjdrive: one tagged suite, loaded the way dm_control's suite is.

    import mjdrive.tasks
    env = mjdrive.tasks.load("town01", "short_route")                # dm_control: (domain, task)
    env = mjdrive.tasks.load("short_route", seed=0)                  # the task alone (domain town01)
    env = mjdrive.tasks.load("long_route", cameras=False)            # options: TaskConfig's fields
    env = mjdrive.tasks.load("random_route", config=TaskConfig(split="eval"))
    mjdrive.tasks.SUITE.tagged("paper")      # {"short_route": factory, "long_route": factory}
    env = mjdrive.tasks.load("short_route_traffic", seed=0)          # 20 vehicles, traffic lights
    env = mjdrive.tasks.load("town02", "random_route", traffic=15, lighting="dusk")
    mjdrive.tasks.ALL_TASKS                  # (("town01", "short_route"), ...)
    mjdrive.tasks.TASK_NAMES                 # ("short_route", "long_route", "random_route", ...)

A domain is a town (town01, and the smaller town02 for held-out testing); every task of the suite
is a route-following task (`route_following`). Tags: `paper` (the paper's two routes),
`generalisation` (held-out random routes), `traffic` (the same with other vehicles and lights).
The gymnasium ids (`mjdrive/ShortRoute-v0`, ...) are built from this registry. `batched` runs the
fixed routes over many worlds at once on MuJoCo Warp (docs/warp.md).

Importing this module is cheap: dm_control's rendering and physics load with the first task.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from dm_control.utils import containers

import mjdrive  # noqa: F401  (chooses the GL backend before dm_control's engine is imported)
from mjdrive.utils.installed import check as _check_installed
from mjdrive.rules.infractions import InfractionConfig
from mjdrive.rules.route import EVAL_SEED_START, EVAL_SEEDS, long_route as _long_route, random_route as _random_route
from mjdrive.rules.route import short_route as _short_route
from mjdrive.sim.sensors import CameraConfig, RenderQuality
from mjdrive.sim.town import RoadNetwork, get_town
from mjdrive.sim.world import world_xml
from mjdrive.utils.errors import OptionError, UnknownNameError, UsageError

_check_installed()  # a shadowing folder named mjdrive would fail later, blaming EGL

DOMAIN = "town01"
DOMAINS = (DOMAIN, "town02")
# "paper": every infraction ends the episode; "leaderboard": CARLA's rules (see route_following)
PROTOCOL_NAMES = ("paper", "leaderboard")
MODES = ("evaluation", "training")
SPLITS = ("train", "eval")
COMPLETION_RESTARTS = ("random", "start")
TRAIN_SEED_RANGE = (0, EVAL_SEED_START)


def check_share(share) -> float:
    """`route_start_share`, a share of training episodes: a number in [0, 1]."""
    if isinstance(share, bool) or not isinstance(share, (int, float, np.integer, np.floating)) or not 0 <= share <= 1:
        raise UsageError(f"route_start_share must be a share of training episodes from 0 to 1, got {share!r}")
    return float(share)


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """The options every task takes (`load(name, **fields)` or `load(name, config=TaskConfig(...))`)."""

    cameras: bool | CameraConfig = True
    """Render the three frontal cameras (True, or a CameraConfig); False: state only (~10x faster)."""
    camera_size: tuple[int, int] | None = None
    """(width, height) of each camera image; None: the CameraConfig's (256x144)."""
    mode: str = "evaluation"
    """evaluation: every episode from the route start; training: restart at the last infraction
    (90%) or at a random dense point (10%)."""
    restart_back_off: float = 0.0
    """training mode: a restart at the last infraction starts this many metres of route before it (0: at
    it, the paper)."""
    restart_after_completion: str = "random"
    """training mode: where the episode after one that completed the route starts: random (a random dense
    point, as any non-restart) or start (the route start)."""
    route_start_share: float = 0.0
    """training mode: this share of the episodes starts at the route start, whatever ended the one before
    (0: the paper's restarts alone). On a route drawn per episode (random_route), a newly drawn route."""
    protocol: str = "paper"
    """paper: every infraction ends the episode; leaderboard: CARLA's rules, only route deviation,
    blocking, timeout and divergence end it."""
    brake: bool | None = None
    """A third action, brake in [0, 1]; None: on when the town has traffic or traffic lights (stopping
    for a red light or a queue by coasting takes a block), off in the paper's empty town."""
    infraction_config: InfractionConfig = InfractionConfig()
    """Thresholds of the infraction monitor (lane invasion, blocking, timeout...)."""
    quality: RenderQuality = RenderQuality()
    """Rendering quality (shadows, MSAA); the default is the fast one."""
    split: str = "train"
    """random_route only: train draws routes from seeds below 1,000,000; eval cycles through the
    20 held-out seeds."""
    route_seed: int | None = None
    """random_route only: always drive the route of this seed."""
    full_model: bool = False
    """Step the model with the town's visual meshes, for tools that draw physics.model directly
    (dm_control.viewer); each physics step then costs more. physics.render shows the town either way."""
    traffic: int = 0
    """Other vehicles driving the town with IDM car-following (0: the paper's empty town). They
    are seen by the cameras, and touching one is the infraction collision_vehicle."""
    lights: bool | None = None
    """Traffic lights at junctions of three or four roads (running a red is the infraction
    red_light); None: on when there is traffic."""
    lighting: str = "default"
    """The look: default (the current one), noon, dusk, overcast, or random (drawn per episode
    from the task's seed)."""
    privileged: bool = False
    """Add the observation `privileged`: the car's signed lateral offset from the route (m, left
    positive), its heading error against the route (rad) and the distance along the route to the next
    junction (m; 0 inside one, to the route's end when none is left). For privileged critics and
    datasets, not for policies (the paper's agent does not see it)."""

    def __post_init__(self):
        for name, allowed in (("mode", MODES), ("protocol", PROTOCOL_NAMES), ("split", SPLITS),
                              ("restart_after_completion", COMPLETION_RESTARTS)):
            if getattr(self, name) not in allowed:
                raise UsageError(f"{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        if not (isinstance(self.restart_back_off, (int, float)) and np.isfinite(self.restart_back_off)
                and self.restart_back_off >= 0):
            raise UsageError(f"restart_back_off must be a finite number of metres >= 0, got {self.restart_back_off!r}")
        check_share(self.route_start_share)
        if not isinstance(self.traffic, (int, np.integer)) or isinstance(self.traffic, bool) or self.traffic < 0:
            raise UsageError(f"traffic must be a number of vehicles >= 0, got {self.traffic!r}")
        if self.brake is not None and not isinstance(self.brake, bool):
            raise UsageError(f"brake must be True, False or None (on with traffic or lights), got {self.brake!r}")
        if self.lights is not None and not isinstance(self.lights, bool):
            raise UsageError(f"lights must be True, False or None (on with traffic), got {self.lights!r}")
        from mjdrive.sim.lighting import LIGHTINGS

        if self.lighting not in LIGHTINGS:
            raise UsageError(f"lighting must be one of {', '.join(LIGHTINGS)}, got {self.lighting!r}")
        if self.camera_size is not None:
            if len(self.camera_size) != 2:
                raise UsageError(f"camera_size must be (width, height), got {self.camera_size!r}")
            object.__setattr__(self, "camera_size", (int(self.camera_size[0]), int(self.camera_size[1])))

    @classmethod
    def make(cls, config: "TaskConfig | None" = None, **options) -> "TaskConfig":
        """`config` with `options` replaced; an unknown option is named with the valid ones."""
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(options) - fields)
        if unknown:
            raise OptionError(f"unknown task option(s) {', '.join(unknown)}; TaskConfig's options: "
                            f"{', '.join(sorted(fields))}")
        return dataclasses.replace(config or cls(), **options)

    @property
    def signals(self) -> bool:
        """Whether the town has traffic lights (`lights`, or traffic when it is None)."""
        return self.traffic > 0 if self.lights is None else bool(self.lights)

    @property
    def has_brake(self) -> bool:
        """Whether the task has the brake action (`brake`, or traffic or lights when it is None)."""
        return (self.traffic > 0 or self.signals) if self.brake is None else self.brake

    def camera_config(self) -> CameraConfig | None:
        if self.cameras is False or self.cameras is None:
            return None
        config = self.cameras if isinstance(self.cameras, CameraConfig) else CameraConfig()
        if self.camera_size is not None:
            config = dataclasses.replace(config, width=self.camera_size[0], height=self.camera_size[1])
        return config


@functools.lru_cache(maxsize=4)
def road_network(town: str = DOMAIN) -> RoadNetwork:
    """The RoadNetwork of a town, built once per process."""
    return RoadNetwork(get_town(town))



def check_seed(seed):
    """A task's seed: a whole number in [0, 2**32) or None (numpy's RandomState range); a
    numpy RandomState is taken as it is, as dm_control's `random=` does."""
    if seed is None or isinstance(seed, np.random.RandomState):
        return seed
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**32:
        raise UsageError(f"seed must be a whole number from 0 to 2**32 - 1, or None (a fresh random state), "
                         f"got {seed!r}")
    return int(seed)


def make_task_environment(route_or_fn, seed=None, config: TaskConfig = TaskConfig(), town: str = DOMAIN,
                          name: str | None = None):
    """A RouteEnvironment following one route, or a route drawn per episode by route_fn(random_state);
    `name` (the task's registered name) is recorded in its snapshots."""
    from mjdrive.tasks.route_following import PROTOCOLS, RouteTask, make_environment

    from mjdrive.sim.traffic import Traffic

    seed = check_seed(seed)

    cam = config.camera_config()
    net = road_network(town)
    # the tasks step a model without the town's visual meshes; cameras draw the full one
    geometry = cam or CameraConfig()  # the XML depends on camera geometry, not on image size
    extras = (config.traffic, config.signals)
    render_xml = world_xml(net.spec, geometry, config.quality, town, True, *extras)
    traffic = Traffic(net, config.traffic, config.signals) if config.traffic or config.signals else None
    kwargs = dict(cameras=cam, mode=config.mode, restart_back_off=config.restart_back_off,
                  restart_after_completion=config.restart_after_completion, brake=config.has_brake,
                  route_start_share=config.route_start_share,
                  infraction_config=config.infraction_config,
                  random=seed, end_on=PROTOCOLS[config.protocol], render_xml=render_xml,
                  full_model=config.full_model, traffic=traffic,
                  lighting=config.lighting, name=name, town=town,
                  privileged=config.privileged)
    if callable(route_or_fn):
        task = RouteTask(net, route_fn=route_or_fn, **kwargs)
    else:
        task = RouteTask(net, route=route_or_fn, **kwargs)
    return make_environment(world_xml(net.spec, geometry, config.quality, town, config.full_model, *extras), task)


SUITE = containers.TaggedTasks()


@SUITE.add("paper")
def short_route(seed=None, config: TaskConfig | None = None, town: str = DOMAIN, **options):
    """The paper's short route: the first 100 m of the long route, one right turn, 80 dense points."""
    return _short_route_env(seed, TaskConfig.make(config, **options), town, "short_route")


def _short_route_env(seed, config: TaskConfig, town: str, name: str):
    return make_task_environment(_short_route(road_network(town)), seed, config, town, name)


@SUITE.add("paper")
def long_route(seed=None, config: TaskConfig | None = None, town: str = DOMAIN, **options):
    """The paper's long route: 2.5 km, four turns (left, left, right, right), 760 dense points."""
    return _long_route_env(seed, TaskConfig.make(config, **options), town, "long_route")


def _long_route_env(seed, config: TaskConfig, town: str, name: str):
    return make_task_environment(_long_route(road_network(town)), seed, config, town, name)


@SUITE.add("generalisation")
def random_route(seed=None, config: TaskConfig | None = None, town: str = DOMAIN, **options):
    """A new random route (200-800 m, at least one turn) each episode: training seeds are drawn
    from [0, 1e6) with the task's random state, `split="eval"` cycles through the 20 held-out
    EVAL_SEEDS; `route_seed` fixes one route."""
    return _random_route_env(seed, TaskConfig.make(config, **options), town, "random_route")


def _random_route_env(seed, config: TaskConfig, town: str, name: str):
    net = road_network(town)
    counter = iter(range(10**9))

    def route_fn(random_state):
        if config.route_seed is not None:
            route = config.route_seed
        elif config.split == "train":
            route = int(random_state.randint(*TRAIN_SEED_RANGE))
        else:
            route = EVAL_SEEDS[next(counter) % len(EVAL_SEEDS)]
        return _random_route(net, route)

    return make_task_environment(route_fn, seed, config, town, name)


# The traffic tasks: the same routes in a town with 20 other vehicles and traffic lights (CARLA's
# "regular" Town01 traffic). The third action, brake, is on: stopping for a red light or a queue
# by coasting would take a block. The agent-blocked limit is 60 s, longer than a red phase (up
# to 47 s at a four-way junction), so waiting at a light is not being blocked.
TRAFFIC_DEFAULTS = dict(traffic=20, lights=True, brake=True, infraction_config=InfractionConfig(blocked_time=60.0))


def _traffic_config(config: TaskConfig | None, options: dict) -> TaskConfig:
    """TRAFFIC_DEFAULTS, under a given config's own settings: a field the config leaves at
    TaskConfig's default takes the traffic tasks' default (so config=TaskConfig(split="eval")
    still has traffic), and keyword options override both."""
    if config is None:
        base = TaskConfig(**TRAFFIC_DEFAULTS)
    else:
        plain = TaskConfig()
        base = dataclasses.replace(config, **{k: v for k, v in TRAFFIC_DEFAULTS.items()
                                              if getattr(config, k) == getattr(plain, k)})
    return TaskConfig.make(base, **options)


@SUITE.add("traffic")
def short_route_traffic(seed=None, config: TaskConfig | None = None, town: str = DOMAIN, **options):
    """The short route with traffic (20 vehicles, traffic lights, brake on)."""
    return _short_route_env(seed, _traffic_config(config, options), town, "short_route_traffic")


@SUITE.add("traffic")
def long_route_traffic(seed=None, config: TaskConfig | None = None, town: str = DOMAIN, **options):
    """The long route with traffic (20 vehicles, traffic lights, brake on)."""
    return _long_route_env(seed, _traffic_config(config, options), town, "long_route_traffic")


@SUITE.add("traffic", "generalisation")
def random_route_traffic(seed=None, config: TaskConfig | None = None, town: str = DOMAIN, **options):
    """Random routes with traffic (20 vehicles, traffic lights, brake on)."""
    return _random_route_env(seed, _traffic_config(config, options), town, "random_route_traffic")


TASK_NAMES = tuple(SUITE)
# the paper's two routes are laid out in town01; random routes exist in every town
TASK_DOMAINS = {name: (DOMAINS if name.startswith("random_route") else (DOMAIN,)) for name in TASK_NAMES}
ALL_TASKS = tuple((domain, name) for domain in DOMAINS for name in TASK_NAMES if domain in TASK_DOMAINS[name])


def load(domain_or_task: str, task_name: str | None = None, *, seed=None, config: TaskConfig | None = None,
         task_kwargs: dict | None = None, **options):
    """A dm_env environment: `load(domain, task)` as dm_control's suite, or `load(task)`.

    seed: the task's random state (training starts, random route draws): a whole number in
    [0, 2**32) or None; config / options / task_kwargs: TaskConfig's fields (see its docstrings)."""
    if task_name is None:
        domain, name = DOMAIN, domain_or_task
    else:
        domain, name = domain_or_task, task_name
    if not isinstance(name, str):
        raise OptionError(f"task_name must be a task name, got {name!r} (the seed is a keyword: seed=...)")
    if domain not in DOMAINS:
        raise UnknownNameError(f"unknown domain {domain!r}; domains: {', '.join(DOMAINS)}")
    try:
        factory = SUITE[name]
    except KeyError:
        raise UnknownNameError(f"unknown task {name!r}; valid tasks: {', '.join(TASK_NAMES)}") from None
    if domain not in TASK_DOMAINS[name]:
        raise UnknownNameError(f"task {name!r} is laid out in {', '.join(TASK_DOMAINS[name])} only, not in "
                               f"{domain!r}; tasks of {domain}: "
                               f"{', '.join(t for d, t in ALL_TASKS if d == domain)}")
    check_seed(seed)
    return factory(seed=seed, config=config, town=domain, **{**(task_kwargs or {}), **options})


def __getattr__(name):
    # the dm_control classes, imported on first use so that `import mjdrive` stays light
    if name in ("EVALUATION", "TRAINING", "RouteEnvironment", "RouteTask", "PROTOCOLS"):
        from mjdrive.tasks import route_following

        return getattr(route_following, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["ALL_TASKS", "DOMAIN", "DOMAINS", "SUITE", "TASK_NAMES", "TaskConfig", "load", "long_route",
           "long_route_traffic", "random_route", "random_route_traffic", "road_network", "short_route",
           "short_route_traffic"]

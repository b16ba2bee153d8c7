"""dm_control tasks of mjdrive: one registry, `load(name, seed=...)`.

    import mjdrive.tasks
    env = mjdrive.tasks.load("short_route", seed=0)          # dm_env API
    env = mjdrive.tasks.load("long_route", cameras=False)     # state only, much faster
    env = mjdrive.tasks.load("random_route", split="eval")   # held-out random routes
"""

from __future__ import annotations

import functools

import mjdrive  # noqa: F401  (chooses the GL backend before dm_control is imported)
from mjdrive.infractions import InfractionConfig
from mjdrive.route import EVAL_SEEDS, EVAL_SEED_START, long_route, random_route, short_route
from mjdrive.sensors import CameraConfig
from mjdrive.town import RoadNetwork, get_town
from mjdrive.world import _cached_xml
from mjdrive.sensors import RenderQuality
from mjdrive.tasks.route_following import (END_ON_ANY, END_ON_LEADERBOARD, EVALUATION, TRAINING, RouteEnvironment,
                                          RouteTask, make_environment)

TOWN = "town01"
# "paper": every infraction ends the episode; "leaderboard": CARLA's rules (see route_following)
PROTOCOLS = {"paper": END_ON_ANY, "leaderboard": END_ON_LEADERBOARD}


@functools.lru_cache(maxsize=4)
def _network(town: str) -> RoadNetwork:
    return RoadNetwork(get_town(town))


def _camera_config(cameras, camera_size) -> CameraConfig | None:
    if cameras is False or cameras is None:
        return None
    config = cameras if isinstance(cameras, CameraConfig) else CameraConfig()
    if camera_size is not None:
        w, h = camera_size
        config = CameraConfig(**{**config.to_dict(), "width": int(w), "height": int(h),
                                 "yaws_deg": config.yaws_deg, "mount": config.mount})
    return config


def _make(route_or_fn, seed=None, cameras=True, camera_size=None, mode=EVALUATION, brake=False,
          infraction_config: InfractionConfig = InfractionConfig(), quality: RenderQuality = RenderQuality(),
          town: str = TOWN, protocol: str = "paper"):
    cam = _camera_config(cameras, camera_size)
    net = _network(town)
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {sorted(PROTOCOLS)}, got {protocol!r}")
    # the tasks step a model without the town's visual meshes; cameras draw the full one
    geometry = cam or CameraConfig()  # the XML depends on camera geometry, not on image size
    render_xml = _cached_xml(net.spec, geometry, quality, town, True)
    kwargs = dict(cameras=cam, mode=mode, brake=brake, infraction_config=infraction_config, random=seed,
                  end_on=PROTOCOLS[protocol], render_xml=render_xml)
    if callable(route_or_fn):
        task = RouteTask(net, route_fn=route_or_fn, **kwargs)
    else:
        task = RouteTask(net, route=route_or_fn, **kwargs)
    return make_environment(_cached_xml(net.spec, geometry, quality, town, False), task)


def _short(**kwargs):
    return _make(short_route(_network(kwargs.get("town", TOWN))), **kwargs)


def _long(**kwargs):
    return _make(long_route(_network(kwargs.get("town", TOWN))), **kwargs)


TRAIN_SEED_RANGE = (0, EVAL_SEED_START)


def _random(split: str = "train", route_seed: int | None = None, **kwargs):
    """A new random route each episode: training seeds are drawn from [0, 1e6), evaluation
    uses the held-out EVAL_SEEDS in turn. `route_seed` fixes one route."""
    if split not in ("train", "eval"):
        raise ValueError(f"split must be 'train' or 'eval', got {split!r}")
    net = _network(kwargs.get("town", TOWN))
    counter = iter(range(10**9))

    def route_fn(random_state):
        if route_seed is not None:
            seed = route_seed
        elif split == "train":
            seed = int(random_state.randint(*TRAIN_SEED_RANGE))
        else:
            seed = EVAL_SEEDS[next(counter) % len(EVAL_SEEDS)]
        return random_route(net, seed)

    return _make(route_fn, **kwargs)


_REGISTRY = {"short_route": _short, "long_route": _long, "random_route": _random}
ALL_TASKS = tuple(_REGISTRY)


def load(name: str, seed=None, **kwargs):
    """A dm_env environment for task `name`. kwargs: cameras (bool or CameraConfig),
    camera_size (w, h), mode ('evaluation' | 'training'), protocol ('paper': every infraction ends
    the episode | 'leaderboard': CARLA's, only deviation/blocked/timeout end it), brake,
    infraction_config, quality;
    random_route also takes split ('train' | 'eval') and route_seed."""
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown task {name!r}; valid tasks: {', '.join(ALL_TASKS)}") from None
    return factory(seed=seed, **kwargs)


__all__ = ["ALL_TASKS", "EVALUATION", "TRAINING", "RouteEnvironment", "RouteTask", "load"]

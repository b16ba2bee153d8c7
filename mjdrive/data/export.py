"""`mjdrive export --minari NAME [--dataset PATH]`: our demonstrations as a Minari dataset.

Users of the Farama stack then open them with `minari.load_dataset(NAME)` (datasets live under
MINARI_DATASETS_PATH, default ~/.minari/datasets). State only: observations are the paper's 9
measurements as a Dict(speed (1,), target (2,), command (6,)) of float32, actions [steer,
throttle] (the expert's clean labels, as BC trains on), rewards the dense points crossed.

Minari episodes hold one observation more than actions (the one after the last step); a
recording keeps only observations an action was taken in, so the last observation is repeated
there. The last step of each episode is a termination (the route completed or an infraction
ended it). Camera images are not exported: Minari would keep them as a second, uncompressed or
JPEG copy next to our own file; train image agents from the mjdrive file.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from mjdrive.data.dataset import DemoDataset
from mjdrive.utils.errors import UsageError

GYM_IDS = {"short_route": "mjdrive/ShortRoute-v0", "long_route": "mjdrive/LongRoute-v0",
           "random_route": "mjdrive/RandomRoute-v0"}
NAME = re.compile(r"^([A-Za-z0-9_\-]+/)?[A-Za-z0-9_\-]+-v\d+$")


def export_minari(dataset, name: str) -> dict:
    """Write Minari dataset `name` ("[namespace/]name-vN") from an mjdrive dataset file."""
    try:
        import minari
        from minari.data_collector.episode_buffer import EpisodeBuffer
    except ImportError:
        raise UsageError("Minari is not installed: pip install 'mjdrive[minari]' (or pip install minari)") from None
    import gymnasium

    if not NAME.match(name):
        raise UsageError(f"Minari dataset name {name!r} must look like 'mjdrive/short_route-v0' "
                         f"([namespace/]name-vN, letters, digits, _ and -)")
    if name in minari.list_local_datasets():
        raise UsageError(f"a Minari dataset {name!r} exists already; delete it with `minari delete {name}` "
                         f"or pick another version (-v1)")
    ds = DemoDataset(dataset)
    keys = ("speed", "target", "command")
    space = gymnasium.spaces.Dict({
        "speed": gymnasium.spaces.Box(-np.inf, np.inf, (1,), np.float32),
        "target": gymnasium.spaces.Box(-np.inf, np.inf, (2,), np.float32),
        "command": gymnasium.spaces.Box(0.0, 1.0, (6,), np.float32)})
    action_space = gymnasium.spaces.Box(np.array([-1.0, 0.0], np.float32), np.array([1.0, 1.0], np.float32))
    buffers = []
    seeds = ds.f["episodes/seed"][:]
    rewards_all = ds.f["rewards"][:]
    small = {k: ds.f[f"observations/{k}"][:] for k in keys}
    actions_all = ds.f["actions"][:]
    for e in range(ds.n_episodes):
        lo, n = int(ds.episode_start[e]), int(ds.episode_length[e])
        hi = lo + n
        obs = {k: np.concatenate([small[k][lo:hi], small[k][hi - 1:hi]]).astype(np.float32) for k in keys}
        terminations = [False] * (n - 1) + [True]
        buffers.append(EpisodeBuffer(id=e, seed=int(seeds[e]), observations=obs,
                                     actions=actions_all[lo:hi].astype(np.float32),
                                     rewards=rewards_all[lo:hi].astype(float).tolist(),
                                     terminations=terminations, truncations=[False] * n, infos={}))
    env_spec = gymnasium.spec(GYM_IDS[ds.task]) if ds.task in GYM_IDS else None
    out = minari.create_dataset_from_buffers(
        name, buffers, env=env_spec, observation_space=space, action_space=action_space,
        algorithm_name="mjdrive privileged PID expert", author="mjdrive",
        code_permalink="https://pypi.org/project/mjdrive/",
        description=f"mjdrive {ds.task} expert demonstrations, state only (speed, target, command), "
                    f"exported from {Path(dataset).name} ({ds.fingerprint})")
    ds.close()
    return {"name": name, "episodes": int(out.total_episodes), "steps": int(out.total_steps)}

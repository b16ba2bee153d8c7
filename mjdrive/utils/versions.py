"""The versions a result depends on. Scores are comparable only on one simulator (CARLA's
leaderboard fixes the CARLA version), so results.json, checkpoints and datasets each record the
simulator's and the learners' library versions beside mjdrive's own."""

from __future__ import annotations

import functools

# key as recorded -> distribution whose installed version it records
VERSIONED = {"mujoco_version": "mujoco", "dm_control_version": "dm-control", "torch_version": "torch"}


def package_versions() -> dict:
    """The installed versions of the simulator's and the agents' libraries, from their
    distributions' metadata (nothing is imported: mjdrive stays free of torch); None when one
    is not installed."""
    return dict(_installed_versions())


@functools.cache  # read once a process: every checkpoint save records them
def _installed_versions() -> tuple:
    from importlib import metadata

    out = []
    for key, dist in VERSIONED.items():
        try:
            out.append((key, metadata.version(dist)))
        except metadata.PackageNotFoundError:
            out.append((key, None))
    return tuple(out)

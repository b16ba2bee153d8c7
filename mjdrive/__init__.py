"""mjdrive: a MuJoCo driving benchmark for imitation learning on urban routes."""

from mjdrive.sim.gl import choose_backend as _choose_backend

# The renderer backend must be chosen before anything imports MuJoCo rendering or dm_control.
_choose_backend()

__version__ = "0.1.0"

from mjdrive.sim.town import TOWNS, RoadNetwork, TownSpec, get_town  # noqa: E402

__all__ = ["TOWNS", "RoadNetwork", "TownSpec", "get_town", "__version__"]

from mjdrive.gym import register_envs as _register_envs  # noqa: E402

_register_envs()

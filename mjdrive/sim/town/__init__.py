"""Procedural towns: TownSpec -> RoadNetwork (pure geometry) -> MJCF world."""

from mjdrive.sim.town.network import Block, Lane, RoadNetwork
from mjdrive.sim.town.spec import TOWNS, TownSpec, get_town

__all__ = ["Block", "Lane", "RoadNetwork", "TOWNS", "TownSpec", "get_town"]

"""Procedural towns: TownSpec -> RoadNetwork (pure geometry) -> MJCF world."""

from mjdrive.town.network import Block, Lane, RoadNetwork
from mjdrive.town.spec import TOWNS, TownSpec, get_town

__all__ = ["Block", "Lane", "RoadNetwork", "TOWNS", "TownSpec", "get_town"]

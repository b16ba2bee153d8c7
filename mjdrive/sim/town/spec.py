"""Town specifications: the few numbers from which a whole town is generated."""

from __future__ import annotations

import dataclasses
from mjdrive.utils.errors import UnknownNameError, UsageError


@dataclasses.dataclass(frozen=True)
class TownSpec:
    """Parameters of a procedurally generated grid town.

    The same spec always yields the same RoadNetwork and byte-identical MJCF.
    """

    seed: int = 0
    """Seed for everything random in the town (building footprints, heights, colours)."""
    grid: tuple[int, int] = (4, 5)
    """Number of intersections along x (east) and y (north)."""
    block_length: float = 400.0
    """Distance between neighbouring intersection centres, metres."""
    lanes_per_direction: int = 1
    """Driving lanes in each direction of every road (1 = two-way road like CARLA Town01)."""
    lane_width: float = 3.5
    """Width of one lane, metres."""
    sidewalk_width: float = 3.0
    """Width of the raised sidewalk between the curb and the building line, metres."""
    curb_height: float = 0.15
    """Height of the sidewalk above the road, metres."""
    corner_radius: float = 6.0
    """How far a junction's paved square extends beyond the road edge, metres (sets turn radii)."""
    building_density: float = 0.8
    """Probability that a building slot along a block edge holds a building."""

    def __post_init__(self):
        if self.grid[0] < 2 or self.grid[1] < 2:
            raise UsageError(f"TownSpec.grid must be at least (2, 2), got {self.grid}")
        if self.lanes_per_direction < 1:
            raise UsageError("TownSpec.lanes_per_direction must be >= 1")
        if self.block_length < 4 * (self.road_half_width + self.corner_radius):
            raise UsageError(
                f"TownSpec.block_length={self.block_length} is too short for the road width; "
                f"use at least {4 * (self.road_half_width + self.corner_radius):.1f} m"
            )
        if not 0.0 <= self.building_density <= 1.0:
            raise UsageError("TownSpec.building_density must be in [0, 1]")

    @property
    def road_half_width(self) -> float:
        return self.lanes_per_direction * self.lane_width

    @property
    def junction_half_size(self) -> float:
        return self.road_half_width + self.corner_radius

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "TownSpec":
        data = dict(data)
        data["grid"] = tuple(data["grid"])
        return cls(**data)


TOWNS: dict[str, TownSpec] = {
    # Large enough for the paper's long route: 2.5 km with four turns and few junctions crossed.
    "town01": TownSpec(seed=1, grid=(4, 5), block_length=400.0),
    # The held-out town (CARLA's Town02 to our Town01): a different, smaller layout of the same
    # kind, ~195 x 195 m like CARLA's Town02 (~200 x 200 m), short blocks (65 m between
    # intersection centres, 46 m of road between junctions) and denser buildings, from its own
    # seed. All 20 held-out random routes (EVAL_SEEDS) fit: 210-430 m, two to six turns.
    "town02": TownSpec(seed=2, grid=(4, 4), block_length=65.0, building_density=0.9),
}


def get_town(name: str) -> TownSpec:
    try:
        return TOWNS[name]
    except KeyError:
        raise UnknownNameError(f"unknown town {name!r}; known towns: {sorted(TOWNS)}") from None

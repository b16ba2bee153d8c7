import mjdrive  # noqa: F401  (chooses the GL backend before anything imports mujoco rendering)
import pytest

from mjdrive.town import RoadNetwork, get_town


@pytest.fixture(scope="session")
def town01():
    return RoadNetwork(get_town("town01"))

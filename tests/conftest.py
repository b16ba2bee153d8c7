import mjdrive  # noqa: F401  (chooses the GL backend before anything imports mujoco rendering)
import pytest

from mjdrive.sim.town import RoadNetwork, get_town


@pytest.fixture(scope="session")
def town01():
    return RoadNetwork(get_town("town01"))


@pytest.fixture(scope="module")
def local_ray():
    """Ray on this machine for one test module (the Ray tests skip where Ray is not installed)."""
    import os

    import ray

    # a loaded machine can take longer than Ray's default to start its agents
    os.environ.setdefault("RAY_agent_register_timeout_ms", "120000")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()

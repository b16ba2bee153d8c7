import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mjdrive  # noqa: F401
from mjdrive.gym import IDS


@pytest.mark.parametrize("env_id", list(IDS))
def test_check_env_passes(env_id):
    env = gymnasium.make(env_id, camera_size=(64, 36), render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    env.close()


def test_dict_observations_and_render():
    env = gymnasium.make("mjdrive/ShortRoute-v0", camera_size=(64, 36), render_mode="rgb_array")
    obs, info = env.reset(seed=0)
    assert isinstance(env.observation_space, gymnasium.spaces.Dict)
    assert obs["cameras"].shape == (3, 36, 64, 3) and obs["cameras"].dtype == np.uint8
    frame = env.render()
    assert frame.ndim == 3 and frame.std() > 10
    terminated = truncated = False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(np.array([0.0, 0.6], dtype=np.float32))
    assert terminated and info["infractions"]


def test_route_timeout_is_truncated_not_terminated():
    from mjdrive.rules.infractions import InfractionConfig

    env = gymnasium.make("mjdrive/ShortRoute-v0", cameras=False,
                         infraction_config=InfractionConfig(timeout_per_metre=0.0, timeout_offset=1.0))
    env.reset(seed=0)
    terminated = truncated = False
    while not (terminated or truncated):
        _, _, terminated, truncated, info = env.step(np.array([0.0, 0.3], dtype=np.float32))
    assert truncated and not terminated and info["status"] == "failed: route_timeout"

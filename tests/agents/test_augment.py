"""--augment-shift: each image of a minibatch shifted by its own offset within the pad, its edge repeated;
the rollouts and the evaluation untouched; refused where it cannot apply."""

import numpy as np
import pytest

from mjdrive.agents.augment import shift_images
from mjdrive.agents.gail import GAILConfig
from mjdrive.agents.learner import augmented, train
from mjdrive.agents.ppo import PPOConfig
from mjdrive.utils.errors import UsageError


def _frames(b=16, views=3, h=12, w=20):
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, size=(b, views, h, w, 3), dtype=np.uint8)


def test_each_image_is_a_window_of_its_edge_padded_self_at_its_own_offset():
    frames, pad = _frames(), 3
    out = shift_images(frames, pad, np.random.default_rng(1))
    assert out.shape == frames.shape and out.dtype == np.uint8
    padded = np.pad(frames, ((0, 0), (0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    offsets = set()
    for i in range(frames.shape[0]):
        for v in range(frames.shape[1]):
            found = [(dy, dx) for dy in range(2 * pad + 1) for dx in range(2 * pad + 1)
                     if np.array_equal(out[i, v], padded[i, v, dy:dy + 12, dx:dx + 20])]
            assert len(found) == 1, (i, v)  # random pixels: exactly one window matches
            offsets.add(found[0])
    assert len(offsets) > 10  # 48 images, 49 possible offsets: not one shift for all
    again = shift_images(frames, pad, np.random.default_rng(1))
    assert np.array_equal(out, again)  # the seed decides
    assert shift_images(frames, 0, np.random.default_rng(1)) is frames


def test_only_the_images_of_a_minibatch_are_shifted_and_only_when_asked():
    obs = {"cameras": _frames(4, h=54, w=96), "speed": np.ones((4, 1), np.float32)}
    on = PPOConfig(preset="fast", augment_shift=4).resolved()
    shifted = augmented(obs, on, np.random.default_rng(0))
    assert shifted["speed"] is obs["speed"] and not np.array_equal(shifted["cameras"], obs["cameras"])
    assert augmented(obs, PPOConfig(preset="fast").resolved(), np.random.default_rng(0)) is obs


def test_bad_shifts_are_refused_naming_the_fix():
    with pytest.raises(UsageError, match="augment_shift must be >= 0"):
        PPOConfig(preset="fast", augment_shift=-1).resolved()
    with pytest.raises(UsageError, match="--preset state has none"):
        PPOConfig(preset="state", augment_shift=4).resolved()
    with pytest.raises(UsageError, match="at most 13"):
        PPOConfig(preset="fast", augment_shift=14).resolved()


def test_a_gail_run_with_shifted_images_trains_and_its_checkpoint_records_the_shift(tmp_path):
    import torch

    from mjdrive.data.dataset import record

    demos = tmp_path / "d.h5"
    record("short_route", 1, demos, cameras=False, progress=False)
    config = GAILConfig(out=str(tmp_path / "run"), dataset=str(demos), preset="fast", critic_input="measurements",
                        actors=1, timesteps_per_update=100, minibatch_size=50, interactions=100, critic_batch=32,
                        critic_warmup_updates=0, critic_epochs=1, eval_every=0, augment_shift=4)
    assert train(config, progress=False)["interactions"] == 100
    ck = torch.load(tmp_path / "run" / "last.pt", weights_only=False)
    assert ck["config"]["augment_shift"] == 4
    with pytest.raises(UsageError, match="augment_shift"):  # a resume with another shift is refused by name
        train(GAILConfig(**{**config.__dict__, "interactions": 200, "augment_shift": 0}), progress=False)

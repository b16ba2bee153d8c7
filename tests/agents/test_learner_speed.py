"""What the learner-speed work changed, each part against the real thing: the privileged state
critic, --overlap, the thread rules and the critic's dropout."""

import dataclasses
import json
import sys

import numpy as np
import pytest
import torch

from mjdrive.agents.critic import Critic
from mjdrive.agents.gail import GAILConfig
from mjdrive.agents.learner import ExpertData, actor_specs, camera_dict, make_critic, train
from mjdrive.agents.networks import Dropout
from mjdrive.agents.ppo import PPOConfig
from mjdrive.agents.threads import available_cores, inference_threads, torch_threads, update_threads
from mjdrive.utils.errors import UsageError

TINY = dict(preset="state", actors=2, timesteps_per_update=200, minibatch_size=100, hidden=32, eval_stochastic=False)


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    from mjdrive.data.dataset import record

    path = tmp_path_factory.mktemp("demos") / "noisy.h5"
    record("short_route", 2, path, cameras=False, steer_noise=0.2, progress=False)
    return path


def _log(out) -> list[dict]:
    return [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]


# -- the privileged state critic ---------------------------------------------------------------------
def test_the_state_critic_reads_the_privileged_state_and_no_camera():
    config = GAILConfig(dataset="x.h5", preset="fast", critic_input="state").resolved()
    critic = make_critic(config, 54, 96)
    assert critic.net.encoder.conv is None and critic.keys == ("speed", "target", "command", "privileged")
    b = 4
    obs = {"cameras": np.zeros((b, 3, 54, 96, 3), np.uint8), "speed": np.ones((b, 1), np.float32),
           "target": np.ones((b, 2), np.float32), "command": np.eye(6, dtype=np.float32)[:b],
           "privileged": np.zeros((b, 3), np.float32)}
    d = critic.scores(obs, np.zeros((b, 2), np.float32))
    shifted = critic.scores({**obs, "privileged": obs["privileged"] + [1.5, 0.3, 20.0]}, np.zeros((b, 2), np.float32))
    assert d.shape == (b,) and not np.allclose(d, shifted)  # the privileged state moves D
    blank = critic.scores({**obs, "cameras": np.full_like(obs["cameras"], 255)}, np.zeros((b, 2), np.float32))
    assert np.array_equal(d, blank)  # the images do not
    with pytest.raises(UsageError, match="privileged"):
        critic.scores({k: v for k, v in obs.items() if k != "privileged"}, np.zeros((b, 2), np.float32))
    # the camera critic, the paper's, sees what the policy sees
    camera = make_critic(GAILConfig(dataset="x.h5", preset="fast").resolved(), 54, 96)
    assert camera.net.encoder.conv is not None and "privileged" not in camera.keys


def test_the_measurements_critic_reads_what_the_policy_measures_and_nothing_else():
    config = GAILConfig(dataset="x.h5", preset="fast", critic_input="measurements").resolved()
    critic = make_critic(config, 54, 96)
    assert critic.net.encoder.conv is None and critic.keys == ("speed", "target", "command")
    assert critic.net.hidden[0].in_features == 9 + 2  # the 9 measurements and the action
    b = 4
    obs = {"cameras": np.zeros((b, 3, 54, 96, 3), np.uint8), "speed": np.ones((b, 1), np.float32),
           "target": np.ones((b, 2), np.float32), "command": np.eye(6, dtype=np.float32)[:b]}
    act = np.zeros((b, 2), np.float32)
    d = critic.scores(obs, act)
    assert not np.allclose(d, critic.scores({**obs, "speed": obs["speed"] * 8}, act))  # the speed moves D
    ignored = {**obs, "cameras": np.full_like(obs["cameras"], 255), "privileged": np.full((b, 3), 5.0, np.float32)}
    assert np.array_equal(d, critic.scores(ignored, act))  # the images and the privileged state do not
    # its run needs neither the privileged state from its actors nor from its dataset
    assert not any("privileged" in s.task_kwargs for s in actor_specs(config)[0])
    with pytest.raises(UsageError, match="critic_input must be one of cameras, state, measurements"):
        GAILConfig(dataset="x.h5", critic_input="lidar").resolved()


def test_gail_with_a_camera_free_critic_reads_no_image_of_the_expert(demos, tmp_path):
    """The critic is the expert data's only reader in GAIL, so a camera policy's GAIL with the
    measurements critic trains from demonstrations recorded without cameras; BC-GAIL's BC term
    reads the expert's images and refuses them, naming what to record."""
    from mjdrive.agents.bcgail import BCGAILConfig
    from mjdrive.data.dataset import DemoDataset

    with pytest.raises(KeyError, match="no observations \\['cameras'\\]"):
        DemoDataset(demos).get([0], keys=("cameras",))
    base = dict(dataset=str(demos), preset="fast", critic_input="measurements", actors=1, timesteps_per_update=100,
                minibatch_size=100, interactions=100, critic_batch=32, critic_warmup_updates=0, critic_epochs=1,
                eval_every=0)
    result = train(GAILConfig(out=str(tmp_path / "gail"), **base), progress=False)
    assert result["interactions"] == 100 and (tmp_path / "gail" / "last.pt").exists()
    with pytest.raises(UsageError, match="stores no cameras, the policy reads 96x54"):
        train(BCGAILConfig(out=str(tmp_path / "bcgail"), **base), progress=False)


def test_only_the_training_actors_of_a_state_critic_run_produce_the_privileged_state():
    train_specs, eval_spec = actor_specs(GAILConfig(dataset="x.h5", critic_input="state", actors=2).resolved())
    assert all(s.task_kwargs["privileged"] for s in train_specs) and "privileged" not in eval_spec.task_kwargs
    train_specs, _ = actor_specs(GAILConfig(dataset="x.h5", actors=2).resolved())
    assert not any("privileged" in s.task_kwargs for s in train_specs)


def test_a_dataset_without_the_privileged_state_is_refused_for_the_state_critic(demos, tmp_path):
    import h5py

    old = tmp_path / "old.h5"
    old.write_bytes(demos.read_bytes())
    with h5py.File(old, "a") as f:  # as a file recorded before the privileged state came
        del f["observations/privileged"]
        f.attrs.pop("checksums", None)  # as an old recording: no content checks to fail on the removal
    assert "privileged" in ExpertData(demos, None, need_privileged=True).keys
    assert "privileged" not in ExpertData(demos, None).keys  # not read when not wanted
    with pytest.raises(UsageError, match="no privileged state.*record it again.*--critic-input cameras"):
        ExpertData(old, None, need_privileged=True)


def test_the_state_critic_learns_to_tell_the_expert_from_a_fresh_policy_on_held_out_samples(demos):
    """Real rollouts of an untrained policy from actors producing the privileged state, against the
    recorded expert: trained on one rollout, the critic ranks a second one below the expert."""
    from mjdrive.actors.local import Actors
    from mjdrive.agents.learner import critic_estimate, critic_update, make_policy
    from mjdrive.agents.rollout import collect

    config = GAILConfig(dataset=str(demos), preset="state", recipe="paper", actors=2, timesteps_per_update=1200,
                        critic_input="state", critic_warmup_updates=0, critic_epochs=10).resolved()
    torch.manual_seed(0)
    policy = make_policy(config, None, None)
    with Actors(actor_specs(config)[0]) as actors:
        obs = actors.reset()
        trained_on, obs = collect(actors, policy, obs, 600, torch.Generator().manual_seed(0))
        held_out, _ = collect(actors, policy, obs, 600, torch.Generator().manual_seed(1))
    assert "privileged" in trained_on.obs
    expert = ExpertData(demos, None, need_executed=True, need_privileged=True)
    critic, rng = make_critic(config, None, None), np.random.default_rng(0)
    before = critic_estimate(critic, held_out, expert, config, 0)
    for _ in range(8):
        critic_update(critic, trained_on, expert, config, rng, None, 10)
    after = critic_estimate(critic, held_out, expert, config, 0)
    assert after["critic_accuracy"] > 0.85 and after["w_estimate"] > 0.15 > before["w_estimate"]


# -- --overlap -----------------------------------------------------------------------------------------
def test_overlap_collects_with_the_policy_of_an_update_before(tmp_path):
    """Update 1 sees the same rollout either way (the first policy's); from update 2 on, --overlap's
    rollout was collected beside update 1, with the weights from before it, and the run differs."""
    logs = {}
    for overlap in (False, True):
        out = tmp_path / str(overlap)
        train(PPOConfig(out=str(out), interactions=600, overlap=overlap, eval_every=0, **TINY), progress=False)
        logs[overlap] = _log(out)
    assert logs[False][0]["policy_loss"] == logs[True][0]["policy_loss"]
    assert logs[False][0]["train_episodes"] == logs[True][0]["train_episodes"]
    assert logs[False][1]["policy_loss"] != logs[True][1]["policy_loss"]
    assert all(e["collect_wait_s"] >= 0 for e in logs[True])


def test_an_overlap_run_resumed_continues_exactly(tmp_path, demos):
    """GAIL with --overlap (the rollout sampled in a thread beside the critic's steps) stopped after 2
    updates and resumed ends where an uninterrupted run does: last.pt holds where the rollout in
    flight started and the weights it drives."""
    base = dict(dataset=str(demos), overlap=True, critic_hidden=32, critic_batch=32, critic_warmup_updates=0,
                critic_epochs=2, eval_every=2, **TINY)
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    train(GAILConfig(out=str(straight), interactions=800, **base), progress=False)
    train(GAILConfig(out=str(resumed), interactions=400, **base), progress=False)
    train(GAILConfig(out=str(resumed), interactions=800, **base), progress=False)
    strip = lambda log: [{k: v for k, v in e.items() if not k.endswith("_s") and k not in ("wall_time",  # noqa: E731
                                                                                          "interactions_per_s")}
                         for e in log]
    assert strip(_log(straight)) == strip(_log(resumed))
    a, b = (torch.load(p / "last.pt", weights_only=False) for p in (straight, resumed))
    for k in a["policy"]:
        assert torch.equal(a["policy"][k], b["policy"][k]), k


# -- threads ----------------------------------------------------------------------------------------
def test_thread_rules_follow_the_cores_and_the_flags():
    cores = available_cores()
    config = PPOConfig()
    assert update_threads(config) == cores and inference_threads(config) == 1
    assert update_threads(dataclasses.replace(config, overlap=True, actors=2)) == cores  # measured best
    assert update_threads(dataclasses.replace(config, threads=3)) == 3
    assert inference_threads(dataclasses.replace(config, inference_threads=2)) == 2
    with pytest.raises(UsageError, match="threads must be >= 0"):
        PPOConfig(threads=-1).resolved()
    before = torch.get_num_threads()
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_actor_processes_start_with_one_thread_for_blas_and_openmp():
    import os

    from mjdrive.actors.local import Actors, ActorSpec

    names = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "LP_NUM_THREADS")
    before = {k: os.environ.get(k) for k in names}
    with Actors([ActorSpec("short_route", 0, dict(cameras=False))]) as actors:
        environ = open(f"/proc/{actors.pids[0]}/environ", "rb").read().decode().split("\0")
    for name in names:
        assert f"{name}=1" in environ, name
    assert {k: os.environ.get(k) for k in names} == before  # the learner's own are left as they were


# -- the critic's dropout -------------------------------------------------------------------------------
def test_dropout_keeps_one_minus_p_scaled_and_is_off_in_eval():
    torch.manual_seed(0)
    x = torch.ones(64, 32, 26, 47).to(memory_format=torch.channels_last)
    d = Dropout(0.5)
    y = d(x)
    kept = (y != 0).float().mean().item()
    assert kept == pytest.approx(0.5, abs=0.01) and set(torch.unique(y).tolist()) == {0.0, 2.0}
    assert y.is_contiguous(memory_format=torch.channels_last)
    assert torch.equal(d.eval()(x), x)
    assert not torch.equal(Dropout(0.5)(x), Dropout(0.5)(x))  # a fresh mask each pass


def test_critic_dropout_draws_from_the_global_generator_so_checkpoints_replay_it():
    critic = Critic(None, None, 16, 1e-3, (0.9, 0.99), 10.0, "softplus", dropout=0.5, ct_weight=2.0)
    obs = {"speed": np.ones((8, 1), np.float32), "target": np.ones((8, 2), np.float32),
           "command": np.eye(6, dtype=np.float32)[[0] * 8]}
    act = np.zeros((8, 2), np.float32)
    torch.manual_seed(5)
    first = critic.net.train().score_and_hidden(*critic._inputs(obs, act))[1]
    torch.manual_seed(5)
    again = critic.net.train().score_and_hidden(*critic._inputs(obs, act))[1]
    assert torch.equal(first, again)


@pytest.fixture(scope="module")
def camera_frames(tmp_path_factory):
    from mjdrive.data.dataset import record

    path = tmp_path_factory.mktemp("frames") / "fast.h5"
    record("short_route", 1, path, camera_size=(96, 54), steer_noise=0.2, progress=False)
    config = GAILConfig(dataset=str(path), preset="fast").resolved()
    return config, ExpertData(str(path), camera_dict(config), need_executed=True)


def test_a_bfloat16_camera_critic_runs_in_bfloat16_and_trains_as_the_float32_one(camera_frames):
    config, expert = camera_frames
    e_obs, e_act = expert.take(np.arange(0, 64), "executed")
    p_obs, p_act = expert.take(np.arange(expert.n - 64, expert.n), "executed")
    critics, losses = {}, {}
    for precision in ("float32", "bfloat16"):
        torch.manual_seed(0)
        critic = critics[precision] = make_critic(dataclasses.replace(config, critic_precision=precision), 54, 96)
        losses[precision] = [critic.update(p_obs, p_act, e_obs, e_act)["critic_loss"] for _ in range(3)]
    half = critics["bfloat16"]
    with half._autocast():
        d = half.net.score(*half._inputs(e_obs, e_act))
    assert d.dtype == torch.bfloat16  # the passes run in bfloat16, not float32 under another name
    assert all(p.dtype == torch.float32 for p in half.net.parameters())  # Adam keeps float32 weights
    np.testing.assert_allclose(losses["bfloat16"], losses["float32"], rtol=0.02)
    d32, d16 = critics["float32"].scores(p_obs, p_act), half.scores(p_obs, p_act)
    assert d16.dtype == np.float32
    assert np.abs(d16 - d32).max() < 0.1 * np.abs(d32).mean() + 1e-3
    assert not np.array_equal(d16, d32)


def test_an_unknown_critic_precision_is_refused_with_the_choices():
    with pytest.raises(UsageError, match="critic_precision must be one of float32, bfloat16"):
        GAILConfig(dataset="x.h5", critic_precision="float16").resolved()

"""The learners' parts against closed forms and hand-computed values."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from mjdrive.agents.bcgail import BCGAILConfig
from mjdrive.agents.gail import GAILConfig
from mjdrive.agents.critic import Critic, gradient_penalty
from mjdrive.agents.ppo import PPOConfig, ppo_loss
from mjdrive.utils.errors import UsageError
from mjdrive.agents.rollout import ReturnNormaliser, gae


def _linear_critic(w_img, w_meas, w_act):
    def score(images, measurements, actions):
        return (images.flatten(1) @ w_img.flatten()) + measurements @ w_meas + actions @ w_act
    return score


def _inputs(b, gen):
    return (torch.rand(b, 9, 6, 8, generator=gen), torch.rand(b, 9, generator=gen), torch.rand(b, 2, generator=gen))


def test_gradient_penalty_of_a_linear_critic_is_its_closed_form():
    gen = torch.Generator().manual_seed(0)
    w_img, w_meas, w_act = torch.randn(9, 6, 8, generator=gen) * 0.05, torch.randn(9, generator=gen), torch.randn(2, generator=gen)
    expert, policy = _inputs(16, gen), _inputs(16, gen)
    gp = gradient_penalty(_linear_critic(w_img, w_meas, w_act), expert, policy)
    # the gradient of a linear critic is its weights, wherever the interpolate lies
    norm = math.sqrt(w_img.pow(2).sum() + w_meas.pow(2).sum() + w_act.pow(2).sum())
    assert gp.item() == pytest.approx((norm - 1) ** 2, rel=1e-5)


def test_gradient_penalty_depends_on_every_input_part():
    gen = torch.Generator().manual_seed(1)
    expert, policy = _inputs(8, gen), _inputs(8, gen)
    w_meas, w_act = torch.full((9,), 0.5), torch.tensor([0.3, -0.2])
    gp = gradient_penalty(_linear_critic(torch.zeros(9, 6, 8), w_meas, w_act), expert, policy)
    norm = math.sqrt(w_meas.pow(2).sum() + w_act.pow(2).sum())
    assert gp.item() == pytest.approx((norm - 1) ** 2, rel=1e-5)  # images carry no gradient: still the rest
    only_action = gradient_penalty(_linear_critic(torch.zeros(9, 6, 8), torch.zeros(9), torch.tensor([3.0, 4.0])),
                                   expert, policy)
    assert only_action.item() == pytest.approx(16.0, rel=1e-5)  # ||(3, 4)|| = 5


def test_gae_by_hand_with_a_terminal_and_a_truncated_end():
    gamma, lam = 0.9, 0.8
    # one actor, 4 steps: the episode is terminated at t=1, truncated at t=3 (its V(final) = 2)
    rewards = np.array([[1.0], [2.0], [0.5], [1.0]], dtype=np.float32)
    values = np.array([[0.5], [1.0], [0.2], [0.4]], dtype=np.float32)
    dones = np.array([[False], [True], [False], [True]])
    trunc = np.array([[0.0], [0.0], [0.0], [2.0]], dtype=np.float32)
    last = np.array([7.0], dtype=np.float32)  # must not leak into the truncated step
    adv, ret = gae(rewards, values, dones, trunc, last, gamma, lam)
    d3 = 1.0 + gamma * 2.0 - 0.4
    d2 = 0.5 + gamma * 0.4 - 0.2
    d1 = 2.0 - 1.0
    d0 = 1.0 + gamma * 1.0 - 0.5
    expected = [d0 + gamma * lam * d1, d1, d2 + gamma * lam * d3, d3]
    np.testing.assert_allclose(adv[:, 0], expected, rtol=1e-6)
    np.testing.assert_allclose(ret, adv + values)
    # without an end the rollout's last value is bootstrapped
    adv2, _ = gae(rewards[2:], values[2:], np.zeros((2, 1), bool), np.zeros((2, 1), np.float32), last, gamma, lam)
    e3 = 1.0 + gamma * 7.0 - 0.4
    np.testing.assert_allclose(adv2[:, 0], [d2 + gamma * lam * e3, e3], rtol=1e-6)


def test_clipped_surrogate_by_hand():
    adv = torch.tensor([1.0, -1.0])  # normalised within the minibatch: (1, -1) / std = +-0.7071
    old = torch.zeros(2)
    new = torch.log(torch.tensor([1.5, 1.5]))  # ratio 1.5, clipped to 1.1
    surrogate, value_loss = ppo_loss(new, old, adv, torch.tensor([1.0, 2.0]), torch.tensor([0.0, 0.0]), 0.1, 0.5)
    a = 1 / math.sqrt(2)
    # positive advantage: min(1.5a, 1.1a) -> 1.1a; negative: min(-1.5a, -1.1a) -> -1.5a; loss = -mean
    assert surrogate.item() == pytest.approx(-(1.1 * a - 1.5 * a) / 2, rel=1e-6)
    assert value_loss.item() == pytest.approx(0.5 * 0.5 * (1 + 4) / 2)


def test_return_normaliser_divides_by_the_running_std_of_returns():
    norm = ReturnNormaliser(1, gamma=0.5)
    rewards = np.random.default_rng(0).uniform(0, 2, (300, 1)).astype(np.float32)
    dones = np.zeros((300, 1), bool)
    dones[150] = True  # the return restarts after an episode's end
    out = norm(rewards, dones)
    returns, g = [], 0.0
    for t in range(300):
        g = g * 0.5 + rewards[t, 0]
        returns.append(g)
        g = 0.0 if dones[t, 0] else g
    assert out[-1, 0] == pytest.approx(rewards[-1, 0] / np.std(returns), rel=1e-3)
    state = norm.state_dict()
    again = ReturnNormaliser(1, gamma=0.5)
    again.load_state_dict(state)
    np.testing.assert_array_equal(again(rewards[:5], np.zeros((5, 1), bool)), norm(rewards[:5], np.zeros((5, 1), bool)))


def test_table_one_defaults_and_per_route_values():
    s = GAILConfig(task="short_route", dataset="x").resolved()
    assert (s.lr, s.epochs, s.minibatch_size, s.gamma, s.gae_lambda, s.clip, s.value_coef, s.entropy_coef,
            s.timesteps_per_update, s.log_std) == (1e-4, 4, 300, 0.99, 0.95, 0.1, 0.5, 0.0, 2400, (-2.0, -3.2))
    assert not s.learn_log_std and s.value_head == "shared"  # the paper's network
    assert PPOConfig().learn_log_std and PPOConfig().value_head == "separate"  # PPO alone: what it needs
    long = GAILConfig(task="long_route", dataset="x").resolved()
    assert (long.minibatch_size, long.timesteps_per_update) == (900, 7200)
    ppo = PPOConfig(task="long_route").resolved()  # PPO alone: SB3's minibatches, Table I's rollout length
    assert (ppo.lr, ppo.epochs, ppo.minibatch_size, ppo.clip, ppo.timesteps_per_update) == (3e-4, 10, 64, 0.2, 7200)
    with pytest.raises(ValueError, match="multiple of actors"):
        PPOConfig(actors=7).resolved()
    with pytest.raises(ValueError, match="needs --dataset"):
        BCGAILConfig().resolved()


def test_critic_separates_expert_from_random_actions(tmp_path):
    """A few critic steps on real demonstrations (state only) against random actions on the same
    states: D scores the expert's actions higher."""
    from mjdrive.data.dataset import DemoDataset, record

    record("short_route", 1, tmp_path / "d.h5", cameras=False, progress=False)
    ds = DemoDataset(tmp_path / "d.h5")
    obs, actions = ds.get(np.arange(ds.n_samples))
    torch.manual_seed(0)
    critic = Critic(None, None, 64, 1e-3, (0.9, 0.99), 10.0, "softplus")
    rng = np.random.default_rng(0)
    random_actions = np.c_[rng.uniform(-1, 1, len(actions)), rng.uniform(0, 1, len(actions))].astype(np.float32)

    def gap():
        with torch.no_grad():
            return (critic.net(_t(obs), torch.from_numpy(actions)).mean()
                    - critic.net(_t(obs), torch.from_numpy(random_actions)).mean()).item()

    before = gap()
    for _ in range(100):
        critic.update(obs, random_actions, obs, actions)
    # the gradient penalty keeps D about 1-Lipschitz in the inputs, so the gap is bounded by the
    # mean distance between the actions (~0.6 here)
    assert gap() > before + 0.2 and gap() > 0.2
    r_expert, r_random = critic.rewards(obs, actions).mean(), critic.rewards(obs, random_actions).mean()
    assert r_expert > r_random  # the policy's reward prefers the expert's actions


def _t(obs):
    from mjdrive.agents.networks import to_tensors

    return to_tensors(obs)


def test_expert_samples_from_disk_equal_those_from_memory(tmp_path):
    """Datasets too large for memory are sampled from the file: the same samples for the same rng."""
    from mjdrive.agents.learner import ExpertData
    from mjdrive.data.dataset import record

    record("short_route", 1, tmp_path / "d.h5", camera_size=(64, 36), progress=False)
    camera = ExpertData(tmp_path / "d.h5", None).ds.camera_config
    in_memory, on_disk = ExpertData(tmp_path / "d.h5", camera), ExpertData(tmp_path / "d.h5", camera, memory_limit=0)
    assert in_memory.memory is not None and on_disk.memory is None
    a_obs, a_act = in_memory.sample(50, np.random.default_rng(7))
    b_obs, b_act = on_disk.sample(50, np.random.default_rng(7))
    assert set(a_obs) == set(b_obs) == {"cameras", "speed", "target", "command"}
    for k in a_obs:
        np.testing.assert_array_equal(a_obs[k], b_obs[k])
    np.testing.assert_array_equal(a_act, b_act)
    with pytest.raises(ValueError, match="record the dataset with --width 96 --height 54"):
        ExpertData(tmp_path / "d.h5", {**camera, "width": 96, "height": 54})
    # a reader without cameras (GAIL's camera-free critic) gets the measurements, and no image is decoded
    blind = ExpertData(tmp_path / "d.h5", None)
    assert set(blind.memory[0]) == {"speed", "target", "command"}
    obs, _ = blind.ds.get([3, 1], keys=("speed", "target"))
    assert set(obs) == {"speed", "target"}  # sorted, as every read
    np.testing.assert_array_equal(obs["speed"], in_memory.memory[0]["speed"][[1, 3]])


def test_a_run_resumes_from_another_folder_but_not_with_other_settings_or_data():
    from mjdrive.agents.learner import _check_resume, _config_dict
    from mjdrive.utils.errors import UsageError

    trained = BCGAILConfig(out="/old/runs/bcgail", dataset="/old/data/demos.h5").resolved()
    ck = {"config": _config_dict(trained), "dataset_fingerprint": "abc"}
    moved = BCGAILConfig(out="/new/runs/bcgail", dataset="/new/data/demos.h5", interactions=10**6).resolved()
    _check_resume(ck, moved, "abc")  # same content under new paths, a larger budget: resumes
    with pytest.raises(UsageError, match="not the dataset"):
        _check_resume(ck, moved, "def")
    other_lr = BCGAILConfig(out="/new/runs/bcgail", dataset="/new/data/demos.h5", lr=3e-4).resolved()
    with pytest.raises(UsageError, match="lr"):
        _check_resume(ck, other_lr, "abc")


def test_a_bounded_learned_log_std_shrinks_but_never_grows_past_its_bound():
    from mjdrive.agents.learner import make_policy

    config = GAILConfig(learn_log_std=True, log_std=(0.0, -3.0), log_std_max=-1.0).with_recipe()
    policy = make_policy(config, None, None)
    assert policy.log_std.tolist() == [-1.0, -3.0]  # a start above the bound starts at it
    optimizer = torch.optim.Adam([policy.log_std], lr=0.1)
    for direction in (-1.0, 1.0):  # first widen both stds, then narrow them
        for _ in range(20):
            optimizer.zero_grad()
            (direction * policy.log_std.sum()).neg().backward()
            optimizer.step()
            policy.bound_log_std(config.log_std_max)
            assert policy.log_std.max().item() <= -1.0
    assert policy.log_std.max().item() < -1.5  # narrowing is free
    fixed = make_policy(GAILConfig(log_std=(0.0, 0.0), log_std_max=-1.0).with_recipe(), None, None)
    assert fixed.log_std.tolist() == [0.0, 0.0]  # the paper's fixed std is not a learned one: left alone
    with pytest.raises(UsageError, match="log_std_max"):
        GAILConfig(log_std_max=float("nan")).resolved()


def test_a_checkpoint_from_before_the_log_std_bound_resumes_unbounded_only():
    from mjdrive.agents.learner import _check_resume, _config_dict

    old = _config_dict(GAILConfig(out="r", dataset="d.h5").resolved())
    del old["log_std_max"]  # written before the field existed
    _check_resume({"config": old, "dataset_fingerprint": "f"}, GAILConfig(out="r", dataset="d.h5").resolved(), "f")
    with pytest.raises(UsageError, match="log_std_max"):
        _check_resume({"config": old, "dataset_fingerprint": "f"},
                      GAILConfig(out="r", dataset="d.h5", log_std_max=-1.0).resolved(), "f")


def test_the_annealed_log_std_bound_narrows_linearly_then_stays():
    from mjdrive.agents.ppo import log_std_bound

    config = PPOConfig(log_std=(-1.0, -1.0), log_std_max=-1.0, log_std_anneal=100_000,
                       log_std_max_final=-2.0).resolved()
    assert [log_std_bound(config, i) for i in (0, 50_000, 100_000, 400_000)] == [-1.0, -1.5, -2.0, -2.0]
    assert log_std_bound(dataclasses.replace(config, log_std_anneal=0), 50_000) == -1.0  # no schedule: the bound
    with pytest.raises(UsageError, match="log_std_max_final"):  # a bound that would widen the std
        PPOConfig(log_std_max=-1.0, log_std_anneal=10, log_std_max_final=0.0).resolved()
    with pytest.raises(UsageError, match="log_std_anneal"):
        PPOConfig(log_std_anneal=-1).resolved()


def test_an_update_projects_the_learned_std_onto_the_bound_it_is_given():
    from mjdrive.agents.learner import make_policy, ppo_update
    from mjdrive.agents.rollout import Rollout

    config = PPOConfig(log_std=(-1.0, -1.0), log_std_max=-1.0, epochs=1, minibatch_size=4, preset="state",
                       value_head="separate").resolved()

    def widened(**bound):
        policy = make_policy(config, None, None)
        optimizer = torch.optim.Adam(policy.parameters(), lr=1.0)  # huge steps: the bound must catch them
        ppo_update(policy, optimizer, rollout, adv, adv, config, np.random.default_rng(0), **bound)
        return policy.log_std.tolist()

    rng = np.random.default_rng(0)
    obs = {"speed": rng.random((8, 1, 1), np.float32), "target": rng.random((8, 1, 2), np.float32),
           "command": np.eye(6, dtype=np.float32)[rng.integers(0, 6, (8, 1))]}
    zeros = np.zeros((8, 1), np.float32)
    # actions ~2.7 stds from the start's mean with positive advantages: the surrogate widens the std
    actions = np.broadcast_to(np.float32([1.0, 1.5]), (8, 1, 2)).copy()
    rollout = Rollout(obs, actions, zeros - 7.2, zeros, zeros, zeros.astype(bool), zeros, np.zeros(1, np.float32), [])
    adv = np.ones((8, 1), np.float32)
    assert widened(bound=-1.7) == pytest.approx([-1.7, -1.7])
    assert widened() == pytest.approx([-1.0, -1.0])  # the config's --log-std-max


def test_the_annealed_learning_rate_falls_to_zero_at_its_horizon():
    from mjdrive.agents.ppo import lr_at

    config = PPOConfig(lr=3e-4, lr_anneal=150_000).resolved()
    assert [lr_at(config, i) for i in (0, 75_000, 150_000, 200_000)] == pytest.approx([3e-4, 1.5e-4, 0.0, 0.0])
    assert lr_at(PPOConfig(lr=3e-4).resolved(), 10**9) == 3e-4

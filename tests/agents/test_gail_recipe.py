"""The authors' GAIL recipe, part by part: the critic's schedule and bounds, the expert actions it
sees, alpha per route, restarts that keep the whole route in the data, the target's encoding and
PPO's value clipping (issue "GAIL that learns")."""

import math

import numpy as np
import pytest
import torch

import mjdrive.tasks
from mjdrive.agents.bcgail import BCGAILConfig, alpha_at
from mjdrive.agents.critic import Critic, consistency_term, ranking_accuracy
from mjdrive.agents.gail import GAILConfig, critic_epochs_at
from mjdrive.agents.learner import ExpertData, critic_batches, start_histogram
from mjdrive.agents.networks import Discriminator, encode_target
from mjdrive.agents.ppo import PPOConfig, ppo_loss
from mjdrive.utils.errors import UsageError


@pytest.fixture(scope="module")
def noisy_demos(tmp_path_factory):
    from mjdrive.data.dataset import record

    path = tmp_path_factory.mktemp("demos") / "noisy.h5"
    record("short_route", 2, path, cameras=False, steer_noise=0.2, progress=False)
    return path


def test_critic_schedule_is_the_authors_warm_up_then_epochs_of_minibatches():
    short = GAILConfig(dataset="x").resolved()
    assert [critic_epochs_at(short, u) for u in range(6)] == [20, 16, 13, 10, 4, 4]
    long = GAILConfig(dataset="x", task="long_route").resolved()
    assert [critic_epochs_at(long, u) for u in range(6)] == [10, 8, 6, 5, 2, 2]
    rng = np.random.default_rng(0)
    # 2,400 rollout steps, 2,327 expert samples, minibatches of 128: 18 steps an epoch
    warm, after = (critic_batches(short, u, 2400, 2327, rng) for u in (0, 4))
    assert len(warm) == 20 * 18 and len(after) == 4 * 18
    epoch = after[:18]
    policy = np.concatenate([p for p, _ in epoch])
    assert all(len(p) == len(e) == 128 for p, e in epoch)
    assert len(np.unique(policy)) == len(policy)  # an epoch draws each rollout step at most once
    first_version = GAILConfig(dataset="x", critic_updates=4, critic_batch=300).resolved()
    steps = critic_batches(first_version, 0, 2400, 2327, rng)
    assert len(steps) == 4 and all(len(p) == 300 for p, _ in steps)


def test_tanh_bounds_the_wasserstein_terms_and_the_reward_uses_the_raw_output():
    torch.manual_seed(0)
    obs = {"speed": np.full((64, 1), 4.0, np.float32), "target": np.tile([[20.0, 1.0]], (64, 1)).astype(np.float32),
           "command": np.tile(np.eye(6, dtype=np.float32)[3], (64, 1))}
    good, bad = np.tile([[0.0, 0.5]], (64, 1)).astype(np.float32), np.tile([[0.9, 0.0]], (64, 1)).astype(np.float32)
    out = {}
    for bound in ("tanh", "none"):
        critic = Critic(None, None, 32, 1e-3, (0.9, 0.99), 0.0, "softplus", bound=bound)
        with torch.no_grad():
            critic.net.out.weight.mul_(1e4)  # a critic with a huge output range
        out[bound] = critic.update(obs, bad, obs, good)["wasserstein"]
        d = critic.scores(obs, bad)
        np.testing.assert_allclose(critic.rewards(obs, bad), np.logaddexp(0.0, d.astype(np.float64)), rtol=1e-4)
    assert abs(out["tanh"]) <= 2.0 < abs(out["none"])


def test_consistency_term_needs_dropout_and_measures_two_passes():
    torch.manual_seed(0)
    inputs = (None, torch.rand(16, 9), torch.rand(16, 2))
    assert consistency_term(Discriminator(None, None, 32, dropout=0.0).train(), inputs).item() == 0.0
    assert consistency_term(Discriminator(None, None, 32, dropout=0.5).train(), inputs).item() > 0.0
    with pytest.raises(UsageError, match="dropout"):
        GAILConfig(dataset="x", critic_dropout=0.0).resolved()
    GAILConfig(dataset="x", critic_dropout=0.0, critic_ct_weight=0.0).resolved()


def test_ranking_accuracy_counts_ordered_pairs():
    assert ranking_accuracy(np.array([3.0, 4.0]), np.array([1.0, 2.0])) == 1.0
    assert ranking_accuracy(np.array([1.0, 2.0]), np.array([3.0, 4.0])) == 0.0
    assert ranking_accuracy(np.array([1.0, 3.0]), np.array([2.0])) == 0.5
    assert ranking_accuracy(np.array([2.0]), np.array([2.0])) == 0.5  # a tie counts half


def test_the_critic_gets_the_executed_actions_and_bc_the_labels(noisy_demos, tmp_path):
    import h5py
    import shutil

    expert = ExpertData(noisy_demos, None, need_executed=True)
    idx = np.arange(0, expert.n, 7)
    _, labels = expert.take(idx, "labels")
    _, executed = expert.take(idx, "executed")
    with h5py.File(noisy_demos, "r") as f:
        np.testing.assert_array_equal(executed, f["executed_actions"][idx])
        np.testing.assert_array_equal(labels, f["actions"][idx])
    assert np.abs(executed[:, 0] - labels[:, 0]).mean() > 0.05  # steering noise 0.2 was executed
    np.testing.assert_array_equal(labels[:, 1], executed[:, 1])
    on_disk = ExpertData(noisy_demos, None, memory_limit=0, need_executed=True)
    np.testing.assert_array_equal(on_disk.take(idx, "executed")[1], executed)
    assert GAILConfig(dataset="x").critic_actions == "executed"
    old = tmp_path / "old.h5"
    shutil.copy(noisy_demos, old)
    with h5py.File(old, "a") as f:
        del f["executed_actions"]
        f.attrs.pop("checksums", None)  # as an old recording: no content checks to fail on the removal
    with pytest.raises(UsageError, match="--critic-actions labels"):
        ExpertData(old, None, need_executed=True)


def test_alpha_per_route_is_the_authors_and_the_first_schedule_stays_reachable():
    short = BCGAILConfig(dataset="x").resolved()
    assert alpha_at(short, 0) == alpha_at(short, 105) == 0.125
    long = BCGAILConfig(dataset="x", task="long_route").resolved()
    assert alpha_at(long, 105) == pytest.approx(0.125 * 0.99 ** 105)
    first = BCGAILConfig(dataset="x", alpha=1.0, alpha_half_life=10).resolved()
    assert alpha_at(first, 10) == pytest.approx(0.5) and alpha_at(first, 20) == pytest.approx(0.25)
    assert alpha_at(BCGAILConfig(dataset="x", alpha_decay=0.9).resolved(), 3) == pytest.approx(0.125 * 0.729)


def _drive_into_the_curb(env):
    """Full left lock until the episode ends; returns the dense points crossed."""
    ts = env.reset()
    while not ts.last():
        ts = env.step(np.array([-1.0, 0.6]))
    return env.task.tracker.crossed


def test_training_restarts_back_off_along_the_route():
    env = mjdrive.tasks.load("long_route", cameras=False, mode="training", restart_back_off=30.0, seed=3)
    task = env.task
    s = task.route.dense_s
    for k in (0, 5, 100, 700):
        b = task.backed_off(k)
        assert b <= k and (b == 0 or s[k] - s[b] <= 30.0 < s[k] - s[b - 1])
    backed = 0
    for _ in range(6):
        crossed = _drive_into_the_curb(env)
        expected = task.backed_off(min(crossed, task.route.n_dense - 1))
        env.reset()
        backed += task.start_index == expected
        if task.start_index == expected and expected:
            assert s[crossed] - s[task.start_index] > 25.0
    assert backed >= 4  # 90% of restarts are at the infraction (less the back-off), 10% at random


def test_a_completed_route_is_followed_by_the_route_start():
    from mjdrive.data.expert import Expert, ExpertConfig, run_expert_episode

    env = mjdrive.tasks.load("short_route", cameras=False, mode="training", restart_after_completion="start",
                             seed=0)
    for _ in range(3):
        run_expert_episode(env, Expert(env, ExpertConfig(steer_noise=0.0), seed=0))
        assert env.task.status == "completed"
        env.reset()
        assert env.task.start_index == 0
    with pytest.raises(UsageError, match="restart_after_completion"):
        mjdrive.tasks.load("short_route", cameras=False, restart_after_completion="middle")


def test_start_histogram_bins_where_episodes_began():
    eps = [{"start_index": 0, "paper_score_max": 80}, {"start_index": 40, "paper_score_max": 40},
           {"start_index": 79, "paper_score_max": 1}]
    assert start_histogram(eps) == [1, 0, 0, 0, 0, 1, 0, 0, 0, 1]


def test_the_log_target_encoding_does_not_saturate_on_the_long_route(town01):
    from mjdrive.rules.route import long_route

    route = long_route(town01)
    # every dense point against the sparse point after it: the targets the car sees on the route
    nxt = np.searchsorted(route.sparse_idx, np.arange(route.n_dense), side="right").clip(max=len(route.sparse_idx) - 1)
    target = torch.from_numpy((route.sparse[nxt] - route.dense).astype(np.float32))
    linear, log = (encode_target(target, e).norm(dim=-1) for e in ("linear", "log"))
    assert linear.max() > 5.0  # the first version: 263.5 m / 50 m
    assert log.max() < 4.0 and log.min() >= 0  # 3.66 at most: 379 m to the next sparse point
    close = torch.tensor([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]])
    assert encode_target(close, "log")[1:, 0].tolist() == pytest.approx([0.05, 0.1], rel=0.06)  # ~d / 10 m near 0
    assert torch.isfinite(encode_target(close, "log")).all()


def test_a_checkpoint_rebuilds_the_network_it_was_trained_with():
    from mjdrive.agents.checkpoint import policy_from_checkpoint
    from mjdrive.agents.learner import make_policy

    config = PPOConfig(preset="state").resolved()
    net = make_policy(config, None, None)
    data = {"camera": None, "config": {**vars(config)}, "policy": net.state_dict()}
    again = policy_from_checkpoint(data)
    assert again.encoder.target_encoding == "log" and again.separate_value
    assert isinstance(again.log_std, torch.nn.Parameter)
    # a checkpoint of the first version names none of these: it was linear, shared, fixed
    old = make_policy(PPOConfig(preset="state", target_encoding="linear", value_head="shared",
                                learn_log_std=False).resolved(), None, None)
    cfg = {k: v for k, v in vars(config).items() if k not in ("target_encoding", "value_head", "learn_log_std")}
    rebuilt = policy_from_checkpoint({"camera": None, "config": cfg, "policy": old.state_dict()})
    assert rebuilt.encoder.target_encoding == "linear" and not rebuilt.separate_value


def test_value_loss_is_clipped_around_the_rollout_value():
    values, old, returns = torch.tensor([1.0, 0.0]), torch.tensor([0.0, 0.0]), torch.tensor([2.0, 0.5])
    lp = torch.zeros(2)
    _, unclipped = ppo_loss(lp, lp, torch.ones(2), values, returns, 0.1, 1.0)
    _, clipped = ppo_loss(lp, lp, torch.ones(2), values, returns, 0.1, 1.0, old_values=old, value_clip=0.1)
    assert unclipped.item() == pytest.approx(0.5 * (1.0 + 0.25) / 2)
    # sample 0: max((1 - 2)^2, (0.1 - 2)^2) = 3.61; sample 1: max(0.25, (0 - 0.5)^2) = 0.25
    assert clipped.item() == pytest.approx(0.5 * (3.61 + 0.25) / 2)
    adv = torch.tensor([1.0, 3.0])
    a, _ = ppo_loss(lp, lp, adv, values, returns, 0.1, 1.0, normalise=False)
    assert a.item() == pytest.approx(-2.0)  # the advantages as given (normalised over the rollout before)


def test_a_run_logs_what_explains_its_curve(tmp_path, noisy_demos):
    """A real (tiny) GAIL run with the authors' schedule: each update's critic steps follow the
    warm-up, and the diagnostics are in log.jsonl and in curve.png's second panel."""
    import json

    from mjdrive.agents.learner import train

    config = GAILConfig(out=str(tmp_path), dataset=str(noisy_demos), preset="state", actors=2, recipe="paper",
                        timesteps_per_update=200, minibatch_size=100, hidden=32, critic_hidden=32, critic_batch=32,
                        critic_warmup_updates=3, critic_warmup_epochs=6, critic_epochs=2, interactions=800,
                        eval_stochastic=False)
    train(config, progress=False)
    log = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    per_epoch = 200 // 32  # 6 minibatches of 32 from a rollout of 200 (the expert has more samples)
    assert [e["critic_steps"] for e in log] == [6 * per_epoch, 4 * per_epoch, 2 * per_epoch, 2 * per_epoch]
    for e in log:
        assert -2.0 <= e["w_estimate"] <= 2.0 and 0.0 <= e["critic_accuracy"] <= 1.0
        assert e["reward_raw_mean"] > 0 and e["reward_raw_std"] > 0  # -log(1 - sigmoid(D)) > 0, not constant
        assert sum(e["start_hist"]) == e["train_episodes"] and len(e["start_hist"]) == 10
        assert (e["policy_std_steer"], e["policy_std_throttle"]) == pytest.approx((math.exp(-2.0), math.exp(-3.2)))
        assert math.isfinite(e["consistency_term"]) and e["consistency_term"] > 0
    from PIL import Image

    assert Image.open(tmp_path / "curve.png").size[1] > 600  # two panels: scores, then the diagnostics


def test_state_preset_gail_takes_the_measured_recipe_and_the_cameras_table_one():
    from mjdrive.agents.gail import FIRST_VERSION, RECIPES
    from mjdrive.agents.ppo import LOG_STD_UNBOUNDED

    state = GAILConfig(dataset="x", preset="state").resolved()
    assert state.recipe == "sb3-annealed"
    assert {k: getattr(state, k) for k in RECIPES["sb3-annealed"]} == RECIPES["sb3-annealed"]
    fast = GAILConfig(dataset="x", preset="fast").resolved()
    assert (fast.recipe, fast.lr, fast.epochs, fast.minibatch_size, fast.clip, fast.log_std, fast.learn_log_std,
            fast.value_head, fast.lr_anneal) == ("paper", 1e-4, 4, 300, 0.1, (-2.0, -3.2), False, "shared", 0)
    # an option given wins over its recipe; the others still come from the recipe
    mixed = GAILConfig(dataset="x", preset="state", lr=1e-4, learn_log_std=False).resolved()
    assert (mixed.lr, mixed.learn_log_std, mixed.epochs, mixed.log_std_anneal) == (1e-4, False, 10, 100_000)
    paper = GAILConfig(dataset="x", preset="state", recipe="paper").resolved()
    assert (paper.lr, paper.value_head, paper.log_std_max) == (1e-4, "shared", LOG_STD_UNBOUNDED)
    assert BCGAILConfig(dataset="x", preset="state").resolved().recipe == "paper"  # measured with BC there
    first = GAILConfig(dataset="x", preset="state", **FIRST_VERSION).resolved()  # the first version stays itself
    assert (first.recipe, first.log_std_max, first.log_std_anneal, first.lr_anneal) == ("paper", LOG_STD_UNBOUNDED, 0, 0)
    with pytest.raises(UsageError, match="recipe must be one of paper, sb3-annealed, paper-annealed, got 'sb3'"):
        GAILConfig(dataset="x", recipe="sb3").resolved()


def test_bcgail_with_the_cameras_takes_the_recipe_measured_at_the_fast_preset_stretched_on_long_routes():
    """The session-21 flags (docs/reproduction/ablation.md: 3 of 3 seeds 80 / 80.0 stochastic) are BC-GAIL's
    camera default; its schedules follow the route's budget; GAIL's camera default stays Table I's."""
    from mjdrive.agents.ppo import log_std_bound, lr_at

    measured = dict(lr=1e-4, epochs=4, minibatch_size=300, clip=0.1, log_std=(-2.0, -2.0), learn_log_std=True,
                    log_std_max=-2.0, log_std_anneal=50_000, log_std_max_final=-3.0, lr_anneal=74_400,
                    value_head="shared")
    for preset in ("fast", "paper"):
        short = BCGAILConfig(dataset="x", preset=preset).resolved()
        assert short.recipe == "paper-annealed" and {k: getattr(short, k) for k in measured} == measured
    assert log_std_bound(short, 25_000) == pytest.approx(-2.5) and log_std_bound(short, 60_000) == -3.0
    assert lr_at(short, 37_200) == pytest.approx(5e-5) and lr_at(short, 74_400) == 0.0
    long = BCGAILConfig(dataset="x", task="long_route").resolved()
    assert (long.log_std_anneal, long.lr_anneal, long.minibatch_size, long.log_std) == (500_000, 750_000, 900, (-2.0, -2.0))
    assert lr_at(long, 74_400) > 0.9e-4  # not spent on the short route's budget
    assert GAILConfig(dataset="x", preset="fast").resolved().recipe == "paper"
    table_one = BCGAILConfig(dataset="x", recipe="paper", preset="fast").resolved()  # the previous default, by flag
    assert (table_one.log_std, table_one.learn_log_std, table_one.lr_anneal) == ((-2.0, -3.2), False, 0)
    given = BCGAILConfig(dataset="x", lr_anneal=100_000, log_std=(-1.0, -2.0)).resolved()  # flags win
    assert (given.recipe, given.lr_anneal, given.log_std, given.log_std_anneal) == ("paper-annealed", 100_000,
                                                                                   (-1.0, -2.0), 50_000)


def test_a_run_left_at_its_default_budget_ends_where_its_recipe_stops_learning():
    """An annealed recipe's run lasts its lr anneal (the budget it was measured with), not PPO's 500,000 of which
    all past the anneal train nothing; a longer run is named on its first line."""
    from mjdrive.agents.ppo import frozen_tail_note

    assert BCGAILConfig(dataset="x", preset="fast").resolved().interactions == 74_400
    assert BCGAILConfig(dataset="x", task="long_route").resolved().interactions == 750_000
    assert GAILConfig(dataset="x", preset="state").resolved().interactions == 151_200
    assert GAILConfig(dataset="x", preset="fast").resolved().interactions == 500_000  # Table I: no anneal
    assert BCGAILConfig(dataset="x", lr_anneal=100_000).resolved().interactions == 100_000
    given = BCGAILConfig(dataset="x", interactions=200_000).resolved()
    assert given.interactions == 200_000 and given.lr_anneal == 74_400
    note = frozen_tail_note(given)
    assert "reaches 0 at 74,400 of this run's 200,000" in note and "the last 125,600 change nothing" in note
    assert "--interactions 74400" in note and "--lr-anneal 200000" in note
    assert frozen_tail_note(BCGAILConfig(dataset="x").resolved()) is None
    assert frozen_tail_note(GAILConfig(dataset="x", preset="fast", interactions=900_000).resolved()) is None


def test_a_state_run_from_before_the_recipe_resumes_under_table_one_only():
    from mjdrive.agents.learner import _check_resume, _config_dict

    old = _config_dict(GAILConfig(out="r", dataset="d.h5", preset="state", recipe="paper").resolved())
    del old["recipe"]  # written before the option: state-preset GAIL trained on Table I
    ck = {"config": old, "dataset_fingerprint": "f"}
    _check_resume(ck, GAILConfig(out="r", dataset="d.h5", preset="state", recipe="paper").resolved(), "f")
    with pytest.raises(UsageError, match="recipe"):
        _check_resume(ck, GAILConfig(out="r", dataset="d.h5", preset="state").resolved(), "f")


def test_stop_score_ends_the_run_at_its_first_evaluation_that_meets_it_and_a_resume_goes_on(tmp_path):
    import json

    from mjdrive.agents.learner import train

    config = dict(out=str(tmp_path), preset="state", actors=2, timesteps_per_update=200, hidden=32,
                  interactions=1200, eval_stochastic=False)
    summary = train(PPOConfig(**config, stop_score=1.0), progress=False)
    log = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    scores = [e["eval_score"] for e in log]
    assert scores[-1] >= 1.0 and all(s < 1.0 for s in scores[:-1]) and summary["interactions"] < 1200, scores
    assert summary["stopped_at_score"]
    with pytest.raises(UsageError, match="--eval-every"):
        PPOConfig(stop_score=80.0, eval_every=0).resolved()
    summary = train(PPOConfig(**config), progress=False)  # the same run, resumed without the stop
    assert summary["interactions"] == 1200 and summary["updates"] == 6 and not summary["stopped_at_score"]


@pytest.mark.parametrize("algorithm", ["ppo", "gail", "bcgail"])
def test_train_help_lists_the_recipe_options(algorithm):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "mjdrive.cli", "train", algorithm, "--help"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "--restart-back-off" in r.stdout and "{log,linear}" in r.stdout
    assert "restarts alone (90% at the last" in " ".join(r.stdout.split())  # a docstring's % as written
    assert ("--critic-epochs" in r.stdout) == ("--recipe {paper,sb3-annealed,paper-annealed}" in r.stdout) == (
        algorithm != "ppo")
    bad = subprocess.run([sys.executable, "-m", "mjdrive.cli", "train", algorithm, "--out", "/tmp/x",
                          "--value-head", "both"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "invalid choice: 'both'" in bad.stderr


@pytest.mark.parametrize("mean, std", [((0.0, 0.5), (0.135, 0.135)), ((0.97, 0.0), (0.135, 0.135)),
                                       ((-1.3, -0.2), (0.3, 0.04)), ((0.5, 0.02), (0.05, 0.135))])
def test_the_expected_readout_is_what_the_clipped_gaussian_drives_on_average(mean, std):
    from mjdrive.agents.networks import ACTION_HIGH, ACTION_LOW, expected_clipped

    mean, std = torch.tensor([mean], dtype=torch.float64), torch.tensor(std, dtype=torch.float64)
    samples = mean + std * torch.randn((400_000, 2), generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    executed = torch.clamp(samples, torch.tensor(ACTION_LOW, dtype=torch.float64),
                           torch.tensor(ACTION_HIGH, dtype=torch.float64)).mean(0)
    assert torch.allclose(expected_clipped(mean, std)[0], executed, atol=1e-3)


def test_a_policy_whose_throttle_mean_sits_at_zero_drives_under_the_expected_readout(tmp_path):
    """The GAIL policies that slow down for the turn push the throttle's mean to the bound and
    drive on their noise: the mean readout stands still, the expected one drives as sampling
    does on average. The readout travels in the checkpoint; --readout overrides it; a checkpoint
    from before the option reads the mean."""
    from mjdrive.agents.checkpoint import CheckpointAgent, save_checkpoint
    from mjdrive.agents.networks import PolicyNetwork

    net = PolicyNetwork(None, None, hidden=16, log_std=(-2.0, -2.0), target_encoding="log")
    with torch.no_grad():
        net.fc[2].weight.zero_()
        net.fc[2].bias.copy_(torch.tensor([0.0, -30.0, 0.0]))  # steer 0, throttle sigmoid(-30) ~ 0, value
    config = dict(GAILConfig(dataset="x", preset="state", recipe="paper", hidden=16, log_std=(-2.0, -2.0)).resolved().__dict__)
    assert config["readout"] == "expected"
    save_checkpoint(tmp_path / "p.pt", {"kind": "gail", "config": config, "camera": None, "policy": net.state_dict()})
    old = {k: v for k, v in config.items() if k != "readout"}
    save_checkpoint(tmp_path / "old.pt", {"kind": "gail", "config": old, "camera": None, "policy": net.state_dict()})
    env = mjdrive.tasks.load("short_route", seed=0, cameras=False)

    def distance(agent):
        ts = env.reset()
        start = env.task.world.position[:2].copy()
        for _ in range(60):
            ts = env.step(agent.act(ts.observation))
        return float(np.linalg.norm(env.task.world.position[:2] - start))

    expected, mean = CheckpointAgent(tmp_path / "p.pt"), CheckpointAgent(tmp_path / "p.pt", readout="mean")
    assert expected.act(env.reset().observation)[1] == pytest.approx(math.exp(-2) / math.sqrt(2 * math.pi), rel=1e-4)  # std / sqrt(2 pi)
    assert distance(mean) < 0.2 < 1.0 < distance(expected)
    assert CheckpointAgent(tmp_path / "old.pt").policy.readout == "mean" and "readout" not in mean.name
    assert expected.name.endswith("(expected readout)")  # results say which action drove
    assert GAILConfig(dataset="x").readout == "expected" and PPOConfig().readout == "mean"

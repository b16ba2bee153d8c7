"""The learners learn: real training runs on the short route, with budgets measured on this 2-core CPU.

Slow (minutes each); they run in CI. Budgets and the scores reached are in the README.
"""

import json

import pytest

from mjdrive.agents.bcgail import BCGAILConfig
from mjdrive.agents.gail import FIRST_VERSION, GAILConfig
from mjdrive.agents.learner import train
from mjdrive.agents.ppo import PPOConfig


def _log(out):
    return [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def fast_demos(tmp_path_factory):
    """Ten expert demonstrations at the fast preset's 96x54, as `mjdrive demo` records them."""
    from mjdrive.data.dataset import record

    path = tmp_path_factory.mktemp("demos") / "short_fast.h5"
    record("short_route", 10, path, camera_size=(96, 54), steer_noise=0.2, progress=False)
    return path


@pytest.fixture(scope="module")
def state_demos(tmp_path_factory):
    """Ten state-only demonstrations with steering noise 0.2 executed (the state rung's data)."""
    from mjdrive.data.dataset import record

    path = tmp_path_factory.mktemp("demos") / "short_state.h5"
    record("short_route", 10, path, cameras=False, steer_noise=0.2, progress=False)
    return path


@pytest.mark.slow
def test_state_bcgail_with_the_authors_recipe_drives_the_short_route(tmp_path, state_demos):
    """The cheap rung of the authors' recipe (docs/reproduction/ablation.md): BC-GAIL, state preset,
    2 actors, every default (critic epochs with warm-up, tanh critic, alpha 0.125 constant).

    The run is deterministic on one machine, not across CPUs: torch's float kernels differ between
    them, and a training run amplifies the difference. On an Intel Xeon its deterministic evaluation
    first drove 80 / 80 at STATE_BCGAIL_FIRST[seed] interactions. On an AMD EPYC seed 0 climbed from
    13 to the turn (53-54 / 80) by update 18 and sat there to 110,400, the same with the code of
    before the layout change (its first three updates' losses equal to 6 digits). So this test
    asserts what held on both: the policy learns to drive the straight to the turn, and the critic
    finds it harder to tell from the expert."""
    config = BCGAILConfig(out=str(tmp_path), dataset=str(state_demos), preset="state", actors=2, seed=0,
                          interactions=STATE_BCGAIL_BUDGET, eval_stochastic=False)
    train(config, progress=False)
    log = _log(tmp_path)
    scores = [e["eval_score"] for e in log]
    assert scores[0] < 30 and max(scores) >= 53, scores  # from the straight's first third to the turn, or past it
    assert log[-1]["critic_accuracy"] < log[5]["critic_accuracy"]  # the policy grew harder to tell apart


@pytest.mark.slow
def test_state_gail_from_scratch_with_its_defaults_drives_the_short_route(tmp_path, state_demos):
    """GAIL from scratch, state preset, 2 actors, every default: the sb3-annealed recipe that --preset state
    takes (docs/reproduction/ablation.md). Measured here (AMD EPYC), its deterministic evaluation first drove
    80 / 80 at STATE_GAIL_FIRST[seed] interactions on seeds 0, 1 and 2; the budget is the largest of them,
    and the run ends at its first 80 (--stop-score), so the test costs this seed's first."""
    config = GAILConfig(out=str(tmp_path), dataset=str(state_demos), preset="state", actors=2, seed=STATE_GAIL_SEED,
                        interactions=STATE_GAIL_BUDGET, eval_stochastic=False, stop_score=80)
    summary = train(config, progress=False)
    assert summary["best_eval"] == 80, [e["eval_score"] for e in _log(tmp_path)]


@pytest.mark.slow
def test_state_ppo_alone_drives_the_short_route(tmp_path):
    """PPO alone on the dense reward with its defaults (SB3's settings, a log-std learned from 0),
    state preset, 2 actors. Measured here: first 80 / 80 at STATE_PPO_FIRST[seed] interactions."""
    config = PPOConfig(out=str(tmp_path), preset="state", actors=2, seed=0, interactions=STATE_PPO_BUDGET,
                       eval_stochastic=False)
    train(config, progress=False)
    assert max(e["eval_score"] for e in _log(tmp_path)) == 80


@pytest.mark.slow
def test_fast_bcgail_with_its_defaults_drives_the_short_route(tmp_path, fast_demos):
    """BC-GAIL at the fast preset with every default (`--recipe paper-annealed`) and the state critic, 2 actors:
    the cameras' learner of docs/reproduction/ablation.md. Measured on an AMD EPYC, seeds 0, 1 and 2 first drove
    80 / 80 at FAST_BCGAIL_FIRST[seed] interactions (seed 0 at 14,400 in sessions 22 and 25, on data recorded
    again: its evaluations 48, 48, 47, 48, 48, 80); the budget is the largest of them and the run stops at its
    first 80. A run is deterministic on one machine, not across CPUs; this recipe was not measured on the Xeon."""
    config = BCGAILConfig(out=str(tmp_path), dataset=str(fast_demos), preset="fast", critic_input="state", actors=2,
                          seed=0, interactions=FAST_BCGAIL_BUDGET, eval_stochastic=False, stop_score=80)
    train(config, progress=False)
    log = _log(tmp_path)
    scores = [e["eval_score"] for e in log]
    assert scores[-1] == 80 and max(scores[:-1]) < 80, scores  # it learned the turn, and stopped there
    assert log[-1]["alpha"] == log[0]["alpha"] == 0.125  # the authors' constant alpha on the short route


@pytest.mark.slow
def test_gail_from_scratch_critic_learns_to_tell_the_expert_from_the_policy(tmp_path, fast_demos):
    """GAIL from scratch, Table I settings and the first version's critic (`FIRST_VERSION`). Within this budget the critic separates the expert's
    samples from the policy's: its Wasserstein estimate E_expert[D] - E_policy[D] grows update
    after update. The policy's own scores do not yet move reliably: measured here over seeds 0-2,
    its deterministic evaluations went 34 -> 17, 46 -> 47 and 10 -> 20 over the same five updates
    while the gap grew 36x, 83x and 38x (one evaluation episode is noisy, and the untrained policy
    already drives the straight part), so this test does not assert them; the README gives GAIL's
    short-route curves."""
    config = GAILConfig(out=str(tmp_path), dataset=str(fast_demos), actors=10, interactions=GAIL_BUDGET,
                        **FIRST_VERSION)
    train(config, progress=False)
    log = _log(tmp_path)
    gaps = [e["wasserstein"] for e in log]
    assert len(log) == GAIL_BUDGET // config.resolved().timesteps_per_update
    assert gaps[-1] > 0.05 and gaps[-1] > 5 * abs(gaps[0]), gaps
    assert log[-1]["d_expert"] > log[-1]["d_policy"], log[-1]


# first 80 / 80 of the deterministic evaluation, seeds 0, 1, 2 (docs/reproduction/ablation.md)
STATE_BCGAIL_FIRST = (100_800, 115_200, 120_000)
STATE_GAIL_FIRST = (62_400, 74_400, 81_600)  # the sb3-annealed recipe, session 17, AMD EPYC
STATE_PPO_FIRST = (69_600, 110_400, 45_600)  # seed 2 on the AMD EPYC, seeds 0 and 1 on the Xeon
STATE_BCGAIL_BUDGET = 110_400
STATE_PPO_BUDGET = 72_000
STATE_GAIL_BUDGET = max(STATE_GAIL_FIRST)
STATE_GAIL_SEED = 0  # the cheapest of the three (the run stops at its first 80)
FAST_BCGAIL_FIRST = (19_200, 19_200, 26_400)  # paper-annealed, the state critic, session 21 (seed 0 again: 14,400)
FAST_BCGAIL_BUDGET = max(FAST_BCGAIL_FIRST)
GAIL_BUDGET = 12_000

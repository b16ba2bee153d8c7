import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from mjdrive.agents.bc import BCConfig, train_bc
from mjdrive.agents.checkpoint import CheckpointAgent, load_checkpoint
from mjdrive.agents.networks import Discriminator, PolicyNetwork, to_tensors
from mjdrive.data.dataset import DemoDataset, record

FAST = (96, 54)


def fake_obs(b, h, w, seed=0):
    rng = np.random.default_rng(seed)
    cmd = np.zeros((b, 6), np.float32)
    cmd[:, 3] = 1
    return {"cameras": rng.integers(0, 255, (b, 3, h, w, 3), dtype=np.uint8),
            "speed": rng.uniform(0, 5, (b, 1)).astype(np.float32),
            "target": rng.uniform(-20, 20, (b, 2)).astype(np.float32), "command": cmd}


def test_paper_network_shape_and_size():
    net = PolicyNetwork(144, 256)
    assert net.encoder.n_features == 256 * 7 * 14 + 9 == 25097
    n = sum(p.numel() for p in net.parameters())
    assert 12e6 < n < 14e6
    mean, value = net(to_tensors(fake_obs(2, 144, 256)))
    assert mean.shape == (2, 2) and value.shape == (2,)
    assert torch.all(mean[:, 0].abs() <= 1) and torch.all((mean[:, 1] >= 0) & (mean[:, 1] <= 1))
    d = Discriminator(144, 256)
    assert d(to_tensors(fake_obs(2, 144, 256)), torch.zeros(2, 2)).shape == (2,)
    assert not any(p is q for p in d.parameters() for q in net.parameters())


def test_any_camera_size_and_clear_error_when_too_small():
    for h, w in ((54, 96), (72, 128), (216, 384)):
        assert PolicyNetwork(h, w)(to_tensors(fake_obs(1, h, w)))[0].shape == (1, 2)
    with pytest.raises(ValueError, match="too small"):
        PolicyNetwork(36, 64)


def test_the_measurement_module_gives_the_measurements_their_own_layers_and_survives_a_checkpoint():
    from mjdrive.agents.checkpoint import policy_from_checkpoint
    from mjdrive.agents.learner import init_policy
    from mjdrive.utils.errors import UsageError

    torch.manual_seed(0)
    net = PolicyNetwork(54, 96, hidden=64, measurement_embed=32)
    assert net.encoder.n_features == 256 * 1 * 4 + 32 and net.fc[0].in_features == 1024 + 32
    assert [m.in_features for m in net.encoder.measure if isinstance(m, torch.nn.Linear)] == [9, 32]
    obs = fake_obs(3, 54, 96)
    mean, _ = net(to_tensors(obs))
    faster, _ = net(to_tensors({**obs, "speed": obs["speed"] + 3}))
    assert not torch.allclose(mean, faster)  # the speed reaches the heads through the module
    # a checkpoint's config names the width; one from before the option reads 0, the paper's network
    cfg = {"hidden": 64, "log_std": [-2.0, -2.0], "measurement_embed": 32}
    back = policy_from_checkpoint({"camera": {"height": 54, "width": 96}, "config": cfg, "policy": net.state_dict()})
    assert torch.equal(back(to_tensors(obs))[0], net.eval()(to_tensors(obs))[0])
    plain = PolicyNetwork(54, 96, hidden=64)
    old = {"camera": {"height": 54, "width": 96}, "config": {"hidden": 64, "log_std": [-2.0, -2.0]},
           "policy": plain.state_dict()}
    assert policy_from_checkpoint(old).encoder.measure is None
    with pytest.raises(UsageError, match="--measurement-embed"):  # a plain BC policy cannot start this one
        init_policy(PolicyNetwork(54, 96, hidden=64, measurement_embed=32), plain.state_dict())
    with pytest.raises(UsageError, match="measurement_embed must be >= 0"):
        PolicyNetwork(54, 96, measurement_embed=-1)
    # the learner builds it from the config, which refuses a negative width before any work
    from mjdrive.agents.learner import make_policy
    from mjdrive.agents.ppo import PPOConfig

    assert make_policy(PPOConfig(measurement_embed=16).resolved(), 54, 96).encoder.measure[0].out_features == 16
    assert make_policy(PPOConfig().resolved(), 54, 96).encoder.measure is None
    with pytest.raises(UsageError, match="measurement_embed must be >= 0 .0: the measurements join raw"):
        PPOConfig(measurement_embed=-1).resolved()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here")
def test_runs_on_cuda():
    net = PolicyNetwork(54, 96).cuda()
    assert net(to_tensors(fake_obs(2, 54, 96), "cuda"))[0].device.type == "cuda"


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("bc") / "tiny.h5"
    record("short_route", 2, path, camera_size=FAST, steer_noise=0.2, progress=False)
    return path


def test_network_overfits_a_tiny_dataset(tiny_dataset):
    ds = DemoDataset(tiny_dataset)
    obs, actions = ds.get(np.arange(64))
    torch.manual_seed(0)
    net = PolicyNetwork(FAST[1], FAST[0], hidden=128)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    o, a = to_tensors(obs), torch.from_numpy(actions)
    floor = net.min_nll()

    def excess():
        with torch.no_grad():
            return float(-net.log_prob(o, a).mean()) - floor

    start = excess()
    for _ in range(300):
        loss = -net.log_prob(o, a).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert excess() < start / 10


def test_checkpoint_round_trip_and_resume(tiny_dataset, tmp_path):
    out = tmp_path / "run"
    train_bc(BCConfig(dataset=str(tiny_dataset), out=str(out), epochs=2, hidden=64), progress=False)
    summary = train_bc(BCConfig(dataset=str(tiny_dataset), out=str(out), epochs=3, hidden=64), progress=False)
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [e["epoch"] for e in log] == [0, 1, 2]  # resumed at epoch 2, not from scratch
    assert (out / "loss.png").stat().st_size > 5000
    ck = load_checkpoint(summary["best"])
    assert ck["kind"] == "bc" and ck["camera"]["width"] == 96 and ck["config"]["lr"] == 3e-4
    ds = DemoDataset(tiny_dataset)
    obs, _ = ds.get(np.arange(5))
    a1, a2 = CheckpointAgent(summary["best"]), CheckpointAgent(summary["best"])
    for k in range(5):
        single = {key: v[k] for key, v in obs.items()}
        np.testing.assert_array_equal(a1.act(single), a2.act(single))
    with pytest.raises(ValueError, match="not an mjdrive agent checkpoint|not a readable"):
        bad = tmp_path / "bad.pt"
        bad.write_bytes(b"junk")
        load_checkpoint(bad)


@pytest.mark.slow
def test_demo_trains_bc_that_drives_the_short_route(tmp_path):
    """The main job end to end: expert data (fast preset), BC, leaderboard evaluation."""
    res = subprocess.run([sys.executable, "-m", "mjdrive.cli", "demo", "--out", str(tmp_path), "--eval-episodes", "2"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-3000:]
    combined = json.loads((tmp_path / "results.json").read_text())
    by_agent = {r["agent"]: r for r in combined["results"]}
    assert by_agent["expert"]["global"]["short_route"]["paper_score"]["mean"] == 80
    # BC's policy depends on float-level differences between machines of the same kind: the same
    # commit scored 80 / 80 on the machine the README's output is from and 56 / 80 (the whole route
    # driven, one lane invasion at the turn, driving score 98.8) on another; both drive the route
    bc = by_agent["bc"]["global"]["short_route"]
    assert bc["paper_score"]["mean"] >= 50 and bc["route_completion"]["mean"] >= 90, bc
    for name in ("results.md", "demo.rrd", "trajectories.png", "bc/best.pt", "bc/loss.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert "| bc | short_route |" in res.stdout

"""Checkpoints are untrusted input: reading one must never run code from it, and every checkpoint
mjdrive itself writes (policies, optimisers, rng states, actor snapshots of every task) must still
load."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

import mjdrive.tasks
from mjdrive.agents.checkpoint import FORMAT, VERSION, load_checkpoint, save_checkpoint
from mjdrive.tasks import TASK_NAMES


class RunsCode:
    """Unpickling this object runs a shell command (the classic malicious pickle)."""

    def __init__(self, command):
        self.command = command

    def __reduce__(self):
        return os.system, (self.command,)


@pytest.fixture
def evil(tmp_path):
    """A file that looks like an mjdrive checkpoint and creates `marker` when unpickled."""
    marker = tmp_path / "marker"
    path = tmp_path / "evil.pt"
    torch.save({"format": FORMAT, "version": VERSION, "kind": "bc", "payload": RunsCode(f"touch {marker}")}, path)
    return path, marker


def test_a_checkpoint_that_would_run_code_is_refused_unread(evil):
    path, marker = evil
    with pytest.raises(ValueError, match=r"evil\.pt was not loaded: it names .*system"):
        load_checkpoint(path)
    assert not marker.exists()


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mjdrive.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_evaluate_and_train_refuse_it_with_one_line(evil, tmp_path):
    """Through each door a checkpoint comes in: evaluate --agent, train --init, a resumed last.pt."""
    path, marker = evil
    res = _cli("evaluate", "--agent", str(path), "--task", "short_route", "--episodes", "1",
               "--out", str(tmp_path / "ev"))
    assert res.returncode == 2 and "evil.pt was not loaded" in res.stderr and "Traceback" not in res.stderr
    run = tmp_path / "run"
    run.mkdir()
    (run / "last.pt").write_bytes(path.read_bytes())
    resumed = _cli("train", "ppo", "--task", "short_route", "--preset", "state", "--actors", "1",
                   "--interactions", "2400", "--out", str(run))
    assert resumed.returncode == 2 and "last.pt was not loaded" in resumed.stderr, resumed.stderr[-2000:]
    init = _cli("train", "ppo", "--task", "short_route", "--preset", "state", "--actors", "1",
                "--interactions", "2400", "--init", str(path), "--out", str(tmp_path / "init"))
    assert init.returncode == 2 and "evil.pt was not loaded" in init.stderr, init.stderr[-2000:]
    assert not marker.exists()


@pytest.mark.parametrize("name", TASK_NAMES)
def test_actor_snapshots_of_every_task_survive_a_checkpoint(name, tmp_path):
    """What a learner saves for an exact resume (numpy rng states, routes, lighting, vehicles)
    loads under the safe reader, and the restored episode goes on step for step."""
    kw = dict(cameras=False, mode="training")
    env = mjdrive.tasks.load(name, seed=3, **kw)
    env.reset()
    actions = np.random.default_rng(0).uniform([-0.3, 0.3], [0.3, 0.9], (60, 2))
    actions = np.pad(actions, ((0, 0), (0, env.action_spec().shape[0] - 2)))  # brake 0 where there is one
    for a in actions[:20]:
        env.step(a)
    save_checkpoint(tmp_path / "last.pt", {"actors": [env.get_state()], "rng": np.random.default_rng(5).bit_generator.state,
                                           "legacy_rng": np.random.RandomState(5).get_state(), "scale": np.float64(2.5)})
    loaded = load_checkpoint(tmp_path / "last.pt")
    assert loaded["scale"] == 2.5 and loaded["legacy_rng"][1].dtype == np.uint32
    other = mjdrive.tasks.load(name, seed=99, **kw)
    other.set_state(loaded["actors"][0])
    for a in actions[20:]:
        x, y = env.step(a), other.step(a)
        assert x.step_type == y.step_type and x.reward == y.reward
        assert all(np.array_equal(x.observation[k], y.observation[k]) for k in x.observation)


def test_a_checkpoint_written_before_the_subpackages_still_loads(town01, tmp_path, monkeypatch):
    """Snapshots pickled Route, Polyline, Lighting ... under mjdrive.route, mjdrive.town.geometry,
    mjdrive.lighting: write one as those did, then read it with today's module paths."""
    import types

    from mjdrive.rules.route import RoadOption, short_route
    from mjdrive.sim.lighting import lighting

    from mjdrive.sim.traffic import Vehicle

    route, light = short_route(town01), lighting("dusk")
    old = {"mjdrive.route": (type(route), RoadOption), "mjdrive.town.geometry": (type(route.path),),
           "mjdrive.lighting": (type(light),), "mjdrive.traffic": (Vehicle,)}
    for module, classes in old.items():
        monkeypatch.setitem(sys.modules, module, types.SimpleNamespace(**{c.__qualname__: c for c in classes}))
        for c in classes:
            monkeypatch.setattr(c, "__module__", module)
    path = tmp_path / "old.pt"
    vehicle = Vehicle(lane="r0", s=12.5, speed=3.0, plan=["r1"])
    torch.save({"format": FORMAT, "version": VERSION, "route": route, "command": RoadOption.LEFT, "light": light,
                "vehicle": vehicle}, path)
    assert "mjdrive.route.Route" in torch.serialization.get_unsafe_globals_in_checkpoint(path)
    monkeypatch.undo()
    data = load_checkpoint(path)
    assert type(data["route"]).__module__ == "mjdrive.rules.route" and data["command"] is RoadOption.LEFT
    assert np.array_equal(data["route"].dense, route.dense) and data["light"] == light and data["vehicle"] == vehicle

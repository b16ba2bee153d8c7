import json
import subprocess
import sys
import textwrap

import pytest

import mjdrive.tasks

from mjdrive.bench.evaluate import AgentError, evaluate, load_agent, write_results
from mjdrive.bench.leaderboard import leaderboard
from rrd_read import RERUN, rrd_rows

WALL_AGENT = textwrap.dedent('''
    class WallAgent:
        """Hard right from the start: over the curb into the buildings."""
        name = "wall"
        camera_size = None
        def setup(self, config): pass
        def reset(self): pass
        def act(self, observation): return [-1.0, 0.6]
''')


def cli(*args):
    return subprocess.run([sys.executable, "-m", "mjdrive.cli", *args], capture_output=True, text=True)


def test_expert_scores_the_short_route_fully_and_writes_results(tmp_path):
    res = cli("evaluate", "--agent", "expert", "--task", "short_route", "--episodes", "2", "--out",
              str(tmp_path), "--rrd", str(tmp_path / "ev.rrd"))
    assert res.returncode == 0, res.stderr[-2000:]
    assert "short_route" in res.stdout and "80.0±0.0/80" in res.stdout
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["schema"] == "mjdrive-results/1" and results["agent"] == "expert"
    for e in results["episodes"]:
        assert e["status"] == "completed" and e["paper_score"] == 80 and e["driving_score"] == 100.0
    g = results["global"]["short_route"]
    # the expert without noise on a fixed route drives the same episode every time: once
    assert results["run_once"] == ["short_route"] and "driven once: short_route" in res.stdout
    assert g["n_episodes"] == 1 and g["driving_score"]["mean"] == 100.0 and g["infractions_per_km"] == 0.0
    assert (tmp_path / "error_map.png").stat().st_size > 10_000
    # the recording loads and holds what was driven
    verify = subprocess.run([RERUN, "rrd", "verify", str(tmp_path / "ev.rrd")], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr
    rows = rrd_rows(tmp_path / "ev.rrd")
    for k, e in enumerate(results["episodes"]):
        steps = round(e["duration"] / 0.1)
        assert rows[f"/world/short_route_{k}/car"] == steps + 2  # static box, start pose, one per step
        assert rows[f"/world/short_route_{k}/route/dense"] == 1
    total_steps = sum(round(e["duration"] / 0.1) for e in results["episodes"])
    cams = "/cameras/expert_256x144"  # one group per agent and image size
    assert rows[f"{cams}/left"] == rows[f"{cams}/right"] == rows["/plots/expert/speed"] == total_steps
    assert rows["/world/town/buildings"] == 1


@pytest.mark.slow
def test_expert_scores_the_long_route_fully():
    results = evaluate(load_agent("expert"), ["long_route"], episodes=1, progress=False)
    e = results["episodes"][0]
    assert e["paper_score"] == 760 and e["driving_score"] == 100.0


def test_agent_driving_into_a_wall_gets_the_collision_and_penalty(tmp_path):
    path = tmp_path / "wall_agent.py"
    path.write_text(WALL_AGENT)
    results = evaluate(load_agent(str(path)), ["short_route"], episodes=1, progress=False)
    e = results["episodes"][0]
    kinds = [i["kind"] for i in e["infractions"]]
    # CARLA rules: the collision is penalised once, the drive goes on until the car is stuck
    assert kinds.count("collision_layout") == 1 and e["status"] == "failed: agent_blocked"
    assert kinds[0] == "lane_invasion"  # it crossed the edge line first
    assert 0.5 < e["infraction_penalty"] <= 0.65
    assert e["driving_score"] == pytest.approx(e["route_completion"] * e["infraction_penalty"], rel=1e-3)
    assert e["paper_score"] < 10
    paper = evaluate(load_agent(str(path)), ["short_route"], episodes=1, progress=False, protocol="paper")
    assert paper["episodes"][0]["status"] == "failed: lane_invasion"  # the paper stops at the first
    assert paper["episodes"][0]["paper_score"] == e["paper_score"]
    write_results(results, tmp_path / "wall")
    table = leaderboard([tmp_path / "wall"])
    assert "| wall | short_route | 1 |" in table


def test_broken_agent_files_give_clear_errors(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("class Agent(:\n")
    with pytest.raises(AgentError, match="importing agent file .*SyntaxError"):
        load_agent(str(bad))
    empty = tmp_path / "empty.py"
    empty.write_text("x = 1\n")
    with pytest.raises(AgentError, match="exactly one class"):
        load_agent(str(empty))
    with pytest.raises(AgentError, match="neither 'expert' nor an existing file"):
        load_agent(str(tmp_path / "missing.py"))
    res = cli("evaluate", "--agent", str(bad), "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and "SyntaxError" in res.stderr


def test_view_replays_a_demonstration(tmp_path):
    from mjdrive.data.dataset import record

    ds = tmp_path / "demo.h5"
    summary = record("short_route", 1, ds, camera_size=(64, 36), progress=False)
    res = cli("view", str(ds), "--episode", "0", "--rrd", str(tmp_path / "demo.rrd"))
    assert res.returncode == 0, res.stderr[-2000:]
    rows = rrd_rows(tmp_path / "demo.rrd")
    assert rows["/cameras/agent_64x36/center"] == summary["samples"]
    assert rows["/world/demo_0/car"] == summary["samples"] + 1
    assert cli("view", str(ds), "--episode", "5", "--rrd", str(tmp_path / "x.rrd")).returncode == 2


def test_a_deterministic_agent_repeats_its_drive_on_a_fixed_route_and_is_driven_once():
    from mjdrive.bench.evaluate import ExpertAgent, evaluate

    # (tests/bench/test_evaluate_seeds.py: driven every time, the deterministic expert's episodes are equal)
    every = evaluate(ExpertAgent(), ["short_route"], episodes=2, progress=False, every_episode=True)
    once = evaluate(ExpertAgent(), ["short_route"], episodes=2, progress=False)
    assert every["run_once"] == [] and once["run_once"] == ["short_route"] and len(once["episodes"]) == 1
    assert once["episodes"][0]["trajectory"] == every["episodes"][1]["trajectory"]
    assert once["global"]["short_route"]["paper_score"] == every["global"]["short_route"]["paper_score"]
    # sampled actions, or a task whose episodes differ (random routes), drive every episode
    noisy = evaluate(ExpertAgent(), ["short_route"], episodes=2, progress=False, stochastic=True)
    assert noisy["run_once"] == [] and len(noisy["episodes"]) == 2
    drawn = evaluate(ExpertAgent(), ["random_route"], episodes=2, progress=False)
    assert drawn["run_once"] == [] and drawn["episodes"][0]["route"] != drawn["episodes"][1]["route"]
    assert mjdrive.tasks.load("short_route", cameras=False).task.repeats_exactly
    assert not mjdrive.tasks.load("short_route", cameras=False, lighting="random").task.repeats_exactly

"""CARLA's NoCrash protocol: `mjdrive evaluate --protocol nocrash` (mjdrive/bench/nocrash.py)."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest

import mjdrive.bench.evaluate
import mjdrive.bench.nocrash as nc
from mjdrive.utils.errors import UsageError
from mjdrive.bench.evaluate import ExpertAgent, evaluate, new_results, write_results
from mjdrive.bench.leaderboard import leaderboard
from mjdrive.rules.route import EVAL_SEEDS
from mjdrive.rules.scoring import infractions_per_km_of


def strict_json(path):
    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(path.read_text(), parse_constant=refuse)


def cli(*args):
    return subprocess.run([sys.executable, "-m", "mjdrive.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=600)


def episode(level, k, status="completed", kinds=(), ds=100.0, rc=100.0, km=0.3, lighting=None):
    return {"task": nc.task_name(level), "episode": k, "level": level, "status": status,
            "lighting": lighting or nc.lighting(k), "driving_score": ds, "route_completion": rc,
            "infraction_penalty": ds / rc if rc else 1.0, "km_completed": km,
            "infractions": [{"kind": kind} for kind in kinds]}


def test_levels_routes_and_lightings_follow_nocrash():
    assert nc.TRAFFIC == {"empty": 0, "regular": 15, "dense": 70}  # NoCrash's Town02 counts
    assert nc.TOWN == "town02" and nc.DEFAULT_EPISODES == len(EVAL_SEEDS) == 20
    assert nc.TRAIN_LIGHTING not in nc.TEST_LIGHTINGS
    # each route once in 20 episodes, half under each unseen lighting; 40 gives every route both
    assert [nc.route_seed(k) for k in range(20)] == list(EVAL_SEEDS)
    assert [nc.lighting(k) for k in range(4)] == ["dusk", "overcast", "dusk", "overcast"]
    pairs = {(nc.route_seed(k), nc.lighting(k)) for k in range(40)}
    assert len(pairs) == 40


def test_success_is_completion_without_collision():
    assert nc.is_success(episode("empty", 0))
    assert nc.is_success(episode("empty", 0, kinds=("lane_invasion", "red_light", "off_road")))
    for kind in ("collision_vehicle", "collision_layout", "collision_pedestrian"):
        assert not nc.is_success(episode("empty", 0, kinds=(kind,)))
    assert not nc.is_success(episode("empty", 0, "failed: route_timeout", ("route_timeout",)))
    assert not nc.is_success(episode("empty", 0, "failed: agent_blocked", ("agent_blocked",)))


def test_level_summaries_count_the_episode_records():
    eps = [episode("empty", 0), episode("empty", 1, kinds=("red_light",), ds=70.0),
           episode("regular", 0, kinds=("collision_vehicle", "red_light"), ds=42.0),
           episode("regular", 1, "failed: route_deviation", ("route_deviation",), ds=20.0, rc=20.0, km=0.06)]
    s = nc.summarize_levels({"nocrash": nc.settings(), "episodes": eps})
    assert list(s) == ["empty", "regular", "dense"]
    e, r, d = s["empty"], s["regular"], s["dense"]
    assert (e["n_episodes"], e["n_success"], e["success_rate"]) == (2, 2, 100.0)
    assert (r["n_success"], r["success_rate"], r["vehicles"]) == (0, 0.0, 15)
    assert e["driving_score"] == {"mean": 85.0, "std": 15.0}
    assert r["route_completion"]["mean"] == 60.0
    assert r["infractions"]["collision_vehicle"] == r["infractions"]["red_light"] == 1
    assert e["infractions"]["collision_vehicle"] == 0  # every known kind is listed
    assert r["infractions_per_km"] == round(infractions_per_km_of(3, 0.36), 4)
    assert r["statuses"] == {"completed": 1, "failed: route_deviation": 1}
    assert e["by_lighting"] == {"dusk": {"n_episodes": 1, "n_success": 1, "success_rate": 100.0},
                                "overcast": {"n_episodes": 1, "n_success": 1, "success_rate": 100.0}}
    assert d["n_episodes"] == 0 and d["success_rate"] is None and d["driving_score"]["mean"] is None
    json.dumps(s, allow_nan=False)
    table = nc.format_table({"agent": "a", "complete": True, "nocrash": {**nc.settings(), "summary": s}})
    assert "| empty | 0 | 2 | 100.0 | 85.0 ± 15.0 |" in table
    assert "collision_vehicle 1, red_light 1, route_deviation 1" in table and "| dense" not in table


class Counting:
    """An agent that records whether anything was asked of it."""

    name = "counting"
    camera_size = None
    calls = 0

    def setup(self, config):
        Counting.calls += 1

    def reset(self):
        Counting.calls += 1

    def act(self, observation):
        return [0.0, 0.0]


def test_bad_combinations_are_refused_before_any_episode(tmp_path):
    out = tmp_path / "o"
    with pytest.raises(UsageError, match="episodes"):
        nc.nocrash(Counting(), episodes=0, out=out, progress=False)
    with pytest.raises(UsageError, match="seed"):
        nc.nocrash(Counting(), seed=-1, out=out, progress=False)
    with pytest.raises(UsageError, match="nocrash"):
        evaluate(Counting(), ["short_route"], protocol="nocrash", progress=False)
    # a run with other protocol settings (here: other traffic) is not resumed into
    old = new_results(Counting(), tasks=[nc.task_name(lv) for lv in nc.LEVELS], episodes=2, seed=0,
                      stochastic=False, protocol="nocrash")
    old["nocrash"] = {**nc.settings(), "traffic": {"empty": 0, "regular": 20, "dense": 100}, "summary": {}}
    write_results(old, out)
    with pytest.raises(UsageError, match="nocrash settings.*regular"):
        nc.nocrash(Counting(), episodes=2, out=out, resume=True, progress=False)
    with pytest.raises(UsageError, match="episodes_per_task"):
        nc.nocrash(Counting(), episodes=3, out=out, resume=True, progress=False)
    assert Counting.calls == 0
    # the command line: --task does not go with nocrash; an incomplete run needs --resume
    res = cli("evaluate", "--agent", "expert", "--protocol", "nocrash", "--task", "short_route",
              "--out", tmp_path / "cli")
    assert res.returncode == 2 and "--task" in res.stderr and not (tmp_path / "cli").exists()
    res = cli("evaluate", "--agent", "expert", "--protocol", "nocrash", "--episodes", "2", "--out", out)
    assert res.returncode == 2 and "--resume" in res.stderr
    assert strict_json(out / "results.json")["episodes"] == []


@pytest.mark.slow
def test_nocrash_runs_end_to_end_with_the_expert_and_resumes(tmp_path):
    out = tmp_path / "nc"
    res = cli("evaluate", "--agent", "expert", "--protocol", "nocrash", "--episodes", "1", "--out", out)
    assert res.returncode == 0, res.stderr[-3000:]
    data = strict_json(out / "results.json")
    assert data["protocol"] == "nocrash" and data["complete"] is True and data["error"] is None
    assert data["nocrash"]["brake"] is True  # the expert brakes: the tasks get the brake action
    assert data["tasks"] == ["nocrash_empty", "nocrash_regular", "nocrash_dense"]
    eps = data["episodes"]
    assert [(e["level"], e["vehicles"], e["route_seed"], e["lighting"]) for e in eps] == [
        ("empty", 0, EVAL_SEEDS[0], "dusk"), ("regular", 15, EVAL_SEEDS[0], "dusk"), ("dense", 70, EVAL_SEEDS[0], "dusk")]
    summary = data["nocrash"]["summary"]
    assert list(summary) == ["empty", "regular", "dense"]
    for e in eps:
        g = summary[e["level"]]
        kinds = [i["kind"] for i in e["infractions"]]
        assert e["success"] == (e["status"] == "completed" and not any(k.startswith("collision") for k in kinds))
        assert g["n_episodes"] == 1 and g["n_success"] == int(e["success"]) and g["success_rate"] == 100.0 * e["success"]
        assert g["driving_score"] == {"mean": e["driving_score"], "std": 0.0}
        assert g["route_completion"]["mean"] == e["route_completion"]
        assert {k: n for k, n in g["infractions"].items() if n} == {k: kinds.count(k) for k in kinds}
        assert g["infractions_per_km"] == pytest.approx(infractions_per_km_of(len(kinds), e["km_completed"]), abs=1e-4)
        assert data["global"][e["task"]]["driving_score"]["mean"] == e["driving_score"]
        row = re.search(rf"^\| {e['level']} \| {e['vehicles']} \| 1 \| {g['success_rate']:.1f} \| "
                        rf"{e['driving_score']:.1f} ± 0.0 \|", res.stdout, re.M)
        assert row, res.stdout
    assert summary["empty"]["success_rate"] == 100.0  # no traffic, nothing to collide with
    assert (out / "error_map.png").stat().st_size > 10_000
    # every field written is documented
    words = set(re.findall(r"[A-Za-z_]+", mjdrive.bench.evaluate.__doc__ + nc.__doc__))
    keys = {*data, *data["nocrash"], *(k for e in eps for k in e), *(k for g in summary.values() for k in g)}
    assert not keys - words, sorted(keys - words)
    # the merged leaderboard shows the levels
    assert "| expert | dense | 70 | 1 |" in leaderboard([out])

    # an interrupted run (the empty level lost) resumes with the same drive
    cut = dict(data, complete=False, episodes=eps[1:])
    write_results(cut, out)
    resumed = nc.nocrash(ExpertAgent(), episodes=1, out=out, resume=True, progress=False)
    assert resumed["complete"] is True and resumed["episodes"][:2] == eps[1:]
    assert resumed["episodes"][2] == eps[0]
    assert resumed["nocrash"]["summary"] == summary
    np.testing.assert_equal(strict_json(out / "results.json")["nocrash"], data["nocrash"])

"""Evaluation keeps finished work, names failing agents and writes strict JSON."""

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from mjdrive.bench.evaluate import AgentCallError, AgentError, evaluate, load_agent, summarize

STILL = '''
class Still:
    """Never moves: blocked after a few simulated seconds, cheap to run."""
    name = "still"
    camera_size = None
    def setup(self, config): pass
    def reset(self): pass
    def act(self, observation): return [0.0, 0.0]
'''


def strict_json(path):
    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(path.read_text(), parse_constant=refuse)


def agent_file(tmp_path, body: str, name="agent.py"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(body))
    return path


def cli(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "mjdrive.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=300, **kwargs)


def test_results_are_strict_json_and_infractions_per_km_is_defined_once(tmp_path):
    agent = load_agent(str(agent_file(tmp_path, STILL)))
    results = evaluate(agent, ["short_route"], episodes=1, progress=False, out=tmp_path / "o")
    data = strict_json(tmp_path / "o" / "results.json")
    ep, g = data["episodes"][0], data["global"]["short_route"]
    assert ep["infractions"] and ep["route_completion"] == 0.0  # blocked without moving
    assert math.isfinite(ep["infractions_per_km"]) and ep["infractions_per_km"] == g["infractions_per_km"] > 0
    assert data["complete"] is True and data["error"] is None
    # a summary over no episodes has nothing to average: null, not NaN
    empty = summarize({"tasks": ["short_route"], "episodes": []})["short_route"]
    assert empty["n_episodes"] == 0 and empty["paper_score"]["mean"] is None
    json.dumps(empty, allow_nan=False)
    with pytest.raises(ValueError, match="episodes"):
        evaluate(agent, ["short_route"], episodes=0, progress=False)
    assert results["global"] == data["global"]


FLAKY = STILL.replace("class Still", "class Flaky").replace('name = "still"', 'name = "flaky"').replace(
    "def reset(self): pass", '''def reset(self):
        self.episodes = getattr(self, "episodes", 0) + 1
    def act(self, observation):
        import os
        if self.episodes == 3 and os.path.exists(os.environ["FLAKY_FLAG"]):
            return {"nonexistent": 1}["missing"]
        return [0.0, 0.0]
    def _unused(self): pass''').replace("    def act(self, observation): return [0.0, 0.0]\n", "")


def test_agent_failing_in_episode_3_keeps_two_episodes_and_resume_finishes(tmp_path):
    agent = agent_file(tmp_path, FLAKY, "flaky.py")
    flag = tmp_path / "fail"
    flag.write_text("")
    env = {**os.environ, "FLAKY_FLAG": str(flag)}
    out = tmp_path / "eval"
    res = cli("evaluate", "--agent", agent, "--episodes", 4, "--out", out, env=env)
    assert res.returncode == 1, res.stderr[-2000:]
    assert "'flaky'" in res.stderr and "act()" in res.stderr and "KeyError" in res.stderr and "episode 2" in res.stderr
    data = strict_json(out / "results.json")
    assert data["complete"] is False and [e["episode"] for e in data["episodes"]] == [0, 1]
    err = data["error"]
    assert (err["agent"], err["task"], err["episode"], err["call"]) == ("flaky", "short_route", 2, "act")
    assert err["exception"].startswith("KeyError")
    log = (out / "error.log").read_text()
    assert "Traceback" in log and "flaky.py" in log and "missing" in log
    first = data["episodes"]

    flag.unlink()
    again = cli("evaluate", "--agent", agent, "--episodes", 4, "--out", out, env=env)
    assert again.returncode == 2 and "--resume" in again.stderr  # an incomplete run is not overwritten
    changed = cli("evaluate", "--agent", agent, "--episodes", 4, "--seed", 1, "--out", out, "--resume", env=env)
    assert changed.returncode == 2 and "seed" in changed.stderr
    resumed = cli("evaluate", "--agent", agent, "--episodes", 4, "--out", out, "--resume", env=env)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    data = strict_json(out / "results.json")
    assert data["complete"] is True and data["error"] is None and not (out / "error.log").exists()
    assert [e["episode"] for e in data["episodes"]] == [0, 1, 2, 3] and data["episodes"][:2] == first
    assert data["episodes"][2]["trajectory"] == first[0]["trajectory"]  # same start, same drive
    assert data["global"]["short_route"]["n_episodes"] == 4


@pytest.mark.parametrize("body, call, words", [
    ("def act(self, observation): return {'steer': 0}", "act", ["returned dict", "[steer, throttle]"]),
    ("def act(self, observation): return None", "act", ["returned NoneType"]),
    ("def act(self, observation): raise SystemExit(0)", "act", ["SystemExit"]),
    ("def act(self, observation): return [0.0, float('nan')]", "act", ["non-finite"]),
])
def test_bad_agents_are_named_with_the_call(tmp_path, body, call, words):
    src = STILL.replace("    def act(self, observation): return [0.0, 0.0]", "    " + body)
    agent = load_agent(str(agent_file(tmp_path, src)))
    with pytest.raises((AgentCallError, AgentError)) as exc:
        evaluate(agent, ["short_route"], episodes=2, progress=False, out=tmp_path / "o")
    msg = str(exc.value)
    assert "'still'" in msg and f"{call}()" in msg and "episode 0" in msg
    for w in words:
        assert w in msg
    data = strict_json(tmp_path / "o" / "results.json")
    assert data["complete"] is False and data["error"]["call"] == call


def test_agent_exit_in_setup_is_an_error_not_success(tmp_path):
    src = STILL.replace("def setup(self, config): pass", "def setup(self, config): raise SystemExit(0)")
    res = cli("evaluate", "--agent", agent_file(tmp_path, src), "--episodes", 1, "--out", tmp_path / "o")
    assert res.returncode == 1 and "setup()" in res.stderr and "SystemExit" in res.stderr
    assert strict_json(tmp_path / "o" / "results.json")["error"]["call"] == "setup"


def test_killed_evaluation_leaves_no_truncated_recording(tmp_path):
    rrd = tmp_path / "eval.rrd"
    agent = agent_file(tmp_path, STILL)
    proc = subprocess.Popen([sys.executable, "-m", "mjdrive.cli", "evaluate", "--agent", str(agent),
                             "--episodes", "3", "--out", str(tmp_path / "o"), "--rrd", str(rrd)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    partial = tmp_path / "eval.partial.rrd"
    deadline = time.time() + 120
    while time.time() < deadline and not (partial.exists() and partial.stat().st_size > 10000):
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert partial.exists(), "the recording never started"
    assert not rrd.exists()  # a rerun of a half file would report a missing footer
    res = cli("evaluate", "--agent", agent, "--episodes", 1, "--out", tmp_path / "o2", "--rrd", rrd)
    assert res.returncode == 0, res.stderr[-2000:]
    assert rrd.stat().st_size > 10000 and f"wrote {rrd}" in res.stdout

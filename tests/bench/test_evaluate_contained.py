"""Files you can trust (issue 28): agents on the traffic tasks' brake action, agents that hang or
end their process, an --out that only looks writable, and the versions results.json records.
Real MuJoCo, real agent processes, a real checkpoint written by the project's own save code."""

import importlib.metadata
import json
import os
import subprocess
import sys
import textwrap
import time

import pytest

from mjdrive.utils.errors import UsageError
from mjdrive.bench.evaluate import AgentCallError, AgentError, evaluate, load_agent

AGENT = '''
import os, sys, time
class Agent:
    name = "probe"
    camera_size = None
    def setup(self, config):
        if os.environ.get("SETUP_FLAG"):
            open(os.environ["SETUP_FLAG"], "w").close()
    def reset(self):
        self.episodes = getattr(self, "episodes", 0) + 1
    def act(self, observation):
        {act}
'''


def agent_file(tmp_path, act: str = "return [0.0, 0.0]", name: str = "probe.py"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(AGENT).replace("{act}", act))
    return path


def cli(*args, timeout=300, **kwargs):
    return subprocess.run([sys.executable, "-m", "mjdrive.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, **kwargs)


def error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if "error:" in line]


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie has ended
        return f.read().split(")")[-1].split()[0] != "Z"


# -- 1. the brake action --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A state-only policy checkpoint, written by the project's own save code (two actions)."""
    import dataclasses

    import torch

    from mjdrive.agents.bc_config import BCConfig
    from mjdrive.agents.checkpoint import save_checkpoint
    from mjdrive.agents.networks import PolicyNetwork

    run = tmp_path_factory.mktemp("runs") / "x"
    torch.manual_seed(0)
    config = BCConfig(dataset="demo.h5", out=str(run), hidden=16)
    policy = PolicyNetwork(None, None, hidden=16)
    return save_checkpoint(run / "best.pt", {
        "kind": "bc", "config": dataclasses.asdict(config), "camera": None, "epoch": 0,
        "observation_spec": {"speed": [1], "target": [2], "command": [6]}, "policy": policy.state_dict()})


def test_a_two_action_checkpoint_drives_a_traffic_task_with_brake_0_and_says_so_once(checkpoint, tmp_path):
    out = tmp_path / "eval"
    res = cli("evaluate", "--agent", checkpoint, "--task", "short_route_traffic", "--episodes", 2, "--out", out)
    assert res.returncode == 0, res.stderr[-2000:]
    notes = [line for line in res.stderr.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and "brake 0" in notes[0] and "[steer, throttle]" in notes[0], res.stderr
    data = json.loads((out / "results.json").read_text())
    assert data["complete"] is True and data["error"] is None
    assert [e["task"] for e in data["episodes"]] == ["short_route_traffic"] * 2


@pytest.mark.parametrize("task, act, words", [
    ("short_route", "return [0.0, 0.5, 0.0]", ["returned 3 numbers", "no brake action",
                                               "return 2 numbers [steer, throttle]"]),
    ("short_route_traffic", "return [0.0]", ["shape (1,)", "3 numbers [steer, throttle, brake]",
                                             "or 2, [steer, throttle], to drive with brake 0"]),
])
def test_an_action_of_the_wrong_size_is_refused_with_what_the_task_takes(tmp_path, task, act, words):
    agent = load_agent(str(agent_file(tmp_path, act)))
    with pytest.raises(AgentError) as info:
        evaluate(agent, [task], episodes=1, progress=False)
    for w in words:
        assert w in str(info.value), str(info.value)
    agent.close()


# -- 2. agents that hang or end their process ------------------------------------------------------

def test_an_agent_file_that_says_it_is_deterministic_is_driven_once_on_a_fixed_route(tmp_path):
    plain = agent_file(tmp_path, "return [0.0, 0.6]")
    said = tmp_path / "said.py"
    said.write_text(plain.read_text().replace('    name = "probe"', '    name = "probe"\n    deterministic = True'))
    once = evaluate(load_agent(said), ["short_route"], episodes=2, progress=False)
    every = evaluate(load_agent(plain), ["short_route"], episodes=2, progress=False)
    assert once["run_once"] == ["short_route"] and len(once["episodes"]) == 1
    assert every["run_once"] == [] and len(every["episodes"]) == 2


def test_an_act_that_hangs_times_out_names_the_call_and_its_process_is_stopped(tmp_path):
    agent = load_agent(str(agent_file(tmp_path, "time.sleep(3600)")), act_timeout=1.5)
    pid = agent.pid
    t0 = time.monotonic()
    with pytest.raises(AgentCallError) as info:
        evaluate(agent, ["short_route"], episodes=1, progress=False, out=tmp_path / "o")
    assert time.monotonic() - t0 < 30
    msg = str(info.value)
    assert "'probe' did not return from act() within 1.5 s" in msg and "step 0" in msg and "--act-timeout" in msg
    err = json.loads((tmp_path / "o" / "results.json").read_text())["error"]
    assert err["call"] == "act" and err["exception"].startswith("TimeoutError")
    deadline = time.monotonic() + 10
    while alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive(pid)  # not left sleeping


def test_the_cli_act_timeout_fails_the_run_with_one_line_and_a_non_zero_status(tmp_path):
    out = tmp_path / "o"
    t0 = time.monotonic()
    res = cli("evaluate", "--agent", agent_file(tmp_path, "time.sleep(3600)"), "--episodes", 1, "--out", out,
              "--act-timeout", 1)
    assert time.monotonic() - t0 < 60
    assert res.returncode == 1, res.stderr[-2000:]
    lines = error_lines(res.stderr)
    assert len(lines) == 1 and "did not return from act() within 1 s" in lines[0], res.stderr
    data = json.loads((out / "results.json").read_text())
    assert data["complete"] is False and data["error"]["call"] == "act"
    assert cli("evaluate", "--agent", "expert", "--out", out, "--act-timeout", 0).returncode == 2


def test_an_agent_that_calls_os_exit_fails_the_run_instead_of_ending_it_with_status_0(tmp_path):
    out = tmp_path / "o"
    act = "if self.episodes == 2: os._exit(0)\n        return [0.0, 0.0]"
    res = cli("evaluate", "--agent", agent_file(tmp_path, act), "--episodes", 3, "--out", out)
    assert res.returncode == 1, (res.returncode, res.stderr[-2000:])
    lines = error_lines(res.stderr)
    assert len(lines) == 1 and "'probe' ended its process (exit code 0) in act()" in lines[0], res.stderr
    assert "episode 1" in lines[0]
    data = json.loads((out / "results.json").read_text())
    assert data["complete"] is False and [e["episode"] for e in data["episodes"]] == [0]
    assert data["error"]["call"] == "act" and data["error"]["exception"] == "AgentProcessEnded: exit code 0"
    assert data["error"]["episode"] == 1


def test_an_incomplete_results_file_always_says_why_even_when_the_evaluator_dies_silently(tmp_path):
    """An agent run in the evaluator's own process (contained=False) can still end it with
    os._exit(0): the file it leaves says the run did not finish."""
    path = agent_file(tmp_path, "if self.episodes == 2: os._exit(0)\n        return [0.0, 0.0]")
    script = (f"from mjdrive.bench.evaluate import evaluate, load_agent\n"
              f"evaluate(load_agent({str(path)!r}, contained=False), ['short_route'], episodes=3, progress=False,"
              f" out={str(tmp_path / 'o')!r})\n")
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0  # nothing can stop os._exit(0) in its own process...
    data = json.loads((tmp_path / "o" / "results.json").read_text())
    assert data["complete"] is False and len(data["episodes"]) == 1
    assert data["error"] is not None and data["error"]["message"].startswith("unfinished:")  # ...but it is said
    assert "--resume" in data["error"]["message"] and "the last task short_route episode 0" in data["error"]["message"]
    assert data["error"]["task"] is None and data["error"]["episode"] is None  # the next may be another task's


def test_the_agent_process_dies_with_the_evaluator(tmp_path):
    path = agent_file(tmp_path, "time.sleep(3600)")
    script = (f"import os\nfrom mjdrive.bench.evaluate import load_agent\n"
              f"a = load_agent({str(path)!r})\nprint(a.pid, flush=True)\nos._exit(0)\n")
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    pid = int(res.stdout.split()[0])
    deadline = time.monotonic() + 10
    while alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive(pid)


def test_a_script_that_evaluates_an_agent_file_without_a_main_guard_runs_once(tmp_path):
    """The agent's process is a fresh interpreter, not multiprocessing's spawn, which would run
    the caller's script again in it."""
    path = agent_file(tmp_path)
    script = tmp_path / "run.py"
    script.write_text(f"from mjdrive.bench.evaluate import evaluate, load_agent\nprint('started', flush=True)\n"
                      f"r = evaluate(load_agent({str(path)!r}), ['short_route'], episodes=1, progress=False)\n"
                      f"print(r['episodes'][0]['status'])\n")
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.split("\n")[:2] == ["started", "failed: agent_blocked"]


# -- 3. an --out that only looks writable -----------------------------------------------------------

@pytest.mark.skipif(os.geteuid() != 0, reason="os.access only says yes under /proc as root")
@pytest.mark.parametrize("protocol", ["leaderboard", "nocrash"])
def test_an_out_folder_that_cannot_be_created_is_refused_before_any_episode(tmp_path, protocol):
    out = "/proc/mjdrive-cannot-write-here/eval"
    assert os.access("/proc", os.W_OK | os.X_OK)  # what used to let it through
    flag = tmp_path / "setup-ran"
    t0 = time.monotonic()
    res = cli("evaluate", "--agent", agent_file(tmp_path), "--episodes", 1, "--protocol", protocol, "--out", out,
              env={**os.environ, "SETUP_FLAG": str(flag)})
    assert res.returncode == 2, res.stderr[-2000:]
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and f"--out {out}: cannot write there" in lines[0], res.stderr
    assert not flag.exists() and time.monotonic() - t0 < 60  # refused before the agent's setup
    with pytest.raises(UsageError, match="cannot write there"):
        evaluate(load_agent("expert"), ["short_route"], episodes=1, progress=False, out=out)


def test_the_probe_leaves_no_trace(tmp_path):
    from mjdrive.utils.atomic import check_output_dir, check_output_file

    check_output_dir(tmp_path / "a" / "b")
    check_output_file(tmp_path / "a" / "data.h5")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "c").mkdir()
    check_output_dir(tmp_path / "c")
    assert list((tmp_path / "c").iterdir()) == []


# -- 4. versions ------------------------------------------------------------------------------------

def test_results_record_the_simulator_and_agent_library_versions_without_importing_torch(tmp_path):
    script = textwrap.dedent(f"""
        import json, sys
        from mjdrive.bench.evaluate import evaluate, load_agent
        evaluate(load_agent({str(agent_file(tmp_path))!r}), ["short_route"], episodes=1, progress=False,
                 out={str(tmp_path / 'o')!r})
        print(json.dumps("torch" in sys.modules))
    """)
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert json.loads(res.stdout.splitlines()[-1]) is False  # mjdrive stays free of torch
    data = json.loads((tmp_path / "o" / "results.json").read_text())
    assert data["mujoco_version"] == importlib.metadata.version("mujoco")
    assert data["dm_control_version"] == importlib.metadata.version("dm-control")
    assert data["torch_version"] == importlib.metadata.version("torch")  # installed here, not imported
    assert data["mjdrive_version"] and data["complete"] is True and data["error"] is None

"""What a new user reads from the command line (issue 28): `mjdrive tasks` as a table (and
strict JSON with --json), `--help` defaults as they would be typed, leaderboard rows that say
which results they came from, and --actors refused above what this machine can run."""

import dataclasses
import json
import re
import subprocess
import sys
import time

import pytest

import mjdrive.tasks
from mjdrive.actors.local import Actors, ActorSpec, actor_limit
from mjdrive.cli.main import build_parser, main
from mjdrive.cli.config import add_config_arguments, check_actors, show_default
from mjdrive.utils.errors import UsageError

MJDRIVE = [sys.executable, "-m", "mjdrive.cli"]


def _subparser(parser, *path):
    import argparse

    for name in path:
        action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = action.choices[name]
    return parser


# -- mjdrive tasks ------------------------------------------------------------------------------
def test_tasks_prints_a_table_for_people_and_strict_json_for_programs(capsys):
    assert main(["tasks"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].split() == ["task", "towns", "tags", "gymnasium", "id"]
    rows = {line.split()[0]: line for line in lines[1:1 + len(mjdrive.tasks.TASK_NAMES)]}
    assert tuple(rows) == mjdrive.tasks.TASK_NAMES
    assert "town01, town02" in rows["random_route"] and rows["short_route"].endswith("mjdrive/ShortRoute-v0")
    assert "generalisation, traffic" in rows["random_route_traffic"]
    assert len(lines) < 15 and "--json" in out  # one line per task, not one per token
    with pytest.raises(ValueError):
        json.loads(out)

    r = subprocess.run(MJDRIVE + ["tasks", "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr

    def no_constants(name):
        raise ValueError(f"not strict JSON: {name}")
    data = json.loads(r.stdout, parse_constant=no_constants)
    assert [tuple(p) for p in data["dm_control"]] == list(mjdrive.tasks.ALL_TASKS)
    assert data["tags"]["paper"] == ["short_route", "long_route"]
    assert [t["name"] for t in data["tasks"]] == list(mjdrive.tasks.TASK_NAMES)
    assert data["tasks"][2] == {"name": "random_route", "towns": ["town01", "town02"], "tags": ["generalisation"],
                                "gymnasium": "mjdrive/RandomRoute-v0"}


# -- --help defaults ----------------------------------------------------------------------------
@dataclasses.dataclass
class Options:
    out: str = ""
    """Folder."""
    path: str = ""
    """A file; empty: none."""
    decay: float = 0.9330329915368074
    """A factor."""
    zero: float = 0.0
    """A number."""
    betas: tuple[float, float] = (0.9, 0.99)
    """Two numbers."""
    flag: bool = True
    """A switch."""


def test_defaults_read_as_they_would_be_typed():
    import argparse

    p = argparse.ArgumentParser()
    add_config_arguments(p, Options)
    text = " ".join(p.format_help().split())
    for shown in ("[default: none]", "[default: 0.933033]", "[default: 0]", "[default: 0.9 0.99]", "[default: on]"):
        assert shown in text, (shown, text)
    assert show_default(1e-8) == "1e-08" and show_default(3e-4) == "0.0003" and show_default(False) == "off"
    assert show_default(120.0) == "120" and show_default(500000) == "500000"


@pytest.mark.parametrize("path", [("train", "bc"), ("train", "ppo"), ("train", "gail"), ("train", "bcgail"),
                                  ("reproduce",)])
def test_no_help_shows_an_empty_or_unreadable_default(path):
    text = " ".join(_subparser(build_parser(), *path).format_help().split())
    defaults = re.findall(r"\[default: ([^\]]*)\]", text)
    assert len(defaults) > 5
    for shown in defaults:
        assert shown.strip(), f"{' '.join(path)}: an empty [default: ]"
        assert not re.search(r"\d\.\d{7,}", shown), f"{' '.join(path)}: [default: {shown}]"
        assert shown not in ("True", "False", "None") and not shown.startswith("("), shown
    if path[0] == "train" and path[1] != "bc":
        limit, _ = actor_limit()
        assert f"At most {limit} on this machine" in text and "MJDRIVE_MAX_ACTORS" in text


# -- --actors has a bound -----------------------------------------------------------------------
def test_too_many_actors_are_refused_before_any_work(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("MJDRIVE_MAX_ACTORS", raising=False)
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    limit, rule = actor_limit()
    assert limit >= 16 and "per CPU core" in rule
    for algorithm in ("ppo", "bcgail"):
        out = tmp_path / algorithm
        assert main(["train", algorithm, "--out", str(out), "--actors", "1000", "--dataset", "nope.h5"]) == 2
        [err] = capsys.readouterr().err.strip().splitlines()
        assert f"1000 actors are more than this machine may run: at most {limit}" in err, err
        assert "MJDRIVE_MAX_ACTORS=1000" in err and "--ray-address" in err
        assert not out.exists()  # refused before the output folder (or the dataset) was touched
    # the override, named in the message that used it
    monkeypatch.setenv("MJDRIVE_MAX_ACTORS", "1")
    assert main(["train", "ppo", "--out", str(tmp_path / "o"), "--actors", "2"]) == 2
    assert "at most 1 (MJDRIVE_MAX_ACTORS=1)" in capsys.readouterr().err
    monkeypatch.setenv("MJDRIVE_MAX_ACTORS", "many")
    assert main(["train", "ppo", "--out", str(tmp_path / "o"), "--actors", "2"]) == 2
    [err] = capsys.readouterr().err.strip().splitlines()
    assert "MJDRIVE_MAX_ACTORS='many' is not a whole number" in err
    # actors on a Ray cluster are the cluster's to hold (RayActors checks its CPUs)
    monkeypatch.setenv("MJDRIVE_MAX_ACTORS", "4")
    check_actors({"actors": 64, "backend": "ray", "ray_address": "head:6379"})
    with pytest.raises(UsageError, match="at most 4"):
        check_actors({"actors": 64, "backend": "ray", "ray_address": ""})  # a local Ray: this machine


def test_the_backends_refuse_too_many_actors_before_starting_one(monkeypatch):
    monkeypatch.setenv("MJDRIVE_MAX_ACTORS", "3")
    spec = ActorSpec("short_route", 0, dict(cameras=False, camera_size=None))
    t = time.perf_counter()
    with pytest.raises(UsageError, match="4 actors are more than this machine may run: at most 3"):
        Actors([spec] * 4)
    assert time.perf_counter() - t < 1.0  # no process was started
    ray = pytest.importorskip("ray")
    if ray.is_initialized():
        pytest.skip("a Ray is running in this process")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    from mjdrive.actors.ray import RayActors

    with pytest.raises(UsageError, match="at most 3"):
        RayActors([spec] * 4)
    assert not ray.is_initialized()  # refused before a local Ray was started


# -- mjdrive leaderboard ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def expert_results(tmp_path_factory):
    """A real run's results (the expert, one episode)."""
    from mjdrive.bench.evaluate import ExpertAgent, evaluate

    return evaluate(ExpertAgent(), ["short_route"], episodes=1, progress=False)


def test_leaderboard_rows_name_the_results_they_came_from(expert_results, tmp_path, capsys):
    from mjdrive.bench.evaluate import write_results

    a, b = tmp_path / "run_a", tmp_path / "run_b"
    write_results(expert_results, a)
    write_results(expert_results, b)
    assert main(["leaderboard", str(a), str(b / "results.json")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("| agent | task |") and lines[0].endswith("| results |")
    rows = [line for line in lines if line.startswith("| expert | short_route | 1 |")]
    assert len(rows) == 2 and rows[0] != rows[1]
    assert rows[0].endswith(f"| {a} |") and rows[1].endswith(f"| {b / 'results.json'} |")
    assert all(len(line.split("|")) == len(lines[0].split("|")) for line in lines[1:])


def test_nocrash_rows_name_the_results_they_came_from(tmp_path, capsys):
    # hand-made (a real NoCrash run takes minutes: tests/bench/test_nocrash.py); only the fields the table reads
    level = {"n_episodes": 1, "vehicles": 70, "success_rate": 100.0, "infractions_per_km": 0.0, "infractions": {},
             "driving_score": {"mean": 90.0, "std": 0.0}, "route_completion": {"mean": 100.0, "std": 0.0}}
    run = {"schema": "mjdrive-results/1", "agent": "expert", "protocol": "nocrash",
           "nocrash": {"summary": {"dense": level}}}
    for name in ("x", "y"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps(run))
    assert main(["leaderboard", str(tmp_path / "x"), str(tmp_path / "y")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("| agent | traffic |") and lines[0].endswith("| results |")
    rows = [line for line in lines if line.startswith("| expert | dense | 70 | 1 |")]
    assert [r.rsplit("|", 2)[1].strip() for r in rows] == [str(tmp_path / "x"), str(tmp_path / "y")]


def test_a_reader_that_stops_early_ends_the_command_quietly():
    """`mjdrive tasks | head -1`: the closed pipe ends the command as SIGPIPE would, without a traceback."""
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "mjdrive.cli", "tasks"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stdout.close()  # before the command has imported enough to print anything
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141 and "Traceback" not in err, err

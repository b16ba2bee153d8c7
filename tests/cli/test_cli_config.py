"""The command line generated from the config dataclasses, --version, and the error handler."""

import argparse
import dataclasses

import pytest

import mjdrive
from mjdrive.cli import main as cli
from mjdrive.cli.main import build_parser, main


def _subparser(parser, *path):
    for name in path:
        action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = action.choices[name]
    return parser


@pytest.mark.parametrize("path, config", [
    (("train", "bc"), "mjdrive.agents.bc_config:BCConfig"),
    (("train", "ppo"), "mjdrive.agents.ppo:PPOConfig"),
    (("train", "gail"), "mjdrive.agents.gail:GAILConfig"),
    (("train", "bcgail"), "mjdrive.agents.bcgail:BCGAILConfig"),
    (("reproduce",), "mjdrive.bench.reproduce_plan:ReproduceConfig"),
])
def test_every_config_field_is_an_option_with_its_help_and_default(path, config):
    import importlib

    module, name = config.split(":")
    cls = getattr(importlib.import_module(module), name)
    parser = _subparser(build_parser(), *path)
    actions = {a.dest: a for a in parser._actions}
    for f in dataclasses.fields(cls):
        assert f.name in actions, f"{' '.join(path)} has no option for {cls.__name__}.{f.name}"
        a = actions[f.name]
        assert a.help and len(a.help) > 10, (path, f.name)
        if not a.required and a.option_strings:
            assert "[default:" in a.help, (path, f.name, a.help)
            if f.name not in ("epochs",):  # bc's epochs default comes from the preset
                assert a.default == f.default or list(a.default) == list(f.default), (path, f.name)
    if "task" in actions and path[0] == "train":
        assert tuple(actions["task"].choices) == mjdrive.tasks.TASK_NAMES


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"mjdrive {mjdrive.__version__}"


def test_our_errors_are_one_line_and_bugs_keep_their_traceback(capsys, tmp_path, monkeypatch):
    assert main(["evaluate", "--agent", "expert", "--task", "nope", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["mjdrive evaluate: error: unknown task(s) 'nope'; valid tasks: short_route, long_route, random_route, "
                   "short_route_traffic, long_route_traffic, random_route_traffic"]

    def buggy(args):
        return {}["a bug"]

    monkeypatch.setattr(cli, "cmd_tasks", buggy)
    with pytest.raises(KeyError, match="a bug"):  # not swallowed into a line
        main(["tasks"])


def test_project_errors_derive_from_the_builtin_a_caller_expects():
    from mjdrive.actors.local import ActorFailure
    from mjdrive.data.dataset import DatasetError
    from mjdrive.utils.errors import MjdriveError, UnknownNameError, UsageError
    from mjdrive.bench.evaluate import AgentError

    assert issubclass(DatasetError, ValueError) and issubclass(DatasetError, MjdriveError)
    assert issubclass(AgentError, UsageError) and issubclass(ActorFailure, RuntimeError)
    with pytest.raises(KeyError) as info:
        mjdrive.tasks.load("nope")
    assert isinstance(info.value, UnknownNameError) and str(info.value).startswith("unknown task 'nope'")

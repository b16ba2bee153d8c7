"""`mjdrive train ppo|gail|bcgail`: the reinforcement and adversarial imitation learners.

The options are generated from the learners' config dataclasses: one flag per field, its help
line from the field's docstring, its default from the dataclass (the paper's Table I). The
configs are torch-free, so `mjdrive --help` does not import torch.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import sys
import typing
from pathlib import Path

from mjdrive import atomic
from mjdrive.cli_types import finite_float, nonneg_int

HELP = {
    "ppo": "PPO on the task's dense reward (points crossed): a baseline and a check of PPO",
    "gail": "GAIL: PPO on the reward of a Wasserstein critic trained against the demonstrations",
    "bcgail": "BC-GAIL: GAIL with an alpha-weighted behaviour-cloning term, alpha decaying per update",
}


def _configs() -> dict:
    from mjdrive.agents.bcgail import BCGAILConfig
    from mjdrive.agents.gail import GAILConfig
    from mjdrive.agents.ppo import PPOConfig

    return {"ppo": PPOConfig, "gail": GAILConfig, "bcgail": BCGAILConfig}


def field_docs(cls) -> dict[str, str]:
    """The docstring under each field of a dataclass (and of its bases)."""
    docs = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        body = ast.parse(inspect.getsource(klass)).body[0].body
        for node, nxt in zip(body, body[1:]):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(nxt, ast.Expr)
                    and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _choices() -> dict:
    from mjdrive.agents.gail import REWARD_KINDS
    from mjdrive.agents.ppo import EVAL_PROTOCOLS, PRESETS

    return {"preset": tuple(PRESETS), "eval_protocol": EVAL_PROTOCOLS, "reward": REWARD_KINDS}


def add_config_arguments(parser, cls, required=("out",)) -> None:
    choices = _choices()
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        kind, default = hints[f.name], f.default
        help_text = docs.get(f.name, "")
        if f.name == "task":
            help_text += " (`mjdrive tasks` lists them)"
        kw = dict(dest=f.name, help=f"{help_text} [default: {default}]" if f.name not in required else help_text)
        if f.name in required:
            kw.update(required=True)
        else:
            kw.update(default=default)
        if kind is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, **kw)
        elif typing.get_origin(kind) is tuple:
            parser.add_argument(flag, type=finite_float, nargs=len(typing.get_args(kind)), metavar="X", **kw)
        else:
            number = {int: nonneg_int, float: finite_float}.get(kind, kind)
            parser.add_argument(flag, type=number, choices=choices.get(f.name), **kw)


def cmd_train_rl(args) -> int:
    import mjdrive.tasks
    from mjdrive.agents.learner import train

    cls = _configs()[args.algorithm]
    config = cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls)})
    if config.task not in mjdrive.tasks.TASK_NAMES:
        raise ValueError(f"unknown task {config.task!r}; valid tasks: {', '.join(mjdrive.tasks.TASK_NAMES)}")
    config.resolved()  # every number checked before the first actor starts
    atomic.check_output_dir(config.out)
    summary = train(config)
    out = Path(config.out)
    promised = [out / "last.pt", out / "log.jsonl"]
    if config.eval_every and summary["updates"] >= config.eval_every:
        promised += [out / "best.pt", out / "curve.png", out / "train.rrd"]
    print(f"{summary['updates']} updates, {summary['interactions']} interactions in {summary['wall_time'] / 60:.1f} min; "
          f"best deterministic evaluation {summary['best_eval']}")
    missing = [p for p in promised if not p.exists()]
    for p in promised:
        if p.exists():
            print(f"wrote {p}")
    if missing:
        print(f"error: missing {', '.join(map(str, missing))}", file=sys.stderr)
        return 1
    return 0


def add_rl_parsers(algo) -> None:
    """Add the ppo, gail and bcgail parsers under `mjdrive train`."""
    for name, cls in _configs().items():
        p = algo.add_parser(name, help=HELP[name], description=HELP[name] + ". Defaults: the paper's Table I.")
        add_config_arguments(p, cls)
        p.set_defaults(func=cmd_train_rl, algorithm=name)

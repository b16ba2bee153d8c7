"""Command-line options generated from config dataclasses: one flag per field, its help line
from the field's docstring, its default from the dataclass, its choices where a field has them.

Restating a default or a help text by hand in a parser is how the two drift apart; here the
dataclass is the only place either is written. Defaults are shown as they would be typed
(`show_default`). A field named `actors` (the training and reproduce configs) has its limit on
this machine added to its help and is checked against it by `config_from_args`, before any work.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import os
import types
import typing

from mjdrive.cli.arg_types import finite_float, nonneg_int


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


def show_default(value) -> str:
    """A default as the help shows it: as it would be typed on the command line. Floats in at
    most 6 significant digits (0.9330329915368074 -> 0.933033), a tuple as its values (0.9 0.99),
    booleans as on / off, an empty text or None as `none`."""
    if value is None or value == "":
        return "none"
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (tuple, list)):
        return " ".join(show_default(v) for v in value) or "none"
    return str(value)


def _actors_note() -> str:
    from mjdrive.actors.local import MAX_ACTORS_ENV, actor_limit
    from mjdrive.utils.errors import UsageError

    try:
        limit, rule = actor_limit()
    except UsageError:  # a bad MJDRIVE_MAX_ACTORS is named when the option is used, not in --help
        limit, rule = "?", f"{MAX_ACTORS_ENV} is not a whole number"
    return (f" At most {limit} on this machine ({rule}); {MAX_ACTORS_ENV}=N overrides; not checked with "
            "--backend ray on a cluster (--ray-address or RAY_ADDRESS), whose CPUs are, nor with --backend warp, "
            "where they are worlds of one batched environment.")


def check_actors(values: dict) -> None:
    """`actors` against this machine's limit (mjdrive.actors.local.actor_limit), unless they run on a Ray
    cluster (--backend ray with --ray-address or RAY_ADDRESS), whose CPUs RayActors checks, or as the
    worlds of --backend warp."""
    if "actors" not in values:
        return
    from mjdrive.actors.local import check_actor_count

    cluster = values.get("backend") == "ray" and (values.get("ray_address") or os.environ.get("RAY_ADDRESS"))
    if not cluster and values.get("backend") != "warp":  # warp's worlds are not processes
        check_actor_count(values["actors"])


def add_config_arguments(parser, cls, required=("out",), choices: dict | None = None, skip=(),
                         defaults: dict | None = None, types: dict | None = None) -> None:
    """One `--field-name` per field of `cls` (bools as --x / --no-x, tuples as N values).
    `choices` maps field names to their allowed values; `defaults` overrides a shown default
    (with its own text) where a command resolves it later, e.g. from a preset; `types` gives a
    stricter parse-time check than the default (whole numbers >= 0, finite numbers)."""
    choices, defaults, types = choices or {}, defaults or {}, types or {}
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        flag = "--" + f.name.replace("_", "-")
        kind = _without_none(hints[f.name])
        default, shown = defaults.get(f.name, (f.default, None))
        shown = show_default(default) if shown is None else shown
        help_text = docs.get(f.name, "").replace("%", "%%")  # argparse formats help with %
        help_text += _actors_note() if f.name == "actors" else ""
        kw = dict(dest=f.name, help=help_text if f.name in required else f"{help_text} [default: {shown}]")
        kw.update(required=True) if f.name in required else kw.update(default=default)
        if kind is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, **kw)
        elif typing.get_origin(kind) is tuple and typing.get_args(kind)[-1] is Ellipsis:
            parser.add_argument(flag, nargs="+", choices=choices.get(f.name), **kw)
        elif typing.get_origin(kind) is tuple:
            parser.add_argument(flag, type=finite_float, nargs=len(typing.get_args(kind)), metavar="X", **kw)
        else:
            number = types.get(f.name) or {int: nonneg_int, float: finite_float}.get(kind, str)
            parser.add_argument(flag, type=number, choices=choices.get(f.name), **kw)


def _without_none(hint):
    """X of `X | None` (a field whose none a config resolves later, e.g. from a recipe); else the hint."""
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return rest[0] if len(rest) == 1 else hint
    return hint


def config_from_args(cls, args, **override):
    """An instance of `cls` from the parsed options (fields the parser skipped keep their defaults);
    more actors than this machine may run are refused here (`check_actors`)."""
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if hasattr(args, f.name)}
    values = {**values, **override}
    check_actors(values)
    return cls(**values)

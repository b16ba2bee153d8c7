"""Command-line options generated from config dataclasses: one flag per field, its help line
from the field's docstring, its default from the dataclass, its choices where a field has them.

Restating a default or a help text by hand in a parser is how the two drift apart; here the
dataclass is the only place either is written.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import typing

from mjdrive.cli_types import finite_float, nonneg_int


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
        kind = hints[f.name]
        default, shown = defaults.get(f.name, (f.default, f.default))
        help_text = docs.get(f.name, "")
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


def config_from_args(cls, args, **override):
    """An instance of `cls` from the parsed options (fields the parser skipped keep their defaults)."""
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if hasattr(args, f.name)}
    return cls(**{**values, **override})

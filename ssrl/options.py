"""Command-line options generated from config dataclasses.

A config's fields are the single source of a command's options: `add_options` gives each named
field a ``--flag`` whose type follows the field's annotation, whose help is the docstring under
the field and whose default is the field's default, so a config built from the parsed options
(`ConfigOptions.build`) equals one built in Python with the same arguments. (A sweep asks for
None defaults instead, to tell an option left out from one given.)

Comma lists (``--followers ssrl,single``, ``--switch-every 1,3``, ``--seeds 0-3,8``) are read by
one parser, `ssrl.config.parse_list`. A bad value is reported by argparse under its flag, and a
ConfigError raised later names the field (``Exp1Config.trials_per_phase``), which
`name_flags` turns back into the flag (``--trials-per-phase``).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import json
import re
import textwrap
import types
import typing
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

from ssrl.config import ConfigError, parse_list

_OPTIONS_KEY = "config_options"  # where a parser keeps its ConfigOptions (see `options_of`)


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """{field: the docstring under it, whitespace folded} of a dataclass, read from its source."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = next(n for n in tree.body if isinstance(n, ast.ClassDef)).body
    docs: dict[str, str] = {}
    for node, after in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def flag_of(name: str) -> str:
    """The option of a field: ``trials_per_phase`` -> ``--trials-per-phase``."""
    return "--" + name.replace("_", "-")


def list_type(kind: type = str, ranges: bool = False) -> Callable[[str], tuple]:
    """An argparse type for a comma list of `kind` (ranges ``0-3`` too, with `ranges`)."""

    def convert(text: str) -> tuple:
        try:
            return parse_list(text, kind, ranges=ranges)
        except ConfigError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    convert.__name__ = f"{kind.__name__} list"  # argparse names the type in some messages
    return convert


def checked(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """An argparse type from a parser that raises ValueError: argparse then names the flag."""

    def convert(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    convert.__name__ = getattr(parse, "__name__", "value")
    return convert


def json_mapping(text: str) -> dict:
    """An argparse type: a JSON object (``'{"release_after": 2.0}'``), or ``@FILE`` naming a
    JSON file that holds one."""
    source = "JSON"
    if text.startswith("@"):
        source = text[1:]
        try:
            text = Path(source).read_text()
        except OSError as e:
            raise argparse.ArgumentTypeError(f"cannot read {source}: {e.strerror}") from None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"{source}: not JSON ({e})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"{source}: expected a JSON object {{...}}, got {value!r}")
    return value


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def _show(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, tuple | list):
        return ",".join(map(str, value)) if value else "none"
    return str(value)


def _argparse_kwargs(hint: Any, flag: str) -> dict[str, Any]:
    """type/choices/metavar/action for a field annotation."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):  # X | None: the option gives an X
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return _argparse_kwargs(rest[0], flag)
    if hint is bool:
        return {"action": argparse.BooleanOptionalAction}
    if origin is Literal:
        return {"choices": args, "type": type(args[0])}
    if hint is dict or origin in (dict, Mapping):
        return {"type": json_mapping, "metavar": "JSON|@FILE"}
    if hint in (int, float, str):
        return {"type": hint, "metavar": {int: "N", float: "X", str: None}[hint]}
    if (
        origin is tuple
        and args
        and args[0] in (int, str)
        and all(a in (args[0], ...) for a in args)
    ):
        kind = args[0]
        metavar = "K[,K...]" if kind is int else "NAME[,NAME...]"
        return {"type": list_type(kind, ranges=kind is int), "metavar": metavar}
    raise TypeError(f"{flag}: no command-line form for a field of type {hint!r}")


@dataclasses.dataclass(frozen=True)
class ConfigOptions:
    """The options `add_options` made for some fields of one config class."""

    cls: type
    flags: Mapping[str, str]  # field -> its flag
    dests: Mapping[str, str]  # field -> its argparse dest

    def given(self, args: argparse.Namespace) -> dict[str, Any]:
        """{field: value} of the options given on the command line."""
        out = {}
        for name, dest in self.dests.items():
            value = getattr(args, dest)
            if value is not None:
                out[name] = value
        return out

    def build(self, args: argparse.Namespace, **fixed: Any) -> Any:
        """The config from the given options, `fixed` fields on top, the rest its defaults.
        A bad value's error names its flag."""
        try:
            return self.cls(**{**self.given(args), **fixed})
        except ValueError as e:
            raise type(e)(name_flags(str(e), [self])) from None


def add_options(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    names: Sequence[str],
    *,
    flags: Mapping[str, str] | None = None,
    notes: Mapping[str, str] | None = None,
    choices: Mapping[str, Sequence] | None = None,
    defaults: bool = True,
) -> ConfigOptions:
    """One option per field of `cls` in `names` (see the module docstring).

    `flags` renames a field's option (``{"from_dir": "--from"}``); `notes` adds to a field's
    help what only the command knows (the registered Follower names, say); `choices` limits a
    field's values. With `defaults` False the parsed default is None, so that a field left out
    can be told from one given (the help still shows the dataclass's default).
    """
    docs = field_docs(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    made_flags, dests = {}, {}
    for name in names:
        if name not in fields:
            raise TypeError(f"{cls.__name__} has no field {name!r}")
        if name not in docs:
            raise TypeError(f"{cls.__name__}.{name} has no docstring to be its help")
        flag = (flags or {}).get(name, flag_of(name))
        field = fields[name]
        default = field.default_factory() if callable(field.default_factory) else field.default
        # The docs name sibling fields; the help names the options the user types.
        help_text = docs[name]
        siblings = [re.escape(n) for n in names if "_" in n]
        if siblings:  # an empty alternation would match at every word boundary
            help_text = re.sub(
                r"\b(" + "|".join(siblings) + r")\b",
                lambda m: (flags or {}).get(m[1], flag_of(m[1])),
                help_text,
            )
        help_text = help_text.replace("%", "%%")
        if notes and name in notes:
            help_text += " " + notes[name].replace("%", "%%")
        help_text += f" (default {_show(default).replace('%', '%%')})"
        kwargs = _argparse_kwargs(hints[name], flag)
        if choices and name in choices:
            kwargs["choices"] = tuple(choices[name])
        dest = name if flag == flag_of(name) else flag.lstrip("-").replace("-", "_")
        parser.add_argument(
            flag, dest=dest, default=default if defaults else None, help=help_text, **kwargs
        )
        made_flags[name], dests[name] = flag, dest
    options = ConfigOptions(cls, made_flags, dests)
    parser.set_defaults(**{_OPTIONS_KEY: [*(parser.get_default(_OPTIONS_KEY) or ()), options]})
    return options


def options_of(args: argparse.Namespace) -> list[ConfigOptions]:
    """Every ConfigOptions of the sub-command that parsed `args`."""
    return list(getattr(args, _OPTIONS_KEY, None) or ())


def name_flags(
    message: str, options: Iterable[ConfigOptions], more: Mapping[str, str] | None = None
) -> str:
    """`message` with each ``Owner.field`` of an option replaced by its flag.

    `more` maps further ``owner.name`` spellings (a run function's argument, say) to flags.
    """
    table = {f"{o.cls.__name__}.{name}": flag for o in options for name, flag in o.flags.items()}
    table.update(more or {})
    if not table:
        return message
    pattern = re.compile(r"\b(" + "|".join(map(re.escape, sorted(table, key=len)[::-1])) + r")\b")
    return pattern.sub(lambda m: table[m[1]], message)

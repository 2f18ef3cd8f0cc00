"""A service's command-line options, built from its config dataclass: each option written once.

A field of a service's config dataclass is its option: `--games` for `games` (underscores
become hyphens), with the field's type and default, and the first sentence of the field's
docstring (the string literal written under it, as every config here does) as its help, the
default appended. `tat.cli.apply_environment` then lets TAT_GAMES set it, so the dataclass is
also the one definition of the service's environment. What the command line needs beyond the
field — another flag, a metavar, choices, a word that stands for None — is said on the field
with `option(...)`. A command names the fields it offers (`add_options`); the others stay
internal. `argv` turns a config back into the arguments that make it, which is how `tat run`
starts its services from the settings it composed of theirs."""
from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import re
import textwrap
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

METADATA_KEY = "tat.option"


@dataclass(frozen=True)
class Option:
    """How a config field is spelled on the command line, beyond what the field says itself."""

    flag: str | None = None
    """The flag, when it is not --<field-name> (e.g. --id for `actor_id`)."""
    metavar: str | None = None
    choices: tuple[Any, ...] | None = None
    none: str | None = None
    """A word that means None (e.g. "off" for a listening address)."""
    help: str | None = None
    """Help text when the docstring's first sentence does not read well as one."""


def option(default: Any = dataclasses.MISSING, *, default_factory: Any = dataclasses.MISSING,
           **spelling: Any) -> Any:
    """A dataclass field with its command-line spelling (`Option`'s fields as keywords)."""
    return dataclasses.field(default=default, default_factory=default_factory,
                             metadata={METADATA_KEY: Option(**spelling)})


class ExtendAfterDefault(argparse.Action):
    """An option that takes several values and may be repeated (`--store A --store B C` is
    [A, B, C]), whose first use on the command line replaces its default (one the environment
    gave, say) instead of adding to it: argparse's "extend" and "append" add to the default."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        current = getattr(namespace, self.dest, None)
        items = [] if current is None or current is self.default else list(current)
        items.extend(values if isinstance(values, list) else [values])
        setattr(namespace, self.dest, items)


def check_positive(obj: object, names: tuple[str, ...]) -> None:
    """ValueError naming the first of the fields `names` of a config that is not > 0."""
    for name in names:
        if getattr(obj, name) <= 0:
            raise ValueError(f"{name} must be > 0, got {getattr(obj, name)}")


def spelling(cls: type, name: str) -> Option:
    return field_of(cls, name).metadata.get(METADATA_KEY, Option())


def flag_of(cls: type, name: str) -> str:
    """The flag of field `name` of `cls`: --field-name unless the field says otherwise."""
    return spelling(cls, name).flag or "--" + name.replace("_", "-")


def field_of(cls: type, name: str) -> dataclasses.Field:
    for f in dataclasses.fields(cls):
        if f.name == name:
            return f
    raise KeyError(f"{cls.__name__} has no field {name!r}")


def has_default(cls: type, name: str) -> bool:
    f = field_of(cls, name)
    return f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING


def default_of(cls: type, name: str) -> Any:
    f = field_of(cls, name)
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise KeyError(f"{cls.__name__}.{name} has no default")


def docstrings(cls: type) -> dict[str, str]:
    """Field name -> the docstring written under it, for `cls` and its dataclass bases."""
    out: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        body = tree.body[0].body  # type: ignore[attr-defined]
        for node, after in zip(body, body[1:]):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                    and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                    and isinstance(after.value.value, str)):
                out[node.target.id] = inspect.cleandoc(after.value.value)
    return out


def first_sentence(text: str) -> str:
    """The docstring's first sentence, on one line, without its full stop."""
    flat = " ".join(text.split())
    return re.split(r"(?<!e\.g\.)(?<!i\.e\.)(?<=\.)\s+(?=[A-Z0-9`])", flat, maxsplit=1)[0].rstrip(".")


def value_type(cls: type, name: str) -> tuple[type, bool]:
    """(the field's type, whether it may be None): `int | None` -> (int, True)."""
    hint = typing.get_type_hints(cls)[name]
    args = typing.get_args(hint)
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        kinds = [a for a in args if a is not type(None)]
        if len(kinds) != 1:
            raise TypeError(f"{cls.__name__}.{name}: only `X | None` unions can be options")
        return kinds[0], True
    return hint, False


def shown(value: Any, none: str | None) -> str:
    if value is None:
        return none or "none"
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def help_text(cls: type, name: str, default: Any, docs: Mapping[str, str]) -> str:
    """The field's help: its first sentence with `other_field` written as --other-field, and
    its default unless the default is None (a docstring says what None means)."""
    spell = spelling(cls, name)
    text = spell.help or first_sentence(docs.get(name, ""))
    names = {f.name for f in dataclasses.fields(cls)}
    text = re.sub(r"`(\w+)`", lambda m: flag_of(cls, m[1]) if m[1] in names else m[0], text)
    text = without_code_references(text)
    text = text.replace("%", "%%")  # argparse formats help with %
    first = text.split(" ", 1)[0]
    if first[:1].isupper() and first[1:].islower():  # "The policy" -> "the policy"; "M:", "TensorBoard" stay
        text = text[0].lower() + text[1:]
    if default is None and spell.none is None:
        return text
    told = f"default {shown(default, spell.none)}"
    return f"{text} ({told})" if text else told


CODE_REFERENCE = r"`[A-Za-z_][\w.]*`"
"""A backticked Python name (`process_seeds`, `tat.bus.access`): written in a docstring for the
reader of the source, it means nothing at a prompt. A backticked command (`tat access init`)
has spaces and stays."""


def without_code_references(text: str) -> str:
    """`text` without the code references it makes in passing: "(`x`)", or ", `x`" / "; `x`"
    closing a parenthesis ("(weights.pub, `tat.bus.signing`)" -> "(weights.pub)")."""
    text = re.sub(rf"\s*\({CODE_REFERENCE}\)", "", text)
    return re.sub(rf"\s*[,;]\s*{CODE_REFERENCE}(?=\))", "", text)


class HelpFormatter(argparse.HelpFormatter):
    """argparse's layout, except that a description or an epilog keeps its paragraphs and its
    indented lines: "Examples:" over commands to paste, one a line, reads as written, while
    the prose around it is still wrapped to the terminal (RawDescriptionHelpFormatter would
    keep every line of the prose as the source breaks it)."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        out: list[str] = []
        prose: list[str] = []

        def wrap_prose() -> None:
            if prose:
                out.append(textwrap.fill(" ".join(prose), width, initial_indent=indent, subsequent_indent=indent))
                prose.clear()
        for line in text.strip("\n").splitlines():
            if not line.strip():
                wrap_prose()
                out.append("")
            elif line[0].isspace():
                wrap_prose()
                out.append(indent + line.rstrip())
            else:
                prose.extend(line.split())
        wrap_prose()
        return "\n".join(out)


def converter(kind: type, none: str | None) -> Callable[[str], Any]:
    """argparse's `type` for a field of `kind`: int, float, str, Path (or a `type` it names)."""
    if kind not in (int, float, str, Path):
        raise TypeError(f"no command-line form for {kind!r}")
    if none is None:
        return kind

    def parse(text: str) -> Any:
        return None if text == none else kind(text)
    parse.__name__ = kind.__name__  # argparse names the type in its error message
    return parse


def add_options(parser: argparse.ArgumentParser | Any, cls: type, names: Iterable[str], *,
                flags: Mapping[str, str] | None = None, defaults: Mapping[str, Any] | None = None,
                shown_defaults: Mapping[str, Any] | None = None) -> None:
    """Add field `names` of config dataclass `cls` to `parser` (or an argument group) as
    options whose dest is the flag's name (`dest_of`; `values` maps them back). `flags` renames a flag here (`tat run
    --eval-episodes` for EvalConfig.episodes: dest eval_episodes); `defaults` replaces a
    field's default; `shown_defaults` what --help says the default is, where the parsed
    default is a marker (`tat run` parses None for "not given", to resume with the saved)."""
    docs = docstrings(cls)
    flags, defaults, shown_defaults = flags or {}, defaults or {}, shown_defaults or {}
    for name in names:
        spell = spelling(cls, name)
        kind, _ = value_type(cls, name)
        flag = flags.get(name) or flag_of(cls, name)
        required = name not in defaults and not has_default(cls, name)
        default = None if required else defaults[name] if name in defaults else default_of(cls, name)
        told = None if required else shown_defaults[name] if name in shown_defaults else default
        kwargs: dict[str, Any] = dict(dest=flag[2:].replace("-", "_"), default=default, required=required,
                                      help=help_text(cls, name, told, docs))
        if kind is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        else:
            kwargs["type"] = converter(kind, spell.none)
            if spell.choices is not None:
                kwargs["choices"] = spell.choices
            if spell.metavar is not None:
                kwargs["metavar"] = spell.metavar
        parser.add_argument(flag, **kwargs)


def dest_of(cls: type, name: str) -> str:
    """Where argparse puts field `name`: its flag's name (`args.spool` for --spool)."""
    return flag_of(cls, name)[2:].replace("-", "_")


def values(args: argparse.Namespace, cls: type, names: Iterable[str]) -> dict[str, Any]:
    """The parsed values of fields `names` of `cls`, by field name, to build a config."""
    return {name: getattr(args, dest_of(cls, name)) for name in names}


def argv(config: Any, names: Iterable[str]) -> list[str]:
    """The command-line arguments that set fields `names` of `config` to its values, the
    inverse of `add_options` (a None without a word for it is left to the default)."""
    out: list[str] = []
    cls = type(config)
    for name in names:
        value, spell = getattr(config, name), spelling(cls, name)
        flag = flag_of(cls, name)
        if isinstance(value, bool):
            out.append(flag if value else "--no-" + flag[2:])
        elif value is None:
            if spell.none is not None:
                out += [flag, spell.none]
            elif default_of(cls, name) is not None:
                raise ValueError(f"{cls.__name__}.{name} = None has no command-line form")
        else:
            out += [flag, repr(value) if isinstance(value, float) else str(value)]
    return out

"""Command-line flags from a dataclass, CleanRL style: each field's docstring is its help."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import itertools
import textwrap
from typing import Any, TypeVar, get_origin, get_type_hints

T = TypeVar("T")


# Plural list flags also answer to their singular (--dataset adult reads naturally).
ALIASES = {"datasets": "--dataset", "policies": "--policy", "params": "--param"}


def field_docs(cls: type) -> dict[str, str]:
    """The string literal under each field of a dataclass (and of its bases), by field name."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__[:-1]):
        tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        body = tree.body[0].body  # type: ignore[attr-defined]
        for node, following in itertools.pairwise(body):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(following, ast.Expr)
                and isinstance(following.value, ast.Constant)
                and isinstance(following.value.value, str)
            ):
                docs[node.target.id] = following.value.value.strip()
    return docs


def parse_args(cls: type[T], argv: list[str] | None = None, prog: str | None = None) -> T:
    """Parse ``--field value`` flags into ``cls``; ``list[str]`` fields are repeatable flags.

    A field named ``params`` is spelt ``--param`` (``--param k=v`` repeated reads better than
    ``--params``); ``datasets`` and ``policies`` also answer to ``--dataset`` and ``--policy``.
    A field whose metadata has ``"parse"`` (a function of the flag's text) takes what it returns
    (for a ``list`` field, one per repetition); a ``ValueError`` it raises is argparse's usage
    error naming the flag (exit status 2).
    """
    parser = argparse.ArgumentParser(prog=prog, description=(cls.__doc__ or "").strip())
    hints = get_type_hints(cls)
    docs = field_docs(cls)
    for field in dataclasses.fields(cls):  # type: ignore[arg-type]
        kind: Any = hints[field.name]
        names = ["--" + field.name.replace("_", "-"), ALIASES.get(field.name)]
        flags = [f for f in names if f] if field.name != "params" else ["--param"]
        default = (
            field.default_factory()
            if field.default_factory is not dataclasses.MISSING
            else field.default
        )
        help_text = f"{docs.get(field.name, '')} (default: {default!r})"
        parse = field.metadata.get("parse")
        if parse is not None:
            many: dict[str, Any] = (
                {"action": "append", "default": None}
                if get_origin(kind) is list
                else {"default": default}
            )
            parser.add_argument(
                *flags, dest=field.name, type=_usage_error(parse), help=help_text, **many
            )
        elif kind is bool:
            parser.add_argument(
                *flags,
                dest=field.name,
                default=default,
                help=help_text,
                action=argparse.BooleanOptionalAction,
            )
        elif kind == list[str]:
            parser.add_argument(
                *flags, dest=field.name, action="append", default=None, help=help_text
            )
        else:
            convert = next(t for t in (int, float, str) if kind in (t, t | None))
            parser.add_argument(
                *flags, dest=field.name, type=convert, default=default, help=help_text
            )
    namespace = vars(parser.parse_args(argv))
    for field in dataclasses.fields(cls):  # type: ignore[arg-type]
        if namespace[field.name] is None and field.default_factory is not dataclasses.MISSING:
            namespace[field.name] = field.default_factory()
    return cls(**namespace)


def _usage_error(parse: Any) -> Any:
    """``parse`` with its ``ValueError`` turned into argparse's (so the message is shown as
    ``prog: error: argument --flag: message``, not as a traceback)."""

    def convert(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as error:
            raise argparse.ArgumentTypeError(str(error)) from None

    convert.__name__ = getattr(parse, "__name__", "value")
    return convert

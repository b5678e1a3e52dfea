"""Command-line flags from a dataclass, CleanRL style: each field's docstring is its help."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
from typing import Any, TypeVar, get_type_hints

T = TypeVar("T")


def field_docs(cls: type) -> dict[str, str]:
    """The string literal under each field of a dataclass, by field name."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for node, following in zip(body, body[1:], strict=False):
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

    A field named ``params`` is spelt ``--param`` on the command line (``--param k=v`` repeated
    reads better than ``--params``).
    """
    parser = argparse.ArgumentParser(prog=prog, description=(cls.__doc__ or "").strip())
    hints = get_type_hints(cls)
    docs = field_docs(cls)
    for field in dataclasses.fields(cls):  # type: ignore[arg-type]
        kind: Any = hints[field.name]
        flag = "--" + ("param" if field.name == "params" else field.name.replace("_", "-"))
        default = (
            field.default_factory()  # type: ignore[misc]
            if field.default_factory is not dataclasses.MISSING
            else field.default
        )
        help_text = f"{docs.get(field.name, '')} (default: {default!r})"
        if kind is bool:
            parser.add_argument(flag, dest=field.name, default=default, help=help_text,
                                action=argparse.BooleanOptionalAction)  # fmt: skip
        elif kind == list[str]:
            parser.add_argument(flag, dest=field.name, action="append", default=None,
                                help=help_text)  # fmt: skip
        else:
            convert = next(t for t in (int, float, str) if kind in (t, t | None))
            parser.add_argument(flag, dest=field.name, type=convert, default=default,
                                help=help_text)  # fmt: skip
    namespace = vars(parser.parse_args(argv))
    for field in dataclasses.fields(cls):  # type: ignore[arg-type]
        if namespace[field.name] is None and field.default_factory is not dataclasses.MISSING:
            namespace[field.name] = field.default_factory()  # type: ignore[misc]
    return cls(**namespace)

"""Errors of case files: :class:`CaseError` (one line per problem, each naming its dotted key
path), the key-path formatting of pydantic's errors, and the TOML spelling of the values they
quote."""


from __future__ import annotations

import json
import math
import re
import types
from typing import Annotated, Union, get_args, get_origin

from pydantic import BaseModel, ValidationError


class CaseError(ValueError):
    """A case file that cannot be run; ``problems`` holds one line per problem, each naming
    the key path."""

    def __init__(self, problems: list[str], source: str = "case"):
        self.problems = problems
        #: what the problems are about, as the user named it: the case file's path as given,
        #: a built-in case's name, ``RUN_DIR/run.json`` of a restart
        self.source = source
        super().__init__(f"{source}: " + "; ".join(problems))

    def __str__(self):  # with the source as it is now (a caller may relabel it)
        return f"{self.source}: " + "; ".join(self.problems)




_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_ONE_KEY = r'(?:[A-Za-z0-9_-]+|"(?:[^"\\]|\\.)*")'
#: a message that starts with a (dotted, maybe quoted) key path: 'lengths: ...'
_KEY_PREFIX = re.compile(rf"{_ONE_KEY}(?:\.{_ONE_KEY})*: ")


def _quote(text: str) -> str:
    """A TOML basic string on one printable line (line breaks, control and other
    non-printable characters escaped)."""
    return "".join(c if c.isprintable() else f"\\u{ord(c):04x}" if ord(c) < 0x10000
                   else f"\\U{ord(c):08x}" for c in json.dumps(text, ensure_ascii=False))


def key_path(parts) -> str:
    """A dotted key path as in a TOML file: ``boundary.front.flux``, list indices as numbers
    (``material.virgin.cp.0``), keys that are not bare TOML keys quoted (``probes."a b"``)."""
    out = []
    for p in parts:
        p = str(p) if isinstance(p, int) else p
        out.append(p if _BARE_KEY.fullmatch(p) else _quote(p))
    return ".".join(out)


def _unwrap(tp):
    """(kind, arg) of an annotation: ('model', cls), ('dict', value type), ('list', item type),
    ('union', None) or ('leaf', None); Optional[X] is X."""
    while get_origin(tp) is Annotated:
        tp = get_args(tp)[0]
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return _unwrap(args[0])
        return "union", None
    if origin is dict:
        return "dict", get_args(tp)[1]
    if origin is list:
        return "list", get_args(tp)[0]
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return "model", tp
    return "leaf", None


def _loc_keys(loc, model=None) -> tuple[list, str | None]:
    """The key path of a pydantic error location: the keys and list indices, without the
    union-branch labels pydantic inserts ('float', 'list[list[float]]', ...), and the label of
    the last union branch crossed (None if none). Follows the schema, so that a user key that
    happens to read 'float' is kept."""
    if model is None:
        from .schema import (
            Case,  # the schema quotes key_path in its messages: import here
        )

        model = Case
    kind, arg = "model", model
    parts = []
    skip = False
    branch = None
    for x in loc:
        if skip:  # the label of a union branch: the branches below are lists and numbers
            skip = False
            kind, arg = "any", None
            branch = str(x)
            continue
        parts.append(x)
        if kind == "model":
            f = arg.model_fields.get(x) if isinstance(x, str) else None
            kind, arg = _unwrap(f.annotation) if f is not None else ("leaf", None)
        elif kind in ("dict", "list"):  # a key of a free table, or an index
            kind, arg = _unwrap(arg)
        elif kind == "any":
            kind, arg = "any", None
        if kind == "union":
            skip = True
    return parts, branch


def format_errors(exc: ValidationError, model=None) -> list[str]:
    """One line per offending key path: ``path: message (got value)``."""
    by_path: dict[str, list[dict]] = {}
    located = [(*_loc_keys(e["loc"], model), e) for e in exc.errors()]
    for parts, branch, e in located:
        # a table given for a number-or-table: the scalar branch's "should be a valid number"
        # is noise when the table branch names the offending row
        if (branch is not None and isinstance(e.get("input"), list) and
                e["type"] in ("float_type", "int_type") and
                any(len(p) > len(parts) and p[:len(parts)] == parts for p, _, _ in located)):
            continue
        path = key_path(parts)
        by_path.setdefault(path or "(top level)", []).append(e)
    lines = []
    for path, errs in by_path.items():
        types_ = {e["type"] for e in errs}
        got = errs[0].get("input")
        if len(errs) > 1 and types_ <= {"float_parsing", "float_type", "list_type", "too_short",
                                        "too_long", "int_type", "int_parsing", "finite_number"}:
            msg = ("must be a finite number or a table of [x, value] rows" if "finite_number" in types_
                   else "must be a number or a table of [x, value] rows")
        else:
            msg = "; ".join(dict.fromkeys(
                "unknown key" if e["type"] == "extra_forbidden" else e["msg"].removeprefix("Value error, ")
                for e in errs))
        hide = (isinstance(got, dict) and types_ != {"extra_forbidden"}) or "missing" in types_ or "got" in msg
        shown = "" if hide else f" (got {_show(got)})"
        for part in msg.split("\n"):
            # a model validator names the key it is about: 'lengths: ...' below 'geometry'
            if _KEY_PREFIX.match(part):
                lines.append(part if path == "(top level)" else f"{path}.{part}")
            else:
                lines.append(f"{path}: {part}{shown if part == msg else ''}")
    return lines


def _toml_repr(v) -> str:
    """A value as TOML writes it: true, "text", nan, inf, [1.0, 2.0], {a = 1}."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return _quote(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_repr(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{key_path([k])} = {_toml_repr(x)}" for k, x in v.items()) + "}"
    return "".join(c if c.isprintable() else f"\\u{ord(c):04x}" for c in repr(v))


def _show(value, limit: int = 80) -> str:
    """A value as TOML writes it, shortened."""
    r = _toml_repr(value)
    return r if len(r) <= limit else r[:limit] + " ..."

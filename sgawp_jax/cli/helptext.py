"""Short `--help` for commands whose options come from config dataclasses: one line per
option (flag, default, the first sentence of the field's docstring), grouped.

tyro's own help prints every field's whole docstring; for SGAWP that is hundreds of
lines. The docstrings stay the reference (in the code and in `docs/`); the help is a map.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import textwrap
import typing
from typing import Any, Iterable

WIDTH = 100


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
  """`{field: docstring}` of a dataclass, from the string literal under each field."""
  out: dict[str, str] = {}
  for klass in reversed(cls.__mro__):
    if not dataclasses.is_dataclass(klass):
      continue
    try:
      tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
    except (OSError, TypeError):
      continue
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    for a, b in zip(body, body[1:] + [None]):
      if isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and \
          isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant) and \
          isinstance(b.value.value, str):
        out[a.target.id] = " ".join(b.value.value.split())
  return out


def first_sentence(doc: str) -> str:
  """Up to the first '. ' / ': ' that ends a clause (or the whole text)."""
  for i, ch in enumerate(doc):
    if ch == "." and (i + 1 == len(doc) or doc[i + 1] == " ") and not doc[max(0, i - 2):i + 1] \
        in ("e.g.", "i.e.") and not doc[i - 1:i].isdigit():
      return doc[:i]
  return doc


def flag(path: str) -> str:
  return "--" + path.replace("_", "-")


def _fmt_default(v: Any) -> str:
  if isinstance(v, tuple):
    return " ".join(str(x) for x in v) or "()"
  if isinstance(v, float):
    return f"{v:g}"
  return str(v)


def _type_name(hint: Any) -> str:
  args = [a for a in typing.get_args(hint) if a is not type(None)]
  if typing.get_origin(hint) in (typing.Union, __import__("types").UnionType) and args:
    hint = args[0]
  if typing.get_origin(hint) is tuple or hint is tuple:
    inner = typing.get_args(hint)
    return f"{getattr(inner[0], '__name__', 'X').upper()}..." if inner else "X..."
  if typing.get_origin(hint) is typing.Literal:
    return "{" + ",".join(str(x) for x in typing.get_args(hint)) + "}"
  return getattr(hint, "__name__", str(hint)).upper()


def _line(left: str, right: str) -> str:
  pad = 34
  text = f"  {left:<{pad}s} {right}" if len(left) <= pad else f"  {left}\n  {'':<{pad}s} {right}"
  lines = text.split("\n")
  last = lines[-1]
  if len(last) > WIDTH:
    lines[-1] = last[:WIDTH - 3].rstrip() + "..."
  return "\n".join(lines)


def option_lines(obj: Any, prefix: str = "", skip: Iterable[str] = ()) -> tuple[list[str], list[tuple[str, Any]]]:
  """The scalar options of dataclass instance `obj` (one line each) and its nested
  dataclass fields `(path, value)`, left for their own group."""
  lines, nested = [], []
  hints = typing.get_type_hints(type(obj))
  docs = field_docs(type(obj))
  for f in dataclasses.fields(obj):
    if f.name in skip:
      continue
    v = getattr(obj, f.name)
    path = prefix + f.name
    if dataclasses.is_dataclass(v):
      nested.append((path, v))
      continue
    tn = _type_name(hints[f.name])
    left = f"{flag(path)}, --no-{flag(path)[2:]}" if tn == "BOOL" else f"{flag(path)} {tn}"
    doc = first_sentence(docs.get(f.name, ""))
    lines.append(_line(left, f"({_fmt_default(v)}) {doc}".rstrip()))
  return lines, nested


def group(title: str, lines: list[str]) -> list[str]:
  return [f"{title}:"] + lines + [""] if lines else []


def shared_group(title: str, items: list[tuple[str, Any]]) -> list[str]:
  """Several nested configs of one class (SGAWP's task and safety learners) as one group:
  `--{a,b}.field` once per field, each one's default."""
  names = [p for p, _ in items]
  objs = [o for _, o in items]
  hints = typing.get_type_hints(type(objs[0]))
  docs = field_docs(type(objs[0]))
  lines = []
  for f in dataclasses.fields(objs[0]):
    vals = [getattr(o, f.name) for o in objs]
    if dataclasses.is_dataclass(vals[0]):
      continue
    left = "--{" + ",".join(n.replace("_", "-") for n in names) + "}." + f.name.replace("_", "-")
    tn = _type_name(hints[f.name])
    left += "" if tn == "BOOL" else f" {tn}"
    dv = " / ".join(_fmt_default(v) for v in vals) if len(set(map(repr, vals))) > 1 \
        else _fmt_default(vals[0])
    lines.append(_line(left, f"({dv}) {first_sentence(docs.get(f.name, ''))}".rstrip()))
  return group(title, lines)

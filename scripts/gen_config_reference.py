#!/usr/bin/env python3
"""Generate ``config/daemon-example.toml`` and ``docs/reference-configuration.md`` from the types.

Both come from :data:`gcs_alloc.daemon.config.SCHEMA` (which key fills which field of which type)
and from the fields themselves: the type, the default (as the field sits in the settings) and the
docstring (an attribute docstring, a ``#:`` comment, or the class's numpydoc ``Parameters``).
So the example and the reference cannot drift from what the loader does:
``tests/unit/test_config_reference.py`` regenerates both and compares them with the committed
files.

Usage::

    python scripts/gen_config_reference.py           # rewrite both files
    python scripts/gen_config_reference.py --check   # exit 1 if either is out of date
"""

from __future__ import annotations

import argparse
import ast
import inspect
import json
import re
import sys
import textwrap
import types
import typing
from collections.abc import Iterator, Mapping
from dataclasses import MISSING
from enum import Enum
from pathlib import Path
from typing import Any

from gcs_alloc.daemon import config as cfg
from gcs_alloc.daemon.config import SCHEMA, Key, Table, default_of

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "config" / "daemon-example.toml"
REFERENCE = REPO / "docs" / "reference-configuration.md"
WIDTH = 100

_DOCS: dict[type[Any], dict[str, str]] = {}


# ================================================================================ field docs


def _clean(text: str) -> str:
    return " ".join(inspect.cleandoc(text).split())


def _numpydoc_parameters(doc: str) -> Iterator[tuple[list[str], str]]:
    """(names, description) of each entry of a numpydoc ``Parameters`` section."""
    lines = inspect.cleandoc(doc).splitlines()
    try:
        start = next(i for i, line in enumerate(lines[:-1])
                     if line.strip() == "Parameters" and set(lines[i + 1].strip()) == {"-"})
    except StopIteration:
        return
    names: list[str] = []
    text: list[str] = []
    for line in lines[start + 2:]:
        if line and not line[0].isspace():
            if re.fullmatch(r"-+", line.strip()) or not re.match(r"^[a-z_]\w*( *[,:]|$)", line):
                break  # the next section
            if names:
                yield names, " ".join(text)
            names = [n.strip() for n in line.partition(" : ")[0].split(",")]
            text = []
        elif line.strip():
            text.append(line.strip())
    if names:
        yield names, " ".join(text)


def field_docs(cls: type[Any]) -> dict[str, str]:
    """Each field's documentation, from the class's source."""
    if cls in _DOCS:
        return _DOCS[cls]
    source = textwrap.dedent(inspect.getsource(cls))
    lines = source.splitlines()
    node = ast.parse(source).body[0]
    assert isinstance(node, ast.ClassDef)
    docs: dict[str, str] = {}
    for i, stmt in enumerate(node.body):
        if not (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)):
            continue
        after = node.body[i + 1] if i + 1 < len(node.body) else None
        if isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant) \
                and isinstance(after.value.value, str):
            docs[stmt.target.id] = _clean(after.value.value)
            continue
        comment: list[str] = []
        k = stmt.lineno - 2
        while k >= 0 and lines[k].strip().startswith("#:"):
            comment.insert(0, lines[k].strip()[2:].strip())
            k -= 1
        if comment:
            docs[stmt.target.id] = " ".join(comment)
    for names, text in _numpydoc_parameters(cls.__doc__ or ""):
        for name in names:
            docs.setdefault(name, text)
    _DOCS[cls] = docs
    return docs


def doc_of(key: Key) -> str:
    text = key.doc or field_docs(key.owner).get(key.field, "")
    if not text:
        raise SystemExit(f"{key.owner.__name__}.{key.field} ([{key.node}] {key.name}) has no "
                         "docstring: document the field, or give the key a doc in SCHEMA")
    return text


def first_sentence(text: str) -> str:
    """The docstring's first sentence, without reST markup (a TOML comment)."""
    text = re.sub(r"``([^`]+)``", r"\1", text)
    match = re.search(r"(?<=\.)\s+(?=[A-Z(\"'])", text)
    return text[: match.start()] if match else text


def markdown(text: str) -> str:
    """A docstring in a Markdown table cell."""
    return re.sub(r"``([^`]+)``", r"`\1`", text).replace("|", "\\|")


# ================================================================================ values


def toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, Enum):
        return toml_value(value.value)
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str | Path):
        return json.dumps(str(value))
    if isinstance(value, tuple | list | frozenset):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if value is None:
        return json.dumps(cfg.NONE)
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no TOML for {value!r}")


def type_text(key: Key) -> str:
    hint = key.hint if key.hint is not None else typing.get_type_hints(key.owner)[key.field]
    if key.choices:
        return "one of " + ", ".join(f'"{c}"' for c in key.choices)
    return _type_text(hint)


def _type_text(hint: Any) -> str:
    args = typing.get_args(hint)
    if isinstance(hint, types.UnionType):
        parts = [_type_text(a) for a in args if a is not type(None)]
        if type(None) in args:
            parts.append(f'"{cfg.NONE}"')
        return " or ".join(parts)
    if isinstance(hint, type) and issubclass(hint, Enum):
        return "one of " + ", ".join(f'"{e.value}"' for e in hint)
    if typing.get_origin(hint) is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            inner = _type_text(args[0])
            return "array of " + (inner.replace("array", "arrays") if inner.startswith("array")
                                  else inner + "s")
        return f"array of {len(args)}"
    names = {bool: "boolean", int: "integer", float: "number", str: "string", Path: "path"}
    return names.get(hint, getattr(hint, "__name__", str(hint)))


def _field_name(key: Key) -> str:
    return f"{key.owner.__name__}.{key.field}"


def _where(table: Table) -> str:
    nodes = dict.fromkeys(k.node for k in (*table.keys, *([table.mapping] if table.mapping
                                                          else [])) if not k.alias_of)
    out = []
    for node in nodes:
        if node.startswith("settings"):
            owner = next(k.owner for k in (*table.keys, *([table.mapping] if table.mapping
                                                          else [])) if k.node == node)
            path = ".".join(["DaemonSettings", *node.split(".")[1:]])
            out.append(f"`{path}` ({owner.__name__})" if "." in node else "`DaemonSettings`")
        elif node == "tasks[]":
            out.append("`DaemonSettings.tasks` (GeoTask)")
        elif node != "file":
            owner = next(k.owner for k in table.keys if k.node == node)
            out.append(f"`LoadedConfig.{node.rstrip('[]')}` ({owner.__name__})")
    return ", ".join(out)


# ================================================================================ the example


def _comment_lines(text: str, prefix: str = "# ") -> list[str]:
    return textwrap.wrap(text, WIDTH - len(prefix), initial_indent=prefix,
                         subsequent_indent=prefix, break_on_hyphens=False)


def _key_line(key: Key, value: str, commented: bool) -> list[str]:
    line = f"{'# ' if commented else ''}{key.name} = {value}"
    note = first_sentence(doc_of(key))
    if len(line) + 3 + len(note) <= WIDTH:
        return [f"{line}  # {note}"]
    return [*_comment_lines(note), line]


def example() -> str:
    out = [
        "# gcs-alloc daemon configuration: every table and key, with its default and what it means.",
        "#",
        "# Generated by scripts/gen_config_reference.py from the types the file is read into; do",
        "# not edit by hand. docs/reference-configuration.md has every key's type and full meaning.",
        "# Check a file with:   gcs-alloc check-config FILE",
        "#",
        "# Units are in the key names (_m metres, _s seconds, _deg degrees, _hz per second, _m2",
        "# square metres). Unknown keys are errors, so a typo never falls back to a default.",
        "# Relative paths are relative to the directory of the file that names them (this file's).",
        f'# An optional value is set to "nothing" with the string "{cfg.NONE}" (TOML has no null);',
        "# a commented-out key shows an example, its default being none.",
    ]
    for table in SCHEMA:
        out.append("")
        if table.path:
            out.append("# " + "-" * (WIDTH - 2))
        out += _comment_lines(table.doc)
        commented = table.optional or (table.mapping is not None
                                       and not default_of(table.mapping))
        mark = "# " if commented else ""
        if table.path:
            out.append(f"{mark}[[{table.path}]]" if table.array else f"{mark}[{table.path}]")
        if table.mapping is not None:
            values = default_of(table.mapping) or table.mapping.example
            out += [f"{mark}{name} = {toml_value(v)}" for name, v in values.items()]
        aliases = [k for k in table.keys if k.alias_of]
        for key in table.keys:
            if key.alias_of:
                continue
            default = default_of(key)
            if default is MISSING or (key.has_example and key.needed):
                out += _key_line(key, toml_value(key.example), table.optional)
            elif key.has_example:
                out += _key_line(key, toml_value(key.example), True)
            else:
                out += _key_line(key, toml_value(default), table.optional)
        if aliases:
            out += _comment_lines("Older names, still read (give one name of a key, not both): "
                                  + "; ".join(f"{k.name} = [{k.alias_of.rpartition('.')[0]}] "
                                              f"{k.alias_of.rpartition('.')[2]}"
                                              for k in aliases) + ".")
    return "\n".join(out) + "\n"


# ================================================================================ the reference


def _default_text(key: Key) -> str:
    default = default_of(key)
    if default is MISSING:
        return "required"
    if default is None:
        return "none"
    return f"`{toml_value(default)}`"


_INTRO = """\
# Configuration reference

<!-- Generated by scripts/gen_config_reference.py from the types the file is read into;
     do not edit by hand (tests/unit/test_config_reference.py checks it is current). -->

`gcs-alloc run --config FILE` reads one TOML file; `gcs-alloc check-config FILE` checks one \
without running anything. `config/daemon-example.toml` has every key below with its default.

- **Units** are in the key names: `_m` metres, `_s` seconds, `_deg` degrees, `_hz` per second, \
`_m2` square metres, `_m_s` metres per second.
- **Unknown keys are errors**, with the closest known key as a hint (`did you mean 'kappa'?`), \
so a typo never falls back to a default silently.
- **Errors** are one line, `FILE: KEY: PROBLEM`, the key as a path (`tasks[2].lat_deg`, \
`policy.sigma.kappa`); a TOML syntax error gives its line and column instead.
- **Relative paths** are relative to the directory of the file that names them.
- **None**: an optional value (type `... or "{none}"`) is set to nothing with the string \
`"{none}"` (TOML has no null); leaving a key out gives its default.
- **Top-level keys** (`tasks_file`, `links`) must come before the first `[table]` header.
- **Sets**: the field each key fills. The file is parsed into the daemon's `DaemonSettings` \
(`gcs_alloc/daemon/settings.py`) and the units' own types, whose defaults and checks these are; \
`LoadedConfig` (`gcs_alloc/daemon/config.py`) keeps the file's own facts beside it.
"""


def reference() -> str:
    out = [_INTRO.format(none=cfg.NONE)]
    for table in SCHEMA:
        title = ("Top level" if not table.path else
                 f"`[[{table.path}]]`" if table.array else f"`[{table.path}]`")
        out += [f"## {title}", "", table.doc]
        if table.required:
            out += ["", f"Required: {table.required}."]
        if table.optional:
            out += ["", "Optional: without this table, it is off."]
        where = _where(table)
        if where:
            out += ["", f"Sets {where}."]
        out += ["", "| key | type | default | meaning | sets |", "|---|---|---|---|---|"]
        if table.mapping is not None:
            m = table.mapping
            values: Mapping[str, Any] = default_of(m) or {}
            for name, v in values.items():
                out.append(f"| `{name}` | number | `{toml_value(v)}` | Asked at this rate (0: "
                           f"not asked). | `{_field_name(m)}` |")
            other = "any other message name" if values else f"`{m.name}`"
            kind = "table" if isinstance(m.example, dict) and any(
                isinstance(v, dict) for v in m.example.values()) else "number"
            out.append(f"| {other} | {kind} | none | {markdown(doc_of(m))} | `{_field_name(m)}` |")
        for key in table.keys:
            if not key.alias_of:
                meaning = doc_of(key)
            else:
                meaning = (f"Older name of `[{key.alias_of.rpartition('.')[0]}] "
                           f"{key.alias_of.rpartition('.')[2]}`, still read (give one of the "
                           "two).")
            if key.scale is not None:
                meaning += f" (The field holds this times {key.scale:.10g}.)"
            out.append(f"| `{key.name}` | {markdown(type_text(key))} | {markdown(_default_text(key))} "
                       f"| {markdown(meaning)} | `{_field_name(key)}` |")
        out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="only say whether the committed files are current (exit 1 if not)")
    args = parser.parse_args(argv)
    stale = []
    for path, text in ((EXAMPLE, example()), (REFERENCE, reference())):
        if path.exists() and path.read_text() == text:
            continue
        stale.append(path)
        if not args.check:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
    for path in stale:
        print(f"{path.relative_to(REPO)}: {'out of date' if args.check else 'written'}")
    return 1 if args.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())

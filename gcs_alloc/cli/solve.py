"""``gcs-alloc solve``: scenarios in (JSON, JSON Lines or stdin), one decision per line out.

A decision line holds the assignment, the per-vehicle figures and the plan's confidence (a
scenario with a ``routes`` object: each vehicle's route instead, ``gcs_alloc.routes.scenario``); the
m × n matrices only with ``--matrices`` (at m = 1000 they are tens of megabytes), which also runs
the paper's framework so that Γs and Σs are among them.

A user's mistake is one line on stderr naming the scenario and the field, and exit status 2;
decisions already printed for earlier scenarios stay valid.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from gcs_alloc.alloc.policies import solve
from gcs_alloc.alloc.problem import FloatArray
from gcs_alloc.alloc.scenario import parse_scenario
from gcs_alloc.errors import InputError
from gcs_alloc.routes.scenario import is_route_scenario, parse_route_scenario, solve_route_scenario

EXIT_BAD_INPUT = 2


def _documents(text: str, name: str, jsonl: bool) -> Iterator[tuple[str, Any]]:
    """(location, decoded scenario) pairs; a ``.json`` file may hold one object or a list."""
    if not jsonl:
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"{name}: not valid JSON ({exc.msg} at line {exc.lineno} "
                             f"column {exc.colno})") from None
        if isinstance(doc, list):
            for k, item in enumerate(doc):
                yield f"{name} scenario {k}", item
        else:
            yield name, doc
        return
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            doc = json.loads(line)
        except json.JSONDecodeError as exc:
            raise InputError(f"{name} line {lineno}: not valid JSON ({exc.msg} at column "
                             f"{exc.colno})") from None
        yield f"{name} line {lineno}", doc


def _read_input(path: str) -> tuple[str, str, bool]:
    if path == "-":
        text = sys.stdin.read()
        stripped = text.strip()
        # One pretty-printed object on stdin is one scenario; anything else is JSON Lines.
        try:
            json.loads(stripped)
            return text, "stdin", False
        except json.JSONDecodeError:
            return text, "stdin", True
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read ({exc})") from None
    if p.suffix == ".jsonl":
        return text, path, True
    if p.suffix == ".json":
        return text, path, False
    raise InputError(f"{path}: expected a .json or .jsonl file, or - for stdin")


def _write_line(out: TextIO, record: dict[str, Any],
                matrices: Mapping[str, FloatArray | None]) -> None:
    """``record`` plus ``matrices`` as one JSON line, the matrices written a row at a time: the
    same text as ``json.dumps`` of ``Decision.to_json(matrices=True)`` without holding every
    matrix as Python lists at once (at m = 1000 that peaked at 700 MB)."""
    head = json.dumps(record, allow_nan=False)
    if not matrices:
        out.write(head + "\n")
        return
    out.write(head[:-1])
    for name, matrix in matrices.items():
        out.write(f", {json.dumps(name)}: ")
        if matrix is None:
            out.write("null")
            continue
        out.write("[")
        for i, row in enumerate(np.asarray(matrix, dtype=np.float64)):
            values: list[float | None] = row.tolist()
            if not np.isfinite(row).all():
                values = [v if math.isfinite(v) else None for v in values]  # type: ignore[arg-type]
            out.write((", " if i else "") + json.dumps(values, allow_nan=False))
        out.write("]")
    out.write("}\n")


def run_solve(input_path: str, policy: str | None, out: TextIO, err: TextIO, *,
              matrices: bool = False) -> int:
    """Decide every scenario of ``input_path`` and write one JSON line each to ``out``.

    ``matrices``: include the (m, n) matrices, and run the framework for Γs and Σs. Returns the
    exit status (2 on a user's mistake, said in one line on ``err``).
    """
    try:
        text, name, jsonl = _read_input(input_path)
        for where, doc in _documents(text, name, jsonl):
            if is_route_scenario(doc):
                try:
                    record = solve_route_scenario(parse_route_scenario(doc))
                except InputError as exc:
                    raise InputError(f"{where}: {exc}") from None
                _write_line(out, record, {})
                out.flush()
                continue
            try:
                sc = parse_scenario(doc, policy)
                config = dataclasses.replace(sc.config, framework=True) if matrices else sc.config
                decision = solve(sc.problem, sc.policy, cost=sc.cost, config=config)
            except InputError as exc:
                raise InputError(f"{where}: {exc}") from None
            record = decision.to_json(matrices=False)
            if sc.id is not None:
                record = {"id": sc.id, **record}
            _write_line(out, record, decision.matrices() if matrices else {})
            out.flush()
    except InputError as exc:
        err.write(f"gcs-alloc solve: {exc}\n")
        return EXIT_BAD_INPUT
    return 0

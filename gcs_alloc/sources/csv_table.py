"""CSV task tables, as a spreadsheet exports them: one task per row.

Rules:

- UTF-8 text; a byte-order mark (Excel's "CSV UTF-8") is dropped. The delimiter is the first of
  ``,`` ``;`` and tab that the header line holds (``,`` if none).
- The header names the columns, in any order and any case: ``id``, ``lat_deg`` (or ``lat``,
  ``latitude``) and ``lon_deg`` (or ``lon``, ``lng``, ``longitude``) are required; ``alt_rel_m``
  (metres above home; else the reader's default), ``name``, ``priority``, ``required``
  (true/false, yes/no, 1/0), ``sigma_m``, ``service_s`` and ``vehicle_types`` (``copter;vtol``) are optional. A priority with no
  ``required`` makes the task optional, as in GeoJSON. Other columns are ignored, except one
  whose name is close to a known one (``prority``): that is an error, so a typo never drops a
  column.
- An empty cell is an absent value; an empty row is ignored. Numbers use a decimal point.
- Errors name the line: ``tasks.csv: line 7: lat_deg: '47,39' is not a number``.
"""

from __future__ import annotations

import csv
import io

from gcs_alloc.sources._build import Builder, Problem, check_names, decode, number, task_from_fields

__all__ = ["ALIASES", "read_csv"]

#: The columns and the other names each is known by.
ALIASES: dict[str, tuple[str, ...]] = {
    "id": (), "name": (), "lat_deg": ("lat", "latitude"),
    "lon_deg": ("lon", "lng", "longitude"), "alt_rel_m": (), "priority": (), "required": (),
    "sigma_m": (), "service_s": (), "vehicle_types": ("types",),
}
_REQUIRED = ("id", "lat_deg", "lon_deg")
_CANONICAL = {alias: column for column, aliases in ALIASES.items()
              for alias in (column, *aliases)}


def _delimiter(header: str) -> str:
    return next((d for d in (",", ";", "\t") if d in header), ",")


def read_csv(b: Builder, data: bytes) -> None:
    text = decode(b, data)
    if not text.strip():
        raise b.error("line 1", "no header line (expected at least id, lat_deg, lon_deg)")
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=_delimiter(text.splitlines()[0]),
                        strict=True)
    try:
        header = next(reader)
        columns = _columns(b, reader.line_num, header)
        for row in reader:
            if not any(cell.strip() for cell in row):
                continue
            where = f"line {reader.line_num}"
            with b.at(where):
                if len(row) > len(header):
                    raise Problem(f"{len(row)} cells, and the header names {len(header)}")
                cells = {column: cell.strip() for column, cell in zip(columns, row)
                         if column is not None}
                if not cells.get("id"):
                    raise Problem("id: missing (every row needs an id)")
                task_from_fields(b, where, cells, lat_deg=_coordinate(cells, "lat_deg"),
                                 lon_deg=_coordinate(cells, "lon_deg"), alt_rel_m=None,
                                 id_fallback="")
    except csv.Error as exc:
        raise b.error(f"line {reader.line_num}", f"invalid CSV: {exc}") from None


def _coordinate(cells: dict[str, str], column: str) -> float:
    value = cells.get(column, "")
    if not value:
        raise Problem(f"{column}: missing")
    return number(column, value)


def _columns(b: Builder, line: int, header: list[str]) -> list[str | None]:
    """The header's columns as their canonical names (None: a column that is ignored)."""
    out: list[str | None] = []
    seen: dict[str, str] = {}
    with b.at(f"line {line}"):
        for raw in header:
            name = raw.strip()
            column = _CANONICAL.get(name.lower())
            if column is None:
                if name:
                    check_names([name.lower()], list(_CANONICAL), "column")
                out.append(None)
                continue
            if column in seen:
                raise Problem(f"columns {seen[column]!r} and {name!r} are both {column}")
            seen[column] = name
            out.append(column)
        for column in _REQUIRED:
            if column not in seen:
                also = f" (or {', '.join(ALIASES[column])})" if ALIASES[column] else ""
                raise Problem(f"missing column {column!r}{also}: the header needs id, lat_deg, "
                              "lon_deg")
    return out

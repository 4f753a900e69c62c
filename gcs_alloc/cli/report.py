"""``gcs-alloc report LOG.mcap``: write a self-contained HTML page (PNGs embedded) of a log.

Exit status: 0 written, 2 the log cannot be read or the output cannot be written.
``gcs_alloc.cli.main`` wires :func:`add_parser` and :func:`run` in.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, TextIO

from gcs_alloc.errors import GcsAllocError

EXIT_OK, EXIT_UNREADABLE = 0, 2


def add_parser(subparsers: Any) -> None:
    """Add the ``report`` sub-command to ``gcs-alloc``'s sub-parsers."""
    p = subparsers.add_parser(
        "report",
        help="write an HTML page of a decision log: maps, cost and confidence, uploads",
        description="Write a self-contained HTML page (PNG figures embedded) of a gcs-alloc "
        "MCAP log: the map of vehicles with 1-sigma and 2-sigma ellipses, tasks and assignments "
        "at each decision; expected cost and confidence over time; uploads and their retries; "
        "with routes, each vehicle's route in order; with batteries, each decision's charge, "
        "P(return with reserve) and predicted end, and the charge over time. "
        "A log cut short is shown as far as it goes.",
    )
    p.add_argument("log", metavar="LOG.mcap", help="the log")
    p.add_argument("--out", metavar="FILE.html", default=None,
                   help="the page to write (default: LOG.html next to the log)")
    p.add_argument("--png-dir", metavar="DIR", default=None,
                   help="also write every figure as a PNG file into DIR")
    p.add_argument("--max-maps", type=int, default=None, metavar="N",
                   help="draw at most N decision maps (default 24: the first, the last, and "
                        "those that changed the plan)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """Run ``gcs-alloc report`` with parsed ``args``; returns the exit status."""
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    from gcs_alloc.report.html import DEFAULT_MAX_MAPS, write_report  # matplotlib: load late

    max_maps = DEFAULT_MAX_MAPS if args.max_maps is None else args.max_maps
    if max_maps < 1:
        err.write("gcs-alloc report: --max-maps must be at least 1\n")
        return EXIT_UNREADABLE
    target = Path(args.out) if args.out else Path(args.log).with_suffix(".html")
    try:
        data = write_report(args.log, target, max_maps=max_maps, png_dir=args.png_dir)
    except GcsAllocError as exc:
        err.write(f"gcs-alloc report: {exc}\n")
        return EXIT_UNREADABLE
    except OSError as exc:
        err.write(f"gcs-alloc report: cannot write {target}: {exc.strerror or exc}\n")
        return EXIT_UNREADABLE
    cut = " (the log was cut short)" if data.end.value == "truncated" else ""
    out.write(f"{target}: {len(data.decisions)} decisions, {len(data.uploads)} uploads{cut}\n")
    return EXIT_OK

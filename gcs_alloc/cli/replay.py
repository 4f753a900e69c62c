"""``gcs-alloc replay LOG.mcap``: re-derive every logged decision and say what differs.

Exit status: 0 every decision agrees, 1 any differs (or cannot be replayed), 2 the file cannot be
read (missing, not MCAP, damaged before its end, another log schema version) or bad flags.
``gcs_alloc.cli.main`` wires :func:`add_parser` and :func:`run` in.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import TYPE_CHECKING, Any, TextIO

from gcs_alloc.alloc.policies import ONE_AT_A_TIME, POLICIES
from gcs_alloc.errors import GcsAllocError
from gcs_alloc.replay import DEFAULT_TOLERANCE

if TYPE_CHECKING:
    from gcs_alloc.replay import ReplayReport

#: A log that cannot be read (0 identical and 1 differs come from ReplayReport.exit_code).
EXIT_UNREADABLE = 2


def add_parser(subparsers: Any) -> None:
    """Add the ``replay`` sub-command to ``gcs-alloc``'s sub-parsers."""
    p = subparsers.add_parser(
        "replay",
        help="re-compute every decision of an MCAP log and compare it with the logged one",
        description="Re-compute every decision of a gcs-alloc MCAP log from its logged input and "
        "compare it with the logged decision (same assignment, figures within --tolerance). "
        "Exit 0 when all agree, 1 when any differs, 2 when the log cannot be read. A log cut "
        "short (the daemon was killed) is replayed as far as it goes.",
    )
    p.add_argument("log", metavar="LOG.mcap", help="the log to replay")
    p.add_argument("--policy", choices=(*POLICIES, ONE_AT_A_TIME), default=None,
                   help="what-if: also re-decide every decision under this policy and report "
                        "the expected cost of both plans and where they part; "
                        f"{ONE_AT_A_TIME}: each route decision's routes against one task at a "
                        "time chained over the same legs")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--start", type=float, default=None, metavar="S",
                   help="only decisions at least S seconds after the log's first decision")
    p.add_argument("--end", type=float, default=None, metavar="S",
                   help="only decisions at most S seconds after the log's first decision")
    p.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE, metavar="X",
                   help=f"figures agree when |a-b| <= X*max(1,|a|,|b|) (default "
                        f"{DEFAULT_TOLERANCE:g})")
    p.add_argument("--from-telemetry", action="store_true",
                   help="re-run the whole pipeline (decoding, covariance source, frame, "
                        "propagation) from the raw telemetry in the log at each decision time, "
                        "and compare the inputs as well as the decisions")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="with --from-telemetry: take the pipeline's settings from this daemon "
                        "config instead of the log")
    p.set_defaults(run=run)


class _Progress:
    """A one-line progress bar on a terminal's stderr, for files over a few MB (nothing when
    stderr is not a terminal)."""

    def __init__(self, err: TextIO) -> None:
        self._err = err
        self._on = bool(getattr(err, "isatty", lambda: False)())
        self._shown = False

    def __call__(self, done: int, total: int) -> None:
        if not self._on or total < 4_000_000:
            return
        width = 30
        filled = width * done // total
        self._err.write(f"\rreplay [{'#' * filled}{'.' * (width - filled)}] "
                        f"{100 * done // total:3d}% of {total / 1e6:.0f} MB")
        self._err.flush()
        self._shown = True

    def close(self) -> None:
        if self._shown:
            self._err.write("\n")
            self._err.flush()


def _fmt_t(t: float | None) -> str:
    return "?" if t is None else f"{t:.1f}"


def render_text(report: ReplayReport) -> str:
    """The human summary: header, counts, each difference, the what-if table."""
    from gcs_alloc.replay import Status
    lines = []
    who = "" if report.software_version is None else f", written by gcs-alloc " \
                                                       f"{report.software_version}"
    state = "complete"
    if report.truncated:
        state = (f"CUT SHORT after byte {report.good_bytes} ({report.read_error}): replayed "
                 f"as far as it goes")
    lines.append(f"{report.path}: log schema {report.log_schema_version}{who}; {state}")
    if report.from_telemetry:
        lines.append(f"from telemetry: {report.raw_packets} raw packets re-ingested; pipeline "
                     f"settings {report.pipeline_source}")
    window = ""
    if report.start_s is not None or report.end_s is not None:
        window = (f" in [{'-' if report.start_s is None else report.start_s}, "
                  f"{'-' if report.end_s is None else report.end_s}] s "
                  f"({report.outside_window} outside)")
    counts = (f"{len(report.decisions)} decisions{window}: "
              f"{report.count(Status.IDENTICAL)} identical, "
              f"{report.count(Status.DIFFERENT)} differing")
    if report.count(Status.UNREPLAYABLE):
        counts += f", {report.count(Status.UNREPLAYABLE)} unreplayable"
    if report.count(Status.CUT):
        counts += f", {report.count(Status.CUT)} cut off by the end of the log"
    lines.append(f"{counts} (tolerance {report.tolerance:g})")
    worst = max((d.max_deviation for d in report.decisions
                 if d.status is Status.IDENTICAL), default=0.0)
    if report.count(Status.IDENTICAL):
        lines.append("largest deviation among the identical: "
                     + ("0 (bit for bit)" if worst == 0 else f"{worst:.3g}"))
    for d in report.decisions:
        if d.status in (Status.IDENTICAL,):
            continue
        trig = "" if d.trigger is None else f", trigger {d.trigger!r}"
        lines.append(f"decision {d.decision_id} (t={_fmt_t(d.t_s)} s{trig}): {d.status.value}")
        lines.extend(f"  {diff}" for diff in d.differences)
        lines.extend(f"  note: {n}" for n in d.notes)
    totals = report.what_if_totals()
    if totals is not None:
        ws = [d for d in report.decisions if d.what_if is not None]
        logged_policy = ws[0].what_if.logged_policy if ws and ws[0].what_if else "?"
        lines.append("")
        lines.append(f"what-if: policy {totals['policy']!r} against the logged {logged_policy!r} "
                     "(both plans costed on the logged E[c])")
        lines.append(f"{'decision':>8} {'t (s)':>8} {'logged':>11} {'what-if':>11} "
                     f"{'delta':>10}  where they part")
        for d in ws:
            w = d.what_if
            assert w is not None
            parts = ", ".join(f"{p.vehicle_id}: {p.logged_task or '-'} -> {p.what_if_task or '-'}"
                              for p in w.parts) or "-"
            lines.append(f"{w.decision_id:>8} {_fmt_t(d.t_s):>8} {w.logged_cost:11.3f} "
                         f"{w.what_if_cost:11.3f} {w.delta:+10.3f}  {parts}")
        pct = totals["delta_pct"]
        pct_s = "" if pct is None else f" ({pct:+.2f}%)"
        lines.append(f"{'total':>8} {'':>8} {totals['logged_cost']:11.3f} "
                     f"{totals['what_if_cost']:11.3f} {totals['delta']:+10.3f}{pct_s}; "
                     f"the plans part in {totals['decisions_parting']} of {totals['decisions']} "
                     "decisions")
    verdict = "OK: every decision replays" if report.exit_code == 0 else \
        f"FAIL: {report.failures} decision(s) do not replay"
    lines.append(verdict)
    return "\n".join(lines)


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def _pipeline_from_config(path: str) -> Any:
    """The pipeline settings of a daemon config file (as ``gcs-alloc run`` would use them)."""
    from gcs_alloc.daemon.config import load_config
    from gcs_alloc.mcaplog.records import PipelineSettings

    settings = load_config(path).settings
    return PipelineSettings(registry=settings.registry, propagation=settings.propagation,
                            fleet=settings.fleet,
                            horizontal=bool(getattr(settings.engine, "horizontal", False)),
                            speeds_m_s=dict(settings.vehicle_speeds_m_s))


def run(args: argparse.Namespace, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """Run ``gcs-alloc replay`` with parsed ``args``; returns the exit status."""
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    if not args.tolerance >= 0 or math.isinf(args.tolerance):
        err.write("gcs-alloc replay: --tolerance must be a finite number >= 0\n")
        return EXIT_UNREADABLE
    if args.start is not None and args.end is not None and args.start > args.end:
        err.write("gcs-alloc replay: --start is after --end\n")
        return EXIT_UNREADABLE
    from_telemetry = bool(getattr(args, "from_telemetry", False))
    config_path = getattr(args, "config", None)
    if config_path is not None and not from_telemetry:
        err.write("gcs-alloc replay: --config only applies with --from-telemetry\n")
        return EXIT_UNREADABLE
    if from_telemetry and args.policy is not None:
        err.write("gcs-alloc replay: --policy and --from-telemetry do not go together\n")
        return EXIT_UNREADABLE
    from gcs_alloc.replay import replay_log  # the log reader and the engine: only when run

    progress = _Progress(err)
    try:
        pipeline = None if config_path is None else _pipeline_from_config(config_path)
        report = replay_log(args.log, policy=args.policy, start_s=args.start, end_s=args.end,
                            tolerance=args.tolerance, progress=progress,
                            from_telemetry=from_telemetry, pipeline=pipeline)
    except GcsAllocError as exc:
        progress.close()
        err.write(f"gcs-alloc replay: {exc}\n")
        return EXIT_UNREADABLE
    progress.close()
    if args.json:
        out.write(json.dumps(_json_safe(report.to_json()), allow_nan=False) + "\n")
    else:
        out.write(render_text(report) + "\n")
    if report.truncated and not args.json:
        err.write(f"gcs-alloc replay: {args.log} was cut short (the writer did not finish it); "
                  "replayed what it holds\n")
    return report.exit_code

"""``gcs-alloc report``: one self-contained HTML page (PNGs embedded) a person would rather look at.

What this is for: read a decision log (finished or cut short) and show, in order, the map of
vehicles with their 1σ/2σ ellipses, the tasks and the assignment lines at each decision (drawn by
:func:`gcs_alloc.report.figure.draw_scenarios`), the expected cost and the confidence over time,
the uploads with their retries and durations, each decision's operator table, and the daemon's
events. :func:`collect` reads the log into :class:`ReportData`; :func:`render_html` turns it into
the page; :func:`write_report` does both and writes the file (and, if asked, the PNGs).

The map of a decision shows the vehicles and tasks of its allocation input, i.e. those that were
free to move; vehicles held by the dwell time are listed under it.

What it must not do: change the log, or be imported by the daemon (matplotlib is slow to load).
"""

from __future__ import annotations

import base64
import html
import io
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Final

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from gcs_alloc.mcaplog.reader import EndState, StreamLogReader
from gcs_alloc.mcaplog.records import (
    AllocationInput,
    LoggedDecision,
    RecordError,
    read_allocation_input,
    read_decision_record,
)
from gcs_alloc.mcaplog.topics import (
    ALLOCATION_INPUT,
    DAEMON_EVENTS,
    DECISION,
    LOG_SCHEMA_VERSION,
    UPLOAD_RESULT,
)
from gcs_alloc.report.figure import draw_scenarios

__all__ = ["DecisionView", "ReportData", "collect", "render_html", "write_report"]

_NS: Final = 1e9
#: At most this many maps by default: the first, every decision that changed something, the last.
DEFAULT_MAX_MAPS: Final = 24


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class DecisionView:
    """One decision with its input (either may be missing in a log cut short)."""

    decision_id: int
    t_s: float
    inp: AllocationInput | None
    dec: LoggedDecision | None


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class ReportData:
    """Everything the page shows, read from one log."""

    path: str
    software_version: str | None
    log_schema_version: int | None
    end: EndState
    good_bytes: int
    decisions: tuple[DecisionView, ...]
    uploads: tuple[dict[str, Any], ...]
    events: tuple[dict[str, Any], ...]
    errors: tuple[str, ...] = field(default=())
    t0_s: float = 0.0


def collect(source: Path | str | IO[bytes]) -> ReportData:
    """Read a log (finished or cut short) into :class:`ReportData`.

    Malformed records are listed in ``errors`` rather than failing the report.

    Raises
    ------
    LogReadError
        The file cannot be read at all (see :mod:`gcs_alloc.mcaplog.reader`).
    """
    name = str(source) if isinstance(source, Path | str) else "<stream>"
    reader = StreamLogReader(source, topics=(ALLOCATION_INPUT.name, DECISION.name,
                                             UPLOAD_RESULT.name, DAEMON_EVENTS.name))
    inputs: dict[int, AllocationInput] = {}
    decisions: dict[int, LoggedDecision] = {}
    uploads: list[dict[str, Any]] = []
    events: list[dict[str, Any]] = []
    errors: list[str] = []
    for m in reader:
        if m.topic == ALLOCATION_INPUT.name:
            try:
                inp = read_allocation_input(m.data)
                inputs[inp.decision_id] = inp
            except RecordError as exc:
                errors.append(str(exc))
        elif m.topic == DECISION.name:
            try:
                dec = read_decision_record(m.data)
                decisions[dec.decision_id] = dec
            except RecordError as exc:
                errors.append(str(exc))
        elif isinstance(m.data, dict):
            item = {**m.data, "_log_time_s": m.log_time_ns / _NS}
            (uploads if m.topic == UPLOAD_RESULT.name else events).append(item)
    summary = reader.summary
    if summary.log_schema_version != LOG_SCHEMA_VERSION:
        errors.append(f"log schema version {summary.log_schema_version}: this report reads "
                      f"version {LOG_SCHEMA_VERSION}; records may be misread")
    times = [x.now_s for x in inputs.values()] + [x.now_s for x in decisions.values()]
    t0 = min(times) if times else 0.0
    views = []
    for did in sorted(set(inputs) | set(decisions)):
        view_inp, view_dec = inputs.get(did), decisions.get(did)
        now = (view_inp.now_s if view_inp is not None
               else (view_dec.now_s if view_dec is not None else t0))
        views.append(DecisionView(decision_id=did, t_s=now - t0, inp=view_inp, dec=view_dec))
    return ReportData(path=name, software_version=summary.software_version,
                      log_schema_version=summary.log_schema_version, end=summary.end,
                      good_bytes=summary.good_bytes, decisions=tuple(views),
                      uploads=tuple(uploads), events=tuple(events), errors=tuple(errors), t0_s=t0)


# --- figures ---------------------------------------------------------------------------------


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()


def _map_png(view: DecisionView, workdir: Path) -> bytes | None:
    inp, dec = view.inp, view.dec
    if inp is None or inp.problem is None:
        return None
    problem = inp.problem
    assignments: dict[str, Any] = {}
    vi = {t: j for j, t in enumerate(problem.task_ids)}
    if dec is not None:
        applied = np.array([vi.get(dec.plan.get(v) or "", -1) for v in problem.vehicle_ids])
        assignments["plan applied"] = applied
        if dec.decision is not None and not np.array_equal(dec.decision.task_of_vehicle, applied):
            assignments[f"{dec.decision.policy} (kept out by hysteresis)"] = (
                dec.decision.task_of_vehicle)
    title = f"decision {view.decision_id} at t = {view.t_s:.1f} s"
    if inp.trigger:
        title += f" ({inp.trigger})"
    path = draw_scenarios([(title, problem, assignments)], workdir / f"d{view.decision_id}.png")
    return path.read_bytes()


def _series_png(data: ReportData) -> bytes | None:
    rows = [(v.t_s, v.dec) for v in data.decisions if v.dec is not None]
    if not rows:
        return None
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9.5, 6.0), sharex=True)
    t = [r[0] for r in rows]
    cost = [np.nan if d.expected_cost is None else d.expected_cost for _, d in rows]
    ax1.plot(t, cost, "o-", color="tab:blue", label="expected cost of the free vehicles' plan")
    changed = [(tt, c) for (tt, d), c in zip(rows, cost) if d.changes]
    if changed:
        ax1.plot(*zip(*changed), "s", mfc="none", mec="tab:red", ms=11, label="plan changed")
    kept = [(tt, c) for (tt, d), c in zip(rows, cost) if d.kept_incumbent]
    if kept:
        ax1.plot(*zip(*kept), "x", color="0.4", ms=8, label="kept by hysteresis")
    ax1.set_ylabel("E[cost]")
    ax1.grid(True, alpha=0.3)
    ax1.legend(fontsize=8, loc="best")
    per_vehicle: dict[str, list[tuple[float, float]]] = {}
    for tt, d in rows:
        core = d.decision
        if core is None:
            continue
        tj = {tid: j for j, tid in enumerate(core.task_ids)}
        for i, vid in enumerate(core.vehicle_ids):
            tid = d.plan.get(vid)
            if tid in tj:
                share = float(core.gamma_s[i, tj[tid]])
                per_vehicle.setdefault(vid, []).append((tt, min(1.0, max(0.0, share))))
    for vid, pts in sorted(per_vehicle.items()):
        ax2.plot(*zip(*pts), ".-", label=f"vehicle {vid}", alpha=0.8)
    ax2.set_ylim(-0.05, 1.05)
    ax2.set_ylabel("confidence (Γs of its pair)")
    ax2.set_xlabel("t since the first decision (s)")
    ax2.grid(True, alpha=0.3)
    if per_vehicle:
        ax2.legend(fontsize=8, loc="best", ncol=2)
    fig.tight_layout()
    return _png(fig)


def _uploads_png(data: ReportData) -> bytes | None:
    ups = [u for u in data.uploads if isinstance(u.get("duration_s"), int | float)]
    if not ups:
        return None
    t_log0 = min(u["_log_time_s"] for u in ups)
    fig, ax = plt.subplots(figsize=(9.5, 3.6))
    ok = [u for u in ups if str(u.get("result", "")).lower() in ("accepted", "ok", "success")]
    bad = [u for u in ups if u not in ok]
    for group, colour, label in ((ok, "tab:green", "accepted"), (bad, "tab:red", "failed")):
        if not group:
            continue
        x = [u["_log_time_s"] - t_log0 for u in group]
        y = [u["duration_s"] for u in group]
        size = [30 + 40 * int(u.get("retries", 0) or 0) for u in group]
        ax.scatter(x, y, s=size, c=colour, alpha=0.7, label=f"{label} (size: retries)")
        for u, xx, yy in zip(group, x, y):
            ax.annotate(str(u.get("sysid", u.get("vehicle_id", "?"))), (xx, yy), fontsize=7,
                        textcoords="offset points", xytext=(4, 4))
    ax.set_xlabel("t since the first upload (s)")
    ax.set_ylabel("upload duration (s)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _png(fig)


# --- the page ----------------------------------------------------------------------------------


def _img(png: bytes, alt: str) -> str:
    b64 = base64.b64encode(png).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{b64}">'


def _fmt(x: Any, spec: str = ".3f") -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return format(x, spec)
    return html.escape(str(x))


def _choose_maps(views: Sequence[DecisionView], max_maps: int) -> list[DecisionView]:
    drawable = [v for v in views if v.inp is not None and v.inp.problem is not None]
    if len(drawable) <= max_maps:
        return drawable
    keep = {drawable[0].decision_id, drawable[-1].decision_id}
    keep |= {v.decision_id for v in drawable if v.dec is not None and v.dec.changes}
    chosen = [v for v in drawable if v.decision_id in keep]
    return chosen[: max_maps - 1] + [drawable[-1]] if len(chosen) > max_maps else chosen


_CSS: Final = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:2em auto;
max-width:1100px;color:#222;padding:0 1em}
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:2em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;font-size:.9em;margin:.5em 0}
td,th{border:1px solid #ddd;padding:.2em .6em;text-align:left}th{background:#f4f4f4}
.warn{background:#fff3cd;border:1px solid #e0c060;padding:.5em 1em}
.bad{color:#b00}pre{background:#f7f7f7;padding:.5em;overflow-x:auto;font-size:.85em}
img{max-width:100%;display:block;margin:.5em 0}figure{margin:1em 0}
"""


def render_html(data: ReportData, *, max_maps: int = DEFAULT_MAX_MAPS,
                png_sink: dict[str, bytes] | None = None) -> str:
    """The page for ``data``; each PNG made is also put in ``png_sink`` (name -> bytes)."""
    sink = {} if png_sink is None else png_sink
    out: list[str] = []
    e = html.escape
    out.append(f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>gcs-alloc report: "
               f"{e(Path(data.path).name)}</title><style>{_CSS}</style></head><body>")
    out.append(f"<h1>gcs-alloc decision log — {e(Path(data.path).name)}</h1>")
    solved = sum(1 for v in data.decisions if v.dec is not None and v.dec.decision is not None)
    changed = sum(1 for v in data.decisions if v.dec is not None and v.dec.changes)
    out.append("<table>")
    for k, val in (("log", data.path), ("written by", f"gcs-alloc {data.software_version}"),
                   ("log schema version", data.log_schema_version),
                   ("decisions", (f"{len(data.decisions)} ({solved} solved, {changed} changed "
                                  "the plan)")),
                   ("uploads", len(data.uploads)), ("daemon events", len(data.events))):
        out.append(f"<tr><th>{e(k)}</th><td>{_fmt(val)}</td></tr>")
    out.append("</table>")
    if data.end is EndState.TRUNCATED:
        out.append(f"<p class='warn'>This log was <b>cut short</b> (the daemon did not finish "
                   f"it, e.g. it was killed): everything up to byte {data.good_bytes} is shown."
                   "</p>")
    for err in data.errors:
        out.append(f"<p class='warn bad'>{e(err)}</p>")

    out.append("<h2>Expected cost and confidence over time</h2>")
    series = _series_png(data)
    if series is None:
        out.append("<p>No decision in this log.</p>")
    else:
        sink["cost-confidence.png"] = series
        out.append(_img(series, "expected cost and confidence over time"))

    out.append("<h2>Uploads</h2>")
    up_png = _uploads_png(data)
    if up_png is None:
        out.append("<p>No upload in this log.</p>")
    else:
        sink["uploads.png"] = up_png
        out.append(_img(up_png, "uploads: duration and retries"))
        out.append("<table><tr><th>vehicle</th><th>decision</th><th>task</th><th>attempts</th>"
                   "<th>retries</th><th>result</th><th>duration (s)</th><th>verified</th></tr>")
        for u in data.uploads:
            task = u.get("task_id")
            if task is None:
                items = u.get("items") or []
                task = next((i.get("task") for i in items if isinstance(i, dict)
                             and i.get("task")), None)
            cls = "" if str(u.get("result", "")).lower() == "accepted" else " class='bad'"
            out.append(f"<tr{cls}><td>{_fmt(u.get('sysid', u.get('vehicle_id')))}</td>"
                       f"<td>{_fmt(u.get('decision_id'))}</td><td>{_fmt(task)}</td>"
                       f"<td>{_fmt(u.get('attempts'))}</td><td>{_fmt(u.get('retries'))}</td>"
                       f"<td>{_fmt(u.get('result'))}</td><td>{_fmt(u.get('duration_s'))}</td>"
                       f"<td>{_fmt(u.get('verified'))}</td></tr>")
        out.append("</table>")

    out.append("<h2>Decisions</h2>")
    maps = {v.decision_id for v in _choose_maps(data.decisions, max_maps)}
    if len(maps) < sum(1 for v in data.decisions if v.inp is not None and v.inp.problem):
        out.append(f"<p>Maps are drawn for {len(maps)} decisions: the first, the last and those "
                   "that changed the plan.</p>")
    with tempfile.TemporaryDirectory(prefix="gcs-alloc-report-") as tmp:
        for v in data.decisions:
            out.append(_decision_html(v, v.decision_id in maps, Path(tmp), sink))

    out.append("<h2>Daemon events</h2>")
    if not data.events:
        out.append("<p>None.</p>")
    else:
        out.append("<table><tr><th>t (s)</th><th>kind</th><th>message</th></tr>")
        t_ev0 = min(ev["_log_time_s"] for ev in data.events)
        for ev in data.events:
            out.append(f"<tr><td>{ev['_log_time_s'] - t_ev0:.1f}</td><td>{_fmt(ev.get('kind'))}"
                       f"</td><td>{_fmt(ev.get('message'))}</td></tr>")
        out.append("</table>")
    out.append("</body></html>")
    return "\n".join(out)


def _decision_html(v: DecisionView, with_map: bool, workdir: Path,
                   sink: dict[str, bytes]) -> str:
    e = html.escape
    dec, inp = v.dec, v.inp
    trigger = "" if inp is None or not inp.trigger else f" — {e(inp.trigger)}"
    parts = [(f"<figure id='decision-{v.decision_id}'><h3>Decision {v.decision_id} at "
              f"t = {v.t_s:.1f} s{trigger}</h3>")]
    if dec is None:
        parts.append("<p class='warn'>Its decision record is not in the log (cut short?).</p>")
    else:
        verdict = "kept the incumbent plan (hysteresis)" if dec.kept_incumbent else "applied"
        parts.append(f"<p>Plan {verdict}; expected cost {_fmt(dec.expected_cost)} "
                     f"(candidate {_fmt(dec.candidate_cost)}, incumbent "
                     f"{_fmt(dec.incumbent_cost)}); lowest confidence {_fmt(dec.confidence)}."
                     "</p>")
        if dec.changes:
            ch = ", ".join(f"{e(k)}: {e(str(a or '-'))} → {e(str(b or '-'))}"
                           for k, (a, b) in sorted(dec.changes.items()))
            parts.append(f"<p>Changes: {ch}</p>")
    if inp is not None and inp.pinned:
        pins = ", ".join(f"{e(k)} → {e(t)}" for k, t in sorted(inp.pinned.items()))
        parts.append(f"<p>Held by the dwell time (not on the map): {pins}</p>")
    if with_map:
        png = _map_png(v, workdir)
        if png is not None:
            sink[f"decision-{v.decision_id:05d}.png"] = png
            parts.append(_img(png, f"map of decision {v.decision_id}"))
    if dec is not None and dec.table:
        parts.append(f"<details><summary>operator table</summary><pre>{e(dec.table)}</pre>"
                     "</details>")
    elif dec is not None and dec.decision is not None:
        rows = "".join(
            f"<tr><td>{e(o.vehicle_id)}</td><td>{_fmt(o.task_id)}</td>"
            f"<td>{_fmt(o.expected_cost)}</td><td>{_fmt(o.cost_std)}</td>"
            f"<td>{_fmt(o.confidence, '.2f')}</td></tr>" for o in dec.decision.vehicles)
        parts.append("<table><tr><th>vehicle</th><th>task</th><th>E[cost]</th><th>± std</th>"
                     f"<th>confidence</th></tr>{rows}</table>")
    parts.append("</figure>")
    return "\n".join(parts)


def write_report(source: Path | str, out_path: Path | str, *, max_maps: int = DEFAULT_MAX_MAPS,
                 png_dir: Path | str | None = None) -> ReportData:
    """Read ``source``, write the HTML page to ``out_path`` (and the PNGs to ``png_dir``)."""
    data = collect(source)
    pngs: dict[str, bytes] = {}
    page = render_html(data, max_maps=max_maps, png_sink=pngs)
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(page, encoding="utf-8")
    if png_dir is not None:
        d = Path(png_dir)
        d.mkdir(parents=True, exist_ok=True)
        for name, png in pngs.items():
            (d / name).write_bytes(png)
    return data

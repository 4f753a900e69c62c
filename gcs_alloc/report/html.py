"""``gcs-alloc report``: one self-contained HTML page (PNGs embedded) a person would rather look at.

What this is for: show a decision log (finished or cut short) as an operator reads it: the fleet
over time (each vehicle's planned task, when it was held or stale, its uploads), the expected
cost and each vehicle's P(optimal pair) over time, the uploads as they ended (verified,
accepted but not verified, failed and why, cleared) each linked to the decision it carried out, every decision
with its map and what it did in words that agree with its record, and the daemon's events as
sentences. :func:`gcs_alloc.report.data.collect` reads the log into ``ReportData``;
:func:`render_html` turns it into the page; :func:`write_report` does both and writes the file
(and, if asked, the PNGs).

A decision's map shows every vehicle the log knew of at that time, each in its own colour (by
system id, the same in every figure): those the solver was given with their 1σ/2σ ellipses,
those kept on their task by the dwell time, and — at their last logged position — those held
out of the allocation or stale.

With routes (``/alloc/routes``) each decision says its routes per vehicle in order (the first
task kept by the dwell time, the expected cost, the length and the battery's limit, the tasks
left out and why) and its map draws each route from the vehicle through its tasks, numbered;
a section shows the routes in force at the end of the log with the tasks done. With batteries
(``energy`` events) each decision gives per vehicle its charge, P(return with reserve) and the
predicted end ± sd, and a figure each vehicle's charge over time with the reserve. A log with
neither renders as it did before them.

P(optimal pair) is the calibrated probability a decision carries (``alloc.confidence``): that the
best assignment for the true positions gives the vehicle its planned task. An old log has none;
its Γs (the share of sigma-point weight behind a pair) is shown instead and said to be no
probability. Beside P(optimal plan), a decision says its expected regret (what the plan is
expected to cost over that best assignment, in the cost's unit, ± its standard error) and each
pair its share of it, where the log has them (not in logs written before them).

What it must not do: change the log, or be imported by the daemon (matplotlib is slow to load).
"""

from __future__ import annotations

import base64
import html
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from gcs_alloc.mcaplog.reader import EndState
from gcs_alloc.mcaplog.records import LoggedDecision
from gcs_alloc.report import figure
from gcs_alloc.report.data import (
    COST_UNITS,
    DecisionView,
    EnergyFigures,
    EventView,
    ReportData,
    UploadOutcome,
    UploadView,
    collect,
)
from gcs_alloc.report.figure import MapState, MapTask, MapVehicle, vehicle_colour

__all__ = ["DEFAULT_MAX_MAPS", "DecisionView", "ReportData", "collect", "render_html",
           "write_report"]

#: At most this many maps by default: the first, every decision that changed something, the last.
DEFAULT_MAX_MAPS: Final = 24

_COST_NAMES: Final = {"distance": "expected distance", "travel_time": "expected travel time"}
#: The axis of each vehicle's figure of its planned pair: calibrated, or an old log's Γs.
P_PAIR_LABEL: Final = "P(optimal pair) (0–1)"
SHARE_LABEL: Final = "Γs share (old log; not a probability)"
#: Γs in a log whose decisions had the probabilities turned off (samples = 0) but the framework on.
SHARE_OFF_LABEL: Final = "Γs share (not a probability; P(optimal pair) was off)"


@dataclass(frozen=True, slots=True, kw_only=True)
class PairFigures:
    """One free vehicle's pair as the plan applied it (the incumbent's when it was kept), read
    from the core decision's matrices; None where the log has no such figure."""

    vehicle_id: str
    task_id: str | None
    expected_cost: float | None
    cost_std: float | None
    #: P(the best assignment for the true positions gives it this task; for no task, none).
    p_pair_optimal: float | None
    #: P(its cost exceeds (1 + cost_margin) × E[cost]).
    p_cost_over: float | None
    #: Γs[i, j], clipped to [0, 1]: the paper's sigma-point share (not a probability).
    weight_share: float | None
    #: Its share of the plan's expected regret, in the cost's unit (None: not in the log).
    regret: float | None = None


def applied_pairs(dec: LoggedDecision) -> list[PairFigures]:
    """The free vehicles' pairs of ``dec`` as applied, with their figures."""
    core = dec.decision
    if core is None:
        return []
    index, outside = core.plan_index(dec.plan)
    regret = dec.vehicle_regret or {}  # of the plan as applied, as logged
    out = []
    for o, out_of_problem in zip(core.outcomes(index), outside, strict=True):
        if out_of_problem:
            continue  # a task outside the solver's problem: no figures of it here
        share = _finite(o.weight_share)
        out.append(PairFigures(
            vehicle_id=o.vehicle_id, task_id=dec.plan.get(o.vehicle_id),
            expected_cost=_finite(o.expected_cost), cost_std=_finite(o.cost_std),
            p_pair_optimal=o.p_pair_optimal, p_cost_over=_finite(o.p_cost_over),
            weight_share=None if share is None else min(1.0, max(0.0, share)),
            regret=_finite(regret.get(o.vehicle_id))))
    return out


def _finite(x: float | None) -> float | None:
    return x if x is not None and np.isfinite(x) else None


def _old_log(dec: LoggedDecision) -> bool:
    """Written before decisions carried the calibrated probabilities (their params say)."""
    return dec.decision is not None and "confidence" not in dec.decision.params


def _pair_label(data: ReportData) -> str | None:
    """What the figure of each vehicle's pair shows for this log: P(optimal pair) where any
    decision has it, else Γs (named as no probability), else None (nothing to show)."""
    decs = [v.dec for v in data.decisions if v.dec is not None and v.dec.decision is not None]
    if any(d.decision is not None and d.decision.confidence is not None for d in decs):
        return P_PAIR_LABEL
    with_share = [d for d in decs if d.decision is not None and d.decision.gamma_s is not None]
    if not with_share:
        return None
    return SHARE_LABEL if any(_old_log(d) for d in with_share) else SHARE_OFF_LABEL


def _img(png: bytes, alt: str, name: str) -> str:
    b64 = base64.b64encode(png).decode("ascii")
    return (f'<img class="figure" data-figure="{html.escape(name)}" alt="{html.escape(alt)}" '
            f'src="data:image/png;base64,{b64}">')


def _fmt(x: Any, spec: str = ".3f") -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return format(x, spec)
    return html.escape(str(x))


def _swatch(sysid: int | str | None) -> str:
    if sysid is None:
        return "-"
    return (f"<span class='veh' style='border-color:{vehicle_colour(sysid)}'>"
            f"<i style='background:{vehicle_colour(sysid)}'></i>{html.escape(str(sysid))}</span>")


def _cost(x: float | None, unit: str | None) -> str:
    if x is None:
        return "-"
    return f"{x:.2f} {unit}" if unit else f"{x:.3f}"


def _drawable(v: DecisionView, data: ReportData) -> bool:
    """A map has something to show: the solver's problem, a route decision, or pinned vehicles
    whose positions the log holds."""
    if v.inp is None:
        return False
    return v.inp.problem is not None or v.routes is not None or (
        bool(v.inp.pinned) and any(t.enu_m.shape[0] for t in data.vehicles.values()))


def _choose_maps(data: ReportData, max_maps: int) -> list[DecisionView]:
    drawable = [v for v in data.decisions if _drawable(v, data)]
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
h3{font-size:1.05em;margin-bottom:.3em}
table{border-collapse:collapse;font-size:.9em;margin:.5em 0}
td,th{border:1px solid #ddd;padding:.2em .6em;text-align:left;vertical-align:top}
th{background:#f4f4f4}
.warn{background:#fff3cd;border:1px solid #e0c060;padding:.5em 1em}
.bad{color:#b00}.note{color:#555;font-size:.9em}
pre{background:#f7f7f7;padding:.5em;overflow-x:auto;font-size:.85em}
img{max-width:100%;display:block;margin:.5em 0}section.decision{margin:1.5em 0}
.scroll{max-height:32em;overflow-y:auto;border:1px solid #eee}
.badge{display:inline-block;padding:0 .45em;border-radius:.6em;font-size:.85em;white-space:nowrap}
.verified,.cleared{background:#e3f4e1;color:#1d5e1a}
.accepted{background:#fff1d6;color:#7a4b00}
.failed,.clear-failed{background:#fbe0de;color:#9b1c12}
.veh{display:inline-block;border-left:4px solid;padding-left:.3em;font-weight:600}
.veh i{display:none}
tr:target{background:#fff7c2}td.t{white-space:nowrap}
"""

_BADGE: Final = {UploadOutcome.VERIFIED: "verified", UploadOutcome.ACCEPTED: "accepted",
                 UploadOutcome.FAILED: "failed", UploadOutcome.CLEARED: "cleared",
                 UploadOutcome.CLEAR_FAILED: "clear-failed"}


def _badge(u: UploadView) -> str:
    return f"<span class='badge {_BADGE[u.outcome]}'>{html.escape(u.outcome.value)}</span>"


def _cost_label(data: ReportData) -> str:
    names = sorted({v.inp.cost_name for v in data.decisions if v.inp is not None})
    if len(names) == 1:
        unit = COST_UNITS.get(names[0])
        what = _COST_NAMES.get(names[0], names[0])
        return f"E[cost]: {what} ({unit})" if unit else f"E[cost]: {what}"
    if names:
        return "E[cost] (" + ", ".join(f"{COST_UNITS.get(n, '?')} for {n}" for n in names) + ")"
    return "E[cost] (unit not in the log)"


def render_html(data: ReportData, *, max_maps: int = DEFAULT_MAX_MAPS,
                png_sink: dict[str, bytes] | None = None) -> str:
    """The page for ``data``; each PNG made is also put in ``png_sink`` (name -> bytes)."""
    sink = {} if png_sink is None else png_sink
    e = html.escape
    ts = data.time
    out: list[str] = []
    title = e(Path(data.path).name)
    out.append(f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
               f"<meta name='viewport' content='width=device-width, initial-scale=1'>"
               f"<title>gcs-alloc report: {title}</title><style>{_CSS}</style></head><body>")
    out.append(f"<h1>gcs-alloc decision log — {title}</h1>")
    solved = sum(1 for v in data.decisions if v.dec is not None and v.dec.decision is not None)
    changed = sum(1 for v in data.decisions if v.dec is not None and v.dec.changes)
    counts = {o: sum(1 for u in data.uploads if u.outcome is o) for o in UploadOutcome}
    up_text = ", ".join(f"{n} {o.value}" for o, n in counts.items() if n) or "none"
    retried = sum(1 for u in data.uploads if u.retried_ok is not None)
    if retried:
        up_text += f" ({retried} failed attempt{'s' if retried > 1 else ''} made good later)"
    out.append("<table class='summary'>")
    for k, val in (("log", data.path), ("written by", f"gcs-alloc {data.software_version}"),
                   ("log schema version", data.log_schema_version),
                   ("length", ts.text(ts.span_s) if ts.unit != "s" else f"{ts.span_s:.1f} s"),
                   ("vehicles", ", ".join(str(s) for s in data.sysids) or "none"),
                   ("decisions", (f"{len(data.decisions)} ({solved} solved, {changed} changed "
                                  "the plan)")),
                   ("uploads", f"{len(data.uploads)}: {up_text}"),
                   ("daemon events", len(data.events))):
        out.append(f"<tr><th>{e(k)}</th><td>{_fmt(val)}</td></tr>")
    out.append("</table>")
    out.append(f"<p class='note'>Times are {e(ts.label)}"
               + ("" if ts.unit == "s" else f", as {'h:mm:ss' if ts.unit == 'h' else 'm:ss'}")
               + ". Each vehicle has one colour, by its system id, in every figure.</p>")
    if data.end is EndState.TRUNCATED:
        out.append(f"<p class='warn'>This log was <b>cut short</b> (the daemon did not finish "
                   f"it, e.g. it was killed): everything up to byte {data.good_bytes} is shown."
                   "</p>")
    for err in data.errors:
        out.append(f"<p class='warn bad'>{e(err)}</p>")

    out.append("<h2 id='fleet'>The fleet over time</h2>")
    if data.sysids:
        png = _timeline_png(data)
        sink["fleet-timeline.png"] = png
        out.append(_img(png, "each vehicle's planned task, holds, stale spans and uploads over "
                             "time", "fleet-timeline"))
    else:
        out.append("<p>No vehicle in this log.</p>")

    pair_label = _pair_label(data)
    calibrated = pair_label in (None, P_PAIR_LABEL)
    out.append(f"<h2 id='cost'>Expected cost and {'P(optimal pair)' if calibrated else 'Γs share'}"
               " over time</h2>")
    if not any(v.dec is not None for v in data.decisions):
        out.append("<p>No decision in this log.</p>")
    else:
        png = _series_png(data, pair_label)
        sink["cost-p-optimal.png"] = png
        shown = "P(optimal pair)" if calibrated else pair_label
        out.append(_img(png, f"{_cost_label(data)} and each vehicle's {shown} over time",
                        "cost-p-optimal"))
        if pair_label == P_PAIR_LABEL:
            out.append("<p class='note'>P(optimal pair): the chance that the best assignment, "
                       "had the true positions been known, would give the vehicle its planned "
                       "task (0.83: in 83% of the possible true positions).</p>")
        elif pair_label is not None:
            out.append("<p class='note'>This log's decisions carry no P(optimal pair): shown "
                       "instead is Γs, the share of sigma-point weight whose allocation gives "
                       "the vehicle its task, which is not a probability.</p>")

    if data.routed or data.with_energy:
        out.append("<h2 id='routes'>Routes and batteries</h2>"
                   if data.routed and data.with_energy
                   else "<h2 id='routes'>Routes</h2>" if data.routed
                   else "<h2 id='routes'>Batteries</h2>")
        out.append(_routes_energy_html(data, sink))

    out.append("<h2 id='uploads'>Uploads</h2>")
    out.append(_uploads_html(data, sink))

    out.append("<h2 id='decisions'>Decisions</h2>")
    maps = {v.decision_id for v in _choose_maps(data, max_maps)}
    drawable = sum(1 for v in data.decisions if _drawable(v, data))
    if len(maps) < drawable:
        out.append(f"<p>Maps are drawn for {len(maps)} of {drawable} decisions: the first, the "
                   "last and those that changed the plan.</p>")
    for v in data.decisions:
        out.append(_decision_html(v, data, v.decision_id in maps, sink))

    out.append("<h2 id='events'>Daemon events</h2>")
    out.append(_events_html(data.events, data))
    out.append("</body></html>")
    return "\n".join(out)


# --- figures of the whole log ------------------------------------------------------------------


def _timeline_png(data: ReportData) -> bytes:
    end = data.time.span_s
    tasks: dict[int, list[tuple[float, float, str]]] = {}
    views = [v for v in data.decisions if v.dec is not None]
    done_at: dict[str, float] = {}
    for ev in data.events:
        if ev.kind == "task_done" and ev.task_id is not None:
            done_at.setdefault(ev.task_id, ev.t_s)
    for k, v in enumerate(views):
        assert v.dec is not None
        b = views[k + 1].t_s if k + 1 < len(views) else end
        for vid, tid in v.dec.plan.items():
            if tid is None or not vid.isdigit():
                continue
            stop = min(b, done_at.get(tid, b)) if done_at.get(tid, b) > v.t_s else b
            spans = tasks.setdefault(int(vid), [])
            if spans and spans[-1][2] == tid and abs(spans[-1][1] - v.t_s) < 1e-6:
                spans[-1] = (spans[-1][0], stop, tid)
            else:
                spans.append((v.t_s, stop, tid))
    held = {s: [(h.start_s, end if h.end_s is None else h.end_s, ", ".join(h.reasons))
                for h in tr.holds] for s, tr in data.vehicles.items()}
    stale = {s: list(tr.stale) for s, tr in data.vehicles.items()}
    uploads = [(u.sysid, u.t_end_s, u.outcome) for u in data.uploads if u.sysid is not None]
    decisions = [(v.t_s, bool(v.dec and v.dec.changes)) for v in data.decisions]
    return figure.draw_fleet_timeline(data.time, data.sysids, tasks, held, stale,
                                      uploads, decisions, data.quiet)


def _series_png(data: ReportData, pair_label: str | None) -> bytes:
    cost: list[tuple[float, float | None, bool, bool]] = []
    pairs: dict[int, list[tuple[float, float]]] = {}
    calibrated = pair_label == P_PAIR_LABEL
    for v in data.decisions:
        d = v.dec
        if d is None:
            continue
        cost.append((v.t_s, d.expected_cost, bool(d.changes), _kept_out(d) is not None))
        for p in applied_pairs(d):
            value = p.p_pair_optimal if calibrated else p.weight_share
            if p.task_id is not None and value is not None and p.vehicle_id.isdigit():
                pairs.setdefault(int(p.vehicle_id), []).append((v.t_s, value))
    return figure.draw_cost_probability(data.time, _cost_label(data), cost, pairs,
                                        pair_label or P_PAIR_LABEL)


# --- routes and batteries ----------------------------------------------------------------------


def _routes_energy_html(data: ReportData, sink: dict[str, bytes]) -> str:
    """The batteries over time (with batteries) and the routes in force at the end of the log
    with what was done of them (with routes)."""
    parts = []
    if data.with_energy:
        png = _batteries_png(data)
        sink["batteries.png"] = png
        parts.append(_img(png, "each vehicle's battery over time, the charge each decision used "
                               "and its predicted end, and the reserve", "batteries"))
        parts.append("<p class='note'>The line is each vehicle's charge as its state records "
                     "say (SYS_STATUS <code>battery_remaining</code>); the dots the charge each "
                     "decision used (its <code>energy</code> event: BATTERY_STATUS once the "
                     "vehicle sends one); the diamonds the charge it was predicted to land with "
                     "after its task or route, ± 1 sd where the log has it, drawn at the time "
                     "of the decision.</p>")
    last = next((v for v in reversed(data.decisions) if v.routes is not None), None)
    if last is None or last.routes is None:
        return "\n".join(parts)
    rv = last.routes
    when = data.time.text(last.t_s)
    parts.append(f"<h3>Routes in force at the end of the log: <a href='#decision-"
                 f"{last.decision_id}'>decision {last.decision_id}</a> at t = "
                 f"{html.escape(when)}</h3>")
    done = set(data.done_by)  # by the log's end
    vehicles = []
    for sysid, r in rv.routes.items():
        rec = next((x for x in rv.record.vehicles if x.sysid == sysid), None)
        if rec is None or r.start_m is None:
            continue
        vehicles.append(MapVehicle(
            sysid=sysid, mean_m=r.start_m, cov_m2=np.asarray(rec.covariance_m2)[:2, :2],
            state=MapState.FREE, task_id=r.tasks[0] if r.tasks else None, route=r.tasks))
    if last.tasks:
        tasks = [MapTask(id=t.id, east_m=t.east_m, north_m=t.north_m,
                         done=t.done or t.id in done) for t in last.tasks]
    else:
        tasks = [MapTask(id=tid, east_m=e, north_m=n, done=tid in done)
                 for tid, (e, n) in rv.task_m.items()]
    tracks: dict[int | str, np.ndarray] = {s: tr.enu_m[:, :2] for s, tr in data.vehicles.items()
                                           if tr.enu_m.shape[0] > 1}
    png = figure.draw_decision_map(
        f"routes of decision {last.decision_id} (t = {when}), done tasks as at the log's end",
        vehicles, tasks, left_out=tuple(x.task_id for x in rv.left_out), tracks=tracks)
    sink["routes-end.png"] = png
    parts.append(_img(png, "the routes in force at the end of the log, the tasks done and the "
                           "positions flown", "routes-end"))
    rows = [("<table class='routes-end'><tr><th>vehicle</th><th>route as last decided"
            "</th><th>tasks it did (when)</th><th>battery at the end"
            "</th><th>predicted end ± sd</th><th>P(return with reserve)</th></tr>")]
    did: dict[int, list[str]] = {}
    for t, (who, at) in sorted(data.done_by.items(), key=lambda kv: kv[1][1]):
        if who is not None:
            did.setdefault(who, []).append(f"{t} ({data.time.text(at)})")
    for sysid in sorted(set(rv.routes) | set(did)):
        route = rv.routes.get(sysid)
        fig = last.energy.get(sysid)
        charge = data.batteries.get(sysid)
        at_end = None if charge is None or not charge.pct.size else float(charge.pct[-1])
        rows.append(
            f"<tr data-vehicle='{sysid}'><td>{_swatch(sysid)}</td>"
            f"<td class='route'>"
            f"{html.escape(route_text(route.tasks)) if route else 'none'}"
            f"</td><td class='did'>{html.escape(', '.join(did.get(sysid, [])) or '-')}</td>"
            f"<td class='battery'{_value(at_end)}>{_pct(at_end)}</td>"
            f"<td class='end'>{_end(fig)}</td>"
            f"<td class='p-return'>{_p(None if fig is None else fig.p_return_with_reserve)}"
            f"</td></tr>")
    rows.append("</table>")
    parts.append("\n".join(rows))
    if rv.left_out:
        left = "; ".join(f"{html.escape(x.task_id)}: {html.escape(x.why)}" for x in rv.left_out)
        parts.append(f"<p class='left-out'>Left out: {left}.</p>")
    return "\n".join(parts)


def _batteries_png(data: ReportData) -> bytes:
    decided: dict[int, list[tuple[float, float | None, float | None, float | None]]] = {}
    reserves: set[float] = set()
    for v in data.decisions:
        for sysid, fig in v.energy.items():
            decided.setdefault(sysid, []).append((v.t_s, fig.remaining_pct, fig.end_pct,
                                                  fig.end_sd_pct))
            if fig.reserve_pct is not None:
                reserves.add(fig.reserve_pct)
    charge = {s: (b.t_s, b.pct) for s, b in data.batteries.items()}
    home = [(ev.sysid, ev.t_s) for ev in data.events
            if ev.kind == "sent_home" and ev.sysid is not None]
    return figure.draw_batteries(data.time, charge, decided, sorted(reserves), home)


# --- uploads ---------------------------------------------------------------------------------


def _uploads_html(data: ReportData, sink: dict[str, bytes]) -> str:
    if not data.uploads:
        return "<p>No upload in this log.</p>"
    ts = data.time
    parts = []
    pts = [(u.sysid, u.t_end_s, u.duration_s, u.outcome) for u in data.uploads
           if u.sysid is not None and u.duration_s is not None]
    if pts:
        png = figure.draw_uploads(ts, pts)
        sink["uploads.png"] = png
        parts.append(_img(png, "uploads: when each ended, how long it took, and its result",
                          "uploads"))
    parts.append("<div class='scroll'><table class='uploads'><tr><th>#</th><th>vehicle</th>"
                 "<th>decision</th><th>task</th><th>attempt</th><th>retries</th>"
                 "<th>result</th><th>started</th><th>duration (s)</th></tr>")
    for u in data.uploads:
        if u.decision_id is None:
            dec = "-"
        else:
            how = " title='the last decision before this upload that gave the vehicle " \
                  "this task (the record names none)'" if u.decision_inferred else ""
            dec = f"<a href='#decision-{u.decision_id}'{how}>{u.decision_id}</a>"
        result = _badge(u)
        if u.why:
            result += f" {html.escape(u.why)}"
        if u.retried_ok is not None:
            later = data.uploads[u.retried_ok]
            result += (f" <span class='note'>— tried again: <a href='#upload-{later.index}'>"
                       f"{html.escape(later.outcome.value)}</a></span>")
        task = "(clear)" if u.task_id is None else html.escape(u.task_id)
        parts.append(
            f"<tr id='upload-{u.index}' class='upload' data-outcome='{u.outcome.value}'>"
            f"<td>{u.index + 1}</td><td>{_swatch(u.sysid)}</td><td>{dec}</td><td>{task}</td>"
            f"<td>{_fmt(u.attempts)}</td><td>{_fmt(u.retries)}</td>"
            f"<td class='result'>{result}</td>"
            f"<td class='t'>{html.escape(ts.text(u.t_start_s))}</td>"
            f"<td>{_fmt(u.duration_s)}</td></tr>")
    parts.append("</table></div>")
    if data.decision_ids_inferred:
        parts.append("<p class='note'>The log's upload records name no decision: each is "
                     "linked to the last decision before it started that gave the vehicle that "
                     "task (for a clear: that left it without one).</p>")
    return "\n".join(parts)


# --- one decision ------------------------------------------------------------------------------


def _names(vids: Sequence[str]) -> str:
    return ", ".join(f"vehicle {v}" for v in vids)


def _route_verdict(v: DecisionView) -> list[str]:
    """What a route decision did, in sentences that follow its ``/alloc/routes`` record (the
    hysteresis of ``gcs_alloc.supervisor.routing.decide_routes``: the routes being flown, with
    the tasks they lack inserted where cheapest, kept unless the solver's are cheaper by more
    than ``min_improvement``)."""
    rv = v.routes
    assert rv is not None
    unit = COST_UNITS.get(rv.cost)
    cand, inc, mi = rv.candidate_cost, rv.incumbent_cost, rv.min_improvement
    heads = any(r.pinned is not None for r in rv.routes.values())
    beyond = " beyond the kept first tasks" if heads else ""
    gain = "" if inc is None or not inc else f", {100 * (inc - cand) / inc:.1f} % cheaper"
    if not rv.routes:
        out = ["No route: no task was planned for any vehicle."]
    elif inc is None:
        out = [f"New routes (solver {rv.solver}): E[cost]{beyond} {_cost(cand, unit)}."]
    elif cand < inc * (1.0 - mi):
        out = [(f"Applied the solver's routes (solver {rv.solver}): E[cost]{beyond} "
               f"{_cost(cand, unit)} against {_cost(inc, unit)} for the routes being flown "
               f"({gain.lstrip(', ')}; needs {mi:.0%}).")]
    elif rv.kept_incumbent:
        out = [(f"Kept the routes being flown (E[cost]{beyond} {_cost(inc, unit)}): the "
               f"solver's ({_cost(cand, unit)}{gain}) are not {mi:.0%} cheaper.")]
    else:
        out = [(f"The solver's best routes are the ones being flown (E[cost]{beyond} "
               f"{_cost(cand, unit)}).")]
    flown = {t for r in rv.incumbent.values() for t in r}
    added = [t for r in rv.routes.values() for t in r.tasks if inc is not None
             and t not in flown and t != r.pinned]
    if added and inc is not None and not cand < inc * (1.0 - mi):
        out.append(f"Inserted into them: {', '.join(added)}.")
    if rv.routes:
        out.append(f"E[cost] of the whole routes: {_cost(rv.total_cost, unit)}.")
    return out


def _route_changes(v: DecisionView, data: ReportData) -> str | None:
    """Each vehicle whose route differs from the last route decision's (less the tasks done
    since): "vehicle 2: E2 → E3, now E2"."""
    rv = v.routes
    assert rv is not None
    before = next((p.routes for p in reversed(data.decisions)
                   if p.routes is not None and p.decision_id < v.decision_id), None)
    if before is None:
        return None
    items = []
    for sysid in sorted(set(before.routes) | set(rv.routes)):
        old = tuple(t for t in (before.routes[sysid].tasks if sysid in before.routes else ())
                    if t not in v.done_before)
        new = rv.routes[sysid].tasks if sysid in rv.routes else ()
        if old != new:
            items.append(f"vehicle {sysid}: {route_text(old)}, now {route_text(new)}")
    return "; ".join(items) or None


def _verdict(v: DecisionView) -> list[str]:
    """What the decision did, in sentences that follow its record."""
    dec, inp = v.dec, v.inp
    assert dec is not None
    if v.routes is not None:
        return _route_verdict(v)
    unit = v.cost_unit
    out: list[str] = []
    pinned = dict(inp.pinned) if inp is not None else {}
    fleet = list(inp.fleet) if inp is not None else []
    if dec.decision is None:
        if fleet and len(pinned) == len(fleet):
            out.append(f"Nothing to solve: every eligible vehicle ({_names(sorted(pinned))}) "
                       "keeps its task for the dwell time.")
        elif not fleet:
            out.append("Nothing to solve: no vehicle was eligible.")
        elif v.tasks and all(t.done or t.id in v.done_before for t in v.tasks):
            out.append("Nothing to solve: every task is done.")
        else:
            out.append("Nothing to solve: no vehicle or no open task was free to move.")
        return out
    cand, inc = dec.candidate_cost, dec.incumbent_cost
    mi = inp.min_improvement if inp is not None else None
    need = f"{mi:.0%}" if mi is not None else "enough"
    solver = {k: t for k, t in dec.decision.assignment.items() if t is not None}
    applied = {k: dec.plan.get(k) for k in dec.decision.vehicle_ids if dec.plan.get(k)}
    incumbent = dict(inp.incumbent or {}) if inp is not None else {}
    added = sorted((k for k in applied if k not in incumbent), key=lambda k: (len(k), k))
    extension = ", ".join(f"vehicle {k} → {applied[k]}" for k in added)
    gain = "" if cand is None or not inc else f", {100 * (inc - cand) / inc:.1f} % cheaper"
    if dec.kept_incumbent and solver == applied:
        out.append(f"For the free vehicles, the solver's best plan is the one being flown "
                   f"(E[cost] {_cost(cand, unit)}).")
    elif dec.kept_incumbent:
        out.append(f"Kept the plan being flown (E[cost] {_cost(inc, unit)}): the solver's "
                   f"(E[cost] {_cost(cand, unit)}{gain}) is not {need} cheaper.")
        if incumbent and extension:
            out.append(f"It was extended to the vehicles that had no task: {extension}.")
    elif inc is None or not incumbent:
        out.append(f"New plan for the free vehicles: E[cost] {_cost(cand, unit)}.")
    elif cand is not None and mi is not None and not cand < inc * (1.0 - mi):
        # Not cheaper by enough, and applied all the same: it is the incumbent extended.
        out.append(f"The plan being flown, extended to the vehicles that had no task"
                   f"{': ' + extension if extension else ''} (E[cost] {_cost(cand, unit)}).")
    else:
        out.append(f"Applied the solver's plan: E[cost] {_cost(cand, unit)} against "
                   f"{_cost(inc, unit)} for the plan being flown ({gain.lstrip(', ')}; "
                   f"needs {need}).")
    if dec.p_pair_optimal_min is not None:
        out[-1] += f" Lowest P(optimal pair) of a planned pair: {dec.p_pair_optimal_min:.2f}"
        if dec.p_plan_optimal is not None:
            out[-1] += f"; P(optimal plan): {dec.p_plan_optimal:.2f}"
        if dec.expected_regret is not None:
            se = ("" if dec.expected_regret_se is None
                  else f" ± {_cost(dec.expected_regret_se, dec.regret_unit)}")
            out[-1] += (f"; expected regret (over the best assignment for the true positions): "
                        f"{_cost(dec.expected_regret, dec.regret_unit)}{se}")
        out[-1] += "."
    elif _old_log(dec):
        shares = [p.weight_share for p in applied_pairs(dec)
                  if p.task_id is not None and p.weight_share is not None]
        if shares:
            out[-1] += (f" Lowest Γs share of a planned pair (old log; not a probability): "
                        f"{min(shares):.2f}.")
    return out


def _why_out(vid: str, v: DecisionView, data: ReportData) -> str:
    """Why a vehicle was not among the decision's eligible ones, as far as the log says."""
    track = data.vehicles.get(int(vid)) if vid.isdigit() else None
    if track is not None:
        hold = track.hold_at(v.t_s + 1e-6)
        if hold is not None:
            return "held: " + ", ".join(hold.reasons)
        if track.stale_at(v.t_s + 1e-6) or (track.t_s.size and track.t_s[-1] < v.t_s - 1.0):
            return "stale: its position records had stopped"
    return "not eligible"


def _changes(v: DecisionView, data: ReportData) -> str | None:
    dec, inp = v.dec, v.inp
    assert dec is not None
    if not dec.changes:
        return "No vehicle changed task." if dec.decision is not None else None
    fleet = set(inp.fleet) if inp is not None else set()
    items = []
    for k, (old, new) in sorted(dec.changes.items(), key=lambda kv: (len(kv[0]), kv[0])):
        text = f"vehicle {html.escape(k)}: {html.escape(old or 'none')} → " \
               f"{html.escape(new or 'none')}"
        if new is None and old is not None:
            if old in v.done_before:
                text += f" ({html.escape(old)} done)"
            elif fleet and k not in fleet:
                text += f" ({_why_out(k, v, data)})"
            else:
                text += f" ({html.escape(old)} no longer open)"
        items.append(text)
    return "Changes: " + "; ".join(items) + "."


def _map_content(v: DecisionView, data: ReportData) -> tuple[list[MapVehicle], list[MapTask],
                                                             dict[int | str, str] | None]:
    inp, dec = v.inp, v.dec
    assert inp is not None
    plan = dict(dec.plan) if dec is not None else {}
    vehicles: list[MapVehicle] = []
    seen: set[str] = set()
    prob = inp.problem
    rv = v.routes
    if rv is not None:
        for sysid, r in rv.routes.items():
            rec = next((x for x in rv.record.vehicles if x.sysid == sysid), None)
            if rec is None or r.start_m is None:
                continue
            seen.add(str(sysid))
            vehicles.append(MapVehicle(
                sysid=sysid, mean_m=r.start_m,
                cov_m2=np.asarray(rec.covariance_m2, dtype=float)[:2, :2],
                state=MapState.PINNED if r.pinned is not None else MapState.FREE,
                task_id=r.tasks[0] if r.tasks else None, route=r.tasks,
                note="dwell" if r.pinned is not None else ""))
    elif prob is not None:
        for i, vid in enumerate(prob.vehicle_ids):
            seen.add(vid)
            mean = prob.vehicle_mean_m[i]
            vehicles.append(MapVehicle(
                sysid=int(vid) if vid.isdigit() else vid, mean_m=(float(mean[0]), float(mean[1])),
                cov_m2=np.asarray(prob.vehicle_cov_m2[i])[:2, :2], state=MapState.FREE,
                task_id=plan.get(vid)))
    for sysid, track in data.vehicles.items():
        vid = str(sysid)
        if vid in seen:
            continue
        k = track.last_fix(v.t_s)
        if k is None or track.enu_m.shape[0] <= k:
            continue
        age = v.t_s - float(track.t_s[k])
        limit = 3.0 * (track.period_s or 0.5)
        hold = track.hold_at(v.t_s)
        if vid in inp.pinned:
            state, note, task = MapState.PINNED, "dwell", inp.pinned[vid]
        elif hold is not None:
            state, note, task = MapState.HELD, "held: " + ", ".join(hold.reasons), None
        elif track.stale_at(v.t_s) or age > max(limit, 1.0):
            state, note, task = MapState.STALE, f"stale, {data.time.text(age)} old", None
        else:
            state, note, task = MapState.OUT, "not eligible", None
        cov = track.cov_enu_m2[k][:2, :2]
        enu = track.enu_m[k]
        if not np.all(np.isfinite(enu[:2])):
            continue
        vehicles.append(MapVehicle(sysid=sysid, mean_m=(float(enu[0]), float(enu[1])),
                                   cov_m2=cov, state=state, task_id=task, note=note))
    if v.tasks:
        tasks = [MapTask(id=t.id, east_m=t.east_m, north_m=t.north_m,
                         done=t.done or t.id in v.done_before) for t in v.tasks]
    elif rv is not None:
        tasks = [MapTask(id=tid, east_m=e, north_m=n) for tid, (e, n) in rv.task_m.items()]
    elif prob is not None:
        tasks = [MapTask(id=tid, east_m=float(prob.task_mean_m[j, 0]),
                         north_m=float(prob.task_mean_m[j, 1]))
                 for j, tid in enumerate(prob.task_ids)]
    else:
        tasks = []
    kept_out = None if dec is None else _kept_out(dec)
    candidate: dict[int | str, str] | None = None if kept_out is None else {
        int(k) if k.isdigit() else k: t for k, t in kept_out.items()}
    return vehicles, tasks, candidate


def _kept_out(dec: LoggedDecision) -> dict[str, str] | None:
    """The solver's plan when the hysteresis kept it out (it differs from the plan applied)."""
    if dec.decision is None or not dec.kept_incumbent:
        return None
    solver = {k: t for k, t in dec.decision.assignment.items() if t is not None}
    return solver if any(dec.plan.get(k) != t for k, t in solver.items()) else None


def _decision_html(v: DecisionView, data: ReportData, with_map: bool,
                   sink: dict[str, bytes]) -> str:
    e = html.escape
    dec, inp = v.dec, v.inp
    when = data.time.text(v.t_s)
    trigger = "" if inp is None or not inp.trigger else f" — {e(inp.trigger)}"
    parts = [(f"<section class='decision' id='decision-{v.decision_id}'><h3>Decision "
              f"{v.decision_id} at t = {e(when)}{trigger}</h3>")]
    if dec is None:
        parts.append("<p class='warn'>Its decision record is not in the log (cut short?).</p>")
    else:
        parts.append(f"<p class='verdict'>{e(' '.join(_verdict(v)))}</p>")
        changes = _changes(v, data)
        if changes:
            parts.append(f"<p class='changes'>{changes}</p>")
    if v.routes is not None:
        pins = ", ".join(f"vehicle {r.sysid} → {e(r.pinned)}" for r in v.routes.routes.values()
                         if r.pinned is not None)
        if pins:
            parts.append(f"<p class='pinned'>First task kept by the dwell time (the rest of the "
                         f"route planned from it): {pins}.</p>")
        changed = _route_changes(v, data)
        if changed:
            parts.append(f"<p class='route-changes'>Routes changed: {e(changed)}.</p>")
        if v.routes.left_out:
            left = "; ".join(f"{e(x.task_id)}: {e(x.why)}" for x in v.routes.left_out)
            parts.append(f"<p class='left-out'>Left out: {left}.</p>")
    elif inp is not None and inp.pinned:
        pins = ", ".join(f"vehicle {e(k)} → {e(t)}" for k, t in sorted(inp.pinned.items()))
        parts.append(f"<p>Kept on their task by the dwell time (not in the solver's problem): "
                     f"{pins}.</p>")
    others = []
    for sysid, track in data.vehicles.items():
        hold = track.hold_at(v.t_s)
        if hold is not None:
            others.append(f"vehicle {sysid} held ({e(', '.join(hold.reasons))})")
        elif track.stale_at(v.t_s):
            others.append(f"vehicle {sysid} stale (its position records had stopped)")
    if others:
        parts.append(f"<p>Out of the allocation: {'; '.join(others)}.</p>")
    ups = data.uploads_of(v.decision_id)
    if ups:
        items = []
        for u in ups:
            what = "clear" if u.task_id is None else f"→ {e(u.task_id)}"
            why = f" ({e(u.why)})" if u.why else ""
            items.append(f"<a href='#upload-{u.index}'>vehicle {u.sysid} {what}: "
                         f"{e(u.outcome.value)}{why}</a>")
        parts.append(f"<p class='led-to'>Uploads it led to: {', '.join(items)}.</p>")
    if with_map and inp is not None:
        vehicles, tasks, candidate = _map_content(v, data)
        if vehicles or tasks:
            title = f"decision {v.decision_id} at t = {when}"
            if inp.trigger:
                title += f" ({inp.trigger})"
            left_ids = () if v.routes is None else tuple(x.task_id for x in v.routes.left_out)
            png = figure.draw_decision_map(title, vehicles, tasks, candidate, left_out=left_ids)
            sink[f"decision-{v.decision_id:05d}.png"] = png
            parts.append(_img(png, f"map of decision {v.decision_id}",
                              f"decision-{v.decision_id}"))
    if v.routes is not None or v.energy:
        parts.append(_routes_table(v))
    if dec is not None and dec.table:
        note = ""
        if _old_log(dec):
            note = ("<p class='note'>Its <code>conf</code> column is Γs, the share of "
                    "sigma-point weight that gives the vehicle this task: not a "
                    "probability (this log is older than P(optimal pair)).</p>")
        parts.append(f"<details><summary>operator table</summary><pre>{e(dec.table)}</pre>"
                     f"{note}</details>")
    elif dec is not None and dec.decision is not None:
        parts.append(_pairs_table(dec, v.cost_unit))
    parts.append("</section>")
    return "\n".join(parts)


def _p(x: float | None) -> str:
    """A probability to 3 places, never rounded to a certainty it is not (0.99999 is
    "> 0.999", not "1.000")."""
    if x is None:
        return "-"
    if 0.9995 <= x < 1.0:
        return "> 0.999"
    if 0.0 < x < 0.0005:
        return "< 0.001"
    return f"{x:.3f}"


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f} %"


def _end(fig: EnergyFigures | None) -> str:
    if fig is None or fig.end_pct is None:
        return "-"
    sd = "" if fig.end_sd_pct is None else f" ± {fig.end_sd_pct:.1f}"
    return f"{fig.end_pct:.1f}{sd} %"


def _value(x: float | None) -> str:
    """A figure's exact value (shortest repr) for a cell's ``data-value``."""
    return "" if x is None else f" data-value='{x!r}'"


def route_text(tasks: Sequence[str], pinned: str | None = None) -> str:
    """A route as the page writes it: ``W1 → W2 → W3``, a head kept by the dwell time marked
    "(kept)"; "none" for no task."""
    return " → ".join(t + (" (kept)" if t == pinned and k == 0 else "")
                      for k, t in enumerate(tasks)) or "none"


def _routes_table(v: DecisionView) -> str:
    """The decision's routes and batteries per vehicle: its route in order (with routes), its
    expected cost, length and battery limit; its charge, learned consumption and, for its task
    or route, P(return with reserve) and the predicted end ± sd (with batteries)."""
    e = html.escape
    rv = v.routes
    unit = None if rv is None else COST_UNITS.get(rv.cost)
    sysids = sorted(set(rv.routes if rv is not None else ()) | set(v.energy))
    head = "<tr><th>vehicle</th>"
    if rv is not None:
        head += ("<th>route (in order)</th><th>E[cost]</th>"
                 "<th title='its length with the way home'>length (m)</th>"
                 "<th title='the longest route its battery allows, the way home included'>"
                 "battery limit (m)</th>")
    else:
        head += "<th>task</th>"
    if v.energy:
        head += ("<th>battery</th><th title='how many increments its consumption is learned "
                 "from'>learned from</th><th>per m / per s (%)</th>"
                 "<th title='P(it flies its task or route and home and lands with its "
                 "reserve)'>P(return with reserve)</th><th>predicted end ± sd</th>"
                 "<th>reserve</th>")
    rows = [head + "</tr>"]
    for sysid in sysids:
        r = None if rv is None else rv.routes.get(sysid)
        fig = v.energy.get(sysid)
        cells = f"<td>{_swatch(sysid)}</td>"
        if rv is not None:
            cells += (f"<td class='route'>{e(route_text(r.tasks, r.pinned)) if r else 'none'}"
                      f"</td><td class='cost'{_value(r.cost if r else None)}>"
                      f"{_cost(r.cost if r else None, unit)}</td>"
                      f"<td{_value(r.route_m if r else None)}>"
                      f"{_fmt(r.route_m if r else None, '.0f')}</td>"
                      f"<td{_value(r.limit_m if r else None)}>"
                      f"{_fmt(r.limit_m if r else None, '.0f')}</td>")
        else:
            cells += f"<td>{_fmt(None if fig is None else fig.task)}</td>"
        if v.energy:
            if fig is None:
                cells += "<td>-</td>" * 6
            else:
                per = ("-" if fig.per_m_pct is None or fig.per_s_pct is None
                       else f"{fig.per_m_pct:.4f} / {fig.per_s_pct:.3f}")
                cells += (f"<td class='battery'{_value(fig.remaining_pct)}>"
                          f"{_pct(fig.remaining_pct)}</td><td>{_fmt(fig.learned_from)}</td>"
                          f"<td>{per}</td>"
                          f"<td class='p-return'{_value(fig.p_return_with_reserve)}>"
                          f"{_p(fig.p_return_with_reserve)}</td>"
                          f"<td class='end'{_value(fig.end_pct)}"
                          f"{'' if fig.end_sd_pct is None else f' data-sd={fig.end_sd_pct!r}'}>"
                          f"{_end(fig)}</td><td>{_pct(fig.reserve_pct)}</td>")
        rows.append(f"<tr data-vehicle='{sysid}'>{cells}</tr>")
    title = ("routes and batteries" if rv is not None and v.energy
             else "routes" if rv is not None else "batteries")
    return f"<table class='routes' data-what='{title}'>{''.join(rows)}</table>"


def _pairs_table(dec: LoggedDecision, unit: str | None) -> str:
    """The free vehicles' pairs as applied: E[cost], its spread, P(opt) and P(over) (in an old
    log, the Γs share in their place)."""
    pairs = applied_pairs(dec)
    old = _old_log(dec)
    with_regret = dec.vehicle_regret is not None
    head = ("<th title='Γs: the share of sigma-point weight that gives it this task'>Γs share "
            "(not a probability)</th>" if old else
            "<th title='P(the best assignment for the true positions gives it this task)'>"
            "P(opt)</th><th title='P(its cost exceeds (1 + cost_margin) × E[cost])'>P(over)"
            "</th>")
    if with_regret:
        head += ("<th title='Its share of the expected regret: E[its cost − its cost in the "
                 "best assignment for the true positions]'>regret</th>")
    rows = []
    for p in pairs:
        figures = (f"<td>{_fmt(p.weight_share, '.2f')}</td>" if old else
                   f"<td class='p-opt'>{_fmt(p.p_pair_optimal, '.2f')}</td>"
                   f"<td class='p-over'>{_fmt(p.p_cost_over, '.2f')}</td>")
        if with_regret:
            figures += f"<td class='regret'>{_cost(p.regret, unit)}</td>"
        rows.append(f"<tr data-vehicle='{html.escape(p.vehicle_id)}'>"
                    f"<td>{_swatch(p.vehicle_id)}</td><td>{_fmt(p.task_id)}</td>"
                    f"<td>{_cost(p.expected_cost, unit)}</td><td>{_cost(p.cost_std, unit)}</td>"
                    f"{figures}</tr>")
    return ("<table class='pairs'><tr><th>vehicle</th><th>task</th><th>E[cost]</th>"
            f"<th>± std</th>{head}</tr>{''.join(rows)}</table>")


# --- events --------------------------------------------------------------------------------------


def _events_html(events: Sequence[EventView], data: ReportData) -> str:
    if not events:
        return "<p>None.</p>"
    rows = [("<div class='scroll'><table class='events'><tr><th>t</th><th>vehicle</th>"
             "<th>event</th><th>what happened</th></tr>")]
    for ev in events:
        rows.append(f"<tr><td class='t'>{html.escape(data.time.text(ev.t_s))}</td>"
                    f"<td>{_swatch(ev.sysid)}</td><td><code>{html.escape(ev.kind)}</code></td>"
                    f"<td>{html.escape(ev.text)}</td></tr>")
    rows.append("</table></div>")
    return "\n".join(rows)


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

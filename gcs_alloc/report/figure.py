"""The report's pictures: maps of decisions, the fleet timeline, cost and P(optimal pair), uploads.

matplotlib with the non-interactive Agg backend, writing PNG bytes; nothing here is needed by
the daemon's decision path. Every figure colours a vehicle by :func:`vehicle_colour` — one
colour per system id, the same in every figure of every report — and puts a unit on every axis.
Timelines run over the whole log on a :class:`~gcs_alloc.report.data.TimeScale` (s, min or h),
so one decision in a 5-second demo and ten thousand in a 6-hour run both read.

:func:`draw_scenarios` is the paper's Figures 3–4 (``gcs-alloc paper``): tasks, vehicles with
1σ/2σ ellipses, assignment lines.
"""

from __future__ import annotations

import io
import math
import re
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any, Final

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Ellipse, Patch

from gcs_alloc.alloc.allocators import IntArray
from gcs_alloc.alloc.problem import Problem
from gcs_alloc.report.data import TimeScale, UploadOutcome

__all__ = [
    "OUTCOME_STYLE",
    "MapState",
    "MapTask",
    "MapVehicle",
    "draw_decision_map",
    "draw_scenarios",
    "fig_png",
    "vehicle_colour",
]

#: Vehicle colours, by system id (1 is the first). Red and grey are kept out: they mean
#: "failed" and "stale". Fleets larger than this share colours, 10 system ids apart.
_PALETTE: Final = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2",
                   "#17becf", "#bcbd22", "#393b79", "#637939")
_TASK_COLOUR: Final = "black"
_HELD_COLOUR: Final = "#c0392b"
_STALE_COLOUR: Final = "0.55"
_QUIET_COLOUR: Final = "#fdf3c4"

#: Marker, face and edge of each upload outcome ("v": the vehicle's colour; red: it failed).
OUTCOME_STYLE: Final[Mapping[UploadOutcome, tuple[str, str, str]]] = {
    UploadOutcome.VERIFIED: ("o", "v", "black"),
    UploadOutcome.ACCEPTED: ("o", "white", "v"),
    UploadOutcome.FAILED: ("X", "v", _HELD_COLOUR),
    UploadOutcome.CLEARED: ("s", "white", "v"),
    UploadOutcome.CLEAR_FAILED: ("P", "v", _HELD_COLOUR),
}

#: Above this many points a series is drawn as a line without markers.
_MARKER_LIMIT: Final = 300


def vehicle_colour(vehicle: int | str) -> str:
    """The colour of a vehicle: by its system id (a name's trailing digits, e.g. "D3"),
    else a stable hash of the name.

    >>> vehicle_colour(1) == vehicle_colour("1") == vehicle_colour("D1")
    True
    """
    if isinstance(vehicle, int):
        n: int | None = vehicle
    else:
        m = re.search(r"(\d+)$", str(vehicle))
        n = int(m.group(1)) if m else None
    if n is None:
        return _PALETTE[zlib.crc32(str(vehicle).encode("utf-8")) % len(_PALETTE)]
    return _PALETTE[(n - 1) % len(_PALETTE)]


def fig_png(fig: Any, dpi: int = 100) -> bytes:
    """The figure as PNG bytes (and closed)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return buf.getvalue()


def _ellipse(mean: np.ndarray, cov: np.ndarray, nsigma: float, **kw: Any) -> Ellipse:
    w, v = np.linalg.eigh(cov[:2, :2])
    w = np.clip(w, 0.0, None)
    angle = float(np.degrees(np.arctan2(v[1, 1], v[0, 1])))
    return Ellipse(xy=(float(mean[0]), float(mean[1])), width=2 * nsigma * np.sqrt(w[1]),
                   height=2 * nsigma * np.sqrt(w[0]), angle=angle, **kw)


def _span(lo: float, hi: float, min_span: float) -> tuple[float, float]:
    """(lo, hi) widened about its middle to at least ``min_span``."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return 0.0, min_span
    if hi - lo >= min_span:
        return lo, hi
    mid = 0.5 * (lo + hi)
    return mid - 0.5 * min_span, mid + 0.5 * min_span


# --- the map of one decision ---------------------------------------------------------------------


class MapState(StrEnum):
    """How a vehicle stands at a decision."""

    FREE = "free"  # in the problem the solver was given
    PINNED = "pinned"  # kept on its task by the dwell time
    HELD = "held"  # held out of the allocation (a pilot, a changed mission, a refusal)
    STALE = "stale"  # its position records had stopped
    OUT = "not eligible"  # heard, but not in this decision (no mission read yet, ...)


@dataclass(frozen=True, slots=True, kw_only=True)
class MapVehicle:
    """A vehicle on a map: where (east, north in m), its covariance (2x2 m², None: unknown),
    its state, the task it is drawn to (None: no line) and a note (e.g. "held: manual_mode").

    With routes, ``route`` is its tasks in order (``task_id`` its first): drawn as one line
    from the vehicle through them, each task numbered by its place in the route; the first
    leg dotted when ``state`` is PINNED (its head kept by the dwell time)."""

    sysid: int | str
    mean_m: tuple[float, float]
    cov_m2: np.ndarray | None
    state: MapState
    task_id: str | None = None
    note: str = ""
    route: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True, kw_only=True)
class MapTask:
    id: str
    east_m: float
    north_m: float
    done: bool = False


def draw_decision_map(title: str, vehicles: Sequence[MapVehicle], tasks: Sequence[MapTask],
                      candidate: Mapping[int | str, str] | None = None,
                      left_out: Sequence[str] = (),
                      tracks: Mapping[int | str, np.ndarray] | None = None) -> bytes:
    """One decision's map: every vehicle known at that time in its colour and state, every
    task, the plan's lines (vehicle → task, or with routes vehicle → its tasks in order, in the
    vehicle's colour) and, when the hysteresis kept the solver's plan out, that plan dashed grey
    (``candidate``: sysid → task). ``left_out``: tasks a route decision left out (labelled so);
    ``tracks``: positions flown ((n, 2) east, north in m), drawn thin in the vehicle's colour."""
    fig, ax = plt.subplots(figsize=(7.2, 6.4))
    where = {t.id: (t.east_m, t.north_m) for t in tasks}
    xs: list[float] = [t.east_m for t in tasks]
    ys: list[float] = [t.north_m for t in tasks]
    for sysid, track in (tracks or {}).items():
        pts = np.asarray(track, dtype=float).reshape(-1, 2)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if pts.shape[0] > 1:
            ax.plot(pts[:, 0], pts[:, 1], color=vehicle_colour(sysid), lw=0.9, alpha=0.45,
                    zorder=1)
            xs += pts[:, 0].tolist()
            ys += pts[:, 1].tolist()
    for t in tasks:
        if t.id in left_out:
            ax.plot(t.east_m, t.north_m, "x", color="0.45", ms=11, mew=2.0)
            ax.annotate(f"{t.id} (left out)", (t.east_m, t.north_m), textcoords="offset points",
                        xytext=(7, -13), fontsize=9, color="0.35")
        elif t.done:
            ax.plot(t.east_m, t.north_m, "P", color="0.6", ms=10, mew=0)
            ax.annotate(f"{t.id} (done)", (t.east_m, t.north_m), textcoords="offset points",
                        xytext=(7, -13), fontsize=9, color="0.45")
        else:
            ax.plot(t.east_m, t.north_m, "x", color=_TASK_COLOUR, ms=11, mew=2.6)
            ax.annotate(t.id, (t.east_m, t.north_m), textcoords="offset points",
                        xytext=(7, -13), fontsize=9, color=_TASK_COLOUR, weight="bold")
    for sysid, tid in (candidate or {}).items():
        mine = next((m for m in vehicles if m.sysid == sysid), None)
        if mine is not None and tid in where:
            ax.plot([mine.mean_m[0], where[tid][0]], [mine.mean_m[1], where[tid][1]],
                    color="0.5", ls="--", lw=1.4, zorder=1)
    for m in sorted(vehicles, key=lambda m: (str(type(m.sysid)), m.sysid)):
        col = vehicle_colour(m.sysid)
        x, y = m.mean_m
        xs.append(x)
        ys.append(y)
        faded = m.state in (MapState.STALE, MapState.OUT)
        if m.cov_m2 is not None and np.all(np.isfinite(m.cov_m2)):
            for ns, alpha in ((1.0, 0.32), (2.0, 0.11)):
                if faded or m.state is MapState.HELD:
                    patch = _ellipse(np.array([x, y]), m.cov_m2, ns, facecolor="none",
                                     edgecolor=col, ls="--", lw=1.0, alpha=0.8)
                else:
                    patch = _ellipse(np.array([x, y]), m.cov_m2, ns, facecolor=col,
                                     edgecolor=col, alpha=alpha)
                ax.add_patch(patch)
                xs += [x - ns * math.sqrt(max(m.cov_m2[0, 0], 0)),
                       x + ns * math.sqrt(max(m.cov_m2[0, 0], 0))]
                ys += [y - ns * math.sqrt(max(m.cov_m2[1, 1], 0)),
                       y + ns * math.sqrt(max(m.cov_m2[1, 1], 0))]
        if m.route:
            stops = [where[t] for t in m.route if t in where]
            if stops:
                ls = ":" if m.state is MapState.PINNED else "-"
                ax.plot([x, stops[0][0]], [y, stops[0][1]], color=col, ls=ls, lw=2.2, zorder=2)
                ax.plot([p[0] for p in stops], [p[1] for p in stops], color=col, lw=2.2,
                        zorder=2)
            for k, stop_id in enumerate(tid for tid in m.route if tid in where):
                ax.annotate(str(k + 1), where[stop_id], textcoords="offset points", xytext=(-13, 5),
                            fontsize=8, color="white", weight="bold", zorder=6,
                            bbox={"boxstyle": "circle,pad=0.2", "fc": col, "ec": "none"})
        elif m.task_id is not None and m.task_id in where:
            tx, ty = where[m.task_id]
            ls = ":" if m.state is MapState.PINNED else "-"
            ax.plot([x, tx], [y, ty], color=col, ls=ls, lw=2.2, zorder=2)
        if m.state is MapState.HELD:
            ax.plot(x, y, "o", mfc="white", mec=_HELD_COLOUR, mew=2.2, ms=11, zorder=3)
            ax.plot(x, y, "o", color=col, ms=5, zorder=4)
        elif faded:
            ax.plot(x, y, "o", mfc="white", mec=col, mew=1.6, ms=8, zorder=3, alpha=0.8)
        else:
            ax.plot(x, y, "o", color=col, mec="black", mew=0.6, ms=8, zorder=3)
        label = f"{m.sysid}" + (f" ({m.note})" if m.note else "")
        ax.annotate(label, (x, y), textcoords="offset points", xytext=(7, 6), fontsize=9,
                    color=col if not faded else "0.35", weight="bold")
    # A square view (metres are metres both ways), at least 5 m across, with a margin.
    ex = _span(min(xs, default=0.0), max(xs, default=1.0), 5.0)
    ey = _span(min(ys, default=0.0), max(ys, default=1.0), 5.0)
    half = 0.58 * max(ex[1] - ex[0], ey[1] - ey[0])
    cx, cy = 0.5 * (ex[0] + ex[1]), 0.5 * (ey[0] + ey[1])
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half, cy + half)
    ax.set_aspect("equal", adjustable="box")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("east of the frame origin (m)")
    ax.set_ylabel("north of the frame origin (m)")
    ax.set_title(title, fontsize=11)
    states = {m.state for m in vehicles}
    routed = any(m.route for m in vehicles)
    handles: list[Any] = [
        Line2D([], [], ls="none", marker="x", color=_TASK_COLOUR, mew=2.4, ms=9,
               label="open task"),
        Line2D([], [], color="0.2", lw=2.2,
               label="route: vehicle → its tasks in order (1, 2, ...)" if routed
               else "plan: vehicle → task"),
        Patch(facecolor="0.5", alpha=0.35, label="1σ / 2σ position ellipse"),
    ]
    if any(t.done for t in tasks):
        handles.insert(1, Line2D([], [], ls="none", marker="P", color="0.6", ms=9,
                                 label="task done"))
    if left_out:
        handles.insert(1, Line2D([], [], ls="none", marker="x", color="0.45", mew=2.0, ms=9,
                                 label="task left out"))
    if tracks:
        handles.append(Line2D([], [], color="0.4", lw=0.9, alpha=0.6, label="positions flown"))
    if MapState.PINNED in states:
        handles.append(Line2D([], [], color="0.2", ls=":", lw=2.2,
                              label="first task kept (dwell time)" if routed
                              else "kept on its task (dwell time)"))
    if candidate:
        handles.append(Line2D([], [], color="0.5", ls="--", lw=1.4,
                              label="solver's plan, not applied (hysteresis)"))
    if MapState.HELD in states:
        handles.append(Line2D([], [], ls="none", marker="o", mfc="white", mec=_HELD_COLOUR,
                              mew=2.2, ms=10, label="held (out of the allocation)"))
    if states & {MapState.STALE, MapState.OUT}:
        handles.append(Line2D([], [], ls="none", marker="o", mfc="white", mec="0.4", mew=1.6,
                              ms=8, label="stale / not eligible: last position"))
    ax.legend(handles=handles, loc="best", fontsize=8, framealpha=0.85)
    fig.tight_layout()
    return fig_png(fig)


# --- timelines -----------------------------------------------------------------------------------


def _time_axis(ax: Any, scale: TimeScale) -> None:
    ax.set_xlim(*scale.limits())
    ax.set_xlabel(scale.label)


def draw_fleet_timeline(scale: TimeScale, sysids: Sequence[int],
                        tasks: Mapping[int, Sequence[tuple[float, float, str]]],
                        held: Mapping[int, Sequence[tuple[float, float, str]]],
                        stale: Mapping[int, Sequence[tuple[float, float]]],
                        uploads: Sequence[tuple[int, float, UploadOutcome]],
                        decisions: Sequence[tuple[float, bool]],
                        quiet: Sequence[tuple[float, float]] = ()) -> bytes:
    """One row per vehicle over the whole log: the task the plan gave it (a bar in its
    colour), when it was held (hatched red) or stale (grey), its uploads (markers by
    outcome); decisions that changed the plan as thin lines; ``quiet`` spans (no vehicle's
    position logged at all) as a pale band across all. Spans are (start, end[, text]) in s
    since the log's start."""
    rows = list(sysids)
    fig, ax = plt.subplots(figsize=(10.0, 1.6 + 0.5 * max(len(rows), 3)))
    y_of = {s: k for k, s in enumerate(reversed(rows))}
    f = scale.axis
    for t, changed in decisions:
        if changed:
            ax.axvline(f(t), color="0.75", lw=0.8, zorder=0)
    for a, b in quiet:
        ax.axvspan(f(a), f(b), facecolor=_QUIET_COLOUR, edgecolor="none", zorder=0)
    min_label = 0.035 * scale.span_s
    for s in rows:
        y, col = y_of[s], vehicle_colour(s)
        for a, b, tid in tasks.get(s, ()):
            ax.broken_barh([(f(a), f(b) - f(a))], (y - 0.22, 0.44), facecolors=col,
                           alpha=0.55, edgecolor=col, zorder=1)
            if b - a >= min_label:
                ax.text(f(0.5 * (a + b)), y, tid, ha="center", va="center", fontsize=8,
                        zorder=5)
        for a, b, _why in held.get(s, ()):
            ax.broken_barh([(f(a), max(f(b) - f(a), 1e-9))], (y - 0.38, 0.76),
                           facecolors="none", edgecolor=_HELD_COLOUR, hatch="////", lw=1.2,
                           zorder=2)
        for a, b in stale.get(s, ()):
            ax.broken_barh([(f(a), max(f(b) - f(a), 1e-9))], (y - 0.38, 0.76),
                           facecolors=_STALE_COLOUR, alpha=0.45, zorder=2)
    for sysid, t, outcome in uploads:
        if sysid not in y_of:
            continue
        marker, face, edge = OUTCOME_STYLE[outcome]
        col = vehicle_colour(sysid)
        ax.plot(f(t), y_of[sysid] + 0.3, marker, ms=7, zorder=6,
                mfc=col if face == "v" else face, mec=col if edge == "v" else edge, mew=1.2)
    ax.set_yticks(range(len(rows)), [f"vehicle {s}" for s in reversed(rows)])
    for tick, s in zip(ax.get_yticklabels(), reversed(rows), strict=True):
        tick.set_color(vehicle_colour(s))
        tick.set_fontweight("bold")
    ax.set_ylim(-0.6, max(len(rows), 1) - 0.4)
    _time_axis(ax, scale)
    ax.grid(True, axis="x", alpha=0.3)
    handles: list[Any] = [Patch(facecolor="0.4", alpha=0.55, label="planned task")]
    if any(held.values()):
        handles.append(Patch(facecolor="none", edgecolor=_HELD_COLOUR, hatch="////",
                             label="held"))
    if any(stale.values()):
        handles.append(Patch(facecolor=_STALE_COLOUR, alpha=0.45, label="stale (no position)"))
    if quiet:
        handles.append(Patch(facecolor=_QUIET_COLOUR, label="no position logged\nfor any vehicle"))
    handles += _outcome_handles({o for _, _, o in uploads})
    if any(c for _, c in decisions):
        handles.append(Line2D([], [], color="0.75", lw=0.8, label="plan changed"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
              frameon=False)
    fig.tight_layout()
    return fig_png(fig)


def _outcome_handles(outcomes: set[UploadOutcome]) -> list[Any]:
    out = []
    for o in UploadOutcome:
        if o not in outcomes:
            continue
        marker, face, edge = OUTCOME_STYLE[o]
        out.append(Line2D([], [], ls="none", marker=marker, ms=8, mew=1.2,
                          mfc="0.6" if face == "v" else face,
                          mec="0.3" if edge == "v" else edge, label=f"upload {o.value}"))
    return out


def draw_cost_probability(scale: TimeScale, cost_label: str,
                          cost: Sequence[tuple[float, float | None, bool, bool]],
                          pairs: Mapping[int, Sequence[tuple[float, float]]],
                          pair_label: str) -> bytes:
    """E[cost] of the free vehicles' plan at each decision ((t, cost, changed, kept_out):
    kept_out when the hysteresis kept the solver's different plan out) and, per vehicle, a
    figure of its planned pair in [0, 1] ((t, value)), over the whole log: P(optimal pair), or
    in an old log the Γs share; ``pair_label`` names it on its axis."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10.0, 6.4), sharex=True)
    f = scale.axis
    pts = [(f(t), c) for t, c, _, _ in cost if c is not None]
    mk = "o-" if len(pts) <= _MARKER_LIMIT else "-"
    if pts:
        ax1.plot(*zip(*pts, strict=True), mk, color="0.15", ms=4, lw=1.2,
                 label="E[cost] of the free vehicles' plan")
        changed = [(f(t), c) for t, c, ch, _ in cost if ch and c is not None]
        if changed:
            ax1.plot(*zip(*changed, strict=True), "s", mfc="none", mec=_HELD_COLOUR, ms=10,
                     label="plan changed")
        kept = [(f(t), c) for t, c, _, k in cost if k and c is not None]
        if kept:
            ax1.plot(*zip(*kept, strict=True), "x", color="0.4", ms=8,
                     label="solver's plan kept out (hysteresis)")
        top = max(c for _, c in pts)
        ax1.set_ylim(0.0, top * 1.15 if top > 0 else 1.0)
        ax1.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    else:
        ax1.set_ylim(0.0, 1.0)
        ax1.text(0.5, 0.5, "no decision solved a problem", transform=ax1.transAxes,
                 ha="center", va="center", color="0.4")
    ax1.set_ylabel(cost_label)
    ax1.grid(True, alpha=0.3)
    for sysid, series in sorted(pairs.items()):
        if series:
            ax2.plot([f(t) for t, _ in series], [c for _, c in series],
                     ".-" if len(series) <= _MARKER_LIMIT else "-", color=vehicle_colour(sysid),
                     label=f"vehicle {sysid}", alpha=0.9, ms=7)
    ax2.set_ylim(-0.05, 1.05)
    ax2.set_ylabel(pair_label)
    ax2.grid(True, alpha=0.3)
    if pairs:
        ax2.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    _time_axis(ax2, scale)
    fig.tight_layout()
    return fig_png(fig)


def draw_batteries(scale: TimeScale, charge: Mapping[int, tuple[np.ndarray, np.ndarray]],
                   decided: Mapping[int, Sequence[tuple[float, float | None, float | None,
                                                        float | None]]],
                   reserves: Sequence[float], sent_home: Sequence[tuple[int, float]] = ()
                   ) -> bytes:
    """Each vehicle's battery over the whole log, in its colour: its charge as its state records
    say (``charge``: sysid → (t, %)); at each decision ((t, charge used, predicted end %, its
    sd)) the charge the decision used (a dot) and the predicted charge at home after its task or
    route (a hollow diamond, with ± 1 sd bars when the log has one), drawn at the decision's
    time; the reserve (red dashed line); a vehicle sent home (▼)."""
    fig, ax = plt.subplots(figsize=(10.0, 4.2))
    f = scale.axis
    sysids = sorted(set(charge) | set(decided))
    for sysid in sysids:
        col = vehicle_colour(sysid)
        if sysid in charge:
            t, pct = charge[sysid]
            ax.step([f(x) for x in t.tolist()], pct.tolist(), where="post", color=col, lw=1.6,
                    alpha=0.9)
        used = [(f(t), r) for t, r, _, _ in decided.get(sysid, ()) if r is not None]
        if used:
            ax.plot(*zip(*used, strict=True), "o", color=col, mec="black", mew=0.5, ms=5,
                    zorder=4)
        ends = [(f(t), e, sd) for t, _, e, sd in decided.get(sysid, ()) if e is not None]
        if ends:
            ax.errorbar([x for x, _, _ in ends], [e for _, e, _ in ends],
                        yerr=[0.0 if sd is None else sd for _, _, sd in ends], fmt="D",
                        mfc="white", mec=col, ecolor=col, ms=6, mew=1.4, capsize=3, lw=1.0,
                        zorder=3)
    for r in sorted(set(reserves)):
        ax.axhline(r, color=_HELD_COLOUR, ls="--", lw=1.2, zorder=1)
    for sysid, sent_s in sent_home:
        ax.plot(f(sent_s), 2.0, "v", color=vehicle_colour(sysid), mec=_HELD_COLOUR, mew=1.4, ms=10,
                zorder=5)
    ax.set_ylim(0.0, 102.0)
    ax.set_ylabel("battery remaining (%)")
    _time_axis(ax, scale)
    ax.grid(True, alpha=0.3)
    handles: list[Any] = [Patch(color=vehicle_colour(s), label=f"vehicle {s}") for s in sysids]
    handles.append(Line2D([], [], color="0.3", lw=1.6, label="charge (its state records)"))
    handles.append(Line2D([], [], ls="none", marker="o", color="0.5", mec="black", mew=0.5,
                          ms=5, label="charge a decision used"))
    if any(e is not None for series in decided.values() for _, _, e, _ in series):
        handles.append(Line2D([], [], ls="none", marker="D", mfc="white", mec="0.3", ms=6,
                              mew=1.4, label="predicted at home after its\n"
                                             "task or route (± 1 sd),\nat the decision"))
    if reserves:
        handles.append(Line2D([], [], color=_HELD_COLOUR, ls="--", lw=1.2, label="reserve"))
    if sent_home:
        handles.append(Line2D([], [], ls="none", marker="v", color="0.5", mec=_HELD_COLOUR,
                              ms=9, label="sent home"))
    ax.legend(handles=handles, fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0),
              frameon=False)
    fig.tight_layout()
    return fig_png(fig)


def draw_uploads(scale: TimeScale, uploads: Sequence[tuple[int, float, float, UploadOutcome]]
                 ) -> bytes:
    """Each upload ((sysid, t_end, duration_s, outcome)) at the time it ended and how long it
    took, in its vehicle's colour, marked by outcome; a log scale when durations spread."""
    fig, ax = plt.subplots(figsize=(10.0, 3.8))
    f = scale.axis
    for sysid, t, d, outcome in uploads:
        marker, face, edge = OUTCOME_STYLE[outcome]
        col = vehicle_colour(sysid)
        ax.plot(f(t), d, marker, ms=9, mew=1.4, mfc=col if face == "v" else face,
                mec=col if edge == "v" else edge, alpha=0.9)
    durations = [d for _, _, d, _ in uploads if d > 0]
    if durations and max(durations) / min(durations) > 30:
        ax.set_yscale("log")
        ax.set_ylim(min(durations) / 2, max(durations) * 2)
    else:
        ax.set_ylim(0.0, max(durations, default=1.0) * 1.25)
    ax.set_ylabel("upload duration (s)")
    _time_axis(ax, scale)
    ax.grid(True, alpha=0.3)
    sysids = sorted({s for s, _, _, _ in uploads})
    handles = _outcome_handles({o for _, _, _, o in uploads})
    handles += [Patch(color=vehicle_colour(s), label=f"vehicle {s}") for s in sysids]
    ax.legend(handles=handles, fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0),
              frameon=False)
    fig.tight_layout()
    return fig_png(fig)


# --- the paper's figures -------------------------------------------------------------------------

#: Line styles for the assignments drawn, in order.
_STYLES = [("0.45", "--", 1.4), ("tab:red", "-", 2.0), ("tab:green", ":", 2.4), ("tab:purple", "-.", 1.6)]


def draw_scenarios(panels: Sequence[tuple[str, Problem, Mapping[str, IntArray]]], path: Path) -> Path:
    """One panel per (title, problem, {label: assignment}); returns the PNG's path."""
    fig, axes = plt.subplots(1, len(panels), figsize=(6.2 * len(panels), 6.0), squeeze=False)
    for ax, (title, prob, assignments) in zip(axes[0], panels):
        for i, vid in enumerate(prob.vehicle_ids):
            mean, cov = prob.vehicle_mean_m[i], prob.vehicle_cov_m2[i]
            col = vehicle_colour(vid)
            for ns, alpha in ((1.0, 0.35), (2.0, 0.12)):
                ax.add_patch(_ellipse(mean, cov, ns, facecolor=col, edgecolor=col, alpha=alpha))
            ax.plot(*mean[:2], "o", color=col, ms=5)
            ax.annotate(vid, mean[:2], textcoords="offset points", xytext=(6, 6), fontsize=9)
        for j, tid in enumerate(prob.task_ids):
            ax.plot(*prob.task_mean_m[j, :2], "x", color="tab:blue", ms=10, mew=2.5)
            ax.annotate(tid, prob.task_mean_m[j, :2], textcoords="offset points",
                        xytext=(6, -12), fontsize=9, color="tab:blue")
        for (label, a), (line_col, ls, lw) in zip(assignments.items(), _STYLES):
            first = True
            for i, j in enumerate(a.tolist()):
                if j < 0:
                    continue
                p, q = prob.vehicle_mean_m[i, :2], prob.task_mean_m[j, :2]
                ax.plot([p[0], q[0]], [p[1], q[1]], color=line_col, ls=ls, lw=lw,
                        label=label if first else None)
                first = False
        ax.set_title(title)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.legend(loc="best", fontsize=8)
    fig.suptitle("Tasks (x), vehicles with 1σ and 2σ ellipses, and assignments", fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

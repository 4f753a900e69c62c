"""``gcs-alloc report`` tells what the log says: upload results, their decisions, held and stale
vehicles, one colour per vehicle, units, a timeline for 5 s and for 6 h, readable texts.

The logs: the real demo run kept in tests/data (refusals made good, clears), a log of the real
fleet supervisor driven by hand (``report_scenario``: a pilot's hold, a stale vehicle, a
read-back that failed), and synthetic logs of the real engine (long, short, travel time).
"""

from __future__ import annotations

import base64
import dataclasses
import io
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib.image
import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from report_scenario import section, text, write_operator_log
from supervisor_shell import upload_refused, upload_succeeded, upload_timed_out

from gcs_alloc.mcaplog.daemon_records import upload_message
from gcs_alloc.mcaplog.reader import read_stream
from gcs_alloc.mission.client import ClearSucceeded
from gcs_alloc.mission.items import MissionItem
from gcs_alloc.replay.testing import write_synthetic_log
from gcs_alloc.report import figure
from gcs_alloc.report.data import (
    ReportData,
    TimeScale,
    UploadOutcome,
    classify_upload,
    collect,
)
from gcs_alloc.report.figure import vehicle_colour
from gcs_alloc.report.html import render_html
from gcs_alloc.supervisor import actions as act

# The schema-1 demo log (kept whole): its uploads include refusals made good, which the current
# demo run (tests/data/golden-demo.mcap) no longer has, and its decisions carry Γs, not P(opt).
GOLDEN = Path(__file__).resolve().parents[1] / "data" / "legacy" / "golden-demo-v1.mcap"
ITEMS = [MissionItem(seq=k, frame=mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                     command=mavlink2.MAV_CMD_NAV_WAYPOINT, x=473977420, y=85455940, z=10.0)
         for k in range(3)]


@dataclass(frozen=True)
class Rendered:
    data: ReportData
    page: str
    pngs: dict[str, bytes]


def rendered(path: Path) -> Rendered:
    pngs: dict[str, bytes] = {}
    data = collect(path)
    return Rendered(data, render_html(data, png_sink=pngs), pngs)


@pytest.fixture(scope="module")
def operator() -> Rendered:
    """The hand-driven supervisor's log (``report_scenario``), rendered once."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "operator.mcap"
        write_operator_log(path)
        return rendered(path)


@pytest.fixture(scope="module")
def golden() -> Rendered:
    return rendered(GOLDEN)


def upload_rows(page: str) -> list[str]:
    return [text(r) for r in re.findall(r"<tr id='upload-\d+'.*?</tr>", page, re.DOTALL)]


# --- upload results ------------------------------------------------------------------------------


def record(result: object, *, task: str | None = "T1", verified: bool, detail: str = "") -> dict:
    """An upload record exactly as the daemon writes it (its own builder)."""
    return upload_message(sysid=2, task_id=task, items=ITEMS if task else [], result=result,
                          attempt=1, duration_s=0.2, verified=verified, detail=detail,
                          now_s=10.0)


@pytest.mark.parametrize(("rec", "outcome", "why"), [
    (record(upload_succeeded(ITEMS), verified=True), UploadOutcome.VERIFIED, None),
    (record(upload_refused(mavlink2.MAV_MISSION_NO_SPACE), verified=False,
            detail="not verified"), UploadOutcome.FAILED,
     "refused by the vehicle: MAV_MISSION_NO_SPACE"),
    (record(upload_refused(mavlink2.MAV_MISSION_DENIED), verified=False),
     UploadOutcome.FAILED, "refused by the vehicle: MAV_MISSION_DENIED"),
    (record(upload_timed_out(), verified=False, detail="not verified"), UploadOutcome.FAILED,
     "no answer (timeout)"),
    (record(upload_succeeded(ITEMS), verified=False, detail="read-back failed"),
     UploadOutcome.ACCEPTED, "reading it back failed"),
    (record(upload_succeeded(ITEMS), verified=False,
            detail="1 differences: seq 1 z: sent 10, got 30"), UploadOutcome.ACCEPTED,
     "read back: 1 differences: seq 1 z: sent 10, got 30"),
    (record(act.JobError("link closed"), verified=False, detail="link closed"),
     UploadOutcome.FAILED, "link closed"),
    (record(ClearSucceeded(attempts=1, retries=0, duration_s=0.1), task=None, verified=True),
     UploadOutcome.CLEARED, None),
    (record(upload_timed_out(), task=None, verified=False), UploadOutcome.CLEAR_FAILED,
     "no answer (timeout)"),
    # Older records, without "transfer" (tests/data/golden-demo.mcap) ...
    ({"task_id": "T1", "result": "UploadSucceeded", "verified": True},
     UploadOutcome.VERIFIED, None),
    ({"task_id": "T1", "result": "NO_SPACE", "mav_mission_result": 4, "verified": False,
      "detail": "not verified"}, UploadOutcome.FAILED,
     "refused by the vehicle: MAV_MISSION_NO_SPACE"),
    # ... and the synthetic logs' hand-written ones.
    ({"items": [{"seq": 1, "task": "T2"}], "result": "accepted", "verified": True},
     UploadOutcome.VERIFIED, None),
])
def test_an_upload_is_classified_from_what_its_record_holds(rec, outcome, why):
    assert classify_upload(rec) == (outcome, why)


def test_the_demo_log_shows_its_verified_uploads_as_verified_and_its_refusals_as_made_good(
        golden: Rendered):
    logged = [m.data for m in read_stream(GOLDEN, topics=["/mission/upload"])[0]]
    page = golden.page
    rows = upload_rows(page)
    assert len(rows) == len(logged) == 10
    for rec, row in zip(logged, rows, strict=True):
        if rec["verified"]:
            assert ("cleared" if rec["task_id"] is None else "verified") in row, row
            assert "failed" not in row, row
        else:
            assert "failed refused by the vehicle: MAV_MISSION_NO_SPACE" in row, row
            assert "tried again: verified" in row, row
    assert "10: 4 verified, 2 failed, 4 cleared (2 failed attempts made good later)" in text(page)


def test_each_upload_links_to_the_decision_that_gave_the_vehicle_its_task(golden: Rendered):
    data = golden.data
    # The record names no decision: the last decision before it that gave the vehicle that
    # task (1: the first plan), or that left it without one (a clear after its task was done).
    assert [u.decision_id for u in data.uploads] == [1, 1, 1, 1, 1, 1, 3, 3, 4, 4]
    assert all(u.decision_inferred for u in data.uploads)
    page = golden.page
    assert "<a href='#decision-1'" in page and "name no decision" in page
    assert "Uploads it led to: vehicle 2 → T1: failed" in text(section(page, 1))
    assert "vehicle 3 clear: cleared" in text(section(page, 3))


def test_a_decision_id_the_record_carries_is_taken_as_it_is(tmp_path: Path):
    path = tmp_path / "synthetic.mcap"
    write_synthetic_log(path, steps=3)  # its upload records carry decision_id
    data = collect(path)
    assert data.uploads and not any(u.decision_inferred for u in data.uploads)
    assert not data.decision_ids_inferred


# --- held and stale vehicles, holds, events ------------------------------------------------------


def test_a_held_vehicle_stays_on_the_map_as_held(operator: Rendered):
    data = operator.data
    [hold] = data.vehicles[1].holds
    assert (hold.start_s, hold.end_s, hold.reasons) == (7.5, 12.5, ("manual_mode",))
    held = section(operator.page, 3)  # "vehicle(s) left: [1]"
    assert "vehicle(s) left: [1]" in held
    assert "Changes: vehicle 1: T1 → none (held: manual_mode)." in text(held)
    assert "Out of the allocation: vehicle 1 held (manual_mode)." in text(held)
    assert "data-figure=\"decision-3\"" in held


def test_a_vehicle_whose_positions_stop_is_stale_and_drawn_at_its_last_one(operator: Rendered):
    data = operator.data
    [(start, end)] = data.vehicles[4].stale
    assert start == pytest.approx(18.0) and end == pytest.approx(data.time.span_s)
    assert not data.vehicles[2].stale
    page = operator.page
    assert "vehicle 4: T4 → none (stale: its position records had stopped)" in \
        text(section(page, 6))
    assert "vehicle 4 stale" in text(section(page, 7))


def test_uploads_that_failed_or_were_not_verified_say_why_and_what_came_next(operator: Rendered):
    rows = upload_rows(operator.page)
    v2 = [r for r in rows if r.split()[1] == "2"]
    v3 = [r for r in rows if r.split()[1] == "3"]
    assert "failed refused by the vehicle: MAV_MISSION_NO_SPACE — tried again: verified" in v2[0]
    assert "verified" in v2[1] and "failed" not in v2[1]
    assert "accepted, not verified reading it back failed — tried again: verified" in v3[0]


def test_events_read_as_sentences_that_name_their_vehicle(operator: Rendered,
                                                           golden: Rendered):
    page = operator.page
    events = text(page[page.index("id='events'"):])
    assert "vehicle 1 appeared (component 1)" in events and "1/1:" not in events
    assert "vehicle 1: manual_mode: STABILIZED armed" in events
    assert "vehicle 4 reached task T4" in text(golden.page)


def test_task_done_by_position_names_the_vehicle_the_plan_had_on_it(golden: Rendered):
    data = golden.data
    # The daemon writes "task T3 reached (within acceptance radius)" without the vehicle; the
    # golden log's are the other kind (MISSION_ITEM_REACHED). At 3.9 s the last decision no
    # longer plans T3 (done at 3.83 s): the vehicle is the last one the plan had on it.
    from gcs_alloc.report.data import _event_view

    ev = _event_view(3.9, {"kind": "task_done", "message": "task T3 reached (within "
                           "acceptance radius)", "monotonic_s": 0.0}, data.decisions)
    assert (ev.sysid, ev.text) == (3, "vehicle 3 reached task T3 (within acceptance radius)")


# --- colours, units, time ----------------------------------------------------------------------


def test_one_colour_per_vehicle_id_in_every_figure(operator: Rendered):
    colours = [vehicle_colour(s) for s in range(1, 11)]
    assert len(set(colours)) == 10 and vehicle_colour(2) == vehicle_colour("2")
    assert vehicle_colour(12) == vehicle_colour(2)  # a wrap, by id, not by list position
    pngs = operator.pngs
    orange = np.array(matplotlib.colors.to_rgb(vehicle_colour(2)))

    def has(png: bytes, rgb: np.ndarray) -> bool:
        img = matplotlib.image.imread(io.BytesIO(png))[..., :3]
        return bool((np.abs(img - rgb).max(axis=-1) < 0.02).sum() > 20)

    # Vehicle 2 is in every map and line, whichever vehicles came before it there (not checked
    # on the P(optimal pair) plot: its line lies under vehicle 4's, of the same value).
    for name in ("fleet-timeline.png", "uploads.png",
                 "decision-00001.png", "decision-00003.png", "decision-00006.png"):
        assert has(pngs[name], orange), name


@pytest.mark.parametrize(("span_s", "unit", "t_s", "shown"), [
    (0.0, "s", 0.04, "0.0 s"), (5.0, "s", 3.25, "3.2 s"), (170.0, "s", 100.0, "100.0 s"),
    (1800.0, "min", 754.4, "12:34"), (6 * 3600.0, "h", 5400.0, "1:30:00"),
])
def test_times_are_shown_in_s_min_or_h_by_the_logs_length(span_s, unit, t_s, shown):
    scale = TimeScale.for_span(span_s)
    assert (scale.unit, scale.text(t_s)) == (unit, shown)
    lo, hi = scale.limits()
    assert hi - lo >= scale.axis(1.0)  # never a degenerate axis


def test_a_six_hour_log_reads_in_hours(tmp_path: Path):
    path = tmp_path / "long.mcap"
    write_synthetic_log(path, steps=5, period_s=5400.0)
    data = collect(path)
    assert data.time.unit == "h"
    page = text(render_html(data))
    assert "time since the log's start (h), as h:mm:ss" in page
    assert "Decision 2 at t = 1:31:40" in page  # 100 s + 5400 s after the log's start


def test_one_decision_is_drawn_against_the_whole_log_with_its_unit(tmp_path: Path):
    path = tmp_path / "short.mcap"
    write_synthetic_log(path, steps=1, cost="travel_time")
    pngs: dict[str, bytes] = {}
    page = render_html(collect(path), png_sink=pngs)
    assert "cost-p-optimal.png" in pngs and "E[cost] " in page
    assert re.search(r"E\[cost\] \d+\.\d\d s", text(section(page, 1)))  # seconds, said so
    img = matplotlib.image.imread(io.BytesIO(pngs["cost-p-optimal.png"]))
    assert img.shape[0] > 300 and img.shape[1] > 600


@pytest.mark.parametrize(("cost", "label"), [
    ("distance", "E[cost]: expected distance (m)"),
    ("travel_time", "E[cost]: expected travel time (s)")])
def test_the_cost_axis_says_its_unit(tmp_path: Path, cost: str, label: str):
    path = tmp_path / f"{cost}.mcap"
    write_synthetic_log(path, steps=2, cost=cost)
    page = render_html(collect(path))
    # The figure's y label, also its alt text.
    assert f'alt="{label} and each vehicle' in page.replace("&#x27;", "'")


# --- P(optimal pair), not the sigma-point share -------------------------------------------------


def _drawn_pairs(data: ReportData, monkeypatch: pytest.MonkeyPatch
                 ) -> tuple[str, dict[int, list[tuple[float, float]]], str]:
    """(the page, each vehicle's series on the pair figure, that figure's axis label)."""
    drawn: dict[str, Any] = {}
    real = figure.draw_cost_probability

    def spy(*args: Any) -> bytes:
        pairs, pair_label = args[3], args[4]
        drawn.update(pairs={k: list(v) for k, v in pairs.items()}, label=pair_label)
        return real(*args)

    monkeypatch.setattr(figure, "draw_cost_probability", spy)
    page = render_html(data)
    return page, drawn["pairs"], drawn["label"]


def _at_applied_pairs(data: ReportData, matrix: str) -> dict[int, list[tuple[float, float]]]:
    """Each vehicle's entry of a core matrix at its pair as applied, decision by decision."""
    out: dict[int, list[tuple[float, float]]] = {}
    for v in data.decisions:
        core = None if v.dec is None else v.dec.decision
        if core is None:
            continue
        tj = {tid: j for j, tid in enumerate(core.task_ids)}
        m = core.confidence.pair_optimal if matrix == "p" else np.clip(core.gamma_s, 0.0, 1.0)
        for i, vid in enumerate(core.vehicle_ids):
            tid = v.dec.plan.get(vid)
            if tid in tj:
                out.setdefault(int(vid), []).append((v.t_s, float(m[i, tj[tid]])))
    return out


def test_the_pair_figure_and_verdicts_give_p_optimal_not_the_sigma_point_share(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    path = tmp_path / "paper.mcap"
    # The paper policy logs Γs too; uncertain enough vehicles for the two figures to differ.
    write_synthetic_log(path, steps=4, policy="paper", sigma_range_m=(5.0, 20.0), spread_m=60.0)
    data = collect(path)
    page, pairs, label = _drawn_pairs(data, monkeypatch)
    assert label == "P(optimal pair) (0–1)"
    assert pairs == _at_applied_pairs(data, "p")
    shares = _at_applied_pairs(data, "share")
    assert any(abs(p - g) > 0.05 for k in pairs for (_, p), (_, g)
               in zip(pairs[k], shares[k], strict=True))  # the two figures tell apart here
    assert "each vehicle's P(optimal pair) over time" in page.replace("&#x27;", "'")
    assert "in 83% of the possible true positions" in text(page)
    said = 0
    for v in data.decisions:
        d = v.dec
        if d is not None and d.p_pair_optimal_min is not None:
            verdict = text(section(page, v.decision_id))
            assert f"Lowest P(optimal pair) of a planned pair: {d.p_pair_optimal_min:.2f}" \
                in verdict
            # Beside P(optimal plan): the expected regret, with its unit and standard error.
            assert d.expected_regret is not None and d.expected_regret_se is not None
            assert d.regret_unit == "m"
            assert (f"expected regret (over the best assignment for the true positions): "
                    f"{d.expected_regret:.2f} m ± {d.expected_regret_se:.2f} m") in verdict
            said += 1
    assert said
    assert "Γs" not in page and "confidence" not in text(page).lower()
    # A decision record without the operator's table text: the page's own table of the pairs.
    bare = dataclasses.replace(data, decisions=tuple(
        dataclasses.replace(v, dec=None if v.dec is None else dataclasses.replace(v.dec,
                                                                                  table=None))
        for v in data.decisions))
    page = render_html(bare)
    first = next(v for v in data.decisions if v.dec is not None and v.dec.decision is not None)
    rows = dict(re.findall(r"<tr data-vehicle='(\d+)'>.*?<td class='p-opt'>([^<]*)</td>",
                           section(page, first.decision_id)))
    assert rows and rows == {str(k): f"{series[0][1]:.2f}" for k, series in pairs.items()
                             if series[0][0] == first.t_s}
    assert "<th title='P(the best assignment for the true positions gives it this task)'>" \
        "P(opt)</th>" in page
    assert first.dec is not None and first.dec.vehicle_regret is not None
    shares = dict(re.findall(r"<tr data-vehicle='(\d+)'>.*?<td class='regret'>([^<]*)</td>",
                             section(page, first.decision_id)))
    assert shares == {vid: f"{x:.2f} m" for vid, x in first.dec.vehicle_regret.items()}


def test_an_old_log_shows_its_sigma_point_share_as_no_probability(
        golden: Rendered, monkeypatch: pytest.MonkeyPatch):
    page, pairs, label = _drawn_pairs(golden.data, monkeypatch)
    assert label == "Γs share (old log; not a probability)"
    assert pairs == _at_applied_pairs(golden.data, "share")
    assert "each vehicle's Γs share (old log; not a probability) over time" in \
        page.replace("&#x27;", "'")
    first = text(section(page, 1))
    assert re.search(r"Lowest Γs share of a planned pair \(old log; not a probability\): "
                     r"[01]\.\d\d\.", first), first
    assert "P(optimal pair) of a planned pair" not in page
    assert "is Γs, the share of sigma-point weight" in first  # under its operator table


def test_decision_texts_agree_with_the_record(golden: Rendered):
    page = golden.page
    first = text(section(page, 1))
    assert "New plan for the free vehicles: E[cost] 15.93 m" in first
    assert "Changes: vehicle 1: none → T2; vehicle 2: none → T1;" in first
    second = text(section(page, 2))  # every vehicle pinned: nothing was solved
    assert "Nothing to solve: every eligible vehicle" in second and "Changes" not in second


def test_the_page_embeds_only_png_it_made(operator: Rendered):
    page = operator.page
    srcs = re.findall(r'src="([^"]+)"', page)
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)
    for s in srcs:
        assert base64.b64decode(s.split(",", 1)[1]).startswith(b"\x89PNG")


def test_a_gap_in_every_vehicles_positions_is_the_daemons_not_a_stale_vehicle(tmp_path: Path):
    from gcs_alloc.mcaplog import topics
    from gcs_alloc.mcaplog.writer import McapLogWriter
    from gcs_alloc.replay.testing import FRAME

    path = tmp_path / "quiet.mcap"
    w = McapLogWriter(path, software_version="test")
    w.start(now_s=0.0)
    w.register_all(topics.STATIC_TOPICS)
    wall0 = 1_765_000_000 * 10**9
    lat, lon, alt = FRAME.to_geodetic((0.0, 0.0, 10.0))
    for sysid in (1, 2):
        w.register(topics.vehicle_location_topic(sysid, 1))
    # Both vehicles every 0.5 s, none from 3 s to 6 s (the daemon was busy); vehicle 2 alone
    # stops at 8 s while vehicle 1 goes on to 12 s.
    for k in range(25):
        t = 0.5 * k
        for sysid in (1, 2):
            if 3.0 < t < 6.0 or (sysid == 2 and t > 8.0):
                continue
            ns = wall0 + int(t * 1e9)
            w.write(topics.vehicle_location_topic(sysid, 1), topics.location_fix_message(
                timestamp_ns=ns, frame_id=f"vehicle_{sysid}", lat_deg=lat, lon_deg=lon,
                alt_m=alt, cov_enu_m2=[[4.0, 0, 0], [0, 4.0, 0], [0, 0, 9.0]]),
                log_time_ns=ns, publish_time_ns=ns, now_s=t)
    w.finish(12.0)
    data = collect(path)
    assert data.quiet == ((3.5, 6.0),)
    assert data.vehicles[1].stale == ()
    assert data.vehicles[2].stale == ((8.5, 12.0),)

"""``gcs-alloc report`` of a log with routes and batteries tells what the log says: each route
decision's routes per vehicle in order (the head kept by the dwell, the cost, the tasks left out
and why), each decision's battery figures (charge, P(return with reserve), predicted end ± sd),
the tasks done and by whom, each vehicle's charge over time, and a route drawn as a route.

The log: the real fleet supervisor flying routes with batteries, driven by hand
(``report_routes_scenario``). Every expected value is read from the log's own records here
(``read_stream``), never from the report's reading of them.
"""

from __future__ import annotations

import io
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib.colors
import matplotlib.image
import numpy as np
import pytest
from report_routes_scenario import write_routes_log
from report_scenario import section, text, write_log

from gcs_alloc.mcaplog.reader import read_stream
from gcs_alloc.report import figure
from gcs_alloc.report.data import ReportData, collect
from gcs_alloc.report.figure import MapState, MapTask, MapVehicle, vehicle_colour
from gcs_alloc.report.html import render_html


@dataclass(frozen=True)
class Routed:
    data: ReportData
    page: str
    pngs: dict[str, bytes]
    routes: list[dict[str, Any]]  # the /alloc/routes records
    events: list[dict[str, Any]]  # the /daemon/events records
    states: list[dict[str, Any]]  # the /vehicle/<sysid>/<compid>/state records


@pytest.fixture(scope="module")
def routed() -> Routed:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "routes.mcap"
        write_routes_log(path)
        messages, _ = read_stream(path)
        pngs: dict[str, bytes] = {}
        data = collect(path)
        page = render_html(data, png_sink=pngs)
    by = {t: [dict(m.data) for m in messages if m.topic == t]
          for t in ("/alloc/routes", "/daemon/events")}
    states = [dict(m.data) for m in messages if re.fullmatch(r"/vehicle/\d+/\d+/state", m.topic)]
    return Routed(data, page, pngs, by["/alloc/routes"], by["/daemon/events"], states)


def row(fragment: str, table: str, sysid: int) -> str:
    """The ``<tr>`` of ``sysid`` in the table of class ``table`` in ``fragment``."""
    m = re.search(rf"<table class='{table}'.*?</table>", fragment, re.DOTALL)
    assert m, f"no table {table}"
    r = re.search(rf"<tr data-vehicle='{sysid}'>(.*?)</tr>", m.group(0), re.DOTALL)
    assert r, f"no row of vehicle {sysid} in {table}"
    return r.group(1)


def cell(tr: str, cls: str) -> tuple[str, str | None]:
    """(text, data-value) of the cell of class ``cls`` in a row."""
    m = re.search(rf"<td class='{cls}'(?: data-value='([^']*)')?[^>]*>(.*?)</td>", tr, re.DOTALL)
    assert m, f"no cell {cls}"
    return text(m.group(2)), m.group(1)


def test_the_scenario_has_what_the_tests_need(routed: Routed) -> None:
    """Routes that change order, heads kept by the dwell, tasks left out, falling batteries
    with a P(return) below certainty, tasks done by both kinds of event: else the tests below
    would pass on nothing."""
    recs = routed.routes
    assert len(recs) >= 4 and any(r["pinned"] for r in recs) and all(r["left_out"] for r in recs)
    assert any(len(r["left_out"]) > 1 for r in recs)
    assert any(len(route) >= 3 for r in recs for route in r["routes"].values())
    energy = [e for e in routed.events if e["kind"] == "energy"]
    assert len(energy) == len(recs)
    ps = [f["p_return_with_reserve"] for e in energy for f in e["details"]["vehicles"].values()]
    assert min(ps) < 0.999
    kinds = {e["kind"] for e in routed.events}
    assert {"task_done", "task_item_reached", "route_left_out"} <= kinds


def test_each_decision_shows_each_vehicles_route_in_order_with_its_cost(routed: Routed) -> None:
    for rec in routed.routes:
        did = rec["decision_id"]
        view = routed.data.decision(did)
        assert view is not None and view.routes is not None
        got = view.routes.routes
        assert sorted(got) == sorted(int(k) for k in rec["routes"])
        html = section(routed.page, did)
        for key, tasks in rec["routes"].items():
            r = got[int(key)]
            head = rec["pinned"].get(key)
            assert r.tasks == tuple(tasks) and r.cost == rec["costs"][key]
            assert r.pinned == (head if head is not None and tasks[0] == head else None)
            assert r.route_m == rec["route_m"][key] and r.limit_m == rec["limits"][key]
            tr = row(html, "routes", int(key))
            shown, _ = cell(tr, "route")
            want = " → ".join(tasks)
            if r.pinned is not None:
                want = want.replace(tasks[0], f"{tasks[0]} (kept)", 1)
            assert shown == want, (did, key)
            cost_text, cost_value = cell(tr, "cost")
            assert cost_value == repr(rec["costs"][key])
            assert cost_text == f"{rec['costs'][key]:.2f} m"
        if any(rec["pinned"].get(k) == t[0] for k, t in rec["routes"].items()):
            pins = [f"vehicle {k} → {t}" for k, t in rec["pinned"].items()]
            assert all(p in text(html) for p in pins), did


def test_route_decisions_say_what_they_did_not_that_there_was_nothing_to_solve(
        routed: Routed) -> None:
    page = routed.page
    first = routed.routes[0]
    assert "New routes (solver exact)" in text(section(page, first["decision_id"]))
    for rec in routed.routes:
        said = text(section(page, rec["decision_id"]))
        assert "Nothing to solve" not in said
        total = sum(rec["costs"].values())
        assert f"E[cost] of the whole routes: {total:.2f} m." in said
    # A task the routes being flown lacked (W4, added by the reload) was inserted into them.
    [grown] = [r for r in routed.routes
               if r["incumbent"] and "W4" in {t for v in r["routes"].values() for t in v}
               and "W4" not in {t for v in r["incumbent"].values() for t in v}]
    assert "Inserted into them: W4." in text(section(page, grown["decision_id"]))
    # A vehicle whose route lost a task says so, the previous route less the tasks done since.
    shrunk = [(a, b) for a, b in zip(routed.routes, routed.routes[1:], strict=False)
              if a["routes"].get("2") and b["routes"].get("2")
              and len(b["routes"]["2"]) < len([t for t in a["routes"]["2"]])
              and set(a["left_out"]) < set(b["left_out"])]
    assert shrunk
    before, after = shrunk[0]
    said = text(section(page, after["decision_id"]))
    assert (f"vehicle 2: {' → '.join(before['routes']['2'])}, now "
            f"{' → '.join(after['routes']['2'])}") in said


def test_tasks_left_out_are_said_with_why_as_the_record_says(routed: Routed) -> None:
    for rec in routed.routes:
        said = text(section(routed.page, rec["decision_id"]))
        everyone = {str(v["sysid"]) for v in rec["vehicles"]}
        for tid in rec["left_out"]:
            barred = {k for k, ts in rec["forbidden"].items() if tid in ts}
            # In this log a task is left out by batteries only: every vehicle's rules it out
            # on its own, or it fits in no vehicle's route limit (the visits' time included).
            why = "every vehicle's battery rules it out" if barred == everyone \
                else "it fits no vehicle's battery limit"
            assert barred == everyone or rec["limits"]
            assert f"{tid}: no vehicle can fly it and come home with its reserve ({why})" in said
        view = routed.data.decision(rec["decision_id"])
        assert view is not None and view.routes is not None
        assert tuple(x.task_id for x in view.routes.left_out) == tuple(rec["left_out"])


def test_battery_figures_equal_the_logged_energy_events(routed: Routed) -> None:
    for ev in (e for e in routed.events if e["kind"] == "energy"):
        did = ev["details"]["decision_id"]
        view = routed.data.decision(did)
        assert view is not None
        html = section(routed.page, did)
        for key, fig in ev["details"]["vehicles"].items():
            got = view.energy[int(key)]
            assert (got.remaining_pct, got.p_return_with_reserve, got.end_pct, got.end_sd_pct,
                    got.reserve_pct, got.route) == (
                fig["remaining_pct"], fig["p_return_with_reserve"], fig["end_pct"],
                fig["end_sd_pct"], fig["reserve_pct"], tuple(fig["route"]))
            tr = row(html, "routes", int(key))
            battery, value = cell(tr, "battery")
            assert value == repr(fig["remaining_pct"])
            assert battery == f"{fig['remaining_pct']:.1f} %"
            p_text, p_value = cell(tr, "p-return")
            p = fig["p_return_with_reserve"]
            assert p_value == repr(p)
            assert p_text == ("> 0.999" if 0.9995 <= p < 1 else f"{p:.3f}")
            end_text, end_value = cell(tr, "end")
            assert end_value == repr(fig["end_pct"])
            assert f"data-sd={fig['end_sd_pct']!r}" in tr
            assert end_text == f"{fig['end_pct']:.1f} ± {fig['end_sd_pct']:.1f} %"
            # The route the figures are for is the route the decision gave the vehicle.
            [rec] = [r for r in routed.routes if r["decision_id"] == did]
            assert fig["route"] == rec["routes"][key]


def test_done_tasks_are_shown_done_with_who_did_them(routed: Routed) -> None:
    data, events = routed.data, routed.events
    reported = [e for e in events if e["kind"] in ("task_done", "task_item_reached")]
    first: dict[str, float] = {}
    for e in reported:
        tid = (e.get("details") or {}).get("task_id") or \
            re.search(r"task (\S+)", e["message"]).group(1)  # type: ignore[union-attr]
        first.setdefault(tid, e["monotonic_s"])
    assert set(data.done_by) == set(first) and len(first) >= 3
    # Who: the event's own vehicle, else (done by position) the vehicle whose route had it.
    for tid, (who, t_s) in data.done_by.items():
        assert t_s == pytest.approx(first[tid] - data.t0_monotonic_s)
        planned = [r["routes"] for r in routed.routes
                   if r["decision_monotonic_s"] <= first[tid] + 1e-9
                   and any(tid in route for route in r["routes"].values())]
        assert tid in planned[-1].get(str(who), ()), tid
    # Every decision knows the tasks done before it, and the end table lists them by vehicle.
    for rec in routed.routes:
        view = data.decision(rec["decision_id"])
        assert view is not None
        assert view.done_before == {tid for tid, t in first.items()
                                    if t <= rec["decision_monotonic_s"] + 1e-9
                                    and any(e["kind"] == "task_done" and tid in e["message"]
                                            for e in reported)}
        assert not view.done_before & {t for r in rec["routes"].values() for t in r}
    end = routed.page[routed.page.index("<table class='routes-end'"):]
    for sysid in (1, 2):
        did, _ = cell(row(end, "routes-end", sysid), "did")
        mine = sorted((t, tid) for tid, (who, t) in data.done_by.items() if who == sysid)
        assert did == ", ".join(f"{tid} ({data.time.text(t)})" for t, tid in mine)


def test_the_routes_in_force_at_the_end_are_the_last_route_decisions(routed: Routed) -> None:
    last = routed.routes[-1]
    page = routed.page
    assert (f"Routes in force at the end of the log: decision {last['decision_id']}"
            in text(page))
    end = page[page.index("<table class='routes-end'"):]
    for key, tasks in last["routes"].items():
        shown, _ = cell(row(end, "routes-end", int(key)), "route")
        assert shown == " → ".join(tasks)
    assert "routes-end.png" in routed.pngs


def test_each_vehicles_charge_over_time_is_its_state_records(routed: Routed) -> None:
    data = routed.data
    for sysid in (1, 2):
        logged = [(s["monotonic_s"], s["battery_remaining_pct"]) for s in routed.states
                  if s["sysid"] == sysid]
        series = data.batteries[sysid]
        assert series.pct.tolist() == [float(p) for _, p in logged]
        assert series.t_s.tolist() == pytest.approx([t - data.t0_monotonic_s for t, _ in logged])
        assert len(set(series.pct.tolist())) > 3  # it falls
        end = routed.page[routed.page.index("<table class='routes-end'"):]
        _, value = cell(row(end, "routes-end", sysid), "battery")
        assert value == repr(float(logged[-1][1]))
    assert "data-figure=\"batteries\"" in routed.page and "batteries.png" in routed.pngs


def test_every_route_decision_has_its_map(routed: Routed) -> None:
    for rec in routed.routes:
        assert f"decision-{rec['decision_id']:05d}.png" in routed.pngs


def test_a_route_is_drawn_through_its_tasks_in_order() -> None:
    """A vehicle at (0, 0) with route A (0, 100) → B (100, 100): the leg A → B is drawn too,
    not only the line to its first task."""
    tasks = [MapTask(id="A", east_m=0.0, north_m=100.0), MapTask(id="B", east_m=100.0,
                                                                  north_m=100.0)]
    blue = np.array(matplotlib.colors.to_rgb(vehicle_colour(1)))

    def blue_pixels(route: tuple[str, ...]) -> int:
        png = figure.draw_decision_map("t", [MapVehicle(
            sysid=1, mean_m=(0.0, 0.0), cov_m2=None, state=MapState.FREE, task_id="A",
            route=route)], tasks)
        img = matplotlib.image.imread(io.BytesIO(png))[..., :3]
        return int((np.abs(img - blue).max(axis=-1) < 0.02).sum())

    one_leg, whole = blue_pixels(()), blue_pixels(("A", "B"))
    assert whole > 1.6 * one_leg, (one_leg, whole)


def test_a_log_without_routes_or_batteries_has_no_such_section(tmp_path: Path) -> None:
    from gcs_alloc.replay.testing import write_synthetic_log

    path = tmp_path / "plain.mcap"
    write_synthetic_log(path, steps=3)
    data = collect(path)
    assert not data.routed and not data.with_energy
    page = render_html(data)
    assert "id='routes'" not in page and "class='routes'" not in page


def test_a_single_task_log_with_batteries_shows_each_vehicles_task_figures(
        tmp_path: Path) -> None:
    """Routes off, energy on: each decision's batteries table gives the planned task's
    P(return with reserve) and predicted end as its energy event logged them (no sd: a
    single-task decision logs none)."""
    from report_scenario import _StampedShell
    from supervisor_shell import ARDUPILOT, FakeVehicle, geo_task, settings

    from gcs_alloc.supervisor import actions as act

    vs = [FakeVehicle(1, (0, 0, 0), autopilot=ARDUPILOT, battery_pct=45),
          FakeVehicle(2, (0, -40, 0), autopilot=ARDUPILOT, battery_pct=100)]
    sh = _StampedShell(settings((geo_task("FAR", 0, 600),), fleet=frozenset({1, 2})), vs)
    for v in vs:
        sh.receive(v.heartbeat())
        sh.receive(v.sys_status())
    sh.telemetry()
    sh.settle()
    sh.run(2.0)
    path = tmp_path / "single.mcap"
    write_log(path, sh)
    [ev] = [dict(a.message) for _, a in sh.stamped if isinstance(a, act.Record)
            and a.topic.name == "/daemon/events" and a.message["kind"] == "energy"]
    data = collect(path)
    assert not data.routed and data.with_energy
    page = render_html(data)
    html = section(page, ev["details"]["decision_id"])
    assert "data-what='batteries'" in html
    v2 = ev["details"]["vehicles"]["2"]
    tr = row(html, "routes", 2)
    assert "<td>FAR</td>" in tr and v2["task"] == "FAR"
    assert cell(tr, "p-return")[1] == repr(v2["p_return_with_reserve"])
    end_text, end_value = cell(tr, "end")
    assert end_value == repr(v2["end_pct"]) and end_text == f"{v2['end_pct']:.1f} %"
    assert "end_sd_pct" not in v2
    # Vehicle 1's battery rules FAR out: it has no task, so no task figures.
    v1 = ev["details"]["vehicles"]["1"]
    assert v1["tasks_ruled_out"] == 1 and "p_return_with_reserve" not in v1
    assert cell(row(html, "routes", 1), "p-return")[0] == "-"
    assert cell(row(html, "routes", 1), "battery")[1] == repr(v1["remaining_pct"])

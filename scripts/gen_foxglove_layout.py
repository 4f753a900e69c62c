"""Write config/foxglove-layout.json: the Foxglove layout for gcs-alloc's log and live view.

Built with foxglove-sdk's own layout types (``foxglove.layouts``, the format Foxglove documents
for layouts made in code), so every panel and key is one the SDK knows, then written in the form
Foxglove's "Import from file…" reads: the app's layout data, ``configById`` (panel id →
config) and ``layout`` (a binary tree of splits), as the SDK's own examples ship their layouts
(python/foxglove-sdk-examples/*/foxglove/*.json) and as Foxglove Studio 1.48's import takes the
file (``LayoutBrowser.importLayout`` saves the parsed JSON as the layout's data, unconverted:
by that code the SDK form, ``{"version", "content"}``, would be saved as a layout without
panels). Four panels:

* Map: the vehicles' ``foxglove.LocationFix`` (``/vehicle/*/*/location``, with their covariance
  ellipses) and the decision's plan (``/plan``: assignment lines, 1σ/2σ ellipses); ``/tasks``
  is off (``/plan`` holds the tasks too);
* 3D: ``/scene`` (tasks, vehicles' covariance ellipsoids, assignment lines) in ``local_enu``,
  with ``/tf`` placing each ``vehicle_N``;
* Log: ``/log`` (every daemon event, warnings for holds and failures);
* Plot: each decision's lowest P(optimal pair), P(optimal plan), expected regret and expected
  cost (``/alloc/decision``; the probabilities that the clairvoyant optimum agrees with the plan,
  and what the plan is expected to cost over it, in the cost's unit).

    python scripts/gen_foxglove_layout.py          # rewrite the file
    python scripts/gen_foxglove_layout.py --check  # exit 1 if it is not current

``tests/unit/test_foxglove_layout.py`` checks that the file is current and that every topic it
names is one the daemon writes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import foxglove.layouts as fl

from gcs_alloc.mcaplog import topics
from gcs_alloc.mcaplog.foxglove import ENU_FRAME_ID

OUT = Path(__file__).resolve().parent.parent / "config" / "foxglove-layout.json"


def layout() -> fl.Layout:
    map_panel = fl.MapPanel(title="Fleet and plan", config=fl.MapConfig(
        layer="map", zoom_level=18, disabled_topics=[topics.TASKS_GEOJSON.name],
        topic_colors={topics.PLAN_GEOJSON.name: "#1f77b4"}))
    three_d = fl.ThreeDeePanel(title="Local ENU", config=fl.ThreeDeeConfig(
        follow_tf=ENU_FRAME_ID, follow_mode="follow-none",
        topics={topics.SCENE.name: fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        layers={"grid": fl.BaseRendererGridLayerSettings(
            layer_id="foxglove.Grid", frame_id=ENU_FRAME_ID, size=400, divisions=40)},
        camera_state=fl.ThreeDeeCameraState(distance=350, perspective=True, phi=50,
                                            theta_offset=45)))
    log_panel = fl.LogPanel(title="Daemon events", config=fl.LogConfig(
        topic_to_render=topics.LOG.name, min_log_level=2))
    plot = fl.PlotPanel(title="Decisions", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{topics.DECISION.name}.p_pair_optimal_min",
                             label="lowest P(optimal pair)", enabled=True, timestamp_method="receiveTime"),
               fl.PlotSeries(value=f"{topics.DECISION.name}.p_plan_optimal",
                             label="P(optimal plan)", enabled=True, timestamp_method="receiveTime"),
               fl.PlotSeries(value=f"{topics.DECISION.name}.expected_regret",
                             label="expected regret (free vehicles; m or s, regret_unit)",
                             enabled=True, timestamp_method="receiveTime"),
               fl.PlotSeries(value=f"{topics.DECISION.name}.expected_cost",
                             label="expected cost (free vehicles)", enabled=True, timestamp_method="receiveTime")],
        show_legend=True, x_axis_val="timestamp"))
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=2, content=map_panel),
            fl.SplitItem(proportion=1, content=plot)])),
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=2, content=three_d),
            fl.SplitItem(proportion=1, content=log_panel)]))]))


#: The SDK's panel types as the app's panel registry names them (Foxglove Studio 1.48,
#: src/panels/index.js; the Log panel keeps its legacy name).
APP_PANEL_TYPE = {"Map": "map", "ThreeDee": "3D", "Log": "RosOut", "Plot": "Plot"}
#: Where the app keeps a panel's own title (src/util/layout.js, PANEL_TITLE_CONFIG_KEY).
TITLE_KEY = "foxglovePanelTitle"


def import_format(sdk: dict[str, Any]) -> dict[str, Any]:
    """The SDK's layout (``{"version": 1, "content": ...}``) as the app's layout data."""
    config_by_id: dict[str, Any] = {}

    def node(content: dict[str, Any]) -> Any:
        if content["type"] == "panel":
            kind = APP_PANEL_TYPE[content["panelType"]]
            # Panel ids are "<type>!<anything unique>"; numbered, so the file is reproducible.
            panel_id = f"{kind}!gcsalloc{len(config_by_id) + 1}"
            config = dict(content.get("config", {}))
            if content.get("title"):
                config[TITLE_KEY] = content["title"]
            config_by_id[panel_id] = config
            return panel_id
        items = content["items"]
        first, rest = items[0], items[1:]
        if not rest:
            return node(first["content"])
        share = float(first.get("proportion", 1))
        total = share + sum(float(i.get("proportion", 1)) for i in rest)
        second = rest[0]["content"] if len(rest) == 1 else {**content, "items": rest}
        return {"direction": content["direction"], "first": node(first["content"]),
                "second": node(second), "splitPercentage": round(100.0 * share / total, 3)}

    tree = node(sdk["content"])
    return {"configById": config_by_id, "layout": tree,
            "globalVariables": sdk.get("variables") or {}, "userNodes": {},
            "playbackConfig": {"speed": 1}}


def text() -> str:
    data = import_format(json.loads(layout().to_json()))
    return json.dumps(data, indent=2, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--check", action="store_true", help="exit 1 if the file is not current")
    args = p.parse_args(argv)
    want = text()
    if args.check:
        current = OUT.read_text(encoding="utf-8") if OUT.exists() else ""
        if current != want:
            print(f"{OUT} is not current: run python scripts/gen_foxglove_layout.py",
                  file=sys.stderr)
            return 1
        return 0
    OUT.write_text(want, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Write config/foxglove-layout.json: the Foxglove layout for gcs-alloc's log and live view.

Built with foxglove-sdk's own layout types (``foxglove.layouts``, the format Foxglove documents
for layouts made in code), so every panel and key is one the SDK knows. Four panels:

* Map: the vehicles' ``foxglove.LocationFix`` (``/vehicle/*/*/location``, with their covariance
  ellipses) and the decision's plan (``/plan``: assignment lines, 1σ/2σ ellipses); ``/tasks``
  is off (``/plan`` holds the tasks too);
* 3D: ``/scene`` (tasks, vehicles' covariance ellipsoids, assignment lines) in ``local_enu``,
  with ``/tf`` placing each ``vehicle_N``;
* Log: ``/log`` (every daemon event, warnings for holds and failures);
* Plot: each decision's lowest P(optimal pair) (``p_pair_optimal_min``: the chance that the best
  assignment for the true positions gives a vehicle its planned task, for the least likely of the
  free vehicles' pairs) and expected cost (``/alloc/decision``).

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
                             label="lowest P(optimal pair)", enabled=True),
               fl.PlotSeries(value=f"{topics.DECISION.name}.expected_cost",
                             label="expected cost (free vehicles)", enabled=True)],
        show_legend=True, x_axis_val="timestamp"))
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=2, content=map_panel),
            fl.SplitItem(proportion=1, content=plot)])),
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=2, content=three_d),
            fl.SplitItem(proportion=1, content=log_panel)]))]))


def text() -> str:
    return json.dumps(json.loads(layout().to_json()), indent=2, ensure_ascii=False) + "\n"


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

"""config/foxglove-layout.json: current with its generator, and naming only what the daemon writes."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from typing import Any

from gcs_alloc.mcaplog import topics as T

ROOT = Path(__file__).resolve().parents[2]
LAYOUT = ROOT / "config" / "foxglove-layout.json"


def _generator() -> Any:
    spec = importlib.util.spec_from_file_location("gen_foxglove_layout",
                                                  ROOT / "scripts" / "gen_foxglove_layout.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _panels(layout: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Panel id → config, as the app reads the file."""
    panels: dict[str, dict[str, Any]] = layout["configById"]
    return panels


def _leaves(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) <= {"direction", "first", "second", "splitPercentage"}, node
    assert node["direction"] in ("row", "column")
    assert 0.0 < node.get("splitPercentage", 50.0) < 100.0
    return _leaves(node["first"]) + _leaves(node["second"])


def _topics_named(config: dict[str, Any]) -> set[str]:
    named = set(config.get("disabledTopics", [])) | set(config.get("topicColors", {}))
    named |= set(config.get("topics", {}))
    if "topicToRender" in config:
        named.add(config["topicToRender"])
    for path in config.get("paths", []):
        named.add(path["value"].split(".", 1)[0])
    return named


def test_the_layout_is_what_its_generator_writes() -> None:
    assert LAYOUT.read_text(encoding="utf-8") == _generator().text()


def test_it_is_the_layout_data_foxglove_imports_with_the_map_3d_log_and_plot_panels() -> None:
    # "Import from file…" saves the parsed JSON as the layout's data (Foxglove Studio 1.48,
    # LayoutBrowser.importLayout): panel ids "<type>!<id>" keyed in configById, and a binary tree
    # of splits whose leaves are exactly those ids.
    layout = json.loads(LAYOUT.read_text())
    assert set(layout) == {"configById", "layout", "globalVariables", "userNodes",
                           "playbackConfig"}
    leaves = _leaves(layout["layout"])
    assert sorted(leaves) == sorted(_panels(layout)) and len(set(leaves)) == len(leaves)
    kinds = {panel_id.split("!", 1)[0] for panel_id in leaves}
    assert kinds == {"map", "3D", "RosOut", "Plot"}  # the app's names: Map, 3D, Log, Plot
    titles = {c.get("foxglovePanelTitle") for c in _panels(layout).values()}
    assert None not in titles and len(titles) == 4


def test_every_topic_it_names_is_one_the_daemon_writes() -> None:
    panels = _panels(json.loads(LAYOUT.read_text()))
    named = set().union(*(_topics_named(p) for p in panels.values()))
    assert named, "the layout names no topic"
    for name in named:
        assert T.topic_for(name) is not None, f"{name} is not a topic of the daemon's log"
    assert {T.PLAN_GEOJSON.name, T.SCENE.name, T.LOG.name} <= named


def test_the_plotted_fields_are_fields_of_their_record() -> None:
    panels = _panels(json.loads(LAYOUT.read_text()))
    for config in panels.values():
        for path in config.get("paths", []):
            topic_name, field = path["value"].split(".", 1)
            topic = T.topic_for(topic_name)
            assert topic is not None and field in topic.schema["properties"], path["value"]
            # ... and one still written (not kept only to read older logs).
            described = topic.schema["properties"][field].get("description", "")
            assert not described.startswith("Log schema 1 only"), path["value"]

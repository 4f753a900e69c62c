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


def _panels(node: dict[str, Any]) -> list[dict[str, Any]]:
    if node.get("type") == "panel":
        return [node]
    return [p for item in node.get("items", []) for p in _panels(item["content"])]


def _topics_named(panel: dict[str, Any]) -> set[str]:
    config = panel["config"]
    named = set(config.get("disabledTopics", [])) | set(config.get("topicColors", {}))
    named |= set(config.get("topics", {}))
    if "topicToRender" in config:
        named.add(config["topicToRender"])
    for path in config.get("paths", []):
        named.add(path["value"].split(".", 1)[0])
    return named


def test_the_layout_is_what_its_generator_writes() -> None:
    assert LAYOUT.read_text(encoding="utf-8") == _generator().text()


def test_it_opens_the_map_3d_log_and_plot_panels() -> None:
    kinds = {p["panelType"] for p in _panels(json.loads(LAYOUT.read_text())["content"])}
    assert kinds == {"Map", "ThreeDee", "Log", "Plot"}


def test_every_topic_it_names_is_one_the_daemon_writes() -> None:
    panels = _panels(json.loads(LAYOUT.read_text())["content"])
    named = set().union(*(_topics_named(p) for p in panels))
    assert named, "the layout names no topic"
    for name in named:
        assert T.topic_for(name) is not None, f"{name} is not a topic of the daemon's log"
    assert {T.PLAN_GEOJSON.name, T.SCENE.name, T.LOG.name} <= named


def test_the_plotted_fields_are_fields_of_their_record() -> None:
    panels = _panels(json.loads(LAYOUT.read_text())["content"])
    for panel in panels:
        for path in panel["config"].get("paths", []):
            topic_name, field = path["value"].split(".", 1)
            topic = T.topic_for(topic_name)
            assert topic is not None and field in topic.schema["properties"], path["value"]
            # ... and one still written (not kept only to read older logs).
            described = topic.schema["properties"][field].get("description", "")
            assert not described.startswith("Log schema 1 only"), path["value"]

"""Foxglove's JSON Schemas, vendored verbatim from foxglove-sdk (``schemas/jsonschema/``).

Taken from github.com/foxglove/foxglove-sdk at ca8a1ced73b2737d03e2e3f282b57359a1a4cb72 (its
workspace version 0.26.0); the fields the daemon writes are the same in foxglove-sdk 0.30.3, the
version pinned here, whose own message types the tests build every message through. Do not edit
the JSON files: replace them with newer ones from the SDK.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Mapping
from importlib import resources
from typing import Any, Final

__all__ = ["NAMES", "load"]

NAMES: Final = ("LocationFix", "GeoJSON", "Log", "SceneUpdate", "FrameTransforms")
"""The schemas held here: ``foxglove.<name>``."""


@functools.cache
def load(name: str) -> Mapping[str, Any]:
    """The JSON Schema ``foxglove.<name>`` (e.g. ``"LocationFix"``) as foxglove-sdk ships it."""
    if name not in NAMES:
        raise KeyError(f"no vendored Foxglove schema {name!r} (have {', '.join(NAMES)})")
    text = resources.files(__name__).joinpath(f"{name}.json").read_text(encoding="utf-8")
    data: Mapping[str, Any] = json.loads(text)
    return data

"""What the fuzz tests share: bounded, reproducible hypothesis settings and the counts report.

Not a test module. ``fuzz_settings(n)`` runs ``n`` derandomised examples with no deadline and no
example database (CI must see the same inputs every run); ``count_reporter(prefix, fed)`` is a
module-scoped autouse fixture that adds ``fed``'s counts, as ``prefix.kind``, to the JSON file
named by ``$GCS_FUZZ_COUNTS`` after the module's tests (nothing is written without it).
"""

from __future__ import annotations

import json
import os
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, settings


def fuzz_settings(max_examples: int) -> settings:
    return settings(max_examples=max_examples, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def count_reporter(prefix: str, fed: Counter[str]) -> Callable[..., Any]:
    @pytest.fixture(scope="module", autouse=True)
    def _report_counts() -> Iterator[None]:
        yield
        path = os.environ.get("GCS_FUZZ_COUNTS")
        if path:
            p = Path(path)
            old = json.loads(p.read_text()) if p.exists() else {}
            old.update({f"{prefix}.{k}": v for k, v in fed.items()})
            p.write_text(json.dumps(old, indent=1, sort_keys=True))

    return _report_counts

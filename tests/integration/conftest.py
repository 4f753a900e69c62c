"""Makes the shared helpers of this folder importable (``import daemon_harness``), and keeps
this folder's tests on one worker under xdist."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

#: Run as a user runs them (subprocesses with their own clocks), apart from the daemon tests.
_BENCHMARKS = "test_bench_smoke.py"


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Under ``pytest -n 2 --dist loadgroup`` (``make test``) the daemon tests of this folder run
    on one worker, one at a time, as they were written to (real sockets, the mock fleet's clock,
    timing bounds); the benchmarks' smoke runs, one at a time, and the unit tests share the
    other."""
    here = Path(__file__).resolve().parent
    for item in items:
        path = Path(str(item.path)).resolve()
        if here in path.parents:
            group = "benchmarks" if path.name == _BENCHMARKS else "integration"
            item.add_marker(pytest.mark.xdist_group(group))

"""ArduPilot's own mission files, read as task files (issue 22: tasks from real files).

The ArduPilot tree `make test-sitl` builds from holds 131 ``QGC WPL 110`` missions under
``Tools/autotest/`` (written by MAVProxy and Mission Planner for its autotests). Each must read
as a task file, or be refused with one line for a reason the daemon documents (an item above
terrain, an ArduSub depth below home, a Rover altitude out of range): no traceback, no other
refusal. Marked ``sitl``: the files are ArduPilot's and only here when its tree is.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
from ardupilot_sitl import find_arducopter
from fleet import skip_reason

from gcs_alloc.errors import ConfigError
from gcs_alloc.sources import read_source

pytestmark = pytest.mark.sitl

#: What a refusal may say: each a reason the daemon documents (docs/guide-tasks.md).
DOCUMENTED = ("altitude above terrain", "a task must be above home", "alt_rel_m: expected <=")


def test_ardupilots_own_mission_files_read_or_are_refused_for_a_documented_reason(
        tmp_path: Path) -> None:
    why = skip_reason("ardupilot")
    if why is not None:
        pytest.skip(why)
    found = find_arducopter()
    assert found is not None
    missions = sorted(p for p in (found[1] / "Tools" / "autotest").rglob("*.txt")
                      if p.read_bytes().startswith(b"QGC WPL 110"))
    assert len(missions) >= 100, f"expected ArduPilot's autotest missions, found {len(missions)}"
    read, tasks, refused = 0, 0, Counter[str]()
    for src in missions:
        copy = tmp_path / (src.stem + ".waypoints")  # the extension names the format
        copy.write_bytes(src.read_bytes())
        try:
            contents = read_source(copy)
        except ConfigError as exc:
            line = str(exc)
            assert "\n" not in line, line
            assert any(reason in line for reason in DOCUMENTED), f"{src}: {line}"
            refused[next(r for r in DOCUMENTED if r in line)] += 1
            continue
        read += 1
        tasks += len(contents.tasks)
        assert all(t.alt_rel_m > 0 for t in contents.tasks)
    print(f"\nSITL FIGURES ardupilot mission files: {len(missions)} files, {read} read "
          f"({tasks} tasks), refused: {dict(refused)}")
    assert read >= 0.8 * len(missions)

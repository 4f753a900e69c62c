"""Kill the daemon with SIGKILL in the middle of uploads, start it again (issue 7).

The second daemon reads each vehicle's mission back before deciding and does not upload a mission
that is already there; both logs are readable (the first up to its last flush).
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import daemon_harness as harness
import pytest

from gcs_alloc.mcaplog.reader import read_finished, read_stream
from sitl_mock import Fleet, LinkFaults, VehicleFaults, load_scenario

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]
GCS_ALLOC = str(Path(sys.executable).with_name("gcs-alloc"))


def config_for(tmp_path: Path, base: int) -> Path:
    cfg = (REPO / "config" / "daemon-demo.toml").read_text()
    for k in range(4):
        cfg = cfg.replace(f"udpin:127.0.0.1:{14540 + k}", f"udpin:127.0.0.1:{base + k}")
    cfg = re.sub(r'log_dir = "[^"]*"', f'log_dir = "{tmp_path / "logs"}"', cfg)
    cfg = re.sub(r'status_file = "[^"]*"', f'status_file = "{tmp_path / "status.json"}"', cfg)
    cfg = cfg.replace("auto_start = true", "auto_start = false")  # missions stay put: nothing is done
    (tmp_path / "logs").mkdir(exist_ok=True)
    path = tmp_path / "daemon.toml"
    path.write_text(cfg)
    return path


def status(tmp_path: Path) -> dict:
    try:
        return json.loads((tmp_path / "status.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def test_sigkill_mid_upload_then_restart_reuses_the_missions_and_both_logs_read(tmp_path: Path):
    base = harness.free_udp_base(4)
    scenario = load_scenario(REPO / "config" / "sitl-paper-scenario-2.toml")
    from dataclasses import replace

    # Vehicle 4 answers slowly, so the kill lands while its upload is still running.
    vehicles = list(scenario.vehicles)
    vehicles[3] = replace(vehicles[3], faults=VehicleFaults(response_delay_s=0.6,
                                                            downlink=LinkFaults(loss_probability=0.1)))
    scenario = replace(scenario, base_port=base, vehicles=tuple(vehicles))
    config = config_for(tmp_path, base)
    with Fleet.start(scenario) as fleet:
        first = subprocess.Popen([GCS_ALLOC, "run", "--config", str(config)],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            ups = status(tmp_path).get("uploads", {})
            verified = [k for k, u in ups.items() if u.get("verified")]
            if len(verified) >= 2 and len(verified) < 4:
                break
            time.sleep(0.05)
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=10)
        assert first.returncode == -signal.SIGKILL
        held = {h.system_id: h.counters()["mission_uploads_accepted"] for h in fleet}
        assert sum(1 for n in held.values() if n > 0) >= 2

        (tmp_path / "status.json").unlink(missing_ok=True)
        second = subprocess.Popen([GCS_ALLOC, "run", "--config", str(config)],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline:
            ups = status(tmp_path).get("uploads", {})
            plan = status(tmp_path).get("plan", {})
            if len(plan) == 4 and all(h.counters()["mission_uploads_accepted"] > 0 for h in fleet):
                break
            time.sleep(0.2)
        time.sleep(1.0)  # a second daemon that re-uploaded would do it now
        after = {h.system_id: h.counters()["mission_uploads_accepted"] for h in fleet}
        second.send_signal(signal.SIGTERM)
        _, err = second.communicate(timeout=20)
        assert second.returncode == 0, err
    logs = sorted((tmp_path / "logs").glob("*.mcap"))
    assert len(logs) == 2
    killed = [p for p in logs if read_stream(p)[1].end.value != "complete"]
    assert len(killed) == 1
    second_log = list(read_finished(next(p for p in logs if p not in killed)))
    # The second daemon found the missions already there and kept them: no vehicle was sent the
    # mission it already held. (Its plan may still move a vehicle to another task — e.g. when the
    # first daemon decided before the whole fleet was in, under load — and that is an upload.)
    kept = {}
    for m in second_log:
        if m.topic == "/daemon/events" and m.data["kind"] == "mission_found" \
                and "kept, not uploaded" in m.data["message"]:
            found = re.search(r"vehicle (\d+) already holds the mission of task (\S+):",
                              m.data["message"])
            assert found, m.data["message"]
            kept[int(found.group(1))] = found.group(2)
    assert len(kept) >= 2 and set(kept) <= {k for k, n in held.items() if n > 0}, (kept, held)
    resent = [(u.data["sysid"], u.data["task_id"]) for u in second_log
              if u.topic == "/mission/upload" and kept.get(u.data["sysid"]) == u.data["task_id"]]
    assert not resent, (kept, resent)
    for sysid, task in kept.items():
        moved = any(u.topic == "/mission/upload" and u.data["sysid"] == sysid for u in second_log)
        assert after[sysid] == held[sysid] or moved, (sysid, task, held, after)
    # Those that held nothing got what they lacked.
    assert all(after[sysid] >= 1 for sysid, n in held.items() if n == 0), (held, after)
    msgs, summary = read_stream(killed[0])
    assert summary.end.value == "truncated"
    assert any(m.topic == "/alloc/decision" for m in msgs)  # flushed before the kill
    finished = next(p for p in logs if p not in killed)
    assert any(m.topic == "/alloc/decision" for m in read_finished(finished))
    proc = subprocess.run([GCS_ALLOC, "replay", str(killed[0])], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "CUT SHORT" in proc.stdout

"""`gcs-alloc run` and `gcs-alloc demo` as a user runs them: real processes, real signals."""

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

from gcs_alloc.mcaplog.reader import read_finished

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def demo_files(tmp_path: Path) -> tuple[Path, Path, int]:
    """The demo's config and fleet scenario, moved to free ports and a temporary log dir."""
    base = harness.free_udp_base(4)
    cfg = (REPO / "config" / "daemon-demo.toml").read_text()
    for k in range(4):
        cfg = cfg.replace(f"udpin:127.0.0.1:{14540 + k}", f"udpin:127.0.0.1:{base + k}")
    cfg = re.sub(r'log_dir = "[^"]*"', f'log_dir = "{tmp_path / "logs"}"', cfg)
    cfg = re.sub(r'status_file = "[^"]*"', f'status_file = "{tmp_path / "status.json"}"', cfg)
    (tmp_path / "logs").mkdir()
    config = tmp_path / "daemon.toml"
    config.write_text(cfg)
    fleet = (REPO / "config" / "sitl-paper-scenario-2.toml").read_text()
    fleet = fleet.replace("base_port = 14540", f"base_port = {base}")
    scenario = tmp_path / "fleet.toml"
    scenario.write_text(fleet)
    return config, scenario, base


def test_demo_closes_the_loop_and_exits_0(tmp_path: Path):
    config, scenario, _ = demo_files(tmp_path)
    # The timeout only bounds the run: that the daemon stops as soon as every task is done and
    # no upload runs is tests/unit/test_supervisor_operator.py::
    # test_exit_when_done_stops_once_every_task_is_done_and_no_upload_runs.
    proc = subprocess.run([str(BIN / "gcs-alloc"), "demo", "--config", str(config), "--fleet",
                           str(scenario)], capture_output=True, text=True, timeout=90)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "every task reached" in proc.stdout
    assert re.search(r"tasks done: \['T1', 'T2', 'T3', 'T4'\]", proc.stdout)
    assert "E[cost]" in proc.stdout  # the decision table
    logs = list((tmp_path / "logs").glob("*.mcap"))
    assert len(logs) == 1
    assert any(m.topic == "/alloc/decision" for m in read_finished(logs[0]))


def test_run_stops_cleanly_on_sigterm_with_a_readable_log(tmp_path: Path):
    config, scenario, _ = demo_files(tmp_path)
    fleet = subprocess.Popen([str(BIN / "sitl-mock"), "--scenario", str(scenario)],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        daemon = subprocess.Popen([str(BIN / "gcs-alloc"), "run", "--config", str(config)],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        status = tmp_path / "status.json"
        deadline = time.monotonic() + 30
        plan = {}
        while time.monotonic() < deadline:
            if status.exists():
                try:
                    plan = json.loads(status.read_text())["plan"]
                except (json.JSONDecodeError, KeyError):
                    plan = {}
                if len(plan) == 4:
                    break
            time.sleep(0.2)
        assert len(plan) == 4, daemon.stderr.read() if daemon.poll() is not None else plan
        shown = subprocess.run([str(BIN / "gcs-alloc"), "status", "--file", str(status)],
                               capture_output=True, text=True, timeout=30)
        assert shown.returncode == 0 and '"plan"' in shown.stdout
        daemon.send_signal(signal.SIGTERM)
        _, err = daemon.communicate(timeout=20)
        assert daemon.returncode == 0, err
    finally:
        fleet.send_signal(signal.SIGTERM)
        fleet.wait(timeout=10)
    assert fleet.returncode == 0
    (log,) = list((tmp_path / "logs").glob("*.mcap"))
    msgs = list(read_finished(log))  # finished: it has its summary
    events = [m.data["kind"] for m in msgs if m.topic == "/daemon/events"]
    assert events[0] == "start" and events[-1] == "stop"


def test_run_refuses_a_broken_config_with_one_line(tmp_path: Path):
    bad = tmp_path / "bad.toml"
    bad.write_text('links = ["udpin:127.0.0.1:1"]\n[fleet]\nmode = "allowlist"\nsystem_ids = [1]\n'
                   '[frame]\norigin = "nowhere"\n')
    proc = subprocess.run([str(BIN / "gcs-alloc"), "run", "--config", str(bad)],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "frame" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_run_refuses_a_port_in_use(tmp_path: Path):
    import socket

    config, _, base = demo_files(tmp_path)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", base + 2))
    try:
        proc = subprocess.run([str(BIN / "gcs-alloc"), "run", "--config", str(config)],
                              capture_output=True, text=True, timeout=30)
    finally:
        s.close()
    assert proc.returncode == 2
    assert f"127.0.0.1:{base + 2}" in proc.stderr and "Traceback" not in proc.stderr
    assert list((tmp_path / "logs").iterdir()) == []  # nothing half-started


def test_sighup_reloads_tasks_and_a_broken_edit_keeps_the_old_ones(tmp_path: Path):
    config, scenario, _ = demo_files(tmp_path)
    text = config.read_text()
    fleet = subprocess.Popen([str(BIN / "sitl-mock"), "--scenario", str(scenario)],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    status = tmp_path / "status.json"

    def wait_for(pred, timeout_s=30.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                st = json.loads(status.read_text())
                if pred(st):
                    return st
            except (OSError, json.JSONDecodeError, KeyError):
                pass
            time.sleep(0.2)
        return None

    try:
        daemon = subprocess.Popen([str(BIN / "gcs-alloc"), "run", "--config", str(config)],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert wait_for(lambda st: len(st["plan"]) == 4) is not None
        # A broken edit: the daemon says so and keeps its four tasks.
        config.write_text(text.replace('lat_deg = 47.397831938', 'lat_deg = "north"'))
        daemon.send_signal(signal.SIGHUP)
        time.sleep(1.0)
        assert daemon.poll() is None
        # Drop task T4: after SIGHUP it is gone from the open tasks and from the plan.
        cut = text.index('[[tasks]]\nid = "T4"')
        config.write_text(text[:cut])
        daemon.send_signal(signal.SIGHUP)
        st = wait_for(lambda st: "T4" not in st["tasks_open"] and "T4" not in st["plan"].values())
        assert st is not None
        assert sorted(st["tasks_open"] + st["tasks_done"]) == ["T1", "T2", "T3"]
        daemon.send_signal(signal.SIGTERM)
        _, err = daemon.communicate(timeout=20)
        assert daemon.returncode == 0
        assert "keeping the current tasks" in err
    finally:
        fleet.send_signal(signal.SIGTERM)
        fleet.wait(timeout=10)

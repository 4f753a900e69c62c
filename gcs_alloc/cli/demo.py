"""``gcs-alloc demo`` (what ``make demo`` runs): the whole loop on a mock fleet, in under a minute.

Starts ``sitl-mock`` with the paper's scenario 2 as a separate process (the daemon's independent
peer, on loopback UDP), runs the daemon on ``config/daemon-demo.toml`` until every vehicle has its
verified mission and every task is reached, prints the decision table, the log file and the time
it took, stops the fleet, and exits 0. Exit 1 if the loop did not close in time.
"""

from __future__ import annotations

import asyncio
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import TextIO

from gcs_alloc.errors import GcsAllocError

REPO = Path(__file__).resolve().parents[2]
DEFAULT_FLEET = REPO / "config" / "sitl-paper-scenario-2.toml"
DEFAULT_CONFIG = REPO / "config" / "daemon-demo.toml"


def _sitl_mock() -> list[str]:
    exe = Path(sys.executable).with_name("sitl-mock")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "sitl_mock.cli"]


async def _demo(config: Path, fleet: Path, speedup: float, timeout_s: float, out: TextIO) -> int:
    from gcs_alloc.daemon.config import load_config
    from gcs_alloc.daemon.runner import Daemon

    settings = replace(load_config(config).settings, exit_when_done=True)
    t0 = time.monotonic()
    # The mock fleet is a plain child process, started (and its first line read) before the
    # daemon's loop has anything to do; blocking here is deliberate.
    proc = subprocess.Popen(  # noqa: ASYNC220
        [*_sitl_mock(), "--scenario", str(fleet), "--speedup", str(speedup)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline().strip()
        out.write(f"mock fleet (pid {proc.pid}): {first}\n")
        daemon = Daemon(settings)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        loop.call_later(timeout_s, stop.set)
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await daemon.run(stop)
        elapsed = time.monotonic() - t0
        done = not daemon.engine.open_tasks() and bool(daemon.engine.tasks)
        out.write(f"\n{len(daemon.decisions)} decision(s); the first:\n")
        if daemon.decisions:
            out.write(daemon.decisions[0].table() + "\n")
        out.write("\nfinal plan and uploads:\n")
        out.writelines(f"  vehicle {sysid}: task {up['task']}, {up['result']}, "
                       f"attempts {up['attempts']}, verified {up['verified']}, "
                       f"start: {up.get('start') or '-'}\n"
                       for sysid, up in sorted(daemon.status()["uploads"].items()))
        out.write(f"tasks done: {sorted(daemon.engine.done_tasks)}\n")
        out.write(f"log: {daemon.log_path}\n")
        out.write(f"{'every task reached' if done else 'NOT every task reached'} in "
                  f"{elapsed:.1f} s (fleet speed-up {speedup}x)\n")
        return 0 if done else 1
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def run_demo(*, config: Path, fleet: Path, speedup: float, timeout_s: float, out: TextIO,
             err: TextIO) -> int:
    try:
        return asyncio.run(_demo(config, fleet, speedup, timeout_s, out))
    except GcsAllocError as exc:
        err.write(f"gcs-alloc demo: {exc}\n")
        return 2

"""``gcs-alloc run``: the long-running daemon, with its signals; and ``gcs-alloc status``.

SIGINT/SIGTERM stop it (the log is finished, exit 0); SIGHUP reloads the tasks (a broken task
file is reported and the current tasks are kept). A broken config or a start-up failure (port in
use, unwritable log directory) is one line on stderr and exit 2, with nothing half-started.
"""

from __future__ import annotations

import asyncio
import json
import logging
import signal
import sys
from pathlib import Path
from typing import Any, TextIO

from gcs_alloc.errors import GcsAllocError

log = logging.getLogger(__name__)


def configure_logging(level: str) -> None:
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)


async def _run(config_path: Path, exit_when_done: bool) -> int:
    from dataclasses import replace

    from gcs_alloc.daemon.config import load_config, reload_tasks
    from gcs_alloc.daemon.runner import Daemon

    cfg = load_config(config_path)
    settings = cfg.settings
    if exit_when_done:
        settings = replace(settings, exit_when_done=True)
    daemon = Daemon(settings)
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()

    def reload() -> None:
        nonlocal cfg
        try:
            # Against the fences in force: those an import added go when the files lack them.
            read = reload_tasks(cfg, daemon.supervisor.settings.fences)
            daemon.reload(read.tasks, fences=read.fences if read.fences_changed else None,
                          rally=read.rally)
        except GcsAllocError as exc:
            log.error("SIGHUP: keeping the current tasks: %s", exc)
            return
        cfg = cfg.with_reload(read)
        log.info("SIGHUP: %s", read.summary())

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    loop.add_signal_handler(signal.SIGHUP, reload)
    try:
        return await daemon.run(stop)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            loop.remove_signal_handler(sig)


def run_daemon(config_path: Path, *, exit_when_done: bool, err: TextIO) -> int:
    try:
        return asyncio.run(_run(config_path, exit_when_done))
    except GcsAllocError as exc:
        err.write(f"gcs-alloc run: {exc}\n")
        return 2


def show_status(path: Path, out: TextIO, err: TextIO) -> int:
    try:
        status = json.loads(path.read_text())
    except FileNotFoundError:
        err.write(f"gcs-alloc status: {path}: no status file (is the daemon running with "
                  f"[daemon] status_file set?)\n")
        return 2
    except (OSError, json.JSONDecodeError) as exc:
        err.write(f"gcs-alloc status: {path}: unreadable ({exc})\n")
        return 2
    out.write(json.dumps(status, indent=2) + "\n")
    return 0


def ask_daemon(status_path: Path, name: str, body: str, timeout_s: float) -> Any:
    """Drop request ``name`` (its text ``body``) in the running daemon's request box,
    ``<status_file>.requests/`` (made private to the user: the daemon reads no box others could
    write to), under a ``.tmp`` name then renamed so that the daemon never reads half of one,
    and wait for the daemon's answer in its status file (None: none within ``timeout_s``)."""
    import os
    import time

    box = status_path.with_name(status_path.name + ".requests")
    box.mkdir(mode=0o700, exist_ok=True)
    tmp = box / (name + ".tmp")
    tmp.write_text(body)
    os.replace(tmp, box / name)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            answer = json.loads(status_path.read_text()).get("requests", {}).get(name)
        except (OSError, json.JSONDecodeError):
            answer = None
        if answer is not None:
            return answer
        time.sleep(0.1)
    return None


def release_vehicle(sysid: int, status_path: Path, out: TextIO, err: TextIO,
                    timeout_s: float = 5.0) -> int:
    """Ask the running daemon to release a held vehicle (through its status file's request box)."""
    import os
    import time

    if not status_path.exists():
        err.write(f"gcs-alloc release: {status_path}: no status file (is the daemon running with "
                  f"[daemon] status_file set?)\n")
        return 2
    name = f"release-{sysid}-{os.getpid()}{int(time.time() * 1000) % 100000}"
    answer = ask_daemon(status_path, name, "", timeout_s)
    if answer is not None:
        out.write(f"vehicle {sysid}: {answer}\n")
        return 0
    err.write(f"gcs-alloc release: no answer from the daemon within {timeout_s:.0f} s\n")
    return 1

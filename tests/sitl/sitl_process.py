"""What the ArduCopter and PX4 SITL launchers share: the `.sitl/*.env` files and a child
process's lifecycle (SIGTERM then SIGKILL of its session, the log file, the log's tail).

Standard library only, no pytest; ``ardupilot_sitl`` and ``px4_sitl`` subclass
:class:`SitlProcess` and add how their autopilot is started and when it is up.
"""

from __future__ import annotations

import os
import signal
import subprocess
from collections import deque
from pathlib import Path
from typing import IO, Any

REPO_ROOT = Path(__file__).resolve().parents[2]


def read_env_file(path: Path) -> dict[str, str]:
    """``KEY=value`` lines of a file written by scripts/sitl/build-*.sh (empty if absent)."""
    out: dict[str, str] = {}
    try:
        text = path.read_text()
    except OSError:
        return out
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#") or "=" not in line:
            continue
        key, _, value = line.partition("=")
        out[key.strip()] = value.strip().strip('"').strip("'")
    return out


class SitlProcess:
    """One SITL process in a session of its own. Subclasses set ``endpoint``, ``log_path``,
    ``stop_timeout`` and start ``_proc`` (writing to ``_log_file``) in ``start()``."""

    endpoint: str
    log_path: Path
    stop_timeout: float
    _proc: subprocess.Popen[bytes] | None = None
    _log_file: IO[bytes] | None = None

    def start(self) -> None:
        raise NotImplementedError

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def stop(self) -> None:
        """SIGTERM (both autopilots shut down cleanly on it), wait up to ``stop_timeout``, then
        SIGKILL."""
        proc = self._proc
        if proc is not None and proc.poll() is None:
            try:
                os.kill(proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                proc.wait(timeout=self.stop_timeout)
            except subprocess.TimeoutExpired:
                self._killpg(proc)
        self._reap()

    def kill(self) -> None:
        """SIGKILL at once (a crash mid-flight): nothing is flushed or shut down."""
        proc = self._proc
        if proc is not None and proc.poll() is None:
            self._killpg(proc)
        self._reap()

    def _killpg(self, proc: subprocess.Popen[bytes]) -> None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # its own session: it and anything it spawned
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass

    def _reap(self) -> None:
        """After the process is gone: close its log, then :meth:`_after_exit`."""
        proc = self._proc
        if proc is not None and proc.poll() is None:
            return  # still alive (unkillable?): leave its files alone
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None
        if proc is not None:
            self._after_exit()

    def _after_exit(self) -> None:
        """Clean what the process leaves behind (PX4: its lock and socket files)."""

    def __enter__(self) -> Any:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def log_tail(self, n: int = 40) -> str:
        try:
            with open(self.log_path, "rb") as f:
                lines = deque(f, maxlen=n)
        except OSError:
            return "(no log)"
        return b"".join(lines).decode("utf-8", "replace")

    def connect(self, source_system: int = 250, **kwargs: Any) -> Any:
        """A pymavlink MAVLink 2 connection to this instance's endpoint."""
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil  # lazy: only when asked

        return mavutil.mavlink_connection(self.endpoint, source_system=source_system, **kwargs)

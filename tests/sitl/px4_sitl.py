"""Launch real PX4 SITL instances (SIH quadrotor, headless, no Gazebo) for tests and recorders.

Standard library only (pymavlink is imported lazily by :meth:`Px4Sitl.connect`), no pytest.

    from tests.sitl.px4_sitl import Px4Sitl, skip_reason
    if (why := skip_reason()) is None:
        with Px4Sitl(0, home=(47.397742, 8.545594, 488.0), workdir=tmp_path) as px4:
            conn = mavutil.mavlink_connection(px4.endpoint, source_system=250)

Where the PX4 build is: env ``PX4_BUILD`` (the ``build/px4_sitl_default`` dir), else env ``PX4_SRC``
(a checkout; ``build/px4_sitl_default`` in it), else ``.sitl/px4.env`` at the repository root,
written by ``scripts/sitl/build-px4.sh``.

Facts this relies on (PX4 v1.15.2, see tests/sitl/PX4_NOTES.md):
  * ``px4 -d -i K -w DIR BUILD/etc`` runs the server for instance K with cwd DIR (an ``etc``
    symlink to BUILD/etc is created there). Params live in DIR/parameters.bson (+ _backup), missions
    in the dataman file DIR/dataman; deleting them is a clean start.
  * Instance K is machine-wide: it holds an fcntl lock on /tmp/px4_lock-K and serves its shell on the
    unix socket /tmp/px4-sock-K; sysid K+1; the offboard/API MAVLink link sends from UDP 14580+K to
    127.0.0.1:14540+K (the GCS listens there: ``udpin:127.0.0.1:14540+K``). Instances >= 10 all send
    to 14549, hence 0..9 only here.
  * SIH takes its start point from env PX4_HOME_LAT / PX4_HOME_LON copied into the INT32 params
    SIH_LOC_LAT0 / SIH_LOC_LON0, whose unit is deg*1e7 (degrees given there are truncated to an
    integer: 47.39 becomes 47e-7 deg). Altitude is SIH_LOC_H0 (m AMSL), set here through a
    ``px4-rc.params`` in DIR, which rcS sources via PATH before the simulator starts.
"""

from __future__ import annotations

import fcntl
import math
import os
import shutil
import subprocess
import time
from collections.abc import Mapping
from pathlib import Path
from typing import IO

from sitl_process import REPO_ROOT, SitlProcess, read_env_file

ENV_FILE = REPO_ROOT / ".sitl" / "px4.env"
BUILD_HINT = "PX4_SRC=/path/to/PX4-v1.15.2-checkout scripts/sitl/build-px4.sh"
AUTOSTART_SIH_QUADX = 10040
MAX_INSTANCE = 9


def _candidate() -> tuple[Path | None, str]:
    """(build dir candidate, where it came from)."""
    if os.environ.get("PX4_BUILD"):
        return Path(os.environ["PX4_BUILD"]), "env PX4_BUILD"
    if os.environ.get("PX4_SRC"):
        return Path(os.environ["PX4_SRC"]) / "build" / "px4_sitl_default", "env PX4_SRC"
    env = read_env_file(ENV_FILE)
    if env.get("PX4_BUILD"):
        return Path(env["PX4_BUILD"]), str(ENV_FILE)
    if env.get("PX4_SRC"):
        return Path(env["PX4_SRC"]) / "build" / "px4_sitl_default", str(ENV_FILE)
    return None, ""


def _usable(build: Path) -> bool:
    return (
        os.access(build / "bin" / "px4", os.X_OK)
        and (build / "etc" / "init.d-posix" / "rcS").is_file()
    )


def find_px4() -> Path | None:
    """The PX4 SITL build dir (holding bin/px4 and etc/), or None when there is none."""
    build, _ = _candidate()
    if build is not None and _usable(build):
        return build.resolve()
    return None


def skip_reason() -> str | None:
    """None when PX4 SITL can be launched here, else one sentence naming what is missing and the fix."""
    build, origin = _candidate()
    if build is None:
        return (
            "PX4 SITL build not found (no PX4_BUILD or PX4_SRC in the environment and no "
            f"{ENV_FILE}): build it with `{BUILD_HINT}`."
        )
    if not _usable(build):
        return (
            f"PX4 SITL build {build} (from {origin}) has no executable bin/px4 or no "
            f"etc/init.d-posix/rcS: (re)build it with `{BUILD_HINT}`."
        )
    if not os.access("/bin/sh", os.X_OK):
        return "PX4 SITL needs /bin/sh to run its startup script, and this machine has none."
    return None


def instance_free(instance: int) -> bool:
    """True when no px4 on this machine holds instance K's lock (/tmp/px4_lock-K)."""
    path = f"/tmp/px4_lock-{instance}"
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return True
    except OSError:
        return False
    try:
        fcntl.lockf(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)  # conflicts with px4's write lock
        return True
    except OSError:
        return False
    finally:
        os.close(fd)


def free_instances(n: int, *, start: int = 0) -> list[int]:
    """n instance numbers (start..9) that no px4 here uses now; ValueError if there are fewer.

    Racy by nature (another process may take one before you start it); start() re-checks.
    """
    free = [k for k in range(start, MAX_INSTANCE + 1) if instance_free(k)]
    if len(free) < n:
        raise ValueError(
            f"only {len(free)} free PX4 instance numbers in {start}..{MAX_INSTANCE}: {free}"
        )
    return free[:n]


def _fmt_param(value: float) -> str:
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, int):
        return str(value)
    return repr(float(value))


class Px4Sitl(SitlProcess):
    """One PX4 SITL process: SIH quadrotor (airframe 10040), headless, MAVLink on UDP.

    ``home`` is (lat deg, lon deg, alt m AMSL). ``keep_state=True`` keeps the working dir's params
    and dataman (stored mission) from a previous run of the same instance/workdir; otherwise the
    working dir is wiped before start. ``params`` are extra ``param set NAME VALUE`` applied at boot
    (before the simulator and commander start). ``ulog=False`` turns the ULog logger off
    (SDLOG_MODE -1); PX4's default logs from boot to first disarm into DIR/log.
    """

    def __init__(
        self,
        instance: int,
        *,
        home: tuple[float, float, float],
        workdir: Path,
        build: Path | None = None,
        keep_state: bool = False,
        params: Mapping[str, float] | None = None,
        ulog: bool = False,
        start_timeout: float = 30.0,
        stop_timeout: float = 10.0,
    ) -> None:
        if not isinstance(instance, int) or not 0 <= instance <= MAX_INSTANCE:
            raise ValueError(f"PX4 instance must be an int 0..{MAX_INSTANCE}, got {instance!r}")
        lat, lon, alt = (float(v) for v in home)
        if not (-85.0 <= lat <= 85.0 and -180.0 <= lon <= 180.0 and -420.0 <= alt <= 8848.0):
            raise ValueError(
                f"home {home!r} out of SIH's range (lat ±85, lon ±180, alt -420..8848 m)"
            )
        self.instance = instance
        self.sysid = instance + 1
        self.endpoint = f"udpin:127.0.0.1:{14540 + instance}"
        self.home = (lat, lon, alt)
        self.workdir = Path(workdir)
        self.rootfs = self.workdir / f"px4-{instance}"
        self.log_path = self.rootfs / "px4.log"
        self.keep_state = keep_state
        self.params = dict(params or {})
        self.ulog = ulog
        self.start_timeout = start_timeout
        self.stop_timeout = stop_timeout
        self._build = Path(build) if build is not None else None
        # The SIH airframe rcS starts (a subclass may fly another: tests/sitl/vehicle_types_sitl.py)
        self.autostart, self.sim_model = AUTOSTART_SIH_QUADX, "sihsim_quadx"
        self._proc: subprocess.Popen[bytes] | None = None
        self._log_file: IO[bytes] | None = None
        self.started_at: float | None = None  # time.monotonic() at launch

    # -- paths -------------------------------------------------------------------------------
    @property
    def lock_path(self) -> Path:
        return Path(f"/tmp/px4_lock-{self.instance}")

    @property
    def socket_path(self) -> Path:
        return Path(f"/tmp/px4-sock-{self.instance}")

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        if self.running():
            raise RuntimeError(f"PX4 instance {self.instance} is already running (pid {self.pid})")
        build = self._build or find_px4()
        if build is None:
            raise RuntimeError(skip_reason() or "PX4 SITL build not found")
        if not _usable(build):
            raise RuntimeError(
                f"PX4 SITL build {build} has no executable bin/px4 or no etc/init.d-posix/rcS: "
                f"(re)build it with `{BUILD_HINT}`"
            )
        airframe = build / "etc" / "init.d-posix" / "airframes" / f"{self.autostart}_{self.sim_model}"
        if not airframe.is_file():
            raise RuntimeError(f"PX4 build {build} has no airframe {airframe.name}")
        self._check_instance_free()

        if not self.keep_state and self.rootfs.exists():
            shutil.rmtree(self.rootfs)
        self.rootfs.mkdir(parents=True, exist_ok=True)
        self._write_rc_params()
        if self.log_path.exists():
            self.log_path.replace(self.log_path.with_suffix(".log.1"))

        lat, lon, _alt = self.home
        env = dict(os.environ)
        for key in (
            "PX4_SIM_SPEED_FACTOR",
            "PX4_GZ_STANDALONE",
            "PX4_SIM_HOSTNAME",
            "PX4_SIM_HOST_ADDR",
        ):
            env.pop(key, None)
        env.update(
            PX4_SYS_AUTOSTART=str(self.autostart),
            PX4_SIMULATOR="sihsim",
            PX4_SIM_MODEL=self.sim_model,
            PX4_HOME_LAT=str(round(lat * 1e7)),  # SIH_LOC_LAT0 is INT32 deg*1e7
            PX4_HOME_LON=str(round(lon * 1e7)),
            HEADLESS="1",
            # our px4-rc.params shadows etc/init.d-posix/px4-rc.params (rcS appends that dir to PATH)
            PATH=f"{self.rootfs}:{env.get('PATH', '/usr/bin:/bin')}",
        )
        cmd = [
            str(build / "bin" / "px4"),
            "-d",
            "-i",
            str(self.instance),
            "-w",
            str(self.rootfs),
            str(build / "etc"),
        ]
        self._log_file = open(self.log_path, "wb")
        self.started_at = time.monotonic()
        self._proc = subprocess.Popen(
            cmd,
            cwd=self.rootfs,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=self._log_file,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self._wait_started()

    def _check_instance_free(self) -> None:
        # PX4 holds an fcntl write lock on /tmp/px4_lock-K for as long as it runs.
        if not instance_free(self.instance):
            raise RuntimeError(
                f"PX4 instance {self.instance} is already in use on this machine (another px4 holds "
                f"{self.lock_path}); pick another instance number (free_instances()) or stop that px4"
            )

    def _write_rc_params(self) -> None:
        lines = [
            "#!/bin/sh",
            "# written by tests/sitl/px4_sitl.py; sourced by rcS",
            f"param set SIH_LOC_H0 {self.home[2]!r}",
        ]
        if not self.ulog:
            lines.append("param set SDLOG_MODE -1")
        for name, value in self.params.items():
            if not name.replace("_", "").isalnum():
                raise ValueError(f"bad PX4 parameter name {name!r}")
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"PX4 parameter {name} must be finite, got {value!r}")
            lines.append(f"param set {name} {_fmt_param(value)}")
        (self.rootfs / "px4-rc.params").write_text("\n".join(lines) + "\n")

    def _wait_started(self) -> None:
        deadline = time.monotonic() + self.start_timeout
        marker = b"Startup script returned successfully"
        while True:
            try:
                data = self.log_path.read_bytes()
            except OSError:
                data = b""
            if marker in data:
                return
            if self._proc is not None and self._proc.poll() is not None:
                rc = self._proc.returncode
                self._cleanup_files()
                raise RuntimeError(
                    f"PX4 instance {self.instance} exited with status {rc} during startup; "
                    f"log {self.log_path}:\n{self.log_tail()}"
                )
            if time.monotonic() > deadline:
                self.kill()
                raise RuntimeError(
                    f"PX4 instance {self.instance} not up after {self.start_timeout:.0f} s (no "
                    f"'{marker.decode()}'); killed. Log {self.log_path}:\n{self.log_tail()}"
                )
            time.sleep(0.1)

    def _after_exit(self) -> None:
        self._cleanup_files()

    def _cleanup_files(self) -> None:
        for path in (self.lock_path, self.socket_path):
            try:
                path.unlink()
            except FileNotFoundError:
                pass
            except OSError:
                pass

    def __repr__(self) -> str:
        state = f"pid {self.pid}" if self.running() else "stopped"
        return f"Px4Sitl(instance={self.instance}, sysid={self.sysid}, {self.endpoint}, {state})"

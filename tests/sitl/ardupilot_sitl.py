"""Launch real ArduCopter SITL instances (built-in multicopter physics, headless) for tests and recorders.

Standard library only (pymavlink is imported lazily by :meth:`ArduCopterSitl.connect`), no pytest.

    from tests.sitl.ardupilot_sitl import ArduCopterSitl, skip_reason
    if (why := skip_reason()) is None:
        with ArduCopterSitl(0, home=(-35.363261, 149.165230, 584.0, 353.0), workdir=tmp_path) as ac:
            conn = mavutil.mavlink_connection(ac.endpoint, source_system=250)

Where the build is: env ``ARDUCOPTER_BIN`` (the ``arducopter`` binary) and/or env ``ARDUPILOT_SRC``
(the checkout; the binary defaults to ``build/sitl/bin/arducopter`` in it, the tree to the one the
binary was built in), else ``.sitl/ardupilot.env`` at the repository root, written by
``scripts/sitl/build-ardupilot.sh``.

Facts this relies on (ArduCopter V4.8.0-dev 64a9c787, measured; see tests/sitl/ARDUPILOT_NOTES.md):
  * SERIAL0 defaults to ``tcp:0:wait``: the process binds 5760+10*instance, prints "Waiting for
    connection ...." and BLOCKS in accept() (0 % CPU, no sim time, nothing booted) until a TCP
    client connects. The launcher passes ``--serial0 tcp:0`` instead, so the boot clock starts at
    process start whether or not a GCS is connected, and ``start()`` never connects itself: it
    returns when the log says "SERIAL0 on TCP port" / the port is in LISTEN (~0.06 s).
  * The port serves ONE client at a time: a second client's connect() succeeds (kernel backlog)
    but it gets no bytes until the first disconnects; then it is served within ~30 ms. SERIAL1
    is ``tcp:2`` (5762+10*instance) and SERIAL2 ``tcp:3`` (5763+10*instance) for more clients.
  * ``--defaults .../copter.parm`` is required to fly headless: without it FRAME_CLASS is 0 and
    arming is refused forever ("PreArm: Motors: Check frame class and type"). With it nothing else
    is needed to arm in GUIDED and fly AUTO with no RC and no GCS heartbeat (FS_GCS_ENABLE is 0):
    SITL's built-in RC input holds throttle (ch3) at 1000 and the mode channel (ch5) at 1800.
    That ch5 is first read at ~2.65 s after start and selects FLTMODE6 (0 = STABILIZE): a mode
    set before then is ACKed, shows in HEARTBEAT, and is silently reverted. Set modes later, or
    pass params={"FLTMODE6": 4} to come up in GUIDED by itself at ~2.65 s.
  * ``-w`` (wipe=True) erases eeprom.bin (params AND stored mission) and reloads the defaults;
    without it params and the mission survive a stop/kill + restart in the same working dir
    (checked: a 3-item mission reads back after SIGKILL + restart with wipe=False, 0 with wipe).
  * SIGTERM: the scheduler exits cleanly ("Exitting", status 0) within milliseconds; SIGKILL is a
    crash. (From source, not exercised here: MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN makes arducopter
    execv() itself -- same pid, "-w" dropped -- so the TCP link drops and the port comes back.)
  * ``--speedup`` scales every boot time (x5: GPS at 2.0 s, STABILIZE-ready at 4.7 s wall).
  * Files in the working dir (cwd): eeprom.bin, logs/ (dataflash, ~70 kB/s; params
    LOG_BACKEND_TYPE=0 turns it off), terrain/, plus this module's arducopter.log (+ .log.1).

Each instance gets its own working dir ``workdir/arducopter-<instance>`` (so instances sharing a
``workdir`` never share an eeprom.bin), holding ``arducopter.log`` (stdout+stderr).
"""

from __future__ import annotations

import math
import os
import subprocess
import time
from collections.abc import Mapping
from pathlib import Path

from sitl_process import REPO_ROOT, SitlProcess, read_env_file

ENV_FILE = REPO_ROOT / ".sitl" / "ardupilot.env"
BUILD_HINT = "ARDUPILOT_SRC=/path/to/ardupilot-checkout scripts/sitl/build-ardupilot.sh"
BASE_PORT = 5760
MAX_INSTANCE = 50
DEFAULTS_REL = Path("Tools") / "autotest" / "default_params" / "copter.parm"
BIN_REL = Path("build") / "sitl" / "bin" / "arducopter"
_READY_MARKER = b"SERIAL0 on TCP port"


def _src_of_binary(binary: Path) -> Path | None:
    """The checkout a binary at <src>/build/sitl/bin/arducopter lives in, if it looks like one."""
    try:
        src = binary.resolve().parents[3]
    except IndexError:
        return None
    return src if (src / DEFAULTS_REL).is_file() else None


def _candidate() -> tuple[Path | None, Path | None, str]:
    """(binary, source tree, where they came from); either may be None."""
    env_bin, env_src = os.environ.get("ARDUCOPTER_BIN"), os.environ.get("ARDUPILOT_SRC")
    origin = "env " + " and ".join(n for n, v in (("ARDUCOPTER_BIN", env_bin), ("ARDUPILOT_SRC", env_src)) if v)
    if not (env_bin or env_src):
        env = read_env_file(ENV_FILE)
        env_bin, env_src = env.get("ARDUCOPTER_BIN"), env.get("ARDUPILOT_SRC")
        origin = str(ENV_FILE)
        if not (env_bin or env_src):
            return None, None, ""
    src = Path(env_src) if env_src else None
    binary = Path(env_bin) if env_bin else (src / BIN_REL if src is not None else None)
    if src is None and binary is not None:
        src = _src_of_binary(binary)
    return binary, src, origin


def _binary_ok(binary: Path | None) -> bool:
    return binary is not None and binary.is_file() and os.access(binary, os.X_OK)


def _src_ok(src: Path | None) -> bool:
    return src is not None and (src / DEFAULTS_REL).is_file()


def find_arducopter() -> tuple[Path, Path] | None:
    """(arducopter binary, ArduPilot source tree), or None when there is no usable build."""
    binary, src, _ = _candidate()
    if _binary_ok(binary) and _src_ok(src):
        return binary.resolve(), src.resolve()  # type: ignore[union-attr]
    return None


def skip_reason() -> str | None:
    """None when ArduCopter SITL can be launched here, else one sentence naming what is missing and the fix."""
    binary, src, origin = _candidate()
    if binary is None and src is None:
        return (
            "ArduCopter SITL build not found (no ARDUCOPTER_BIN or ARDUPILOT_SRC in the environment "
            f"and no {ENV_FILE}): build it with `{BUILD_HINT}`."
        )
    if not _binary_ok(binary):
        return (
            f"ArduCopter SITL binary {binary} (from {origin}) is missing or not executable: "
            f"(re)build it with `{BUILD_HINT}`."
        )
    if src is None:
        return (
            f"no ArduPilot source tree known for binary {binary} (from {origin}; its copter.parm "
            f"defaults are needed): set ARDUPILOT_SRC to the checkout it was built from."
        )
    if not _src_ok(src):
        return (
            f"ArduPilot source tree {src} (from {origin}) has no {DEFAULTS_REL}: set ARDUPILOT_SRC to "
            f"the checkout the binary was built from, or rerun `{BUILD_HINT}`."
        )
    return None


def _listening(port: int) -> bool:
    """Whether some socket is in LISTEN on TCP `port` (Linux /proc; False where unreadable)."""
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) > 3 and fields[3] == "0A" and int(fields[1].rsplit(":", 1)[1], 16) == port:
                return True
    return False


class ArduCopterSitl(SitlProcess):
    """One arducopter SITL process: MAVLink 2 on TCP 5760+10*instance, sysid instance+1.

    ``home`` is (lat deg, lon deg, alt m AMSL, heading deg). ``wipe=True`` starts from a wiped
    eeprom (defaults file params, no mission); ``wipe=False`` keeps params and the stored mission
    of a previous run in the same working dir. ``model`` is the SITL frame ("+" quad; "quad" is the
    same physics, "x" an X quad). ``params`` are extra parameter defaults written to
    ``<rundir>/extra.parm`` and loaded after copter.parm (``--defaults a,b``); like every defaults
    file they do not override a value already saved in eeprom.bin (wipe=False), e.g.
    ``{"LOG_BACKEND_TYPE": 0}`` stops the ~70 kB/s dataflash log. ``extra_args`` go to arducopter
    verbatim.
    """

    def __init__(
        self,
        instance: int,
        *,
        home: tuple[float, float, float, float],
        workdir: Path,
        speedup: float = 1.0,
        wipe: bool = True,
        binary: Path | None = None,
        model: str = "+",
        params: Mapping[str, float] | None = None,
        extra_args: tuple[str, ...] = (),
        start_timeout: float = 30.0,
        stop_timeout: float = 10.0,
    ) -> None:
        if not isinstance(instance, int) or not 0 <= instance <= MAX_INSTANCE:
            raise ValueError(f"ArduCopter instance must be an int 0..{MAX_INSTANCE}, got {instance!r}")
        lat, lon, alt, hdg = (float(v) for v in home)
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and -420.0 <= alt <= 9000.0
                and math.isfinite(hdg)):
            raise ValueError(f"home {home!r} must be (lat ±90, lon ±180, alt -420..9000 m, finite heading)")
        if not (math.isfinite(speedup) and speedup > 0):
            raise ValueError(f"speedup must be > 0, got {speedup!r}")
        self.instance = instance
        self.sysid = instance + 1
        self.port = BASE_PORT + 10 * instance
        self.endpoint = f"tcp:127.0.0.1:{self.port}"
        self.home = (lat, lon, alt, hdg)
        self.workdir = Path(workdir)
        self.rundir = self.workdir / f"arducopter-{instance}"
        self.log_path = self.rundir / "arducopter.log"
        self.speedup = float(speedup)
        self.wipe = wipe
        self.model = model
        self.params = dict(params or {})
        for name, value in self.params.items():
            if not (name and name.replace("_", "").isalnum() and name.upper() == name and len(name) <= 16):
                raise ValueError(f"bad ArduPilot parameter name {name!r}")
            if not math.isfinite(float(value)):
                raise ValueError(f"parameter {name} must be finite, got {value!r}")
        self.extra_args = tuple(extra_args)
        self.start_timeout = start_timeout
        self.stop_timeout = stop_timeout
        self._binary = Path(binary) if binary is not None else None
        self.defaults_rel = DEFAULTS_REL  # relative to the ArduPilot tree (another vehicle's: a subclass)
        self._proc: subprocess.Popen[bytes] | None = None
        self._log_file = None
        self.started_at: float | None = None  # time.monotonic() at launch
        self.command: list[str] = []

    def _resolve(self) -> tuple[Path, Path]:
        found = find_arducopter()
        if self._binary is not None:
            binary = self._binary
            src = _src_of_binary(binary) or (found[1] if found else None)
            if not _binary_ok(binary):
                raise RuntimeError(f"arducopter binary {binary} is missing or not executable")
            if not _src_ok(src):
                raise RuntimeError(
                    f"no ArduPilot tree with {DEFAULTS_REL} for binary {binary}: set ARDUPILOT_SRC")
            return binary, src  # type: ignore[return-value]
        if found is None:
            raise RuntimeError(skip_reason() or "ArduCopter SITL build not usable")
        return found

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        """Launch and return once TCP 5760+10*instance listens (boot goes on in the background)."""
        if self.running():
            raise RuntimeError(f"ArduCopter instance {self.instance} is already running (pid {self.pid})")
        binary, src = self._resolve()
        if _listening(self.port):
            raise RuntimeError(
                f"TCP port {self.port} (ArduCopter instance {self.instance}) is already in use, likely by "
                "another arducopter: pick another instance number or stop that process")
        self.rundir.mkdir(parents=True, exist_ok=True)
        if self.log_path.exists():
            self.log_path.replace(self.log_path.with_suffix(".log.1"))
        defaults = [str(src / self.defaults_rel)]
        if self.params:
            extra = self.rundir / "extra.parm"
            extra.write_text("# written by tests/sitl/ardupilot_sitl.py\n"
                             + "".join(f"{k} {float(v)!r}\n" for k, v in self.params.items()))
            defaults.append(str(extra))
        lat, lon, alt, hdg = self.home
        self.command = [
            str(binary),
            "-I", str(self.instance),
            "--sysid", str(self.sysid),
            "--home", f"{lat:.8f},{lon:.8f},{alt:.3f},{hdg:.2f}",
            "--model", self.model,
            "--speedup", f"{self.speedup:g}",
            "--defaults", ",".join(defaults),
            "--serial0", "tcp:0",  # not the default tcp:0:wait, which blocks boot until a client connects
            *(["-w"] if self.wipe else []),  # "-w", not "--wipe": only "-w" is dropped on a reboot
            *self.extra_args,
        ]
        self._log_file = open(self.log_path, "wb")
        self.started_at = time.monotonic()
        self._proc = subprocess.Popen(
            self.command, cwd=self.rundir, stdin=subprocess.DEVNULL, stdout=self._log_file,
            stderr=subprocess.STDOUT, start_new_session=True,
        )
        self._wait_listening()

    def _wait_listening(self) -> None:
        deadline = time.monotonic() + self.start_timeout
        while True:
            try:
                data = self.log_path.read_bytes()
            except OSError:
                data = b""
            if _READY_MARKER in data or _listening(self.port):
                return
            if self._proc is not None and self._proc.poll() is not None:
                rc = self._proc.returncode
                self._reap()
                raise RuntimeError(
                    f"ArduCopter instance {self.instance} exited with status {rc} during startup; "
                    f"log {self.log_path}:\n{self.log_tail()}")
            if time.monotonic() > deadline:
                self.kill()
                raise RuntimeError(
                    f"ArduCopter instance {self.instance} did not listen on TCP {self.port} within "
                    f"{self.start_timeout:.0f} s; killed. Log {self.log_path}:\n{self.log_tail()}")
            time.sleep(0.05)

    # -- diagnostics -------------------------------------------------------------------------
    def __repr__(self) -> str:
        state = f"pid {self.pid}" if self.running() else "stopped"
        return f"ArduCopterSitl(instance={self.instance}, sysid={self.sysid}, {self.endpoint}, {state})"

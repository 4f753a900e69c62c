"""Launch the other vehicle types' SITL: ArduPlane, its QuadPlane and Rover (ArduPilot), PX4 SIH airplane and
tailsitter -- the way ``ardupilot_sitl.ArduCopterSitl`` and ``px4_sitl.Px4Sitl`` launch theirs.

Standard library only, no pytest (as the launchers it extends).

    from vehicle_types_sitl import ArduPilotVehicleSitl, Px4SihSitl
    with ArduPilotVehicleSitl("plane", 0, home=(47.397742, 8.545594, 488.0, 0.0), workdir=d) as ap:
        conn = ap.connect()
    with Px4SihSitl("airplane", 0, home=(47.397742, 8.545594, 488.0), workdir=d) as px4:
        conn = px4.connect()

Where the builds are: ``.sitl/ardupilot.env`` (``ARDUPLANE_BIN`` / ``ARDUROVER_BIN``, written by
``scripts/sitl/build-ardupilot.sh`` with ``SITL_VEHICLES`` containing plane / rover) or env vars
of the same names; ``ARDUPILOT_SRC`` for the defaults files. PX4: as ``px4_sitl`` (one build,
``px4_sitl_default``, holds all SIH airframes: nothing is rebuilt per type). ``Px4SihSitl(...,
sih_fw_fix=True)`` takes instead the build with PX4 PR #24034's SIH fix
(scripts/sitl/px4-sih-fw-fix.patch): env ``PX4_FW_BUILD``, else ``PX4_FW_BUILD`` in
``.sitl/px4.env`` (``PX4_SIH_FW_FIX=1 scripts/sitl/build-px4.sh`` writes it).

Facts (measured 2026-12-24, see tests/sitl/ARDUPILOT_NOTES.md, PX4_NOTES.md and
docs/vehicle-types-firmware.md):
  * ArduPlane: ``--model plane --defaults Tools/autotest/models/plane.parm`` (what
    Tools/autotest/pysim/vehicleinfo.py gives frame "plane"); the QuadPlane: the same binary,
    ``--model quadplane --defaults Tools/autotest/default_params/quadplane.parm`` (frame
    "quadplane"); Rover: ``--model rover --defaults
    Tools/autotest/default_params/rover.parm``. Same TCP port scheme as ArduCopter
    (5760+10*instance, ``--serial0 tcp:0`` so boot does not wait for a client).
  * PX4 SIH fixed wing = airframe 10041 ``sihsim_airplane``, tailsitter = 10042 ``sihsim_xvert``:
    rcS takes ``PX4_SYS_AUTOSTART`` (the airframe number) before ``PX4_SIM_MODEL``; both are in
    the v1.15.2 px4_sitl_default build's ROMFS.
"""

from __future__ import annotations

import os
from pathlib import Path

import ardupilot_sitl
import px4_sitl
from sitl_process import read_env_file

#: ArduPilot vehicle -> (env key of the binary, binary under build/sitl/bin, SITL --model,
#: defaults file relative to the source tree)
ARDUPILOT_VEHICLES: dict[str, tuple[str, str, str, Path]] = {
    "copter": ("ARDUCOPTER_BIN", "arducopter", "+",
               Path("Tools") / "autotest" / "default_params" / "copter.parm"),
    "plane": ("ARDUPLANE_BIN", "arduplane", "plane", Path("Tools") / "autotest" / "models" / "plane.parm"),
    # the ArduPlane binary as a QuadPlane (Q_ENABLE 1, four lift motors): vehicleinfo.py's frame
    # "quadplane" is --model quadplane with default_params/quadplane.parm alone
    "quadplane": ("ARDUPLANE_BIN", "arduplane", "quadplane",
                  Path("Tools") / "autotest" / "default_params" / "quadplane.parm"),
    "rover": ("ARDUROVER_BIN", "ardurover", "rover",
              Path("Tools") / "autotest" / "default_params" / "rover.parm"),
}

#: PX4 SIH airframes in the v1.15.2 ROMFS (etc/init.d-posix/airframes/<N>_<model>)
PX4_SIH_AIRFRAMES: dict[str, tuple[int, str]] = {
    "quadx": (10040, "sihsim_quadx"),
    "airplane": (10041, "sihsim_airplane"),
    "xvert": (10042, "sihsim_xvert"),
}


def find_px4_fw_build() -> Path | None:
    """The PX4 build patched with scripts/sitl/px4-sih-fw-fix.patch (its SIH airplane flies), or
    None: env ``PX4_FW_BUILD``, else ``PX4_FW_BUILD`` in ``.sitl/px4.env``."""
    s = os.environ.get("PX4_FW_BUILD") or read_env_file(px4_sitl.ENV_FILE).get("PX4_FW_BUILD")
    if not s:
        return None
    build = Path(s)
    return build.resolve() if px4_sitl._usable(build) else None


def find_ardupilot_vehicle(vehicle: str) -> tuple[Path, Path] | None:
    """(binary, source tree) of an ArduPilot SITL vehicle ("copter", "plane", "quadplane",
    "rover"), or None."""
    key, name, _model, defaults = ARDUPILOT_VEHICLES[vehicle]
    env = read_env_file(ardupilot_sitl.ENV_FILE)
    src_s = os.environ.get("ARDUPILOT_SRC") or env.get("ARDUPILOT_SRC")
    bin_s = os.environ.get(key) or env.get(key)
    src = Path(src_s) if src_s else None
    binary = Path(bin_s) if bin_s else (src / "build" / "sitl" / "bin" / name if src else None)
    if binary is None or not (binary.is_file() and os.access(binary, os.X_OK)):
        return None
    if src is None:
        src = binary.resolve().parents[3]
    if not (src / defaults).is_file():
        return None
    return binary.resolve(), src.resolve()


class ArduPilotVehicleSitl(ardupilot_sitl.ArduCopterSitl):
    """An ArduPlane (fixed-wing or QuadPlane) / Rover (or ArduCopter) SITL process; otherwise as
    :class:`ArduCopterSitl` (``rundir`` is ``workdir/ardu<vehicle>-<instance>``)."""

    def __init__(self, vehicle: str, instance: int, **kwargs: object) -> None:
        if vehicle not in ARDUPILOT_VEHICLES:
            raise ValueError(f"vehicle must be one of {sorted(ARDUPILOT_VEHICLES)}, got {vehicle!r}")
        kwargs.setdefault("model", ARDUPILOT_VEHICLES[vehicle][2])
        super().__init__(instance, **kwargs)
        self.vehicle = vehicle
        self.rundir = self.workdir / f"ardu{vehicle}-{instance}"
        self.log_path = self.rundir / f"ardu{vehicle}.log"
        self.defaults_rel = ARDUPILOT_VEHICLES[vehicle][3]

    def _resolve(self) -> tuple[Path, Path]:
        """This vehicle's binary and tree (ArduCopterSitl.start launches it as it launches
        ArduCopter, with this vehicle's defaults file)."""
        found = find_ardupilot_vehicle(self.vehicle)
        if found is None:
            raise RuntimeError(
                f"no Ardu{self.vehicle} SITL build: run SITL_VEHICLES={self.vehicle} "
                f"{ardupilot_sitl.BUILD_HINT}")
        return self._binary or found[0], found[1]

    def __repr__(self) -> str:
        state = f"pid {self.pid}" if self.running() else "stopped"
        return f"ArduPilotVehicleSitl({self.vehicle}, instance={self.instance}, {self.endpoint}, {state})"


class Px4SihSitl(px4_sitl.Px4Sitl):
    """A PX4 SIH process of any SIH airframe ("quadx", "airplane", "xvert"); otherwise as
    :class:`Px4Sitl`. ``sih_fw_fix=True``: the build from :func:`find_px4_fw_build` (v1.15.2 with
    the upstream SIH fix; plain v1.15.2's airplane and tailsitter do not fly) unless ``build`` is
    given."""

    def __init__(self, airframe: str, instance: int, *, sih_fw_fix: bool = False, **kwargs: object) -> None:
        if airframe not in PX4_SIH_AIRFRAMES:
            raise ValueError(f"airframe must be one of {sorted(PX4_SIH_AIRFRAMES)}, got {airframe!r}")
        if sih_fw_fix and kwargs.get("build") is None:
            fw_build = find_px4_fw_build()
            if fw_build is None:
                raise RuntimeError("no PX4 build with the SIH fix: set PX4_FW_BUILD or run "
                                   "PX4_SIH_FW_FIX=1 PX4_SRC=/path/to/copy-of-v1.15.2 scripts/sitl/build-px4.sh")
            kwargs["build"] = fw_build
        super().__init__(instance, **kwargs)  # type: ignore[arg-type]
        self.sih_fw_fix = sih_fw_fix
        self.airframe = airframe
        self.autostart, self.sim_model = PX4_SIH_AIRFRAMES[airframe]

    def __repr__(self) -> str:
        state = f"pid {self.pid}" if self.running() else "stopped"
        return f"Px4SihSitl({self.airframe}, instance={self.instance}, {self.endpoint}, {state})"

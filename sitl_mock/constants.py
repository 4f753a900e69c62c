"""The mock's own constants: which autopilot it imitates, its flight modes, and their numbering.

MAVLink's enums are not here: they are generated from pymavlink into :mod:`sitl_mock.mavlink_vocab`
(ArduCopter's ``COPTER_MODE`` too, which the ardupilotmega dialect defines). What stays is what
MAVLink does not define: the flavour, the flavour-neutral :class:`FlightMode`, and PX4's main/sub
mode packed in ``custom_mode`` (``px4_custom_mode.h``, no MAVLink enum).
"""

from __future__ import annotations

import enum

from .mavlink_vocab import CopterMode, MavType, PlaneMode, RoverMode


class Flavour(enum.Enum):
    """Which autopilot a vehicle imitates on the wire."""

    ARDUPILOT = "ardupilot"
    PX4 = "px4"


class Airframe(enum.Enum):
    """What the vehicle is: how it flies (or drives), and with ArduPilot which firmware
    (ArduCopter, ArduPlane, Rover: each numbers its modes its own way)."""

    COPTER = "copter"
    """A multicopter: hovers, turns on the spot, lands."""
    PLANE = "plane"
    """A fixed-wing aircraft: always moving at its cruise speed, turns on ``turn_radius_m``,
    circles where a copter would hover, never lands by itself (RTL circles home)."""
    ROVER = "rover"
    """A ground rover: on the ground (altitude 0), stops where it holds, no takeoff."""
    VTOL = "vtol"
    """ArduPlane's QuadPlane: takes off and lands vertically on its lift motors, flies between
    waypoints as a plane, circles as a plane at a NAV_LOITER_* unless a DO_VTOL_TRANSITION put
    it in VTOL flight, where it hovers; QLAND lands it where it is (ArduPilot only)."""

    @property
    def mav_type(self) -> int:
        """Its HEARTBEAT ``type`` (a QuadPlane's is FIXED_WING: ``Q_MAV_TYPE`` 0, the default,
        ``QuadPlane::get_mav_type``; measured on SITL ``--model quadplane``)."""
        return {Airframe.COPTER: MavType.QUADROTOR, Airframe.PLANE: MavType.FIXED_WING,
                Airframe.ROVER: MavType.GROUND_ROVER, Airframe.VTOL: MavType.FIXED_WING}[self]

    @property
    def is_arduplane(self) -> bool:
        """Flown by ArduPlane (its mode numbers, its mission storage)."""
        return self in (Airframe.PLANE, Airframe.VTOL)


class FlightMode(enum.Enum):
    """Flavour-neutral flight modes; each flavour maps them to its own numbering."""

    STABILIZE = "STABILIZE"
    GUIDED = "GUIDED"
    AUTO = "AUTO"
    LOITER = "LOITER"
    RTL = "RTL"
    LAND = "LAND"
    TAKEOFF = "TAKEOFF"
    BRAKE = "BRAKE"
    """ArduCopter only: stop and hold where it is (Mode::Number::BRAKE)."""
    HOLD = "HOLD"
    """Rover only: stop where it is (Rover's Mode::Number::HOLD)."""


class Px4MainMode(enum.IntEnum):
    """PX4 ``custom_mode`` main mode (bits 16..23), from PX4's ``px4_custom_mode.h``."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class Px4AutoSubMode(enum.IntEnum):
    """PX4 ``custom_mode`` sub mode of AUTO (bits 24..31)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


def px4_custom_mode(main: Px4MainMode, sub: int = 0) -> int:
    """Pack a PX4 main/sub mode into HEARTBEAT/SET_MODE ``custom_mode`` (``union px4_custom_mode``)."""
    return (int(main) << 16) | (int(sub) << 24)


_ARDUPILOT_MODES: dict[FlightMode, int] = {
    FlightMode.STABILIZE: CopterMode.STABILIZE,
    FlightMode.GUIDED: CopterMode.GUIDED,
    FlightMode.AUTO: CopterMode.AUTO,
    FlightMode.LOITER: CopterMode.LOITER,
    FlightMode.RTL: CopterMode.RTL,
    FlightMode.LAND: CopterMode.LAND,
    FlightMode.BRAKE: CopterMode.BRAKE,
    # ArduCopter has no takeoff mode: a takeoff happens in GUIDED (or AUTO).
}

# ArduPlane (PLANE_MODE): it boots in MANUAL (the mock's STABILIZE); LOITER circles; it has no
# LAND or BRAKE (QLAND is a quadplane's).
_ARDUPLANE_MODES: dict[FlightMode, int] = {
    FlightMode.STABILIZE: PlaneMode.MANUAL,
    FlightMode.GUIDED: PlaneMode.GUIDED,
    FlightMode.AUTO: PlaneMode.AUTO,
    FlightMode.LOITER: PlaneMode.LOITER,
    FlightMode.RTL: PlaneMode.RTL,
    FlightMode.TAKEOFF: PlaneMode.TAKEOFF,
}
# A QuadPlane has ArduPlane's modes and its Q modes: QLAND lands where it is.
_QUADPLANE_MODES: dict[FlightMode, int] = {**_ARDUPLANE_MODES, FlightMode.LAND: PlaneMode.QLAND}

# Rover (ROVER_MODE): MANUAL at boot; HOLD stops it.
_ARDUROVER_MODES: dict[FlightMode, int] = {
    FlightMode.STABILIZE: RoverMode.MANUAL,
    FlightMode.GUIDED: RoverMode.GUIDED,
    FlightMode.AUTO: RoverMode.AUTO,
    FlightMode.LOITER: RoverMode.LOITER,
    FlightMode.RTL: RoverMode.RTL,
    FlightMode.HOLD: RoverMode.HOLD,
}

_PX4_MODES: dict[FlightMode, int] = {
    FlightMode.STABILIZE: px4_custom_mode(Px4MainMode.STABILIZED),
    FlightMode.GUIDED: px4_custom_mode(Px4MainMode.OFFBOARD),
    FlightMode.AUTO: px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.MISSION),
    FlightMode.LOITER: px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER),
    FlightMode.RTL: px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.RTL),
    FlightMode.LAND: px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND),
    FlightMode.TAKEOFF: px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF),
}


def _table(flavour: Flavour, airframe: Airframe) -> dict[FlightMode, int]:
    if flavour is Flavour.PX4:
        return _PX4_MODES  # PX4 numbers its modes alike for every airframe
    return {Airframe.COPTER: _ARDUPILOT_MODES, Airframe.PLANE: _ARDUPLANE_MODES,
            Airframe.ROVER: _ARDUROVER_MODES, Airframe.VTOL: _QUADPLANE_MODES}[airframe]


def custom_mode_of(flavour: Flavour, mode: FlightMode,
                   airframe: Airframe = Airframe.COPTER) -> int:
    """The HEARTBEAT ``custom_mode`` a flavour reports for ``mode``."""
    table = _table(flavour, airframe)
    if mode not in table:
        # ArduCopter reports a GUIDED takeoff as GUIDED.
        return table[FlightMode.GUIDED]
    return table[mode]


def mode_from_custom(flavour: Flavour, custom_mode: int,
                     airframe: Airframe = Airframe.COPTER) -> FlightMode | None:
    """The flight mode a flavour's ``custom_mode`` number means, or None if the mock lacks it.

    For PX4 only the main mode and (for AUTO) the sub mode count; the low 16 bits are ignored.
    """
    if flavour is Flavour.ARDUPILOT:
        table = _table(flavour, airframe)
        key = int(custom_mode)
    else:
        table = _PX4_MODES
        main = (int(custom_mode) >> 16) & 0xFF
        sub = (int(custom_mode) >> 24) & 0xFF if main == Px4MainMode.AUTO else 0
        key = px4_custom_mode(Px4MainMode(main), sub) if main in Px4MainMode._value2member_map_ else -1
    for mode, number in table.items():
        if number == key:
            return mode
    return None

"""The mock's own constants: which autopilot it imitates, its flight modes, and their numbering.

MAVLink's enums are not here: they are generated from pymavlink into :mod:`sitl_mock.mavlink_vocab`
(ArduCopter's ``COPTER_MODE`` too, which the ardupilotmega dialect defines). What stays is what
MAVLink does not define: the flavour, the flavour-neutral :class:`FlightMode`, and PX4's main/sub
mode packed in ``custom_mode`` (``px4_custom_mode.h``, no MAVLink enum).
"""

from __future__ import annotations

import enum

from .mavlink_vocab import CopterMode


class Flavour(enum.Enum):
    """Which autopilot a vehicle imitates on the wire."""

    ARDUPILOT = "ardupilot"
    PX4 = "px4"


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

_PX4_MODES: dict[FlightMode, int] = {
    FlightMode.STABILIZE: px4_custom_mode(Px4MainMode.STABILIZED),
    FlightMode.GUIDED: px4_custom_mode(Px4MainMode.OFFBOARD),
    FlightMode.AUTO: px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.MISSION),
    FlightMode.LOITER: px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER),
    FlightMode.RTL: px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.RTL),
    FlightMode.LAND: px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND),
    FlightMode.TAKEOFF: px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF),
}


def custom_mode_of(flavour: Flavour, mode: FlightMode) -> int:
    """The HEARTBEAT ``custom_mode`` a flavour reports for ``mode``."""
    table = _ARDUPILOT_MODES if flavour is Flavour.ARDUPILOT else _PX4_MODES
    if mode not in table:
        # ArduCopter reports a GUIDED takeoff as GUIDED.
        return table[FlightMode.GUIDED]
    return table[mode]


def mode_from_custom(flavour: Flavour, custom_mode: int) -> FlightMode | None:
    """The flight mode a flavour's ``custom_mode`` number means, or None if the mock lacks it.

    For PX4 only the main mode and (for AUTO) the sub mode count; the low 16 bits are ignored.
    """
    if flavour is Flavour.ARDUPILOT:
        table = _ARDUPILOT_MODES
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

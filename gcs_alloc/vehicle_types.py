"""What kind of vehicle a system is, and what that changes: modes, missions, costs.

What this is for: a multicopter hovers and turns on the spot; a fixed-wing aircraft cannot stop
and circles where a copter would hold; a VTOL takes off and lands like a copter and cruises like
a plane; a rover (or boat) never leaves the ground. The daemon learns which one a system is from
its HEARTBEAT (``type``, MAV_TYPE) and the configuration may say it instead
(``[fleet.vehicle_type]``). :func:`vehicle_type_of` reads MAV_TYPE; :func:`ardupilot_modes`
gives the ``custom_mode`` numbers of the ArduPilot firmware that flies each type (ArduCopter,
ArduPlane, Rover number their modes differently; PX4 numbers its modes alike for every type).

What it must not do: no I/O, no clock. Pure values from MAVLink numbers.

The numbers are ardupilotmega.xml's COPTER_MODE, PLANE_MODE and ROVER_MODE; which mode does a
hold, a return and a landing for each type is from the firmware (``ArduPlane/mode.h``,
``Rover/mode.h``: docs/vehicle-types-firmware.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Final

from gcs_alloc.mavlink_vocab import CopterMode, MavType, PlaneMode, RoverMode

__all__ = [
    "ArduPilotModes",
    "VehicleType",
    "ardupilot_modes",
    "vehicle_type_of",
]


class VehicleType(StrEnum):
    """The kinds of vehicle the daemon plans for. Values appear in the config and the logs."""

    COPTER = "copter"
    """Multirotor or helicopter: takes off vertically, hovers, turns on the spot."""
    PLANE = "plane"
    """Fixed-wing aircraft: takes off along a climb-out, cannot hover (it circles), turns on a
    radius."""
    VTOL = "vtol"
    """Takes off and lands vertically, cruises as a fixed-wing aircraft (tailsitter, tiltrotor,
    quadplane)."""
    ROVER = "rover"
    """Ground rover or surface boat: no takeoff, no altitude, stops where it is told to hold."""

    @property
    def airborne(self) -> bool:
        """Whether it flies (a takeoff, an altitude at each task)."""
        return self is not VehicleType.ROVER


_BY_MAV_TYPE: Final[Mapping[int, VehicleType]] = {
    MavType.FIXED_WING: VehicleType.PLANE,
    MavType.QUADROTOR: VehicleType.COPTER,
    MavType.COAXIAL: VehicleType.COPTER,
    MavType.HELICOPTER: VehicleType.COPTER,
    MavType.HEXAROTOR: VehicleType.COPTER,
    MavType.OCTOROTOR: VehicleType.COPTER,
    MavType.TRICOPTER: VehicleType.COPTER,
    MavType.DODECAROTOR: VehicleType.COPTER,
    MavType.DECAROTOR: VehicleType.COPTER,
    MavType.GENERIC_MULTIROTOR: VehicleType.COPTER,
    MavType.GROUND_ROVER: VehicleType.ROVER,
    MavType.SURFACE_BOAT: VehicleType.ROVER,
    # 19..25: the VTOL types (22 is VTOL_FIXEDROTOR in newer MAVLink, PX4's standard VTOL;
    # this pymavlink still calls 22..25 RESERVED); 47: gyrodyne.
    MavType.VTOL_DUOROTOR: VehicleType.VTOL,
    MavType.VTOL_QUADROTOR: VehicleType.VTOL,
    MavType.VTOL_TILTROTOR: VehicleType.VTOL,
    MavType.VTOL_RESERVED2: VehicleType.VTOL,
    MavType.VTOL_RESERVED3: VehicleType.VTOL,
    MavType.VTOL_RESERVED4: VehicleType.VTOL,
    MavType.VTOL_RESERVED5: VehicleType.VTOL,
    MavType.VTOL_GYRODYNE: VehicleType.VTOL,
}


def vehicle_type_of(mav_type: int) -> VehicleType | None:
    """The :class:`VehicleType` a HEARTBEAT's ``type`` (MAV_TYPE) names, or None for any other
    (GENERIC, a GCS, a gimbal, a submarine...): the caller decides what an unknown type is.

    >>> vehicle_type_of(1), vehicle_type_of(2), vehicle_type_of(10), vehicle_type_of(20)
    (<VehicleType.PLANE: 'plane'>, <VehicleType.COPTER: 'copter'>, \
<VehicleType.ROVER: 'rover'>, <VehicleType.VTOL: 'vtol'>)
    >>> vehicle_type_of(0) is None
    True
    """
    return _BY_MAV_TYPE.get(int(mav_type))


@dataclass(frozen=True, slots=True, kw_only=True)
class ArduPilotModes:
    """The ``custom_mode`` numbers one ArduPilot firmware uses for what the daemon commands.

    ``hold`` stops where it is (Copter BRAKE, Plane LOITER: it circles, Rover HOLD); ``land``
    is None where the firmware cannot land where it is (a fixed-wing plane without VTOL
    motors, a rover).
    """

    auto: int
    guided: int
    rtl: int
    hold: int
    land: int | None
    names: Mapping[int, str]

    def __post_init__(self) -> None:  # plain ints, whatever enum the numbers came from
        for name in ("auto", "guided", "rtl", "hold", "land"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, int(value))


def _names(enum: type[CopterMode | PlaneMode | RoverMode]) -> dict[int, str]:
    return {int(m): m.name for m in enum}


_ARDUCOPTER: Final = ArduPilotModes(
    auto=CopterMode.AUTO, guided=CopterMode.GUIDED, rtl=CopterMode.RTL,
    hold=CopterMode.BRAKE, land=CopterMode.LAND, names=_names(CopterMode))
_ARDUPLANE: Final = ArduPilotModes(
    auto=PlaneMode.AUTO, guided=PlaneMode.GUIDED, rtl=PlaneMode.RTL,
    hold=PlaneMode.LOITER, land=None, names=_names(PlaneMode))
# A quadplane is ArduPlane too: QLAND lands where it is, vertically.
_ARDUPLANE_VTOL: Final = replace(_ARDUPLANE, land=PlaneMode.QLAND)
_ARDUROVER: Final = ArduPilotModes(
    auto=RoverMode.AUTO, guided=RoverMode.GUIDED, rtl=RoverMode.RTL,
    hold=RoverMode.HOLD, land=None, names=_names(RoverMode))


def ardupilot_modes(vehicle_type: VehicleType) -> ArduPilotModes:
    """The mode numbers of the ArduPilot firmware that flies ``vehicle_type``.

    >>> ardupilot_modes(VehicleType.PLANE).auto, ardupilot_modes(VehicleType.COPTER).auto
    (10, 3)
    """
    return {VehicleType.COPTER: _ARDUCOPTER, VehicleType.PLANE: _ARDUPLANE,
            VehicleType.VTOL: _ARDUPLANE_VTOL, VehicleType.ROVER: _ARDUROVER}[vehicle_type]

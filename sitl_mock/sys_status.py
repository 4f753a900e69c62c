"""SYS_STATUS sensor bits as each firmware sets them: what a GCS's health and fence displays read.

A GCS reads three bitmasks of MAV_SYS_STATUS_SENSOR: *present*, *enabled* and *health*. MAVProxy's
fence module says "fence breach" when the GEOFENCE health bit drops (it starts out healthy),
"fence present"/"fence enabled" when those bits appear; its console colours AHRS, GPS, RC, LOG,
PRE (pre-arm) and others from the three; QGroundControl does likewise. So the bits are given as
the SITL binaries give them, from tests/data/transcripts/:

* ArduCopter (``GCS_MAVLINK::update_sensor_status_flags``, ``GCS_Copter``; ardupilot-*):
  present 0x5371fc2f (0x5371fc0f before the GPS is detected); GEOFENCE present and healthy,
  enabled only with FENCE_ENABLE; AHRS enabled and healthy once the EKF has its origin; altitude
  and position control enabled (and healthy) only in modes that use them (GUIDED, AUTO, LOITER,
  RTL, LAND); LOGGING enabled while armed and for 15 s after an arm is refused or the vehicle
  disarms (``AP_Logger::log_while_disarmed``, HAL_LOGGER_ARM_PERSIST); PROXIMITY healthy though
  not present; PREARM_CHECK healthy once the pre-arm checks pass.
* PX4 v1.15 SIH (``SYS_STATUS.hpp`` from the health report; px4-*): nothing present or enabled
  before its first health report (~3 s), then present 0x220000d (gyro, mag, baro, AHRS,
  battery; the GPS once the estimator uses it), enabled = present + RC receiver, health
  0x2220803f (healthy bits also for sensors not present; RC unhealthy: SITL has none), and
  PREARM_CHECK in health only, when it could arm in its current mode (not without a position);
  in a GPS outage the GPS unhealthy, and not present once the estimator stops using it.
  PX4 sets no GEOFENCE bit at
  all, so MAVProxy says "fence breach" once for a real PX4 too.

Not emulated: PX4's AHRS health dropping for ~2 s while EKF2 starts fusing GPS (px4-boot 35.5 s).
This module is pure: it maps a :class:`SensorState` to the three masks.
"""

from __future__ import annotations

from dataclasses import dataclass

from .constants import Flavour, FlightMode
from .mavlink_vocab import MavSysStatusSensor as S

__all__ = ["SensorState", "sys_status_bits"]

_AP_PRESENT = (S.SENSOR_3D_GYRO | S.SENSOR_3D_ACCEL | S.SENSOR_3D_MAG | S.SENSOR_ABSOLUTE_PRESSURE
               | S.SENSOR_ANGULAR_RATE_CONTROL | S.SENSOR_ATTITUDE_STABILIZATION
               | S.SENSOR_YAW_POSITION | S.SENSOR_Z_ALTITUDE_CONTROL | S.SENSOR_XY_POSITION_CONTROL
               | S.SENSOR_MOTOR_OUTPUTS | S.SENSOR_RC_RECEIVER | S.GEOFENCE | S.AHRS | S.TERRAIN
               | S.LOGGING | S.SENSOR_BATTERY | S.PREARM_CHECK | S.SENSOR_PROPULSION)
#: Present but enabled only now and then (see the module docstring).
_AP_SOMETIMES = (S.SENSOR_Z_ALTITUDE_CONTROL | S.SENSOR_XY_POSITION_CONTROL | S.GEOFENCE | S.AHRS
                 | S.LOGGING)
#: Healthy whatever the phase (ardupilot-boot from 3 s on).
_AP_HEALTHY = ((_AP_PRESENT & ~(S.SENSOR_Z_ALTITUDE_CONTROL | S.SENSOR_XY_POSITION_CONTROL
                                | S.AHRS | S.PREARM_CHECK)) | S.SENSOR_PROXIMITY)
#: ArduCopter modes that control altitude and position (GCS_Copter), of those the mock has.
_AP_POSITION_MODES = frozenset({FlightMode.GUIDED, FlightMode.AUTO, FlightMode.LOITER,
                                FlightMode.RTL, FlightMode.LAND, FlightMode.BRAKE})

_PX4_PRESENT = (S.SENSOR_3D_GYRO | S.SENSOR_3D_MAG | S.SENSOR_ABSOLUTE_PRESSURE | S.AHRS
                | S.SENSOR_BATTERY)
_PX4_HEALTH = (S.SENSOR_3D_GYRO | S.SENSOR_3D_ACCEL | S.SENSOR_3D_MAG | S.SENSOR_ABSOLUTE_PRESSURE
               | S.SENSOR_DIFFERENTIAL_PRESSURE | S.SENSOR_GPS | S.SENSOR_MOTOR_OUTPUTS | S.AHRS
               | S.SENSOR_BATTERY | S.OBSTACLE_AVOIDANCE)


@dataclass(frozen=True, slots=True, kw_only=True)
class SensorState:
    """What decides the bits, at one moment.

    sensors_reported : PX4 has sent its first health report (before it nothing is present).
    gps_detected : a GPS is connected (ArduPilot marks it present only then).
    gps_fix : the GPS has had its first 3D fix.
    gps_lost : the GPS has lost its fix (an outage): PX4 then reports it unhealthy; ArduPilot's
        GPS health stays (the receiver still talks: ardupilot-gps-outage).
    ekf_ok : ArduPilot's EKF has its origin (AHRS enabled and healthy).
    gps_in_use : PX4's estimator uses the GPS (GPS present and enabled).
    prearm_ok : the pre-arm checks of the current mode pass.
    mode : the flight mode.
    fence_enabled : ArduPilot's FENCE_ENABLE.
    logging : ArduPilot is logging (armed, or within 15 s of a refused arm or a disarm).
    """

    sensors_reported: bool = True
    gps_detected: bool = True
    gps_fix: bool = True
    gps_lost: bool = False
    ekf_ok: bool = True
    gps_in_use: bool = True
    prearm_ok: bool = True
    mode: FlightMode = FlightMode.STABILIZE
    fence_enabled: bool = False
    logging: bool = False


def sys_status_bits(flavour: Flavour, s: SensorState) -> tuple[int, int, int]:
    """(present, enabled, health) of a ``flavour`` vehicle in state ``s``."""
    if flavour is Flavour.ARDUPILOT:
        present = _AP_PRESENT | (S.SENSOR_GPS if s.gps_detected else 0)
        enabled = present & ~_AP_SOMETIMES
        health = _AP_HEALTHY | (S.SENSOR_GPS if s.gps_fix else 0)
        if s.mode in _AP_POSITION_MODES:
            control = S.SENSOR_Z_ALTITUDE_CONTROL | S.SENSOR_XY_POSITION_CONTROL
            enabled |= control
            health |= control
        if s.fence_enabled:
            enabled |= S.GEOFENCE
        if s.ekf_ok:
            enabled |= S.AHRS
            health |= S.AHRS
        if s.logging:
            enabled |= S.LOGGING
        if s.prearm_ok:
            health |= S.PREARM_CHECK
        return int(present), int(enabled), int(health)
    health = _PX4_HEALTH | (S.PREARM_CHECK if s.prearm_ok else 0)
    if s.gps_lost:  # px4-gps-outage: health 0x3220803f -> 0x3220801f
        health &= ~S.SENSOR_GPS
    if not s.sensors_reported:
        return 0, 0, int(health | S.SENSOR_RC_RECEIVER)
    present = _PX4_PRESENT | (S.SENSOR_GPS if s.gps_in_use else 0)
    return int(present), int(present | S.SENSOR_RC_RECEIVER), int(health)

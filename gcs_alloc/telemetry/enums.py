"""MAVLink enumerations the telemetry code reads, mirroring the constants of ``common.xml``.

Generated once from pymavlink 2.4.50's ``ardupilotmega`` dialect (which includes ``common``), with
the ``MAV_TYPE_`` style prefix dropped: ``MavType.QUADROTOR == mavlink2.MAV_TYPE_QUADROTOR``. A
test checks every member against pymavlink. Decoded messages keep unknown values as plain ``int``
(a newer autopilot may send a value this list lacks); compare them with these members.
"""

from __future__ import annotations

from enum import IntEnum, IntFlag

__all__ = [
    "EstimatorStatusFlags",
    "GpsFixType",
    "MavAutopilot",
    "MavEstimatorType",
    "MavFrame",
    "MavModeFlag",
    "MavState",
    "MavType",
]


class MavType(IntEnum):
    """MAV_TYPE: what kind of system a HEARTBEAT describes."""

    GENERIC = 0
    FIXED_WING = 1
    QUADROTOR = 2
    COAXIAL = 3
    HELICOPTER = 4
    ANTENNA_TRACKER = 5
    GCS = 6
    AIRSHIP = 7
    FREE_BALLOON = 8
    ROCKET = 9
    GROUND_ROVER = 10
    SURFACE_BOAT = 11
    SUBMARINE = 12
    HEXAROTOR = 13
    OCTOROTOR = 14
    TRICOPTER = 15
    FLAPPING_WING = 16
    KITE = 17
    ONBOARD_CONTROLLER = 18
    VTOL_DUOROTOR = 19
    VTOL_QUADROTOR = 20
    VTOL_TILTROTOR = 21
    VTOL_RESERVED2 = 22
    VTOL_RESERVED3 = 23
    VTOL_RESERVED4 = 24
    VTOL_RESERVED5 = 25
    GIMBAL = 26
    ADSB = 27
    PARAFOIL = 28
    DODECAROTOR = 29
    CAMERA = 30
    CHARGING_STATION = 31
    FLARM = 32
    SERVO = 33
    ODID = 34
    DECAROTOR = 35
    BATTERY = 36
    PARACHUTE = 37
    LOG = 38
    OSD = 39
    IMU = 40
    GPS = 41
    WINCH = 42
    GENERIC_MULTIROTOR = 43
    ILLUMINATOR = 44
    SPACECRAFT_ORBITER = 45
    GROUND_QUADRUPED = 46
    VTOL_GYRODYNE = 47
    GRIPPER = 48


class MavAutopilot(IntEnum):
    """MAV_AUTOPILOT: the autopilot family (INVALID: not a flight controller)."""

    GENERIC = 0
    RESERVED = 1
    SLUGS = 2
    ARDUPILOTMEGA = 3
    OPENPILOT = 4
    GENERIC_WAYPOINTS_ONLY = 5
    GENERIC_WAYPOINTS_AND_SIMPLE_NAVIGATION_ONLY = 6
    GENERIC_MISSION_FULL = 7
    INVALID = 8
    PPZ = 9
    UDB = 10
    FP = 11
    PX4 = 12
    SMACCMPILOT = 13
    AUTOQUAD = 14
    ARMAZILA = 15
    AEROB = 16
    ASLUAV = 17
    SMARTAP = 18
    AIRRAILS = 19
    REFLEX = 20


class MavState(IntEnum):
    """MAV_STATE: HEARTBEAT.system_status."""

    UNINIT = 0
    BOOT = 1
    CALIBRATING = 2
    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5
    EMERGENCY = 6
    POWEROFF = 7
    FLIGHT_TERMINATION = 8


class MavModeFlag(IntFlag):
    """MAV_MODE_FLAG: bits of HEARTBEAT.base_mode."""

    CUSTOM_MODE_ENABLED = 1
    TEST_ENABLED = 2
    AUTO_ENABLED = 4
    GUIDED_ENABLED = 8
    STABILIZE_ENABLED = 16
    HIL_ENABLED = 32
    MANUAL_INPUT_ENABLED = 64
    SAFETY_ARMED = 128


class GpsFixType(IntEnum):
    """GPS_FIX_TYPE: GPS_RAW_INT.fix_type."""

    NO_GPS = 0
    NO_FIX = 1
    _2D_FIX = 2
    _3D_FIX = 3
    DGPS = 4
    RTK_FLOAT = 5
    RTK_FIXED = 6
    STATIC = 7
    PPP = 8


class EstimatorStatusFlags(IntFlag):
    """ESTIMATOR_STATUS_FLAGS: which EKF outputs are valid (ESTIMATOR_STATUS.flags)."""

    ATTITUDE = 1
    VELOCITY_HORIZ = 2
    VELOCITY_VERT = 4
    POS_HORIZ_REL = 8
    POS_HORIZ_ABS = 16
    POS_VERT_ABS = 32
    POS_VERT_AGL = 64
    CONST_POS_MODE = 128
    PRED_POS_HORIZ_REL = 256
    PRED_POS_HORIZ_ABS = 512
    GPS_GLITCH = 1024
    ACCEL_ERROR = 2048


class MavEstimatorType(IntEnum):
    """MAV_ESTIMATOR_TYPE: the estimator behind a position message."""

    UNKNOWN = 0
    NAIVE = 1
    VISION = 2
    VIO = 3
    GPS = 4
    GPS_INS = 5
    MOCAP = 6
    LIDAR = 7
    AUTOPILOT = 8


class MavFrame(IntEnum):
    """MAV_FRAME: coordinate frames (ODOMETRY.frame_id uses the LOCAL_* ones)."""

    GLOBAL = 0
    LOCAL_NED = 1
    MISSION = 2
    GLOBAL_RELATIVE_ALT = 3
    LOCAL_ENU = 4
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6
    LOCAL_OFFSET_NED = 7
    BODY_NED = 8
    BODY_OFFSET_NED = 9
    GLOBAL_TERRAIN_ALT = 10
    GLOBAL_TERRAIN_ALT_INT = 11
    BODY_FRD = 12
    RESERVED_13 = 13
    RESERVED_14 = 14
    RESERVED_15 = 15
    RESERVED_16 = 16
    RESERVED_17 = 17
    RESERVED_18 = 18
    RESERVED_19 = 19
    LOCAL_FRD = 20
    LOCAL_FLU = 21

"""MAVLink constants the mock uses, as enums mirroring the MAVLink names and values.

Values are checked against pymavlink's generated ``ardupilotmega`` dialect in the unit tests, so a
typo here cannot silently change what goes on the wire. Flavour-specific mode numbering
(ArduCopter ``COPTER_MODE``, PX4's main/sub mode packed in ``custom_mode``) lives here too.
"""

from __future__ import annotations

import enum


class Flavour(enum.Enum):
    """Which autopilot a vehicle imitates on the wire."""

    ARDUPILOT = "ardupilot"
    PX4 = "px4"


class MavAutopilot(enum.IntEnum):
    MAV_AUTOPILOT_ARDUPILOTMEGA = 3
    MAV_AUTOPILOT_PX4 = 12


class MavType(enum.IntEnum):
    MAV_TYPE_QUADROTOR = 2


class MavState(enum.IntEnum):
    MAV_STATE_UNINIT = 0
    MAV_STATE_BOOT = 1
    MAV_STATE_STANDBY = 3
    MAV_STATE_ACTIVE = 4


class MavModeFlag(enum.IntFlag):
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
    MAV_MODE_FLAG_AUTO_ENABLED = 4
    MAV_MODE_FLAG_GUIDED_ENABLED = 8
    MAV_MODE_FLAG_STABILIZE_ENABLED = 16
    MAV_MODE_FLAG_SAFETY_ARMED = 128


class MavSeverity(enum.IntEnum):
    MAV_SEVERITY_EMERGENCY = 0
    MAV_SEVERITY_ALERT = 1
    MAV_SEVERITY_CRITICAL = 2
    MAV_SEVERITY_ERROR = 3
    MAV_SEVERITY_WARNING = 4
    MAV_SEVERITY_NOTICE = 5
    MAV_SEVERITY_INFO = 6
    MAV_SEVERITY_DEBUG = 7


class MavSysStatusSensor(enum.IntFlag):
    """SYS_STATUS onboard_control_sensors_* bits the mock reports."""

    MAV_SYS_STATUS_SENSOR_3D_GYRO = 0x1
    MAV_SYS_STATUS_SENSOR_3D_ACCEL = 0x2
    MAV_SYS_STATUS_SENSOR_3D_MAG = 0x4
    MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE = 0x8
    MAV_SYS_STATUS_SENSOR_GPS = 0x20
    MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL = 0x400
    MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION = 0x800
    MAV_SYS_STATUS_SENSOR_YAW_POSITION = 0x1000
    MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL = 0x2000
    MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL = 0x4000
    MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS = 0x8000
    MAV_SYS_STATUS_AHRS = 0x200000
    MAV_SYS_STATUS_PREARM_CHECK = 0x10000000


class EkfStatusFlags(enum.IntFlag):
    """EKF_STATUS_REPORT.flags (ArduPilot's EKF_STATUS_FLAGS)."""

    EKF_ATTITUDE = 1
    EKF_VELOCITY_HORIZ = 2
    EKF_VELOCITY_VERT = 4
    EKF_POS_HORIZ_REL = 8
    EKF_POS_HORIZ_ABS = 16
    EKF_POS_VERT_ABS = 32
    EKF_POS_VERT_AGL = 64
    EKF_CONST_POS_MODE = 128
    EKF_PRED_POS_HORIZ_REL = 256
    EKF_PRED_POS_HORIZ_ABS = 512
    EKF_UNINITIALIZED = 1024


class GpsFixType(enum.IntEnum):
    GPS_FIX_TYPE_NO_GPS = 0
    GPS_FIX_TYPE_NO_FIX = 1
    GPS_FIX_TYPE_2D_FIX = 2
    GPS_FIX_TYPE_3D_FIX = 3


class MavMissionResult(enum.IntEnum):
    MAV_MISSION_ACCEPTED = 0
    MAV_MISSION_ERROR = 1
    MAV_MISSION_UNSUPPORTED_FRAME = 2
    MAV_MISSION_UNSUPPORTED = 3
    MAV_MISSION_NO_SPACE = 4
    MAV_MISSION_INVALID = 5
    MAV_MISSION_INVALID_PARAM1 = 6
    MAV_MISSION_INVALID_PARAM2 = 7
    MAV_MISSION_INVALID_PARAM3 = 8
    MAV_MISSION_INVALID_PARAM4 = 9
    MAV_MISSION_INVALID_PARAM5_X = 10
    MAV_MISSION_INVALID_PARAM6_Y = 11
    MAV_MISSION_INVALID_PARAM7 = 12
    MAV_MISSION_INVALID_SEQUENCE = 13
    MAV_MISSION_DENIED = 14
    MAV_MISSION_OPERATION_CANCELLED = 15


class MavMissionType(enum.IntEnum):
    MAV_MISSION_TYPE_MISSION = 0
    MAV_MISSION_TYPE_FENCE = 1
    MAV_MISSION_TYPE_RALLY = 2
    MAV_MISSION_TYPE_ALL = 255


class MavResult(enum.IntEnum):
    MAV_RESULT_ACCEPTED = 0
    MAV_RESULT_TEMPORARILY_REJECTED = 1
    MAV_RESULT_DENIED = 2
    MAV_RESULT_UNSUPPORTED = 3
    MAV_RESULT_FAILED = 4
    MAV_RESULT_IN_PROGRESS = 5


class MavFrame(enum.IntEnum):
    MAV_FRAME_GLOBAL = 0
    MAV_FRAME_LOCAL_NED = 1
    MAV_FRAME_MISSION = 2
    MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
    MAV_FRAME_LOCAL_ENU = 4
    MAV_FRAME_GLOBAL_INT = 5
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
    MAV_FRAME_GLOBAL_TERRAIN_ALT = 10
    MAV_FRAME_GLOBAL_TERRAIN_ALT_INT = 11
    MAV_FRAME_BODY_FRD = 12


class MavCmd(enum.IntEnum):
    MAV_CMD_NAV_WAYPOINT = 16
    MAV_CMD_NAV_LOITER_UNLIM = 17
    MAV_CMD_NAV_LOITER_TURNS = 18
    MAV_CMD_NAV_LOITER_TIME = 19
    MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
    MAV_CMD_NAV_LAND = 21
    MAV_CMD_NAV_TAKEOFF = 22
    MAV_CMD_NAV_DELAY = 93
    MAV_CMD_CONDITION_DELAY = 112
    MAV_CMD_CONDITION_YAW = 115
    MAV_CMD_DO_SET_MODE = 176
    MAV_CMD_DO_JUMP = 177
    MAV_CMD_DO_CHANGE_SPEED = 178
    MAV_CMD_DO_SET_HOME = 179
    MAV_CMD_DO_SET_SERVO = 183
    MAV_CMD_DO_SET_ROI_LOCATION = 195
    MAV_CMD_DO_DIGICAM_CONTROL = 203
    MAV_CMD_DO_MOUNT_CONTROL = 205
    MAV_CMD_DO_SET_CAM_TRIGG_DIST = 206
    MAV_CMD_DO_SET_MISSION_CURRENT = 224
    MAV_CMD_MISSION_START = 300
    MAV_CMD_COMPONENT_ARM_DISARM = 400
    MAV_CMD_GET_HOME_POSITION = 410
    MAV_CMD_SET_MESSAGE_INTERVAL = 511
    MAV_CMD_REQUEST_MESSAGE = 512
    MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
    MAV_CMD_IMAGE_START_CAPTURE = 2000
    MAV_CMD_IMAGE_STOP_CAPTURE = 2001


class MavDataStream(enum.IntEnum):
    MAV_DATA_STREAM_ALL = 0
    MAV_DATA_STREAM_RAW_SENSORS = 1
    MAV_DATA_STREAM_EXTENDED_STATUS = 2
    MAV_DATA_STREAM_RC_CHANNELS = 3
    MAV_DATA_STREAM_RAW_CONTROLLER = 4
    MAV_DATA_STREAM_POSITION = 6
    MAV_DATA_STREAM_EXTRA1 = 10
    MAV_DATA_STREAM_EXTRA2 = 11
    MAV_DATA_STREAM_EXTRA3 = 12


class MissionState(enum.IntEnum):
    MISSION_STATE_UNKNOWN = 0
    MISSION_STATE_NO_MISSION = 1
    MISSION_STATE_NOT_STARTED = 2
    MISSION_STATE_ACTIVE = 3
    MISSION_STATE_PAUSED = 4
    MISSION_STATE_COMPLETE = 5


class MavEstimatorType(enum.IntEnum):
    MAV_ESTIMATOR_TYPE_GPS_INS = 5
    MAV_ESTIMATOR_TYPE_AUTOPILOT = 8


class MsgId(enum.IntEnum):
    """MAVLink message ids the mock streams or answers requests for."""

    HEARTBEAT = 0
    SYS_STATUS = 1
    GPS_RAW_INT = 24
    ATTITUDE = 30
    GLOBAL_POSITION_INT = 33
    MISSION_CURRENT = 42
    GLOBAL_POSITION_INT_COV = 63
    VFR_HUD = 74
    AUTOPILOT_VERSION = 148
    EKF_STATUS_REPORT = 193
    ESTIMATOR_STATUS = 230
    EXTENDED_SYS_STATE = 245
    HOME_POSITION = 242
    ODOMETRY = 331


class FlightMode(enum.Enum):
    """Flavour-neutral flight modes; each flavour maps them to its own numbering."""

    STABILIZE = "STABILIZE"
    GUIDED = "GUIDED"
    AUTO = "AUTO"
    LOITER = "LOITER"
    RTL = "RTL"
    LAND = "LAND"
    TAKEOFF = "TAKEOFF"


class CopterMode(enum.IntEnum):
    """ArduCopter ``custom_mode`` numbers (``COPTER_MODE`` in ardupilotmega.xml)."""

    STABILIZE = 0
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    BRAKE = 17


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

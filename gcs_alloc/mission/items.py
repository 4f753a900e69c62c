"""Mission items as values and their one wire conversion.

What this is for: a :class:`MissionItem` is the frozen, validated value of one MAVLink mission
item (the fields of MISSION_ITEM_INT). It is what the planner produces, what the mission-protocol
client uploads and downloads, and what the daemon logs and compares. The conversion to and from
the pymavlink MISSION_ITEM_INT / MISSION_ITEM messages lives here and nowhere else, and so does
"comparison by meaning" (:func:`compare_missions`), which is how an upload is verified against
what the vehicle reports back.

What it must not do: no I/O, no clock, no ``pymavlink.mavutil``. Only the generated codec classes
are used, to build and read messages.

Units: ``x``/``y`` are the MISSION_ITEM_INT integers: degE7 in global frames, metres x 1e4 in local
frames, raw values in ``MavFrame.MISSION``; ``z`` is in metres (altitude per ``frame``) or a raw
value. ``param1..4`` are the command's own parameters, NaN meaning "use the default" where the
command says so.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum, IntEnum
from typing import Any, Final

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.errors import InputError, RemoteProtocolError

# The MAVLink enums of mission items, re-exported here for gcs_alloc.mission and the daemon; they
# are generated, with the rest of the vocabulary, in gcs_alloc.mavlink_vocab.
from gcs_alloc.mavlink_vocab import MavAutopilot, MavCmd, MavFrame, MavMissionResult, MavMissionType

__all__ = [
    "GLOBAL_FRAMES",
    "HomePolicy",
    "ItemDifference",
    "MavAutopilot",
    "MavCmd",
    "MavFrame",
    "MavMissionResult",
    "MavMissionType",
    "MeaningTolerance",
    "MissionItem",
    "compare_missions",
    "item_from_message",
    "item_to_message",
]


GLOBAL_FRAMES: Final = frozenset(
    {
        MavFrame.GLOBAL,
        MavFrame.GLOBAL_RELATIVE_ALT,
        MavFrame.GLOBAL_INT,
        MavFrame.GLOBAL_RELATIVE_ALT_INT,
        MavFrame.GLOBAL_TERRAIN_ALT,
        MavFrame.GLOBAL_TERRAIN_ALT_INT,
    }
)
_LOCAL_FRAMES: Final = frozenset(
    {
        MavFrame.LOCAL_NED,
        MavFrame.LOCAL_ENU,
        MavFrame.LOCAL_OFFSET_NED,
        MavFrame.BODY_NED,
        MavFrame.BODY_OFFSET_NED,
        MavFrame.BODY_FRD,
        MavFrame.LOCAL_FRD,
        MavFrame.LOCAL_FLU,
    }
)
# The plain global frames and their _INT twins mean the same thing; ArduPilot reports 3 for 6.
_FRAME_MEANING: Final[dict[int, int]] = {
    MavFrame.GLOBAL_INT: MavFrame.GLOBAL,
    MavFrame.GLOBAL_RELATIVE_ALT_INT: MavFrame.GLOBAL_RELATIVE_ALT,
    MavFrame.GLOBAL_TERRAIN_ALT_INT: MavFrame.GLOBAL_TERRAIN_ALT,
}

_INT32_MIN: Final = -(2**31)
_INT32_MAX: Final = 2**31 - 1
_UINT16_MAX: Final = 2**16 - 1
_UINT8_MAX: Final = 2**8 - 1


def _as_enum(enum_type: type[IntEnum], value: int) -> int:
    """Return ``value`` as a member of ``enum_type`` when it is one, else the plain int."""
    try:
        return enum_type(value)
    except ValueError:
        return int(value)


def _float32(value: float) -> float:
    """``value`` rounded to the float32 the wire carries (NaN and inf pass through)."""
    result: float = struct.unpack("<f", struct.pack("<f", value))[0]
    return result


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionItem:
    """One mission item, with the fields of MAVLink's MISSION_ITEM_INT.

    Parameters
    ----------
    seq : int
        Position in the mission, from 0 (0..65535).
    frame : MavFrame | int
        Frame of ``x``, ``y``, ``z``; a value we do not list is kept as a plain int.
    command : MavCmd | int
        MAV_CMD id; a command outside :class:`MavCmd` is kept as a plain int.
    current : bool
        Marks the item the vehicle starts from (MAVSDK's vehicle side needs exactly one).
    autocontinue : bool
        Continue to the next item when this one completes.
    param1, param2, param3, param4 : float
        The command's parameters 1-4, in the command's units (NaN = default where allowed).
    x, y : int
        Param 5/6 as int32: latitude/longitude in degE7 in global frames.
    z : float
        Param 7: altitude in metres in global frames.
    mission_type : MavMissionType | int
        Mission, fence or rally list.

    Examples
    --------
    >>> item = MissionItem(seq=1, frame=MavFrame.GLOBAL_RELATIVE_ALT_INT,
    ...                    command=MavCmd.NAV_WAYPOINT, x=473977420, y=85455940, z=20.0)
    >>> round(item.lat_deg, 7), round(item.lon_deg, 7)
    (47.397742, 8.545594)
    """

    seq: int
    frame: int = MavFrame.GLOBAL_RELATIVE_ALT_INT
    command: int = MavCmd.NAV_WAYPOINT
    current: bool = False
    autocontinue: bool = True
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = MavMissionType.MISSION

    def __post_init__(self) -> None:
        for name, low, high in (
            ("seq", 0, _UINT16_MAX),
            ("frame", 0, _UINT8_MAX),
            ("command", 0, _UINT16_MAX),
            ("x", _INT32_MIN, _INT32_MAX),
            ("y", _INT32_MIN, _INT32_MAX),
            ("mission_type", 0, _UINT8_MAX),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise InputError(f"MissionItem.{name} must be an int, got {value!r}")
            if not low <= value <= high:
                raise InputError(f"MissionItem.{name}={value} is outside [{low}, {high}]")
        for name in ("param1", "param2", "param3", "param4", "z"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise InputError(f"MissionItem.{name} must be a float, got {value!r}")
            object.__setattr__(self, name, float(value))
        object.__setattr__(self, "frame", _as_enum(MavFrame, self.frame))
        object.__setattr__(self, "command", _as_enum(MavCmd, self.command))
        object.__setattr__(self, "mission_type", _as_enum(MavMissionType, self.mission_type))
        object.__setattr__(self, "current", bool(self.current))
        object.__setattr__(self, "autocontinue", bool(self.autocontinue))
        if self.frame in GLOBAL_FRAMES:
            if not -900_000_000 <= self.x <= 900_000_000:
                raise InputError(f"MissionItem.x={self.x} degE7 is not a latitude")
            if not -1_800_000_000 <= self.y <= 1_800_000_000:
                raise InputError(f"MissionItem.y={self.y} degE7 is not a longitude")

    @property
    def is_global(self) -> bool:
        """Whether x/y/z are latitude/longitude (degE7) and altitude (m)."""
        return self.frame in GLOBAL_FRAMES

    @property
    def lat_deg(self) -> float:
        """Latitude in degrees (meaningful in global frames only)."""
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        """Longitude in degrees (meaningful in global frames only)."""
        return self.y * 1e-7

    def replace(self, **changes: Any) -> MissionItem:
        """A copy with ``changes`` applied (validated like a new item)."""
        values = {name: getattr(self, name) for name in _FIELD_NAMES}
        values.update(changes)
        return MissionItem(**values)


_FIELD_NAMES: Final = (
    "seq",
    "frame",
    "command",
    "current",
    "autocontinue",
    "param1",
    "param2",
    "param3",
    "param4",
    "x",
    "y",
    "z",
    "mission_type",
)


def item_to_message(
    item: MissionItem, *, target_system: int, target_component: int
) -> mavlink2.MAVLink_mission_item_int_message:
    """The MISSION_ITEM_INT that carries ``item`` to ``target_system``/``target_component``."""
    return mavlink2.MAVLink_mission_item_int_message(
        target_system=target_system,
        target_component=target_component,
        seq=item.seq,
        frame=int(item.frame),
        command=int(item.command),
        current=int(item.current),
        autocontinue=int(item.autocontinue),
        param1=item.param1,
        param2=item.param2,
        param3=item.param3,
        param4=item.param4,
        x=item.x,
        y=item.y,
        z=item.z,
        mission_type=int(item.mission_type),
    )


def _legacy_to_int(value: float, frame: int, name: str) -> int:
    """Scale a legacy MISSION_ITEM float x/y to the MISSION_ITEM_INT integer for ``frame``."""
    if not math.isfinite(value):
        raise RemoteProtocolError(f"MISSION_ITEM.{name}={value!r} is not a finite number")
    if frame in GLOBAL_FRAMES:
        scaled = round(value * 1e7)
    elif frame in _LOCAL_FRAMES:
        scaled = round(value * 1e4)
    else:
        scaled = round(value)
    if not _INT32_MIN <= scaled <= _INT32_MAX:
        raise RemoteProtocolError(f"MISSION_ITEM.{name}={value!r} does not fit MISSION_ITEM_INT")
    return scaled


def item_from_message(msg: Any) -> MissionItem:
    """The :class:`MissionItem` a received MISSION_ITEM_INT or legacy MISSION_ITEM carries.

    Raises
    ------
    RemoteProtocolError
        If the message is neither, or its values cannot be a mission item.

    Notes
    -----
    In MISSION_ITEM_INT, x/y of any global frame are read as degE7 (what ArduPilot and PX4 send,
    also for the plain frames 0/3/10 that the spec says should be "unencoded"). Legacy
    MISSION_ITEM floats are scaled to the integers MISSION_ITEM_INT would have carried.
    """
    kind = msg.get_type()
    if kind not in ("MISSION_ITEM_INT", "MISSION_ITEM"):
        raise RemoteProtocolError(f"expected MISSION_ITEM_INT or MISSION_ITEM, got {kind}")
    frame = int(msg.frame)
    if kind == "MISSION_ITEM_INT":
        x, y = int(msg.x), int(msg.y)
    else:
        x = _legacy_to_int(float(msg.x), frame, "x")
        y = _legacy_to_int(float(msg.y), frame, "y")
    try:
        return MissionItem(
            seq=int(msg.seq),
            frame=frame,
            command=int(msg.command),
            current=bool(msg.current),
            autocontinue=bool(msg.autocontinue),
            param1=float(msg.param1),
            param2=float(msg.param2),
            param3=float(msg.param3),
            param4=float(msg.param4),
            x=x,
            y=y,
            z=float(msg.z),
            mission_type=int(getattr(msg, "mission_type", 0)),
        )
    except InputError as exc:
        raise RemoteProtocolError(f"{kind} seq {msg.seq} is not a valid item: {exc}") from exc


class HomePolicy(Enum):
    """How :func:`compare_missions` treats item 0."""

    COMPARE = "compare"
    """Item 0 is an ordinary item (PX4, MAVSDK)."""
    VEHICLE_REPORTS = "vehicle_reports"
    """Item 0 is the vehicle's home (ArduPilot): it reports its own home there, so it is not
    compared with what we sent; only its presence is."""


@dataclass(frozen=True, slots=True, kw_only=True)
class MeaningTolerance:
    """How far two values may differ and still mean the same.

    Parameters
    ----------
    coord_degE7 : int
        Extra slack on x/y in global frames, on top of float32 rounding of the degree value
        (the legacy MISSION_ITEM carries degrees as float32: ~4 degE7 near 47 degrees).
    z_m : float
        Slack on z (ArduPilot stores altitudes in cm), on top of float32 rounding.
    param_rel : float
        Relative slack on param1..4, on top of float32 rounding.
    param_abs : float
        Absolute slack on param1..4 (raise it for autopilots that store params coarsely).
    """

    coord_degE7: int = 1
    z_m: float = 0.01
    param_rel: float = 1e-6
    param_abs: float = 1e-4


@dataclass(frozen=True, slots=True, kw_only=True)
class ItemDifference:
    """One way in which the mission read back differs from the one sent."""

    seq: int | None
    field: str
    sent: object
    received: object
    expected: object = None
    """What the autopilot should have read back when it stores less than it is sent
    (:mod:`gcs_alloc.mission.stored`); None when that is ``sent`` itself."""

    def describe(self) -> str:
        """One line for an operator: ``seq 2 param1: sent 2.5, expected 2.0, got 0.0``."""
        where = "count" if self.seq is None else f"seq {self.seq} {self.field}"
        expected = "" if self.expected is None else f", expected {_show(self.expected)}"
        return f"{where}: sent {_show(self.sent)}{expected}, got {_show(self.received)}"

    def as_record(self) -> dict[str, object]:
        """JSON-ready (NaN as the string "NaN", enums as ints)."""
        out: dict[str, object] = {"seq": self.seq, "field": self.field,
                                  "sent": _jsonable_value(self.sent),
                                  "received": _jsonable_value(self.received)}
        if self.expected is not None:
            out["expected"] = _jsonable_value(self.expected)
        return out


def _show(value: object) -> str:
    if isinstance(value, IntEnum):
        return f"{int(value)} ({value.name})"
    if isinstance(value, float):
        return "NaN" if math.isnan(value) else f"{value:g}"
    return str(value)


def _jsonable_value(value: object) -> object:
    if isinstance(value, bool):
        return value
    if isinstance(value, IntEnum):
        return int(value)
    if isinstance(value, float) and not math.isfinite(value):
        return str(value) if not math.isnan(value) else "NaN"
    return value


def _float32_ulp(value: float) -> float:
    """One unit in the last place of ``value`` held as a float32."""
    magnitude = abs(value)
    if magnitude == 0.0 or not math.isfinite(magnitude):
        return 0.0
    return 2.0 ** (math.floor(math.log2(magnitude)) - 23)


def _floats_alike(a: float, b: float, *, rel: float, abs_: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    a32, b32 = _float32(a), _float32(b)
    return abs(a32 - b32) <= abs_ + rel * max(abs(a32), abs(b32)) + _float32_ulp(
        max(abs(a32), abs(b32))
    )


def _coords_alike(a: int, b: int, *, slack_degE7: int) -> bool:
    # Rounding of the degree value through float32 (legacy frames) plus the configured slack.
    limit = slack_degE7 + _float32_ulp(max(abs(a), abs(b)) * 1e-7) * 1e7
    return abs(a - b) <= limit


def _frame_meaning(frame: int) -> int:
    return _FRAME_MEANING.get(frame, frame)


def compare_missions(
    sent: Sequence[MissionItem],
    received: Sequence[MissionItem],
    *,
    home: HomePolicy = HomePolicy.COMPARE,
    tolerance: MeaningTolerance | None = None,
) -> list[ItemDifference]:
    """The differences in meaning between the mission sent and the one read back.

    Frames 5/0, 6/3 and 11/10 are alike; coordinates and floats are compared after float32
    rounding with ``tolerance``; ``current`` is not compared (the vehicle reports the item it is
    on); with ``home=HomePolicy.VEHICLE_REPORTS`` item 0 is the vehicle's home and only its
    presence counts.

    Returns
    -------
    list of ItemDifference
        Empty when the missions mean the same; otherwise one entry per differing field
        (``seq=None`` for a different item count).

    Examples
    --------
    >>> a = MissionItem(seq=0, frame=MavFrame.GLOBAL_RELATIVE_ALT_INT, x=473977420, y=85455940)
    >>> compare_missions([a], [a.replace(frame=MavFrame.GLOBAL_RELATIVE_ALT, x=473977421)])
    []
    """
    if tolerance is None:
        tolerance = MeaningTolerance()
    differences: list[ItemDifference] = []
    if len(sent) != len(received):
        differences.append(
            ItemDifference(seq=None, field="count", sent=len(sent), received=len(received))
        )
    for ours, theirs in zip(sent, received, strict=False):
        if ours.seq == 0 and home is HomePolicy.VEHICLE_REPORTS:
            continue
        checks: list[tuple[str, bool]] = [
            ("seq", ours.seq == theirs.seq),
            ("frame", _frame_meaning(ours.frame) == _frame_meaning(theirs.frame)),
            ("command", ours.command == theirs.command),
            ("autocontinue", ours.autocontinue == theirs.autocontinue),
            ("mission_type", ours.mission_type == theirs.mission_type),
        ]
        for name in ("param1", "param2", "param3", "param4"):
            alike = _floats_alike(
                getattr(ours, name),
                getattr(theirs, name),
                rel=tolerance.param_rel,
                abs_=tolerance.param_abs,
            )
            checks.append((name, alike))
        if ours.is_global:
            checks.append(("x", _coords_alike(ours.x, theirs.x, slack_degE7=tolerance.coord_degE7)))
            checks.append(("y", _coords_alike(ours.y, theirs.y, slack_degE7=tolerance.coord_degE7)))
        else:
            checks.append(("x", ours.x == theirs.x))
            checks.append(("y", ours.y == theirs.y))
        checks.append(("z", _floats_alike(ours.z, theirs.z, rel=0.0, abs_=tolerance.z_m)))
        for name, alike in checks:
            if not alike:
                differences.append(
                    ItemDifference(
                        seq=ours.seq,
                        field=name,
                        sent=getattr(ours, name),
                        received=getattr(theirs, name),
                    )
                )
    return differences

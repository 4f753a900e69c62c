"""What an autopilot keeps of a mission item: the form it reads back after storing it.

What this is for: verification by meaning (:func:`gcs_alloc.mission.items.compare_missions`)
compares what the vehicle reads back with what it *could* have stored, not with what we sent.
An autopilot that stores less than it is sent is not refusing the mission; one that stores
something else is. :func:`stored_form` maps a sent item to the item the autopilot reads back.

What it must not do: no I/O; no guessing. Each rule below is taken from the firmware's own
storage code, named where it is used, and checked against recorded SITL transcripts
(``tests/data/transcripts/``).

ArduPilot (``libraries/AP_Mission/AP_Mission.cpp``, ``mavlink_int_to_mission_cmd`` and
``mission_cmd_to_mavlink_int``; ArduPilot master, March 2026): each command is packed into a
16-bit ``p1`` and a ``Location`` (lat/lng degE7, alt in integer cm, flags). On read-back every
param not stored is 0 (the packet is zeroed, not NaN), ``autocontinue`` is 1, and the frame is 3
(GLOBAL_RELATIVE_ALT) or 0 (GLOBAL) from the relative-alt flag; a command without a location
(RETURN_TO_LAUNCH) reads back frame 0 with x = y = z = 0. Seq 0 is home, filled from the AHRS
(all zero, frame 0, until home is set). Plane packs NAV_WAYPOINT differently from Copter and
Rover (acceptance radius and pass-by in two bytes instead of the hold time).

PX4 (``src/modules/mavlink/mavlink_mission.cpp``) keeps the params of the commands gcs-alloc
plans: its read-back is the sent item (frames and NaN included).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

from gcs_alloc.mavlink_vocab import MavAutopilot, MavCmd, MavFrame, MavType
from gcs_alloc.mission.client import DownloadSucceeded, TransferFailed, UploadSucceeded
from gcs_alloc.mission.items import (
    HomePolicy,
    ItemDifference,
    MeaningTolerance,
    MissionItem,
    compare_missions,
)

__all__ = ["StorageModel", "VerifiedUpload", "storage_model_for", "stored_form", "stored_mission", "verify_readback"]

_UINT16_MAX = 65535
# MAV_TYPE values of ArduPlane builds (fixed wing and its VTOL variants): AP_Mission packs
# NAV_WAYPOINT for Plane differently (APM_BUILD_TYPE(APM_BUILD_ArduPlane)).
_PLANE_TYPES = frozenset({
    MavType.FIXED_WING, MavType.VTOL_DUOROTOR, MavType.VTOL_QUADROTOR, MavType.VTOL_TILTROTOR,
    MavType.VTOL_RESERVED2, MavType.VTOL_RESERVED3, MavType.VTOL_RESERVED4, MavType.VTOL_RESERVED5,
})


class StorageModel(Enum):
    """Which firmware's storage rules apply to a vehicle."""

    EXACT = "exact"
    """The vehicle reads back what it was sent (PX4, MAVSDK, anything not listed)."""
    ARDUPILOT = "ardupilot"
    """ArduCopter and ArduRover: AP_Mission, non-Plane build."""
    ARDUPLANE = "arduplane"
    """ArduPlane: AP_Mission, Plane build."""


def storage_model_for(autopilot: int, mav_type: int | None = None) -> StorageModel:
    """The storage model of a vehicle from its HEARTBEAT ``autopilot`` and ``type``."""
    if int(autopilot) != MavAutopilot.ARDUPILOTMEGA:
        return StorageModel.EXACT
    if mav_type is not None and int(mav_type) in _PLANE_TYPES:
        return StorageModel.ARDUPLANE
    return StorageModel.ARDUPILOT


def _u16(value: float) -> float:
    """C's ``(uint16_t)float`` for a value AP_Mission has range-checked: truncation."""
    if math.isnan(value):
        return 0.0
    return float(min(max(int(value), 0), _UINT16_MAX))


def _u8(value: float) -> float:
    if math.isnan(value):
        return 0.0
    return float(min(max(int(value), 0), 0xFF))


def _alt_cm_to_m(z_m: float) -> float:
    """``Location.alt = packet.z * 100.0f`` (int32 cm, truncated) then ``alt * 0.01f``."""
    as_f32 = struct.unpack("<f", struct.pack("<f", z_m * 100.0))[0]
    return float(struct.unpack("<f", struct.pack("<f", int(as_f32) * 0.01))[0])


_HAS_LOCATION = frozenset({
    MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_UNLIM, MavCmd.NAV_LOITER_TURNS,
    MavCmd.NAV_LOITER_TIME, MavCmd.NAV_LAND, MavCmd.NAV_TAKEOFF, MavCmd.DO_SET_HOME,
    MavCmd.NAV_VTOL_TAKEOFF, MavCmd.NAV_VTOL_LAND,
})
#: Commands without a Location that gcs-alloc plans; read back as the zeroed packet with the
#: params ``mission_cmd_to_mavlink_int`` writes.
_NO_LOCATION = frozenset({MavCmd.NAV_RETURN_TO_LAUNCH, MavCmd.DO_VTOL_TRANSITION})
_RELATIVE_FRAMES = frozenset({MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT})


def _ardupilot_params(item: MissionItem, plane: bool) -> tuple[float, float, float, float]:
    """param1..4 as ``mission_cmd_to_mavlink_int`` writes them back (0 where not stored)."""
    p1, p2, p3, p4 = item.param1, item.param2, item.param3, item.param4
    cmd = item.command
    if cmd == MavCmd.NAV_WAYPOINT:
        if plane:  # low byte: acceptance radius, high byte: pass-by distance
            return 0.0, _u8(p2), _u8(p3), 0.0
        return _u16(p1), 0.0, 0.0, 0.0  # hold time only; WPNAV_RADIUS is Copter's radius
    if cmd == MavCmd.NAV_LOITER_UNLIM:  # radius in p1, direction in the ccw flag
        radius = _u16(abs(p3))
        return 0.0, 0.0, -radius if p3 < 0 else radius, 0.0
    if cmd == MavCmd.NAV_LOITER_TIME:
        return _u16(p1), 0.0, -1.0 if p3 < 0 else 1.0, 1.0 if p4 > 0 else 0.0
    if cmd == MavCmd.NAV_LAND:  # abort altitude; param4 from the ccw flag, NaN leaves it clear
        ccw = not math.isnan(p4) and p4 < 0
        return _u16(p1), 0.0, 0.0, -1.0 if ccw else 1.0
    if cmd == MavCmd.NAV_TAKEOFF:  # minimum pitch (Plane only, stored by every build)
        return _u16(p1), 0.0, 0.0, 0.0
    if cmd == MavCmd.NAV_RETURN_TO_LAUNCH:
        return 0.0, 0.0, 0.0, 0.0
    # The QuadPlane's (AP_Mission.cpp, mavlink_int_to_mission_cmd / mission_cmd_to_mavlink_int):
    # NAV_VTOL_TAKEOFF keeps its location only (param4 NaN reads back 0; measured on ArduPlane
    # SITL), NAV_VTOL_LAND its options (p1, uint16), DO_VTOL_TRANSITION its target state (uint8).
    if cmd == MavCmd.NAV_VTOL_TAKEOFF:
        return 0.0, 0.0, 0.0, 0.0
    if cmd == MavCmd.NAV_VTOL_LAND:
        return _u16(p1), 0.0, 0.0, 0.0
    if cmd == MavCmd.DO_VTOL_TRANSITION:
        return _u8(p1), 0.0, 0.0, 0.0
    # Commands gcs-alloc does not plan: assume they survive (compared as sent).
    return p1, p2, p3, p4


def stored_form(item: MissionItem, model: StorageModel) -> MissionItem:
    """The item as ``model``'s autopilot reads it back after storing it.

    Examples
    --------
    >>> wp = MissionItem(seq=2, frame=MavFrame.GLOBAL_RELATIVE_ALT_INT, command=MavCmd.NAV_WAYPOINT,
    ...                  param1=2.0, param2=3.0, param4=float("nan"), x=473977420, y=85455940, z=20)
    >>> got = stored_form(wp, StorageModel.ARDUPILOT)
    >>> int(got.frame), got.param1, got.param2, got.param4
    (3, 2.0, 0.0, 0.0)
    """
    if model is StorageModel.EXACT:
        return item
    if item.command not in _HAS_LOCATION and item.command not in _NO_LOCATION:
        return item
    p1, p2, p3, p4 = _ardupilot_params(item, model is StorageModel.ARDUPLANE)
    changes: dict[str, object] = {
        "param1": p1, "param2": p2, "param3": p3, "param4": p4, "autocontinue": True,
    }
    if item.command in _HAS_LOCATION:
        changes["frame"] = (MavFrame.GLOBAL_RELATIVE_ALT if item.frame in _RELATIVE_FRAMES
                            else MavFrame.GLOBAL)
        changes["z"] = _alt_cm_to_m(item.z)
    else:  # no Location stored: the zeroed packet
        changes.update(frame=MavFrame.GLOBAL, x=0, y=0, z=0.0)
    return item.replace(**changes)


def stored_mission(items: Sequence[MissionItem], model: StorageModel) -> list[MissionItem]:
    """:func:`stored_form` of every item."""
    return [stored_form(it, model) for it in items]


def verify_readback(
    sent: Sequence[MissionItem],
    received: Sequence[MissionItem],
    *,
    model: StorageModel,
    home: HomePolicy = HomePolicy.COMPARE,
    tolerance: MeaningTolerance | None = None,
) -> list[ItemDifference]:
    """The differences in meaning between what ``model``'s autopilot should read back after
    being sent ``sent`` and what it did read back (``received``). A field read back as sent
    is no difference either.

    Each difference names the value sent and, where the autopilot stores less, the value
    expected back (``ItemDifference.expected``).
    """
    # A field is right when it reads back as stored or, from a firmware that keeps more than the
    # one these rules were taken from, as sent: either way the vehicle holds our mission.
    diffs = compare_missions(stored_mission(sent, model), received, home=home,
                             tolerance=tolerance)
    if not diffs:
        return []
    as_sent = {(d.seq, d.field) for d in compare_missions(sent, received, home=home,
                                                          tolerance=tolerance)}
    by_seq = {it.seq: it for it in sent}
    out = []
    for d in diffs:
        if (d.seq, d.field) not in as_sent:
            continue
        original = by_seq.get(d.seq) if d.seq is not None else None
        sent_value = getattr(original, d.field) if original is not None else d.sent
        same = sent_value == d.sent or (isinstance(sent_value, float) and isinstance(d.sent, float)
                                        and math.isnan(sent_value) and math.isnan(d.sent))
        out.append(ItemDifference(seq=d.seq, field=d.field, sent=sent_value, received=d.received,
                                  expected=None if same else d.sent))
    return out


@dataclass(frozen=True, slots=True, kw_only=True)
class VerifiedUpload:
    """An upload and the download that checked it.

    ``verified`` is True only when the mission read back means the same as the one sent.
    ``download`` is None when the upload failed outright (nothing worth reading back).
    """

    upload: UploadSucceeded | TransferFailed
    download: DownloadSucceeded | TransferFailed | None
    differences: tuple[ItemDifference, ...]
    verified: bool

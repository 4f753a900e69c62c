"""The vehicle side of the MAVLink mission protocol, sans-I/O.

Theory of operation
-------------------
:class:`MissionServer` holds the stored mission (type 0; fence and rally are answered
MAV_MISSION_UNSUPPORTED) and the current item. A GCS drives it:

* upload: MISSION_COUNT -> we request each seq (``ardupilot``: always legacy MISSION_REQUEST, as
  ArduPilot does; ``px4``: MISSION_REQUEST until the GCS has used an _INT message, then
  MISSION_REQUEST_INT, as PX4's ``_int_mode`` does; a MISSION_ACK UNSUPPORTED from the GCS
  mid-upload switches the request kind and asks again) -> MISSION_ITEM_INT or MISSION_ITEM -> ... ->
  MISSION_ACK. An item that does not arrive within ``item_timeout_s`` is requested again, up to
  ``retries`` times, then the upload ends with MAV_MISSION_OPERATION_CANCELLED. An out-of-sequence
  item is ignored and the expected one requested again. An unsupported frame or command ends the
  upload with an error ACK. If our final ACK was lost, the GCS re-sends the last item: ``px4`` ACKs
  again; ``ardupilot`` answers MAV_MISSION_ERROR, as ArduPilot does for any item while not receiving.
  ``px4`` uploads are atomic (the old mission stays until the new one is complete); ``ardupilot``
  writes items as they arrive, so a failed upload leaves a mix, as ArduPilot does. A MISSION_COUNT
  from the same GCS in the middle of an upload: ``ardupilot`` starts over; ``px4``, once item 0
  has arrived, answers MAV_MISSION_ERROR ("busy") and the upload goes on, as PX4 does.
* download: MISSION_REQUEST_LIST -> MISSION_COUNT; every MISSION_REQUEST(_INT) is answered with
  the item (MISSION_ITEM_INT for _INT, MISSION_ITEM for the legacy request). The GCS's final ACK is
  optional. ``ardupilot`` stores and reads back what ArduCopter's AP_Mission keeps of each item
  (:mod:`sitl_mock.ap_mission`: param1 only of a NAV_WAYPOINT, plain frames, whole centimetres,
  NaN refused outside param4), reads seq 0 back as the current home ((0, 0, 0) before home is
  set), refuses a download while an upload is under way (DENIED), and says (as
  :class:`MissionText` from :meth:`MissionServer.next_text`, which the vehicle sends as STATUSTEXT) what ArduPilot says
  ("Flight plan received", "Only 0 items are supported", "got MISSION_REQUEST; use
  MISSION_REQUEST_INT!").
* MISSION_CLEAR_ALL, MISSION_SET_CURRENT (answered with MISSION_CURRENT). ``ardupilot`` refuses
  the clear with MAV_MISSION_ERROR while the vehicle is armed and flies its mission
  (``AP_Mission::clear``); PX4 clears in flight.

Inputs are decoded pymavlink messages and ``now_s`` (monotonic seconds); outputs are pymavlink
message objects from :meth:`messages_to_send`, and :class:`MissionEvent` values from
:meth:`next_event`. No sockets, no clock: the caller feeds time.
"""

from __future__ import annotations

import struct
import zlib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, ClassVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from . import ap_mission
from .constants import Flavour
from .mavlink_vocab import (
    MavCmd,
    MavComponent,
    MavFrame,
    MavMissionResult,
    MavMissionType,
    MavSeverity,
)

#: Frames a mission item may use. Local frames are refused; terrain frames need a terrain model
#: the mock does not have, so they are refused too.
SUPPORTED_FRAMES = frozenset({
    MavFrame.GLOBAL, MavFrame.GLOBAL_INT,
    MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT,
    MavFrame.MISSION,
})

#: Commands a mission may hold (the NAV ones are flown, the others accepted and stepped over,
#: DO_CHANGE_SPEED and DO_JUMP are honoured).
SUPPORTED_MISSION_COMMANDS = frozenset({
    MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_UNLIM, MavCmd.NAV_LOITER_TURNS,
    MavCmd.NAV_LOITER_TIME, MavCmd.NAV_RETURN_TO_LAUNCH, MavCmd.NAV_LAND,
    MavCmd.NAV_TAKEOFF, MavCmd.NAV_DELAY, MavCmd.CONDITION_DELAY,
    MavCmd.CONDITION_YAW, MavCmd.DO_JUMP, MavCmd.DO_CHANGE_SPEED,
    MavCmd.DO_SET_HOME, MavCmd.DO_SET_SERVO, MavCmd.DO_SET_ROI_LOCATION,
    MavCmd.DO_DIGICAM_CONTROL, MavCmd.DO_MOUNT_CONTROL,
    MavCmd.DO_SET_CAM_TRIGG_DIST, MavCmd.IMAGE_START_CAPTURE,
    MavCmd.IMAGE_STOP_CAPTURE, MavCmd.DO_LAND_START,
    MavCmd.NAV_VTOL_TAKEOFF, MavCmd.NAV_VTOL_LAND, MavCmd.DO_VTOL_TRANSITION,
})

#: Commands PX4 takes in a global frame (MavlinkMissionManager::parse_mavlink_mission_item);
#: any other command there is MAV_MISSION_UNSUPPORTED (a DO_ item goes in MAV_FRAME_MISSION).
_PX4_GLOBAL_COMMANDS = frozenset({
    MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_UNLIM, MavCmd.NAV_LOITER_TIME,
    MavCmd.NAV_LAND, MavCmd.NAV_TAKEOFF, MavCmd.DO_SET_ROI_LOCATION,
})

_PX4_PLAIN_FRAME = {MavFrame.GLOBAL_INT: MavFrame.GLOBAL,
                    MavFrame.GLOBAL_RELATIVE_ALT_INT: MavFrame.GLOBAL_RELATIVE_ALT}

_GLOBAL_FRAMES = frozenset({
    MavFrame.GLOBAL, MavFrame.GLOBAL_INT,
    MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT,
    MavFrame.GLOBAL_TERRAIN_ALT, MavFrame.GLOBAL_TERRAIN_ALT_INT,
})

@dataclass(frozen=True, slots=True, kw_only=True)
class MissionItem:
    """A stored mission item, in MISSION_ITEM_INT terms.

    For global frames ``x_int``/``y_int`` are latitude/longitude in degE7; for other frames they
    are the integer params 5/6. ``z`` is the altitude in metres (frame-relative) or param 7.
    """

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x_int: int = 0
    y_int: int = 0
    z: float = 0.0

    @property
    def is_global(self) -> bool:
        return self.frame in _GLOBAL_FRAMES

    @property
    def lat_deg(self) -> float:
        return self.x_int * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y_int * 1e-7

    @classmethod
    def from_message(cls, msg: Any) -> MissionItem:
        """From a decoded MISSION_ITEM_INT or (legacy, float degrees) MISSION_ITEM."""
        if msg.get_type() == "MISSION_ITEM_INT":
            x_int, y_int = int(msg.x), int(msg.y)
        elif msg.frame in _GLOBAL_FRAMES:
            x_int, y_int = round(msg.x * 1e7), round(msg.y * 1e7)
        else:
            x_int, y_int = round(msg.x), round(msg.y)
        return cls(seq=int(msg.seq), frame=int(msg.frame), command=int(msg.command),
                   current=int(msg.current), autocontinue=int(msg.autocontinue),
                   param1=float(msg.param1), param2=float(msg.param2), param3=float(msg.param3),
                   param4=float(msg.param4), x_int=x_int, y_int=y_int, z=float(msg.z))

    def to_item_int(self, target_system: int, target_component: int) -> Any:
        return mavlink2.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4,
            self.x_int, self.y_int, self.z, MavMissionType.MISSION)

    def to_item(self, target_system: int, target_component: int) -> Any:
        scale = 1e-7 if self.is_global else 1.0
        return mavlink2.MAVLink_mission_item_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4,
            self.x_int * scale, self.y_int * scale, self.z, MavMissionType.MISSION)


# ------------------------------------------------------------------ opaque_id on the wire

class _MissionAckOpaque(mavlink2.MAVLink_mission_ack_message):  # type: ignore[misc]
    """MISSION_ACK with the MAVLink 2 extension ``opaque_id`` (uint32), which pymavlink 2.4.50's
    generated dialect lacks. The extension goes after the base fields; CRC_EXTRA covers only the
    base fields, so older decoders read the message and ignore the extra bytes."""

    _wire = struct.Struct("<BBBBI")

    def __init__(self, target_system: int, target_component: int, type: int,
                 mission_type: int = MavMissionType.MISSION, opaque_id: int = 0) -> None:
        super().__init__(target_system, target_component, type, mission_type)
        self.opaque_id = opaque_id

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        packed: bytes = self._pack(mav, self.crc_extra, self._wire.pack(
            self.target_system, self.target_component, self.type, self.mission_type,
            self.opaque_id), force_mavlink1=force_mavlink1)
        return packed


class _MissionCountOpaque(mavlink2.MAVLink_mission_count_message):  # type: ignore[misc]
    """MISSION_COUNT with the ``opaque_id`` extension (see :class:`_MissionAckOpaque`)."""

    _wire = struct.Struct("<HBBBI")

    def __init__(self, target_system: int, target_component: int, count: int,
                 mission_type: int = MavMissionType.MISSION, opaque_id: int = 0) -> None:
        super().__init__(target_system, target_component, count, mission_type)
        self.opaque_id = opaque_id

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        packed: bytes = self._pack(mav, self.crc_extra, self._wire.pack(
            self.count, self.target_system, self.target_component, self.mission_type,
            self.opaque_id), force_mavlink1=force_mavlink1)
        return packed


# ----------------------------------------------------------------------------- events

@dataclass(frozen=True, slots=True, kw_only=True)
class MissionUploaded:
    """An upload completed and was accepted; ``count`` items are now stored."""

    count: int


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionUploadFailed:
    """An upload ended with an error ACK (``result``)."""

    result: MavMissionResult


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionCleared:
    """MISSION_CLEAR_ALL (or an empty upload) emptied the mission."""


@dataclass(frozen=True, slots=True, kw_only=True)
class CurrentItemSet:
    """The GCS set the current item with MISSION_SET_CURRENT."""

    seq: int


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionText:
    """What the firmware says about the exchange in STATUSTEXT (the vehicle sends it)."""

    severity: MavSeverity
    text: str


MissionEvent = MissionUploaded | MissionUploadFailed | MissionCleared | CurrentItemSet


@dataclass(slots=True)
class _Upload:
    peer: tuple[int, int]
    count: int
    expected_seq: int
    retries_left: int
    deadline_s: float
    items: list[MissionItem]


class MissionServer:
    """Vehicle side of the mission protocol (see the module docstring).

    Parameters
    ----------
    system_id : our system id; messages addressed to another system are ignored.
    flavour : ``ardupilot`` requests with MISSION_REQUEST, keeps seq 0 as home, reads back plain
        frames, uploads non-atomically and refuses uploads with NO_SPACE while booting.
    home_item : returns the item an ``ardupilot`` vehicle reports as seq 0 (its current home).
    capacity : most items it stores; a larger MISSION_COUNT gets MAV_MISSION_NO_SPACE.
    item_timeout_s, retries : re-request an item after ``item_timeout_s``, ``retries`` times.
    booting_until_s : an ``ardupilot`` vehicle refuses uploads with NO_SPACE before this time.
    reject_result : if set, every upload is refused with this result (a fault).
    """

    def __init__(
        self,
        *,
        system_id: int,
        flavour: Flavour,
        home_item: Callable[[], MissionItem],
        capacity: int = 500,
        item_timeout_s: float = 0.25,
        retries: int = 5,
        booting_until_s: float = 0.0,
        reject_result: MavMissionResult | None = None,
        plane: bool = False,
    ) -> None:
        self.system_id = system_id
        self.flavour = flavour
        #: ``ardupilot``: store items as ArduPlane does (``ap_mission.store(plane=True)``).
        self.plane = plane
        self.capacity = capacity
        self.item_timeout_s = item_timeout_s
        self.retries = retries
        self.booting_until_s = booting_until_s
        #: ``ardupilot``: asked before a MISSION_CLEAR_ALL; True refuses it (MAV_MISSION_ERROR), as
        #: ``AP_Mission::clear`` does while the vehicle is armed and its mission runs (the vehicle
        #: sets it: it knows both).
        self.clear_refused: Callable[[], bool] = lambda: False
        self.reject_result = reject_result
        self._home_item = home_item
        self._items: list[MissionItem] = []
        #: Id of the stored plan, sent in MISSION_COUNT and the final MISSION_ACK (0: none).
        self.opaque_id = 0
        self._current_seq = 0
        self._upload: _Upload | None = None
        # (peer, count) of the last accepted upload, to re-ACK a re-sent last item.
        self._last_accepted: tuple[tuple[int, int], int] | None = None
        self._out: list[Any] = []
        self._events: deque[MissionEvent] = deque()
        self._request_warning_sent = False
        self._texts: deque[MissionText] = deque()
        # PX4's _int_mode: starts false, follows the last _INT / legacy message from the GCS.
        self._int_mode = False
        #: Uploads begun (a MISSION_COUNT of the mission type that was not refused) and completed.
        self.uploads_started = 0
        self.uploads_accepted = 0

    # ----------------------------------------------------------------- what is stored

    @property
    def items(self) -> tuple[MissionItem, ...]:
        """The stored items as they would be read back (``ardupilot``: seq 0 is home)."""
        return tuple(self._readback(i) for i in range(self.count))

    @property
    def count(self) -> int:
        """Number of items a download returns (``ardupilot``: home included once a mission was
        stored; 0 on a fresh or cleared vehicle, as ``AP_Mission::num_commands``)."""
        return len(self._items)

    @property
    def current_seq(self) -> int:
        return self._current_seq

    @property
    def uploading(self) -> bool:
        return self._upload is not None

    def set_current(self, seq: int) -> None:
        """Called by the flight logic when it moves to item ``seq``."""
        self._current_seq = seq

    def stored_item(self, seq: int) -> MissionItem:
        """The item at ``seq`` as stored (frame as uploaded), for the flight logic."""
        return self._items[seq]

    @property
    def stored_count(self) -> int:
        return len(self._items)

    # ------------------------------------------------------------------ sans-I/O API

    def messages_to_send(self) -> list[Any]:
        out, self._out = self._out, []
        return out

    def next_event(self) -> MissionEvent | None:
        return self._events.popleft() if self._events else None

    def next_text(self) -> MissionText | None:
        """What the firmware would say in STATUSTEXT about the exchange (the vehicle sends it)."""
        return self._texts.popleft() if self._texts else None

    def next_deadline(self) -> float | None:
        return self._upload.deadline_s if self._upload is not None else None

    def handle_timer(self, now_s: float) -> None:
        up = self._upload
        if up is None or now_s < up.deadline_s:
            return
        if up.retries_left > 0:
            up.retries_left -= 1
            up.deadline_s = now_s + self.item_timeout_s
            self._request(up.peer, up.expected_seq)
        else:
            self._finish_upload(MavMissionResult.OPERATION_CANCELLED)

    def receive_message(self, msg: Any, now_s: float) -> bool:
        """Handle a mission-protocol message; returns False if it was not one (or not for us)."""
        kind = msg.get_type()
        handler = self._HANDLERS.get(kind)
        if handler is None:
            return False
        if getattr(msg, "target_system", self.system_id) != self.system_id:
            return False
        if getattr(msg, "target_component", MavComponent.AUTOPILOT1) not in (
                MavComponent.ALL, MavComponent.AUTOPILOT1):
            return False
        handler(self, msg, (msg.get_srcSystem(), msg.get_srcComponent()), now_s)
        return True

    # ------------------------------------------------------------------ handlers

    def _on_count(self, msg: Any, peer: tuple[int, int], now_s: float) -> None:
        mission_type = getattr(msg, "mission_type", MavMissionType.MISSION)
        if mission_type != MavMissionType.MISSION:
            self._ack(peer, MavMissionResult.UNSUPPORTED, mission_type)
            return
        if self._upload is not None and self._upload.peer != peer:
            self._ack(peer, MavMissionResult.DENIED)  # busy with another GCS
            return
        if (self.flavour is Flavour.PX4 and self._upload is not None
                and self._upload.expected_seq > 0):
            # PX4 (MavlinkMissionManager::handle_mission_count) in the middle of an upload from
            # this GCS: "busy, already receiving seq N", MAV_MISSION_ERROR, and the upload goes
            # on. (Before item 0 arrived it asks for item 0 again, as below.) ArduPilot restarts
            # the upload (MissionItemProtocol::cancel_upload).
            self._ack(peer, MavMissionResult.ERROR)
            self._text(MavSeverity.CRITICAL, "WPM: REJ. CMD: Busy")
            return
        self._upload = None
        if self.reject_result is not None:
            self._fail(peer, self.reject_result)
            return
        if self.flavour is Flavour.ARDUPILOT and now_s < self.booting_until_s:
            # ArduPilot before its storage is up (MissionItemProtocol::handle_mission_count).
            self._fail(peer, MavMissionResult.NO_SPACE)
            self._text(MavSeverity.WARNING, "Only 0 items are supported")
            return
        count = int(msg.count)
        if count > self.capacity:
            self._fail(peer, MavMissionResult.NO_SPACE)
            if self.flavour is Flavour.ARDUPILOT:
                self._text(MavSeverity.WARNING,
                           f"Only {self.capacity} items are supported")
            return
        if count == 0:
            self._clear()
            self._ack(peer, MavMissionResult.ACCEPTED)
            self._last_accepted = None
            return
        self._upload = _Upload(peer=peer, count=count, expected_seq=0, retries_left=self.retries,
                               deadline_s=now_s + self.item_timeout_s, items=[])
        self.uploads_started += 1
        self._request_warning_sent = False
        self._request(peer, 0)

    def _on_item(self, msg: Any, peer: tuple[int, int], now_s: float) -> None:
        if getattr(msg, "mission_type", MavMissionType.MISSION) != MavMissionType.MISSION:
            return
        up = self._upload
        if up is None:
            if self.flavour is Flavour.ARDUPILOT:
                # GCS_MAVLINK::handle_mission_item: an item while not receiving is answered
                # MAV_MISSION_ERROR, a repeated last item after a lost ACK included.
                self._ack(peer, MavMissionResult.ERROR)
                return
            last = self._last_accepted
            if last is not None and last[0] == peer and msg.seq == last[1] - 1:
                # Our ACK was lost (PX4 acknowledges the repeated last item again).
                self._ack(peer, MavMissionResult.ACCEPTED, opaque_id=self.opaque_id)
            return
        if peer != up.peer:
            return
        if msg.seq != up.expected_seq:
            if msg.seq > up.expected_seq:
                self._request(peer, up.expected_seq)
                up.deadline_s = now_s + self.item_timeout_s
            return  # a duplicate of one we have: ignore
        item = MissionItem.from_message(msg)
        self._int_mode = msg.get_type() == "MISSION_ITEM_INT"
        if self.flavour is Flavour.ARDUPILOT:
            if msg.get_type() == "MISSION_ITEM" and ap_mission.has_location(item.command):
                item = replace(item, x_int=ap_mission.legacy_degE7(msg.x),
                               y_int=ap_mission.legacy_degE7(msg.y))
            stored = (ap_mission.store(item, plane=self.plane)
                      if item.command in SUPPORTED_MISSION_COMMANDS
                      else MavMissionResult.UNSUPPORTED)
            if isinstance(stored, MavMissionResult):
                self._fail(peer, stored)
                return
            # ArduPilot writes items to storage as they come (a failed upload is not rolled back).
            item = stored
            if item.seq < len(self._items):
                self._items[item.seq] = item
            else:
                self._items.append(item)
        elif item.frame not in SUPPORTED_FRAMES:
            self._fail(peer, MavMissionResult.UNSUPPORTED_FRAME)
            return
        elif item.command not in SUPPORTED_MISSION_COMMANDS or (
                item.frame in _GLOBAL_FRAMES and item.command not in _PX4_GLOBAL_COMMANDS):
            self._fail(peer, MavMissionResult.UNSUPPORTED)
            return
        if item.command == MavCmd.NAV_TAKEOFF:
            # PX4's parse_mavlink_mission_item keeps a takeoff's position, altitude and yaw
            # (param 4) only: params 1..3 read back 0 (SITL v1.15.2, measured).
            item = replace(item, param1=0.0, param2=0.0, param3=0.0)
        up.items.append(item)
        up.expected_seq += 1
        up.retries_left = self.retries
        up.deadline_s = now_s + self.item_timeout_s
        if up.expected_seq < up.count:
            self._request(peer, up.expected_seq)
            return
        # Complete.
        if self.flavour is Flavour.ARDUPILOT:
            del self._items[up.count:]
        else:
            self._items = list(up.items)
        self._upload = None
        # ArduPilot starts at its first item after home; PX4 at the item the upload marked
        # current (mavlink_mission.cpp: _transfer_current_seq), the first when none is.
        self._current_seq = 1 if (self.flavour is Flavour.ARDUPILOT and up.count > 1) else \
            0 if self.flavour is Flavour.ARDUPILOT else \
            next((it.seq for it in up.items if it.current), 0)
        self._last_accepted = (peer, up.count)
        self._update_opaque_id()
        self.uploads_accepted += 1
        self._ack(peer, MavMissionResult.ACCEPTED, opaque_id=self.opaque_id)
        if self.flavour is Flavour.ARDUPILOT:
            self._text(MavSeverity.INFO, "Flight plan received")
        self._events.append(MissionUploaded(count=up.count))

    def store(self, items: list[MissionItem] | tuple[MissionItem, ...]) -> None:
        """Store ``items`` as if someone else (another GCS behind a router, a companion computer)
        had uploaded them: the mission changes under the GCS talking to us, which sees it only
        in MISSION_CURRENT and by reading the mission back. An empty list clears it."""
        self._upload = None
        self._last_accepted = None
        if not items:
            self._clear()
            return
        stored = []
        for seq, item in enumerate(items):
            item = replace(item, seq=seq)
            if self.flavour is Flavour.ARDUPILOT and seq > 0:
                kept = ap_mission.store(item, plane=self.plane)
                if isinstance(kept, MavMissionResult):
                    raise ValueError(f"ArduPilot refuses item {seq} with {kept.name}: {item!r}")
                item = kept
            stored.append(item)
        self._items = stored
        self._current_seq = 1 if (self.flavour is Flavour.ARDUPILOT and len(stored) > 1) else 0
        self._update_opaque_id()
        self._events.append(MissionUploaded(count=len(stored)))

    def _on_request_list(self, msg: Any, peer: tuple[int, int], now_s: float) -> None:
        mission_type = getattr(msg, "mission_type", MavMissionType.MISSION)
        if mission_type != MavMissionType.MISSION:
            self._ack(peer, MavMissionResult.UNSUPPORTED, mission_type)
            return
        if self.flavour is Flavour.ARDUPILOT and self._upload is not None:
            self._ack(peer, MavMissionResult.DENIED)  # someone is uploading
            return
        self._out.append(_MissionCountOpaque(
            peer[0], peer[1], self.count, MavMissionType.MISSION, self.opaque_id))

    def _on_request(self, msg: Any, peer: tuple[int, int], now_s: float) -> None:
        mission_type = getattr(msg, "mission_type", MavMissionType.MISSION)
        if mission_type != MavMissionType.MISSION:
            self._ack(peer, MavMissionResult.UNSUPPORTED, mission_type)
            return
        seq = int(msg.seq)
        if (self.flavour is Flavour.ARDUPILOT and self._upload is not None
                and msg.get_type() == "MISSION_REQUEST_INT"):
            self._ack(peer, MavMissionResult.DENIED)  # someone is uploading
            return
        home_always = self.flavour is Flavour.ARDUPILOT and seq == 0  # get_item: home always reads
        if not (0 <= seq < self.count or home_always):
            self._ack(peer, MavMissionResult.INVALID_SEQUENCE)
            return
        item = self._readback(seq)
        self._int_mode = msg.get_type() == "MISSION_REQUEST_INT"
        if self.flavour is Flavour.PX4 and not self._int_mode:
            # PX4 in float mode sends the plain frame of an _INT one.
            item = replace(item, frame=int(_PX4_PLAIN_FRAME.get(MavFrame(item.frame),
                                                                MavFrame(item.frame))))
        if msg.get_type() == "MISSION_REQUEST_INT":
            self._out.append(item.to_item_int(*peer))
        else:
            self._out.append(item.to_item(*peer))
            if self.flavour is Flavour.ARDUPILOT and not self._request_warning_sent:
                self._request_warning_sent = True
                self._text(MavSeverity.WARNING,
                           "got MISSION_REQUEST; use MISSION_REQUEST_INT!")

    def _on_ack(self, msg: Any, peer: tuple[int, int], now_s: float) -> None:
        # The end of a download (optional), or a GCS cancelling our upload with an error.
        up = self._upload
        if (self.flavour is Flavour.PX4 and up is not None and peer == up.peer
                and msg.type == MavMissionResult.UNSUPPORTED):
            # PX4 (handle_mission_ack, GETLIST): the GCS does not take this request kind; switch
            # between MISSION_REQUEST and MISSION_REQUEST_INT and ask again.
            self._int_mode = not self._int_mode
            up.deadline_s = now_s + self.item_timeout_s
            self._request(peer, up.expected_seq)
            return
        if up is not None and peer == up.peer and msg.type != MavMissionResult.ACCEPTED:
            self._upload = None

    def _on_clear_all(self, msg: Any, peer: tuple[int, int], now_s: float) -> None:
        mission_type = getattr(msg, "mission_type", MavMissionType.MISSION)
        if mission_type not in (MavMissionType.MISSION,
                                MavMissionType.ALL):
            self._ack(peer, MavMissionResult.UNSUPPORTED, mission_type)
            return
        self._upload = None
        if self.flavour is Flavour.ARDUPILOT and self.clear_refused():
            # MissionItemProtocol::handle_mission_clear_all: clear_all_items() -> AP_Mission::clear
            # is false "while it is running unless disarmed"; the answer is MAV_MISSION_ERROR.
            self._ack(peer, MavMissionResult.ERROR, mission_type)
            return
        self._last_accepted = None
        self._clear()
        self._ack(peer, MavMissionResult.ACCEPTED, mission_type)

    def _on_set_current(self, msg: Any, peer: tuple[int, int], now_s: float) -> None:
        self.request_current(int(msg.seq))

    def request_current(self, seq: int) -> bool:
        """A GCS asks for item ``seq`` to be current (MISSION_SET_CURRENT or
        MAV_CMD_DO_SET_MISSION_CURRENT); returns False (and changes nothing) if it is invalid.

        Either way a :class:`CurrentItemSet` event follows, which the vehicle answers with
        MISSION_CURRENT, as the spec asks.
        """
        ok = 0 <= seq < self.count
        if ok:
            if self.flavour is Flavour.ARDUPILOT and seq == 0 and self.count > 1:
                seq = 1  # home cannot be the current item
            self._current_seq = seq
        self._events.append(CurrentItemSet(seq=self._current_seq))
        return ok

    _HANDLERS: ClassVar[dict[str, Callable[[MissionServer, Any, tuple[int, int], float], None]]] = {
        "MISSION_COUNT": _on_count,
        "MISSION_ITEM_INT": _on_item,
        "MISSION_ITEM": _on_item,
        "MISSION_REQUEST_LIST": _on_request_list,
        "MISSION_REQUEST_INT": _on_request,
        "MISSION_REQUEST": _on_request,
        "MISSION_ACK": _on_ack,
        "MISSION_CLEAR_ALL": _on_clear_all,
        "MISSION_SET_CURRENT": _on_set_current,
    }

    # ------------------------------------------------------------------ helpers

    def _readback(self, seq: int) -> MissionItem:
        if self.flavour is Flavour.ARDUPILOT:
            # get_item compares the command id with the current nav index: current reads 0.
            item = replace(self._home_item(), seq=0) if seq == 0 else self._items[seq]
            return replace(item, current=0)
        return replace(self._items[seq], current=1 if seq == self._current_seq else 0)

    def _clear(self) -> None:
        self._items = []
        self._current_seq = 0
        self.opaque_id = 0
        self._events.append(MissionCleared())

    def _request(self, peer: tuple[int, int], seq: int) -> None:
        # ArduPilot always requests with MISSION_REQUEST; PX4 with the mode it is in.
        if self.flavour is Flavour.ARDUPILOT or not self._int_mode:
            msg = mavlink2.MAVLink_mission_request_message(
                peer[0], peer[1], seq, MavMissionType.MISSION)
        else:
            msg = mavlink2.MAVLink_mission_request_int_message(
                peer[0], peer[1], seq, MavMissionType.MISSION)
        self._out.append(msg)

    def _text(self, severity: MavSeverity, text: str) -> None:
        self._texts.append(MissionText(severity=severity, text=text))

    def _ack(self, peer: tuple[int, int], result: MavMissionResult,
             mission_type: int = MavMissionType.MISSION,
             opaque_id: int = 0) -> None:
        self._out.append(_MissionAckOpaque(peer[0], peer[1], int(result), mission_type, opaque_id))

    def _update_opaque_id(self) -> None:
        # An id of the stored plan that changes when the plan does (0 means "none").
        if not self._items:
            self.opaque_id = 0
            return
        digest = zlib.crc32(repr([(i.frame, i.command, i.param1, i.param2, i.param3, i.param4,
                                   i.x_int, i.y_int, i.z) for i in self._items]).encode())
        self.opaque_id = digest or 1

    def _fail(self, peer: tuple[int, int], result: MavMissionResult) -> None:
        self._upload = None
        self._ack(peer, result)
        self._events.append(MissionUploadFailed(result=result))

    def _finish_upload(self, result: MavMissionResult) -> None:
        up = self._upload
        assert up is not None
        self._fail(up.peer, result)

"""Is an ArduPlane a QuadPlane? Its HEARTBEAT does not say: ask its ``Q_ENABLE``.

What this is for: ArduPlane calls itself MAV_TYPE_FIXED_WING whether or not it has VTOL motors
(``QuadPlane::get_mav_type``, ArduPlane/quadplane.cpp: ``Q_MAV_TYPE`` 0, the default, gives
FIXED_WING; measured on ArduPlane V4.8.0-dev SITL ``--model quadplane``: HEARTBEAT type 1). A
QuadPlane flown as a plane never gets a landing pad's task nor lands at its task, and is
released to RTL where it could QLAND. So every ArduPilot system that says FIXED_WING is asked
for ``Q_ENABLE`` (PARAM_REQUEST_READ by name; ``QuadPlane::var_info``, 1 = enabled) and, until
it answers or :data:`ANSWER_WAIT_S` has passed, it is not *settled*: the supervisor does not
allocate it (a first plan made for a plane would be replanned, and uploaded twice). No answer in
that time (a build without the QuadPlane code has no such parameter, and ArduPilot answers an
unknown name with nothing): a plane.

What it must not do: no I/O, no clock (``now_s``: monotonic seconds). It makes the messages; the
supervisor sends them and tells it what came back.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.mavlink_vocab import MavAutopilot, MavComponent, MavType

__all__ = ["ANSWER_WAIT_S", "PARAM", "RESEND_S", "QuadPlaneCheck"]

#: The parameter asked (ArduPlane ``Q_ENABLE``: 0 plane, 1 QuadPlane).
PARAM: Final = "Q_ENABLE"
#: Seconds between two reads while no answer came (a read or its answer may be lost).
RESEND_S: Final = 1.0
#: Seconds after the first read without an answer after which the vehicle is taken for a plane.
ANSWER_WAIT_S: Final = 6.0


@dataclass(slots=True)
class _Asked:
    first_s: float
    last_s: float
    vtol: bool | None = None  # None: not answered


class QuadPlaneCheck:
    """The ``Q_ENABLE`` reads, by vehicle (sent as ``own_system``/``own_component``)."""

    def __init__(self, *, own_system: int, own_component: int) -> None:
        self.own_system = own_system
        self.own_component = own_component
        self._asked: dict[int, _Asked] = {}

    @staticmethod
    def applies(autopilot: int, mav_type: int) -> bool:
        """Does a HEARTBEAT of ``autopilot`` with ``mav_type`` leave the question open?"""
        return int(autopilot) == MavAutopilot.ARDUPILOTMEGA and int(mav_type) == MavType.FIXED_WING

    def heartbeat(self, sysid: int, *, autopilot: int, mav_type: int, now_s: float) -> Any | None:
        """A HEARTBEAT of ``sysid``: the PARAM_REQUEST_READ to send it now, or None (not an
        ArduPlane, answered, asked less than :data:`RESEND_S` ago, or its wait is over: a late
        answer is still taken)."""
        if not self.applies(autopilot, mav_type):
            return None
        asked = self._asked.get(sysid)
        if asked is None:
            asked = self._asked[sysid] = _Asked(first_s=now_s, last_s=now_s)
        elif (asked.vtol is not None or now_s - asked.last_s < RESEND_S
              or now_s - asked.first_s >= ANSWER_WAIT_S):  # answered, just asked, given up
            return None
        asked.last_s = now_s
        return mavlink2.MAVLink_param_request_read_message(
            sysid, MavComponent.AUTOPILOT1, PARAM.encode(), -1)

    def param_value(self, sysid: int, param_id: str | bytes, value: float) -> bool:
        """A PARAM_VALUE from ``sysid``: True when it answers the question (now settled)."""
        name = param_id.decode(errors="replace") if isinstance(param_id, bytes) else param_id
        asked = self._asked.get(sysid)
        if asked is None or name.rstrip("\x00") != PARAM:
            return False
        asked.vtol = value >= 0.5
        return True

    def is_quadplane(self, sysid: int) -> bool:
        """Did ``sysid`` say ``Q_ENABLE`` 1?"""
        asked = self._asked.get(sysid)
        return asked is not None and asked.vtol is True

    def settled(self, sysid: int, now_s: float) -> bool:
        """May ``sysid`` be allocated: never asked (not an ArduPlane), answered, or its wait
        over?"""
        asked = self._asked.get(sysid)
        return asked is None or asked.vtol is not None or now_s - asked.first_s >= ANSWER_WAIT_S

    def rebooted(self, sysid: int) -> None:
        """New firmware or parameters, maybe: ask again."""
        self._asked.pop(sysid, None)

"""The vehicle side of the MAVLink parameter protocol, sans-I/O: a few real parameters per flavour.

Theory of operation
-------------------
:class:`ParameterServer` holds a small set of the flavour's real parameters (names, types and
defaults from the firmware, :data:`ARDUPILOT_PARAMS` and :data:`PX4_PARAMS`) and answers a GCS as
the firmware does:

* PARAM_REQUEST_LIST -> one PARAM_VALUE per parameter, ``param_index`` 0..N-1 and
  ``param_count`` N (ArduPilot ``GCS_MAVLINK::queued_param_send``: in its table order; PX4
  ``MavlinkParametersManager::send_one``: in name order, preceded by ``_HASH_CHECK``, a UINT32
  hash of every name and value with ``param_index`` -1, which a GCS uses to load a cached copy).
* PARAM_REQUEST_READ -> that parameter's PARAM_VALUE, by index or (index -1) by name. An unknown
  one gets no answer, except on PX4 an unknown index: STATUSTEXT "[pm] unknown param ID: N".
  ArduPilot answers a read by name with ``param_index`` -1 (it echoes the request's index); PX4
  with the parameter's index.
* PARAM_SET -> the new value, echoed as PARAM_VALUE (ArduPilot ``AP_Param::save`` notifies every
  GCS, ``param_index`` -1; PX4 ``send_param`` answers with its index). ArduPilot ignores an
  unknown name; PX4 says "[pm] unknown param: NAME", or "[pm] param types mismatch param: NAME"
  when ``param_type`` is not the parameter's, and changes nothing.

How a value sits in the float ``param_value`` (MAVLink's parameter encoding): ArduPilot casts an
integer to float (``AP_Param::cast_to_float``; MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST), and
rounds a float it is sent back to the integer type, clamped to its range (``AP_Param::set_float``);
PX4 copies an INT32's four bytes into the float (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE),
so MAV_SYS_ID 1 reads as 1.4e-45 to a GCS that does not know it.

What it must not do: no I/O and no clock. Two parameters change how the vehicle behaves
(``FENCE_ENABLE``: its SYS_STATUS geofence enabled bit; ``MIS_TAKEOFF_ALT``: PX4's NAV_TAKEOFF
without an altitude); the others are stored and echoed.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections import deque
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .constants import Flavour
from .mavlink_vocab import MavParamType, MavSeverity

__all__ = ["ARDUPILOT_PARAMS", "PX4_PARAMS", "ParamSpec", "ParamText", "ParameterServer",
           "arduplane_params", "decode_value", "encode_value"]

#: PARAM_VALUE.param_index of a value not sent as part of a list (uint16 -1).
NO_INDEX = 0xFFFF
#: PX4's hash of the parameter set, sent first in a list and read by name.
HASH_PARAM = "_HASH_CHECK"

_INT_RANGE: dict[MavParamType, tuple[int, int]] = {
    MavParamType.INT8: (-(2**7), 2**7 - 1),
    MavParamType.INT16: (-(2**15), 2**15 - 1),
    MavParamType.INT32: (-(2**31), 2**31 - 1),
    MavParamType.UINT32: (0, 2**32 - 1),
}


@dataclass(frozen=True, slots=True, kw_only=True)
class ParamSpec:
    """One parameter: its name, type and default, and what it means (units in the text)."""

    name: str
    type: MavParamType
    default: float
    meaning: str

    @property
    def is_int(self) -> bool:
        return self.type is not MavParamType.REAL32


#: ArduCopter 4.5 parameters (``ArduCopter/Parameters.h``, ``AC_WPNav``, ``AC_Fence``,
#: ``AP_Arming``), in its table order. SYSID_THISMAV is replaced by the vehicle's system id.
ARDUPILOT_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(name="SYSID_THISMAV", type=MavParamType.INT16, default=1,
              meaning="MAVLink system id of this vehicle"),
    ParamSpec(name="RTL_ALT", type=MavParamType.INT32, default=1500,
              meaning="RTL return altitude, cm above home"),
    ParamSpec(name="WPNAV_SPEED", type=MavParamType.REAL32, default=1000.0,
              meaning="horizontal speed between waypoints, cm/s"),
    ParamSpec(name="WPNAV_RADIUS", type=MavParamType.REAL32, default=200.0,
              meaning="waypoint radius, cm (Copter's acceptance radius: item param2 is not kept)"),
    ParamSpec(name="FENCE_ENABLE", type=MavParamType.INT8, default=0,
              meaning="geofence enabled (SYS_STATUS MAV_SYS_STATUS_GEOFENCE enabled bit)"),
    ParamSpec(name="FENCE_ACTION", type=MavParamType.INT8, default=1,
              meaning="action on a breach, 1 = RTL or land"),
    ParamSpec(name="ARMING_CHECK", type=MavParamType.INT32, default=1,
              meaning="arming checks bitmask, 1 = all (MAVProxy says 'Arming checks disabled' "
                      "on arming otherwise)"),
)

#: What an ArduPlane adds (ArduPlane/quadplane.cpp ``QuadPlane::var_info``): Q_ENABLE, 0 on a plane,
#: 1 on a QuadPlane -- what tells a GCS a QuadPlane, whose HEARTBEAT says FIXED_WING.
def arduplane_params(*, quadplane: bool) -> tuple[ParamSpec, ...]:
    return (ParamSpec(name="Q_ENABLE", type=MavParamType.INT8, default=1 if quadplane else 0,
                      meaning="QuadPlane (VTOL lift motors) enabled"),)


#: PX4 v1.15 parameters (``mavlink_main``, ``mc_pos_control``, ``navigator`` param files), in
#: name order as PX4 indexes them. MAV_SYS_ID is replaced by the vehicle's system id.
PX4_PARAMS: tuple[ParamSpec, ...] = tuple(sorted((
    ParamSpec(name="MAV_SYS_ID", type=MavParamType.INT32, default=1,
              meaning="MAVLink system id of this vehicle"),
    ParamSpec(name="MPC_XY_CRUISE", type=MavParamType.REAL32, default=5.0,
              meaning="horizontal cruise speed in missions, m/s"),
    ParamSpec(name="RTL_RETURN_ALT", type=MavParamType.REAL32, default=60.0,
              meaning="return altitude, m above home"),
    ParamSpec(name="GF_ACTION", type=MavParamType.INT32, default=2,
              meaning="geofence violation action, 2 = hold"),
    ParamSpec(name="MIS_TAKEOFF_ALT", type=MavParamType.REAL32, default=2.5,
              meaning="takeoff altitude when none is given, m (what the mock's NAV_TAKEOFF uses)"),
), key=lambda p: p.name))

_SYSID_PARAM = {Flavour.ARDUPILOT: "SYSID_THISMAV", Flavour.PX4: "MAV_SYS_ID"}


@dataclass(frozen=True, slots=True)
class ParamText:
    """A STATUSTEXT the firmware sends about a parameter request."""

    severity: MavSeverity
    text: str


def _f32(x: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


def encode_value(flavour: Flavour, type_: MavParamType, value: float) -> float:
    """``value`` as it travels in ``param_value`` from a ``flavour`` vehicle."""
    if type_ is MavParamType.REAL32:
        return _f32(value)
    if flavour is Flavour.ARDUPILOT:
        return _f32(float(int(value)))  # C cast
    fmt = "<I" if type_ is MavParamType.UINT32 else "<i"
    return float(struct.unpack("<f", struct.pack(fmt, int(value)))[0])  # the bytes, as a float


def decode_value(flavour: Flavour, type_: MavParamType, wire: float) -> float:
    """What a ``flavour`` vehicle stores when sent ``wire`` for a parameter of ``type_``."""
    if type_ is MavParamType.REAL32:
        return _f32(wire)
    if flavour is Flavour.PX4:
        fmt = "<I" if type_ is MavParamType.UINT32 else "<i"
        return float(struct.unpack(fmt, struct.pack("<f", wire))[0])
    # AP_Param::set_float: a little rounding towards the nearest integer, then clamped.
    lo, hi = _INT_RANGE[type_]
    if not math.isfinite(wire):
        return float(lo if wire < 0 else hi) if math.isinf(wire) else 0.0
    nudged = wire + (0.01 if wire >= 0 else -0.01)
    return float(max(lo, min(hi, math.trunc(nudged))))


def _param_id(msg: Any) -> str:
    raw = msg.param_id
    text = raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)
    return text.split("\0", 1)[0][:16]


class ParameterServer:
    """The parameters of one vehicle (see the module docstring).

    Parameters
    ----------
    flavour : whose parameter set and protocol behaviour.
    system_id, component_id : the vehicle's address (requests for others are ignored).
    extra : parameters of its firmware beside the flavour's (ArduPlane's: :func:`arduplane_params`).
    """

    def __init__(self, *, flavour: Flavour, system_id: int, component_id: int = 1,
                 extra: tuple[ParamSpec, ...] = ()) -> None:
        self.flavour = flavour
        self.system_id = system_id
        self.component_id = component_id
        specs = (ARDUPILOT_PARAMS if flavour is Flavour.ARDUPILOT else PX4_PARAMS) + extra
        self.specs: tuple[ParamSpec, ...] = specs
        self._index = {p.name: i for i, p in enumerate(specs)}
        self._values: dict[str, float] = {p.name: float(p.default) for p in specs}
        self._values[_SYSID_PARAM[flavour]] = float(system_id)
        self._out: list[Any] = []
        self._texts: deque[ParamText] = deque()
        self.lists_sent = 0

    # ------------------------------------------------------------------ sans-I/O API

    def receive_message(self, msg: Any) -> bool:
        """Handle ``msg`` if it is a parameter message; True if it was one (for us or not)."""
        kind = msg.get_type()
        if kind not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return False
        if not self._for_us(int(msg.target_system), int(msg.target_component)):
            return True
        if kind == "PARAM_REQUEST_LIST":
            self._on_request_list()
        elif kind == "PARAM_REQUEST_READ":
            self._on_request_read(int(msg.param_index), _param_id(msg))
        else:
            self._on_set(_param_id(msg), float(msg.param_value), int(msg.param_type))
        return True

    def messages_to_send(self) -> list[Any]:
        out, self._out = self._out, []
        return out

    def next_text(self) -> ParamText | None:
        return self._texts.popleft() if self._texts else None

    # ------------------------------------------------------------------ values

    def value(self, name: str) -> float:
        """The stored value of ``name`` (an integer type's is a whole number)."""
        return self._values[name]

    @property
    def count(self) -> int:
        return len(self.specs)

    def hash(self) -> int:
        """PX4's ``param_hash_check``: CRC-32 (NuttX ``crc32part``: no pre/post inversion) over
        every name and its value's bytes."""
        crc = 0
        for p in self.specs:
            v = self._values[p.name]
            data = p.name.encode() + (struct.pack("<i", int(v)) if p.is_int
                                      else struct.pack("<f", v))
            crc = ~zlib.crc32(data, ~crc & 0xFFFFFFFF) & 0xFFFFFFFF
        return crc

    # ------------------------------------------------------------------ handlers

    def _for_us(self, target_system: int, target_component: int) -> bool:
        component_ok = target_component in (0, self.component_id)
        if self.flavour is Flavour.PX4:  # MavlinkParametersManager: the exact system id
            return target_system == self.system_id and component_ok
        # ArduPilot's routing: broadcast (0) or ours.
        return target_system in (0, self.system_id) and component_ok

    def _param_value(self, i: int, index: int | None = None) -> Any:
        p = self.specs[i]
        return mavlink2.MAVLink_param_value_message(
            p.name.encode(), encode_value(self.flavour, p.type, self._values[p.name]),
            int(p.type), self.count, i if index is None else index)

    def _hash_value(self) -> Any:
        wire = struct.unpack("<f", struct.pack("<I", self.hash()))[0]
        return mavlink2.MAVLink_param_value_message(
            HASH_PARAM.encode(), wire, int(MavParamType.UINT32), self.count, NO_INDEX)

    def _on_request_list(self) -> None:
        self.lists_sent += 1
        if self.flavour is Flavour.PX4:
            self._out.append(self._hash_value())
        self._out.extend(self._param_value(i) for i in range(self.count))

    def _on_request_read(self, index: int, name: str) -> None:
        if index >= 0 and index != NO_INDEX:  # int16 on the wire: -1 means "by name"
            if index < self.count:
                self._out.append(self._param_value(index))
            elif self.flavour is Flavour.PX4:
                self._texts.append(ParamText(MavSeverity.INFO, f"[pm] unknown param ID: {index}"))
            return
        if self.flavour is Flavour.PX4 and name == HASH_PARAM:
            self._out.append(self._hash_value())
            return
        i = self._index.get(name)
        if i is None:
            return  # neither answers an unknown name (PX4 v1.15 logs it on its console only)
        if self.flavour is Flavour.ARDUPILOT:
            self._out.append(self._param_value(i, NO_INDEX))  # it echoes the request's index
        else:
            self._out.append(self._param_value(i))

    def _on_set(self, name: str, wire: float, param_type: int) -> None:
        i = self._index.get(name)
        if self.flavour is Flavour.PX4 and name == HASH_PARAM:
            return  # "stop sending the list": ours is always sent whole
        if i is None:
            if self.flavour is Flavour.PX4:
                self._texts.append(ParamText(MavSeverity.INFO, f"[pm] unknown param: {name}"))
            return
        p = self.specs[i]
        if self.flavour is Flavour.PX4 and param_type != p.type:
            self._texts.append(ParamText(MavSeverity.INFO,
                                         f"[pm] param types mismatch param: {name}"))
            return
        self._values[name] = decode_value(self.flavour, p.type, wire)
        self._out.append(self._param_value(i, NO_INDEX if self.flavour is Flavour.ARDUPILOT
                                           else None))

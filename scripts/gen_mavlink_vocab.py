#!/usr/bin/env python3
"""Write the MAVLink vocabulary modules (IntEnum/IntFlag classes) from pymavlink's dialect.

What this is for: gcs_alloc and sitl_mock name MAVLink constants with enum members instead of
numbers, and those enums must be MAVLink's own. This script reads pymavlink's generated
``ardupilotmega`` dialect (which includes ``common.xml``): its ``enums`` table and its
``MAVLINK_MSG_ID_*`` constants, and writes one module per package, each with the enums that
package lists in :data:`OUTPUTS` (not all ~200 of the dialect). sitl_mock gets its own copy so it
never imports gcs_alloc. ``tests/unit/test_mavlink_vocab.py`` regenerates both into a temporary
directory and compares them byte for byte with the committed files.

Naming (the same rules are written into each generated module's docstring):

* class: the MAVLink enum name in CamelCase (``MAV_CMD`` -> ``MavCmd``, ``GPS_FIX_TYPE`` ->
  ``GpsFixType``); message ids are ``MsgId`` (``MAVLINK_MSG_ID_HEARTBEAT`` -> ``MsgId.HEARTBEAT``).
* member: the entry name without the words every entry of the enum starts with (pymavlink's
  ``*_ENUM_END`` sentinel left out): ``MAV_CMD_NAV_WAYPOINT`` -> ``NAV_WAYPOINT``,
  ``ESTIMATOR_ATTITUDE`` -> ``ATTITUDE``, ``MAV_SYS_STATUS_SENSOR_GPS`` -> ``SENSOR_GPS`` (the
  entries of MAV_SYS_STATUS_SENSOR share only ``MAV_SYS_STATUS_``). An entry keeps at least its
  last word.
* a member that would start with a digit keeps the last dropped word: ``GPS_FIX_TYPE_3D_FIX`` ->
  ``TYPE_3D_FIX``. So every member name is the tail of its MAVLink name.
* ``IntFlag`` for the enums MAVLink marks ``bitmask="true"`` (pymavlink's ``Enum.bitmask``),
  ``IntEnum`` for the others. Members are in value order, each with the first sentence of its
  MAVLink description as a ``#:`` comment.

Usage::

    .venv/bin/python scripts/gen_mavlink_vocab.py              # rewrite the committed modules
    .venv/bin/python scripts/gen_mavlink_vocab.py --out-dir D  # write D/gcs_alloc/..., D/sitl_mock/...
    .venv/bin/python scripts/gen_mavlink_vocab.py --check      # exit 1 if a committed one differs
"""

from __future__ import annotations

import argparse
import importlib.metadata
import keyword
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from pymavlink.dialects.v20 import ardupilotmega as dialect

DIALECT = "ardupilotmega"
COMMAND = ".venv/bin/python scripts/gen_mavlink_vocab.py"
ROOT = Path(__file__).resolve().parent.parent
LINE_LENGTH = 100


@dataclass(frozen=True, slots=True)
class EnumSpec:
    """One MAVLink enum to emit, with a line on where it appears (the class docstring)."""

    name: str
    doc: str


@dataclass(frozen=True, slots=True)
class Output:
    """One generated module: where it goes, what it is for, and what it holds."""

    path: str
    purpose: str
    enums: tuple[EnumSpec, ...]
    messages: tuple[str, ...] = ()
    messages_doc: str = ""


_COMMON: dict[str, str] = {
    "COPTER_MODE": "ArduCopter's HEARTBEAT.custom_mode numbers (ardupilotmega.xml).",
    "ESTIMATOR_STATUS_FLAGS": "which EKF outputs are valid (ESTIMATOR_STATUS.flags).",
    "EKF_STATUS_FLAGS": "ArduPilot's EKF_STATUS_REPORT.flags.",
    "GPS_FIX_TYPE": "GPS_RAW_INT.fix_type.",
    "MAV_AUTOPILOT": "the autopilot family of a HEARTBEAT (INVALID: not a flight controller).",
    "MAV_CMD": "commands: MISSION_ITEM_INT.command, COMMAND_LONG.command, COMMAND_ACK.command.",
    "MAV_COMPONENT": "component ids (MAV_COMP_ID_*); 0 (ALL) addresses every component.",
    "MAV_DATA_STREAM": "REQUEST_DATA_STREAM.req_stream_id (ArduPilot's stream groups).",
    "MAV_ESTIMATOR_TYPE": "the estimator behind a position message.",
    "MAV_FRAME": "coordinate frames (mission items; ODOMETRY.frame_id uses the LOCAL_* ones).",
    "MAV_LANDED_STATE": "EXTENDED_SYS_STATE.landed_state.",
    "MAV_MISSION_RESULT": "the ``type`` of a MISSION_ACK.",
    "MAV_MISSION_TYPE": "which of a vehicle's separately stored lists a mission transfer is about.",
    "MAV_MODE_FLAG": "bits of HEARTBEAT.base_mode.",
    "MAV_MOUNT_MODE": "a mount's (gimbal's) mode, e.g. MAV_CMD_DO_MOUNT_CONTROL param7.",
    "MAV_PARAM_TYPE": "the ``param_type`` of PARAM_VALUE and PARAM_SET (how to read param_value).",
    "MAV_PROTOCOL_CAPABILITY": "bits of AUTOPILOT_VERSION.capabilities.",
    "MAV_RESULT": "the ``result`` of a COMMAND_ACK.",
    "MAV_SEVERITY": "STATUSTEXT.severity (RFC 5424: 0 is the most severe).",
    "MAV_STATE": "HEARTBEAT.system_status.",
    "MAV_SYS_STATUS_SENSOR": "bits of SYS_STATUS.onboard_control_sensors_present/enabled/health.",
    "MAV_TYPE": "what kind of system a HEARTBEAT describes.",
    "MAV_VTOL_STATE": "EXTENDED_SYS_STATE.vtol_state (UNDEFINED: not a VTOL).",
    "MISSION_STATE": "MISSION_CURRENT.mission_state.",
    "PLANE_MODE": "ArduPlane's HEARTBEAT.custom_mode numbers (ardupilotmega.xml).",
    "ROVER_MODE": "ArduPilot Rover's HEARTBEAT.custom_mode numbers (ardupilotmega.xml).",
}


def _specs(*names: str) -> tuple[EnumSpec, ...]:
    return tuple(EnumSpec(name, _COMMON[name]) for name in names)


OUTPUTS: tuple[Output, ...] = (
    Output(
        path="gcs_alloc/mavlink_vocab.py",
        purpose="The MAVLink enums gcs_alloc reads and sends, one definition of each.",
        enums=_specs(
            "COPTER_MODE",
            "ESTIMATOR_STATUS_FLAGS",
            "GPS_FIX_TYPE",
            "MAV_AUTOPILOT",
            "MAV_CMD",
            "MAV_COMPONENT",
            "MAV_DATA_STREAM",
            "MAV_ESTIMATOR_TYPE",
            "MAV_FRAME",
            "MAV_MISSION_RESULT",
            "MAV_MISSION_TYPE",
            "MAV_MODE_FLAG",
            "MAV_RESULT",
            "MAV_SEVERITY",
            "MAV_STATE",
            "MAV_SYS_STATUS_SENSOR",
            "MAV_TYPE",
            "MAV_VTOL_STATE",
            "MISSION_STATE",
            "PLANE_MODE",
            "ROVER_MODE",
        ),
    ),
    Output(
        path="sitl_mock/mavlink_vocab.py",
        purpose=("The MAVLink enums the mock vehicles use: sitl_mock's own copy, so that it never "
                 "imports gcs_alloc."),
        enums=_specs(
            "COPTER_MODE",
            "EKF_STATUS_FLAGS",
            "ESTIMATOR_STATUS_FLAGS",
            "GPS_FIX_TYPE",
            "MAV_AUTOPILOT",
            "MAV_CMD",
            "MAV_COMPONENT",
            "MAV_DATA_STREAM",
            "MAV_ESTIMATOR_TYPE",
            "MAV_FRAME",
            "MAV_LANDED_STATE",
            "MAV_MISSION_RESULT",
            "MAV_MISSION_TYPE",
            "MAV_MODE_FLAG",
            "MAV_MOUNT_MODE",
            "MAV_PARAM_TYPE",
            "MAV_PROTOCOL_CAPABILITY",
            "MAV_RESULT",
            "MAV_SEVERITY",
            "MAV_STATE",
            "MAV_SYS_STATUS_SENSOR",
            "MAV_TYPE",
            "MAV_VTOL_STATE",
            "MISSION_STATE",
            "PLANE_MODE",
            "ROVER_MODE",
        ),
        # Membership matters: these are the messages the mock knows (scenario rates_hz keys,
        # SET_MESSAGE_INTERVAL and REQUEST_MESSAGE targets).
        messages=(
            "HEARTBEAT",
            "SYS_STATUS",
            "GPS_RAW_INT",
            "ATTITUDE",
            "GLOBAL_POSITION_INT",
            "MISSION_CURRENT",
            "GLOBAL_POSITION_INT_COV",
            "VFR_HUD",
            "AUTOPILOT_VERSION",
            "EKF_STATUS_REPORT",
            "ESTIMATOR_STATUS",
            "HOME_POSITION",
            "EXTENDED_SYS_STATE",
            "ODOMETRY",
            "BATTERY_STATUS",
        ),
        messages_doc="MAVLink message ids the mock streams or answers requests for.",
    ),
)


# --------------------------------------------------------------------------------- naming


def class_name(mavlink_name: str) -> str:
    """``MAV_CMD`` -> ``MavCmd``."""
    return "".join(word.capitalize() for word in mavlink_name.split("_"))


def member_names(entry_names: list[str]) -> dict[str, str]:
    """MAVLink entry name -> member name, by the rules of the module docstring."""
    words = [name.split("_") for name in entry_names]
    shared = 0
    # Every entry keeps at least its last word.
    while (all(len(w) > shared + 1 for w in words)
           and len({w[shared] for w in words}) == 1):
        shared += 1
    out: dict[str, str] = {}
    for name, w in zip(entry_names, words, strict=True):
        keep = shared
        while keep > 0 and w[keep][:1].isdigit():
            keep -= 1
        member = "_".join(w[keep:])
        if not member.isidentifier() or keyword.iskeyword(member) or member.startswith("_"):
            raise SystemExit(f"{name}: {member!r} is no usable member name; add a rule")
        out[name] = member
    if len(set(out.values())) != len(out):
        raise SystemExit(f"member names clash: {sorted(out.values())}")
    return out


def _first_sentence(text: str) -> str:
    text = " ".join(text.split())
    return re.split(r"(?<=[a-z0-9)\]][.!?])\s+(?=[A-Z])", text, maxsplit=1)[0]


def _comment(text: str, member: str, indent: str) -> list[str]:
    text = _first_sentence(text)
    if re.sub(r"[\W_]", "", text).upper() in ("", re.sub(r"[\W_]", "", member)):
        return []  # says nothing the name does not
    room = LINE_LENGTH - len(indent) - len("#: ")
    if len(text) > room:
        text = text[: room - 3].rsplit(" ", 1)[0].rstrip(",;:") + "..."
    return [f"{indent}#: {text}"]


# -------------------------------------------------------------------------------- rendering


def _enum_entries(module: ModuleType, name: str) -> list[tuple[int, str, str]]:
    """(value, MAVLink name, description) of each entry, in value order, without ENUM_END."""
    table = module.enums[name]
    return sorted((int(value), entry.name, entry.description) for value, entry in table.items()
                  if entry.name != f"{name}_ENUM_END")


def _render_enum(module: ModuleType, spec: EnumSpec) -> list[str]:
    entries = _enum_entries(module, spec.name)
    if not entries:
        raise SystemExit(f"{spec.name}: not an enum of the {DIALECT} dialect")
    flag = bool(module.enums[spec.name].bitmask)
    names = member_names([name for _, name, _ in entries])
    lines = [
        f"class {class_name(spec.name)}({'IntFlag' if flag else 'IntEnum'}):",
        f'    """{spec.name}: {spec.doc}"""',
        "",
    ]
    for value, name, description in entries:
        lines += _comment(description, names[name], "    ")
        lines.append(f"    {names[name]} = {hex(value) if flag else value}")
    return lines


def _render_messages(module: ModuleType, out: Output) -> list[str]:
    lines = ["class MsgId(IntEnum):", f'    """{out.messages_doc}"""', ""]
    ids = []
    for name in out.messages:
        value = getattr(module, f"MAVLINK_MSG_ID_{name}", None)
        if value is None:
            raise SystemExit(f"MAVLINK_MSG_ID_{name}: not a message of the {DIALECT} dialect")
        ids.append((int(value), name))
    lines += [f"    {name} = {value}" for value, name in sorted(ids)]
    return lines


_NAMING = """\
Naming: a class is the MAVLink enum name in CamelCase (``MAV_CMD`` -> ``MavCmd``); a member is the
entry name without the words all entries of its enum start with (``MAV_CMD_NAV_WAYPOINT`` ->
``MavCmd.NAV_WAYPOINT``, ``MAV_SYS_STATUS_SENSOR_GPS`` -> ``MavSysStatusSensor.SENSOR_GPS``), and
a member that would then start with a digit keeps the last dropped word (``GPS_FIX_TYPE_3D_FIX``
-> ``GpsFixType.TYPE_3D_FIX``): every member name is the tail of its MAVLink name. Bitmask enums
are ``IntFlag``, the others ``IntEnum``. A value these enums lack (a newer autopilot's) stays a
plain ``int`` where it is decoded; compare it with the members."""


def render(out: Output, module: ModuleType, version: str) -> str:
    """The text of one generated module."""
    classes = {class_name(spec.name): _render_enum(module, spec) for spec in out.enums}
    if out.messages:
        classes["MsgId"] = _render_messages(module, out)
    header = [
        f"# Generated by scripts/gen_mavlink_vocab.py from pymavlink {version} ({DIALECT} dialect).",
        f"# Do not edit; change the lists there and regenerate: {COMMAND}",
        f'"""{out.purpose}',
        "",
        _NAMING,
        '"""',
        "",
        "from enum import IntEnum, IntFlag",
        "",
        "__all__ = [",
        *[f'    "{name}",' for name in sorted(classes)],
        "]",
    ]
    body: list[str] = []
    for name in sorted(classes):
        body += ["", "", *classes[name]]
    text = "\n".join(header + body) + "\n"
    if "IntFlag)" not in text:
        text = text.replace("from enum import IntEnum, IntFlag", "from enum import IntEnum")
    return text


def generate(out_dir: Path) -> list[Path]:
    """Write every module of :data:`OUTPUTS` under ``out_dir``; return the paths written."""
    version = importlib.metadata.version("pymavlink")
    written = []
    for out in OUTPUTS:
        path = out_dir / out.path
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(render(out, dialect, version), encoding="utf-8")
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--out-dir", type=Path, default=ROOT,
                        help="write <DIR>/gcs_alloc/... and <DIR>/sitl_mock/... (default: the repo)")
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 if a committed module is not what it would be")
    args = parser.parse_args(argv)
    if args.check:
        version = importlib.metadata.version("pymavlink")
        stale = [out.path for out in OUTPUTS
                 if not (ROOT / out.path).is_file()
                 or (ROOT / out.path).read_text(encoding="utf-8") != render(out, dialect, version)]
        for name in stale:
            print(f"{name}: stale; run {COMMAND}", file=sys.stderr)
        return 1 if stale else 0
    for path in generate(args.out_dir):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())

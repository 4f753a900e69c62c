"""The generated MAVLink vocabularies: what the generator writes now, and what pymavlink says."""

from __future__ import annotations

import ast
import functools
import importlib.util
import subprocess
import sys
from enum import IntEnum, IntFlag
from pathlib import Path
from types import ModuleType

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

import gcs_alloc.mavlink_vocab as gcs_vocab
import sitl_mock.mavlink_vocab as mock_vocab

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "gen_mavlink_vocab.py"
GENERATED = ("gcs_alloc/mavlink_vocab.py", "sitl_mock/mavlink_vocab.py")


@functools.cache
def _generator() -> ModuleType:
    """The script as a module (scripts/ is no package)."""
    spec = importlib.util.spec_from_file_location("gen_mavlink_vocab", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_committed_modules_are_what_the_generator_writes(tmp_path: Path) -> None:
    # Fails when someone edits a generated file, changes the script without regenerating, or
    # installs another pymavlink: regenerate with `.venv/bin/python scripts/gen_mavlink_vocab.py`.
    subprocess.run([sys.executable, str(SCRIPT), "--out-dir", str(tmp_path)], check=True,
                   capture_output=True)
    for rel in GENERATED:
        assert (tmp_path / rel).read_bytes() == (ROOT / rel).read_bytes(), rel


def test_generator_lists_exactly_the_two_outputs() -> None:
    assert tuple(out.path for out in _generator().OUTPUTS) == GENERATED


def _classes(module: ModuleType) -> list[type[IntEnum]]:
    return [getattr(module, name) for name in module.__all__]


@pytest.mark.parametrize("module", [gcs_vocab, mock_vocab], ids=["gcs_alloc", "sitl_mock"])
def test_every_member_is_its_pymavlink_entry(module: ModuleType) -> None:
    for cls in _classes(module):
        if cls.__name__ == "MsgId":
            for msg in cls:
                assert getattr(mavlink2, f"MAVLINK_MSG_ID_{msg.name}") == msg.value, msg
            continue
        mav_name = (cls.__doc__ or "").split(":", 1)[0]
        table = mavlink2.enums[mav_name]
        entries = {value: e.name for value, e in table.items()
                   if e.name != f"{mav_name}_ENUM_END"}
        assert {int(m) for m in cls} == set(entries), cls  # the whole enum, nothing more
        assert issubclass(cls, IntFlag) == bool(table.bitmask), cls
        for member in cls:
            # The naming rule: a member is the tail of its MAVLink name.
            assert member.name is not None
            assert entries[member.value].endswith("_" + member.name), member
            assert getattr(mavlink2, entries[member.value]) == member.value


def test_a_few_members_by_name() -> None:
    for vocab in (gcs_vocab, mock_vocab):
        assert vocab.MavCmd.NAV_WAYPOINT == mavlink2.MAV_CMD_NAV_WAYPOINT == 16
        assert vocab.MavCmd.MISSION_START == mavlink2.MAV_CMD_MISSION_START == 300
        assert vocab.MavType.QUADROTOR == mavlink2.MAV_TYPE_QUADROTOR
        assert vocab.MavModeFlag.SAFETY_ARMED == mavlink2.MAV_MODE_FLAG_SAFETY_ARMED == 128
        assert vocab.MavMissionResult.NO_SPACE == mavlink2.MAV_MISSION_NO_SPACE
        assert vocab.GpsFixType.TYPE_3D_FIX == mavlink2.GPS_FIX_TYPE_3D_FIX == 3
        assert vocab.MavSysStatusSensor.PREARM_CHECK == mavlink2.MAV_SYS_STATUS_PREARM_CHECK
        assert vocab.MavSysStatusSensor.SENSOR_GPS == mavlink2.MAV_SYS_STATUS_SENSOR_GPS
        assert vocab.MavFrame.GLOBAL_RELATIVE_ALT_INT == mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        assert vocab.EstimatorStatusFlags.POS_HORIZ_ABS == mavlink2.ESTIMATOR_POS_HORIZ_ABS
        assert vocab.CopterMode.GUIDED == mavlink2.COPTER_MODE_GUIDED == 4
    assert mock_vocab.EkfStatusFlags.UNINITIALIZED == mavlink2.EKF_UNINITIALIZED
    assert mock_vocab.MsgId.ODOMETRY == mavlink2.MAVLINK_MSG_ID_ODOMETRY == 331
    # Unknown bits survive in a flag value, as a HEARTBEAT's base_mode must.
    assert int(gcs_vocab.MavModeFlag(0x80 | 0x100)) == 0x180


def test_the_two_vocabularies_agree_where_they_overlap() -> None:
    mock = {cls.__name__: cls for cls in _classes(mock_vocab)}
    for cls in _classes(gcs_vocab):
        if cls.__name__ in mock:
            assert [(m.name, m.value) for m in cls] == \
                [(m.name, m.value) for m in mock[cls.__name__]], cls


def test_generated_modules_import_only_enum() -> None:
    # The generated modules import nothing but enum: no gcs_alloc, not even pymavlink at run time.
    for rel in GENERATED:
        tree = ast.parse((ROOT / rel).read_text(encoding="utf-8"))
        imported = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
        imported |= {a.name for node in ast.walk(tree) if isinstance(node, ast.Import)
                     for a in node.names}
        assert imported == {"enum"}, rel


@pytest.mark.parametrize(("entries", "expected"), [
    (["MAV_CMD_NAV_WAYPOINT", "MAV_CMD_DO_JUMP"], ["NAV_WAYPOINT", "DO_JUMP"]),
    (["GPS_FIX_TYPE_NO_FIX", "GPS_FIX_TYPE_3D_FIX"], ["NO_FIX", "TYPE_3D_FIX"]),
    (["MAV_SYS_STATUS_SENSOR_GPS", "MAV_SYS_STATUS_AHRS"], ["SENSOR_GPS", "AHRS"]),
    (["ONLY_ONE_ENTRY"], ["ENTRY"]),
])
def test_member_naming_rule(entries: list[str], expected: list[str]) -> None:
    assert list(_generator().member_names(entries).values()) == expected

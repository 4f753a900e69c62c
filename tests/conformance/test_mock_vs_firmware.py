"""The mock follows the firmware: replay recorded GCS exchanges against sitl_mock, compare by meaning.

For every transcript in tests/data/transcripts/ recorded from a real SITL binary
(``tests/conformance/record.py``), the GCS side is replayed at its recorded times to a sans-I/O
:class:`~sitl_mock.vehicle.VehicleCore` of the same flavour (firmware-like boot, same home, same
sysid) on a hand-advanced clock, and the answers are compared by meaning:

* COMMAND_ACK result of every command;
* the mission protocol: what each MISSION_COUNT / MISSION_ITEM_INT / MISSION_REQUEST_LIST is
  answered with (MISSION_REQUEST vs _INT and its seq, MISSION_ACK type, MISSION_COUNT count);
* every downloaded item: frame, command, params (NaN = NaN), x/y (degE7, +-1), z (+-1 cm);
* the STATUSTEXT reasons that belong to an exchange (substring), and the set of "PreArm:" reasons;
* boot milestones: GPS fix, position (lat/lon non-zero), home, pre-arm checks passing; same
  order, times within a tolerance;
* SYS_STATUS: every present/enabled/health bit the firmware reports at a time is reported so by
  the mock within the milestone tolerance (what a GCS shows as fence, AHRS, GPS, pre-arm...).

The mock is configured as the SITL was: the firmware's boot and estimator
(:data:`~sitl_mock.uncertainty.SITL_SIGMA_ENU_M`), and the faults the GCS caused (the simulated
GPS switched off with SIM_GPS1_ENABLE / SIM_GPS_USED, EKF2 restarted from the shell): see
:func:`faults_of`. The reported uncertainty over time is compared in test_mock_uncertainty.py.

What the mock cannot emulate is listed in :data:`EXCLUSIONS`, by name, with the reason; every
other difference fails the test. Files named ``*-DEV-from-mock.json`` were recorded from the mock
itself (for developing this test) and are not used unless ``CONFORMANCE_DEV=1``.
No sockets, no sleeps.
"""

from __future__ import annotations

import json
import math
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock import GeoPosition, VehicleConfig, VehicleCore
from sitl_mock.config import BootProfile, GpsOutage, VehicleFaults
from sitl_mock.constants import Flavour
from sitl_mock.mavlink_vocab import MavSysStatusSensor
from sitl_mock.testing import CoreDriver, GcsCodec
from sitl_mock.uncertainty import SITL_SIGMA_ENU_M, EstimatorProfile

DIR = Path(__file__).resolve().parents[1] / "data" / "transcripts"
_DEV = os.environ.get("CONFORMANCE_DEV") == "1"
TRANSCRIPTS = sorted(p for p in DIR.glob("*.json") if _DEV or "DEV-from-mock" not in p.name)

#: STATUSTEXTs that answer an exchange (compared); the firmware's other chatter ("EKF3 IMU0 is
#: using GPS", "Barometer 1 calibration complete", parameter/board banners...) is not emulated.
RELEVANT_TEXT = ("Arm: ", "No ap_message", "Flight plan received", "Only ", "Auto: ",
                 "Mode change to", "Mission start denied", "got MISSION_REQUEST", "Arming motors", "Arming denied",
                 "Disarming motors", "EKF variance", "stopped aiding", "is using GPS")

#: Named differences the mock does not emulate, and why. A check whose name is here is skipped
#: for that autopilot; everything else must match.
EXCLUSIONS: dict[tuple[str, str], str] = {
    ("ardupilot", "MISSION_REQUEST_INT(seq 0) z"):
        "ArduCopter SITL's vehicle (and so the home it sets) sits 0.1 m above the home altitude "
        "it is given (488.1 m for 488.0); the mock's home is the given one",
    ("ardupilot", "MISSION_REQUEST(seq 0) z"): "as above, for the legacy download",
    ("px4", "SYS_STATUS health AHRS=0"):
        "PX4's EKF2 reports AHRS unhealthy for a moment while it starts fusing GPS (px4-boot "
        "and px4-arming at 35.5 s, with 'Preflight Fail: horizontal velocity unstable') or in "
        "its first health report (px4-start at 2.7 s): transients the mock does not emulate",
    ("px4", "SYS_STATUS present AHRS=0"):
        "px4-estimator-reset: for the 2 s between the shell's `ekf2 stop` and `ekf2 start` "
        "there is no AHRS; the mock's estimator reset is a restart in one step",
    ("px4", "SYS_STATUS enabled AHRS=0"): "as above",
}

#: Boot milestone tolerance: max(_TOL_S, _TOL_REL * firmware time).
_TOL_S, _TOL_REL = 5.0, 0.25
_REPLY_WINDOW_S = 3.0
_TEXT_TOL_S = 1.5


@dataclass(frozen=True, slots=True)
class Entry:
    t_s: float
    source: str
    kind: str
    fields: dict[str, Any]


def _load(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())


def _num(v: Any) -> Any:
    if v == "NaN":
        return math.nan
    if isinstance(v, list):
        return [_num(x) for x in v]
    return v


def _build(kind: str, fields: dict[str, Any]) -> Any:
    cls = getattr(mavlink2, f"MAVLink_{kind.lower()}_message")
    names = cls.fieldnames
    args = {k: _num(v) for k, v in fields.items() if k in names}
    for name, field_type in zip(names, cls.fieldtypes, strict=True):
        if field_type == "char" and isinstance(args.get(name), str):  # text, param_id
            args[name] = args[name].encode()
    return cls(**args)


def _entries(doc: dict[str, Any]) -> list[Entry]:
    return [Entry(m["t_s"], m["from"], m["type"], m["fields"]) for m in doc["messages"]]


def _gps_switched_on(fields: dict[str, Any]) -> bool | None:
    """What a recorded PARAM_SET did to the SITL's simulated GPS (record.py GPS_SWITCH), if
    anything: ArduPilot SIM_GPS1_ENABLE 0/1, PX4 SIH SIM_GPS_USED (an INT32 sent bytewise:
    fewer than 4 satellites is no fix)."""
    name = str(fields["param_id"]).rstrip("\x00")
    value = _num(fields["param_value"])
    if name == "SIM_GPS1_ENABLE":
        return value >= 0.5
    if name == "SIM_GPS_USED":
        return struct.unpack("<i", struct.pack("<f", value))[0] >= 4
    return None


def faults_of(doc: dict[str, Any]) -> VehicleFaults:
    """The faults the recorded GCS caused, as the mock's fault config: the simulated GPS
    switched off and on again, EKF2 restarted (``ekf2 start`` to PX4's MAVLink shell)."""
    outages, resets, off_at = [], [], None
    for e in _entries(doc):
        if e.source != "gcs":
            continue
        if e.kind == "PARAM_SET":
            on = _gps_switched_on(e.fields)
            if on is False and off_at is None:
                off_at = e.t_s
            elif on is True and off_at is not None:
                outages.append(GpsOutage(start_s=off_at, end_s=e.t_s))
                off_at = None
        elif e.kind == "SERIAL_CONTROL":
            text = bytes(e.fields["data"][:e.fields["count"]]).decode(errors="replace")
            if text.strip() == "ekf2 start":
                resets.append(e.t_s)
    if off_at is not None:
        outages.append(GpsOutage(start_s=off_at))
    return VehicleFaults(gps_outages=tuple(outages), estimator_reset_at_s=tuple(resets))


def firmware_config(doc: dict[str, Any]) -> VehicleConfig:
    """The mock vehicle that stands for the SITL of ``doc``: its flavour, sysid, boot, estimator,
    converged sigma and the faults its GCS caused."""
    flavour = Flavour(doc["autopilot"])
    sysid = next((m["fields"].get("target_system") for m in doc["messages"]
                  if m["from"] == "gcs" and m["fields"].get("target_system")), 1)
    sigma = SITL_SIGMA_ENU_M[flavour]
    return VehicleConfig(system_id=int(sysid), flavour=flavour,
                         boot=BootProfile.firmware_like(flavour),
                         estimator=EstimatorProfile.firmware_like(flavour),
                         cov_enu_m2=tuple(tuple(sigma[i] ** 2 if i == j else 0.0 for j in range(3))
                                          for i in range(3)),
                         faults=faults_of(doc))


@dataclass(frozen=True, slots=True)
class Replay:
    """What the mock sent (``entries``) and where, in it, each GCS message was delivered."""

    entries: list[Entry]
    marks: list[int]  # marks[i]: len(entries) when the i-th GCS message was delivered


def replay(doc: dict[str, Any]) -> Replay:
    """The GCS side of ``doc`` played to a mock vehicle at its recorded times."""
    lat, lon, alt = doc["home"]
    cfg = firmware_config(doc)
    core = VehicleCore(cfg, home=GeoPosition(lat_deg=lat, lon_deg=lon, alt_msl_m=alt),
                       rng=np.random.default_rng(0), start_s=0.0)
    gcs_sys, gcs_comp = doc.get("gcs", [250, 190])
    d = CoreDriver(core, gcs=GcsCodec(gcs_sys, gcs_comp))
    marks: list[int] = []
    gcs = [e for e in _entries(doc) if e.source == "gcs"]
    for e in gcs:
        d.run_until(e.t_s)
        marks.append(len(d.sent))
        d.send(_build(e.kind, e.fields))
    d.run_until(max((m["t_s"] for m in doc["messages"]), default=0.0) + _REPLY_WINDOW_S)
    out = []
    for t, msg in d.sent:
        f = msg.to_dict()
        f.pop("mavpackettype", None)
        out.append(Entry(t, "vehicle", msg.get_type(), f))
    return Replay(out, marks)


# ----------------------------------------------------------------------------- meaning

def _replies(entries: list[Entry], start: int, stop: int, t_max: float) -> list[Entry]:
    """Vehicle entries[start:stop] no later than ``t_max``: the replies to one GCS message."""
    return [e for e in entries[start:stop] if e.source == "vehicle" and e.t_s <= t_max]


def _first(entries: list[Entry], kinds: tuple[str, ...], **match: Any) -> Entry | None:
    for e in entries:
        if e.kind in kinds and all(e.fields.get(k) == v for k, v in match.items()):
            return e
    return None


def _same_float(a: Any, b: Any, tol: float) -> bool:
    a, b = _num(a), _num(b)
    if isinstance(a, float) and math.isnan(a) or isinstance(b, float) and math.isnan(b):
        return isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)
    return abs(float(a) - float(b)) <= tol


def _item_diffs(fw: dict[str, Any], mock: dict[str, Any], legacy: bool) -> list[str]:
    diffs = []
    for k in ("seq", "frame", "command", "autocontinue", "current", "mission_type"):
        if fw.get(k) != mock.get(k):
            diffs.append(f"{k}: firmware {fw.get(k)!r}, mock {mock.get(k)!r}")
    for k in ("param1", "param2", "param3", "param4"):
        if not _same_float(fw[k], mock[k], 1e-4):
            diffs.append(f"{k}: firmware {fw[k]!r}, mock {mock[k]!r}")
    xy_tol = 2e-6 if legacy else 1.0
    for k in ("x", "y"):
        if not _same_float(fw[k], mock[k], xy_tol):
            diffs.append(f"{k}: firmware {fw[k]!r}, mock {mock[k]!r}")
    if not _same_float(fw["z"], mock["z"], 0.011):
        diffs.append(f"z: firmware {fw['z']!r}, mock {mock['z']!r}")
    return diffs


def _texts(entries: list[Entry]) -> list[str]:
    return [str(e.fields["text"]).rstrip("\x00") for e in entries if e.kind == "STATUSTEXT"]


def _relevant(text: str) -> bool:
    return any(p in text for p in RELEVANT_TEXT)


def compare_exchanges(doc: dict[str, Any], rp: Replay) -> list[str]:
    """Every difference in meaning between the firmware's answers and the mock's.

    The replies to a GCS message are what the vehicle sent after it and before the next
    (non-HEARTBEAT) GCS message, within _REPLY_WINDOW_S; the recorder waits for each answer
    before it sends the next message, so the order in the transcript is the exchange.
    """
    fw = _entries(doc)
    mock = rp.entries
    gcs_idx = [i for i, e in enumerate(fw) if e.source == "gcs"]
    sends = [(k, i) for k, i in enumerate(gcs_idx) if fw[i].kind != "HEARTBEAT"]
    diffs: list[str] = []
    for n, (k, i) in enumerate(sends):
        g = fw[i]
        k_next, i_next = sends[n + 1] if n + 1 < len(sends) else (len(gcs_idx), len(fw))
        m_stop = rp.marks[k_next] if k_next < len(rp.marks) else len(mock)
        t_max = g.t_s + _REPLY_WINDOW_S
        a = _replies(fw, i + 1, i_next, t_max)
        b = _replies(mock, rp.marks[k], m_stop, t_max)
        where = f"t={g.t_s:.1f}s {g.kind}"
        if g.kind in ("COMMAND_LONG", "COMMAND_INT"):
            cmd = g.fields["command"]
            where += f"({cmd}, p1={g.fields.get('param1')})"
            ra = _first(a, ("COMMAND_ACK",), command=cmd)
            rb = _first(b, ("COMMAND_ACK",), command=cmd)
            got = (ra.fields["result"] if ra else None, rb.fields["result"] if rb else None)
            if got[0] != got[1]:
                diffs.append(f"{where}: COMMAND_ACK result firmware {got[0]}, mock {got[1]}")
        elif g.kind in ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM"):
            kinds = ("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK")
            ra, rb = _first(a, kinds), _first(b, kinds)

            def key(e: Entry | None) -> Any:
                if e is None:
                    return None
                return (e.kind, e.fields["type"] if e.kind == "MISSION_ACK" else e.fields["seq"])
            if key(ra) != key(rb):
                diffs.append(f"{where}(seq {g.fields.get('seq', g.fields.get('count'))}): "
                             f"answered firmware {key(ra)}, mock {key(rb)}")
        elif g.kind == "MISSION_REQUEST_LIST":
            ra = _first(a, ("MISSION_COUNT", "MISSION_ACK"))
            rb = _first(b, ("MISSION_COUNT", "MISSION_ACK"))
            ka = (ra.kind, ra.fields.get("count", ra.fields.get("type"))) if ra else None
            kb = (rb.kind, rb.fields.get("count", rb.fields.get("type"))) if rb else None
            if ka != kb:
                diffs.append(f"{where}: answered firmware {ka}, mock {kb}")
        elif g.kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            kind = "MISSION_ITEM_INT" if g.kind == "MISSION_REQUEST_INT" else "MISSION_ITEM"
            ra = _first(a, (kind, "MISSION_ACK"))
            rb = _first(b, (kind, "MISSION_ACK"))
            if (ra is None) != (rb is None) or (ra and rb and ra.kind != rb.kind):
                diffs.append(f"{where}(seq {g.fields['seq']}): firmware "
                             f"{ra and ra.kind}, mock {rb and rb.kind}")
            elif ra and rb and ra.kind == kind:
                for dd in _item_diffs(ra.fields, rb.fields, legacy=kind == "MISSION_ITEM"):
                    diffs.append(f"{where}(seq {g.fields['seq']}) {dd}")
    # A reason the firmware gives must be given by the mock too, within _TEXT_TOL_S (a text may
    # come just before or after the ACK it explains).
    mock_texts = [(e.t_s, str(e.fields["text"]).rstrip("\x00").strip()) for e in mock
                  if e.kind == "STATUSTEXT"]
    for e in fw:
        if e.source != "vehicle" or e.kind != "STATUSTEXT":
            continue
        text = str(e.fields["text"]).rstrip("\x00").strip()
        if not _relevant(text):
            continue
        if not any(abs(t - e.t_s) <= _TEXT_TOL_S and (text in x or x in text) for t, x in mock_texts):
            near = [x for t, x in mock_texts if abs(t - e.t_s) <= _TEXT_TOL_S]
            diffs.append(f"t={e.t_s:.1f}s: firmware says {text!r}, mock says {near}")
    prearm_fw = {t for t in _texts([e for e in fw if e.source == "vehicle"])
                 if t.startswith("PreArm: ")}
    prearm_mock = {t for t in _texts(mock) if t.startswith("PreArm: ")}
    for t in sorted(prearm_fw - prearm_mock):
        diffs.append(f"periodic pre-arm report {t!r} missing from the mock")
    return diffs


def milestones(entries: list[Entry], autopilot: str) -> dict[str, float]:
    """First time (s) of each boot milestone seen in ``entries``."""
    got: dict[str, float] = {}

    def first(name: str, t: float) -> None:
        got.setdefault(name, t)
    for e in entries:
        if e.source != "vehicle":
            continue
        f = e.fields
        if e.kind == "GPS_RAW_INT" and f["fix_type"] >= 3:
            first("gps_fix", e.t_s)
        elif e.kind == "GLOBAL_POSITION_INT" and (f["lat"], f["lon"]) != (0, 0):
            first("position", e.t_s)
        elif e.kind == "HOME_POSITION":
            first("home", e.t_s)
        elif e.kind == "SYS_STATUS" and f["onboard_control_sensors_health"] & 0x10000000:
            first("prearm_ok", e.t_s)
    return got


def compare_boot(doc: dict[str, Any], rp: Replay) -> list[str]:
    a = milestones(_entries(doc), doc["autopilot"])
    b = milestones(rp.entries, doc["autopilot"])
    if doc["scenario"] != "boot":
        return []  # the other scenarios request telemetry late or not at all
    diffs = []
    for name, t in a.items():
        if name not in b:
            diffs.append(f"boot: firmware reaches {name} at {t:.1f}s, the mock never does")
        elif abs(b[name] - t) > max(_TOL_S, _TOL_REL * t):
            diffs.append(f"boot: {name} at {t:.1f}s on the firmware, {b[name]:.1f}s on the mock")
    for name in b:
        if name not in a and any(e.kind in ("GPS_RAW_INT", "GLOBAL_POSITION_INT", "SYS_STATUS")
                                 for e in _entries(doc)):
            diffs.append(f"boot: the mock reaches {name} at {b[name]:.1f}s, the firmware not")
    # Order: a milestone clearly (> 1 s) before another on the firmware is before it on the mock.
    for x in a:
        for y in a:
            if x in b and y in b and a[x] + 1.0 < a[y] and not b[x] <= b[y]:
                diffs.append(f"boot: {x} before {y} on the firmware, after it on the mock")
    return diffs


def _sys_status_bits(entries: list[Entry]) -> list[tuple[float, dict[str, int]]]:
    return [(e.t_s, {m: int(e.fields[f"onboard_control_sensors_{m}"])
                     for m in ("present", "enabled", "health")})
            for e in entries if e.source == "vehicle" and e.kind == "SYS_STATUS"]


def compare_sys_status(doc: dict[str, Any], rp: Replay) -> list[str]:
    """Each bit of each firmware SYS_STATUS, by value, must be shown by the mock within the
    milestone tolerance of its time (phases start a little earlier or later on the mock)."""
    fw = _sys_status_bits(_entries(doc))
    mock = _sys_status_bits(rp.entries)
    if not fw:
        return []
    diffs: list[str] = []
    said: set[tuple[str, str, int]] = set()
    for t, masks in fw:
        tol = max(_TOL_S, _TOL_REL * t)
        near = [m for tm, m in mock if abs(tm - t) <= tol]
        for mask, bits in masks.items():
            for sensor in MavSysStatusSensor:
                bit = int(sensor)
                if bit & (bit - 1):
                    continue  # a combination, not one bit
                want = int(bool(bits & bit))
                if any(int(bool(m[mask] & bit)) == want for m in near):
                    continue
                key = (mask, sensor.name, want)
                if key not in said:  # once per bit, at its first time
                    said.add(key)
                    diffs.append(f"SYS_STATUS {mask} {sensor.name}={want} at {t:.1f}s: the mock "
                                 f"never shows it within {tol:.1f} s")
    return diffs


# ----------------------------------------------------------------------------- the tests

def _excluded(doc: dict[str, Any], diffs: list[str]) -> list[str]:
    keep = []
    for d in diffs:
        if not any(key[0] == doc["autopilot"] and key[1] in d for key in EXCLUSIONS):
            keep.append(d)
    return keep


@pytest.mark.skipif(not TRANSCRIPTS, reason=f"no firmware transcripts in {DIR}")
@pytest.mark.parametrize("path", TRANSCRIPTS, ids=[p.stem for p in TRANSCRIPTS])
def test_mock_answers_as_the_firmware_did(path: Path) -> None:
    doc = _load(path)
    if "DEV-from-mock" not in path.name:
        assert "NOT FIRMWARE" not in doc["firmware"], f"{path.name} was recorded from the mock"
    mock = replay(doc)
    diffs = compare_exchanges(doc, mock) + compare_boot(doc, mock) + compare_sys_status(doc, mock)
    diffs = _excluded(doc, diffs)
    assert not diffs, f"{path.name} ({doc['firmware']}):\n  " + "\n  ".join(diffs)


def test_every_transcript_names_its_firmware_and_stays_small() -> None:
    for path in DIR.glob("*.json"):
        doc = _load(path)
        assert doc["firmware"] and doc["autopilot"] in ("ardupilot", "px4"), path.name
        assert ("DEV-from-mock" in path.name) == ("NOT FIRMWARE" in doc["firmware"]), path.name
        assert path.stat().st_size < 200_000, f"{path.name} is {path.stat().st_size} bytes"

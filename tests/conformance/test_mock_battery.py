"""The mock's battery follows the firmware's: BATTERY_STATUS compared by meaning with what real
ArduCopter and PX4 SITL sent (tests/data/battery/*.json, recorded from the daemon's log of a
`make test-sitl` run), and a charge that drains while armed, by time and by distance flown.

Compared per autopilot: the rate (ArduPilot: its EXTRA3 stream, asked with REQUEST_DATA_STREAM
ALL at 4 Hz as the daemon does; PX4: 0.5 Hz unasked), id, function and type, temperature unknown,
the pack voltage in the first cell with the rest UINT16_MAX, whether current, consumed mAh and
energy are measured (ArduPilot) or not (PX4 SIH: -1 A as -100 cA, 0 mAh, energy -1), no time
remaining, charge state OK, the percentage falling while armed and never while disarmed, and
SYS_STATUS's percentage the same as BATTERY_STATUS's. The rate of the drain is the scenario's
(``battery_endurance_s``, ``battery_range_m``), not the firmware's (SITL's depends on its params).
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock import DEFAULT_HOME, VehicleConfig, VehicleCore
from sitl_mock.constants import Flavour
from sitl_mock.mavlink_vocab import CopterMode, MavCmd, MavDataStream
from sitl_mock.testing import CoreDriver

DIR = Path(__file__).resolve().parents[1] / "data" / "battery"
UNKNOWN_CELL = 65535


def recorded(name: str) -> dict[str, Any]:
    return json.loads((DIR / f"{name}-battery.json").read_text())


def meaning(fields: dict[str, Any]) -> dict[str, Any]:
    """What a GCS makes of one BATTERY_STATUS (the fields the comparison is about)."""
    cells = list(fields["voltages"])
    return {
        "id": fields["id"], "function": fields["battery_function"], "type": fields["type"],
        "temperature_known": fields["temperature"] != 32767,
        "pack_in_first_cell": cells[0] != UNKNOWN_CELL and all(c == UNKNOWN_CELL
                                                                for c in cells[1:]),
        "current_measured": fields["current_battery"] >= 0,
        "mah_counted": fields["current_consumed"] > 0 or (
            fields["current_consumed"] == 0 and fields["current_battery"] >= 0),
        "energy_known": fields["energy_consumed"] >= 0,
        "time_remaining": fields["time_remaining"], "charge_state": fields["charge_state"],
        "mode": fields["mode"], "fault_bitmask": fields["fault_bitmask"],
    }


def as_fields(m: Any) -> dict[str, Any]:
    return {k: getattr(m, k) for k in (
        "id", "battery_function", "type", "temperature", "voltages", "current_battery",
        "current_consumed", "energy_consumed", "battery_remaining", "time_remaining",
        "charge_state", "mode", "fault_bitmask")}


def fly(flavour: Flavour, **kw: Any) -> tuple[CoreDriver, float, float]:
    """A mock vehicle asked for its streams as the daemon asks, 20 s on the ground, then armed
    and flown a mission 400 m north and back (RTL); returns (driver, armed at, landed at)."""
    cfg = VehicleConfig(system_id=1, flavour=flavour, boot_time_s=0.0, **kw)
    d = CoreDriver(VehicleCore(cfg, home=DEFAULT_HOME, rng=np.random.default_rng(2)))
    if flavour is Flavour.ARDUPILOT:
        d.send(mavlink2.MAVLink_request_data_stream_message(1, 1, MavDataStream.ALL, 4, 1))
    d.advance(20.0)

    def command(cmd: int, *params: float) -> None:
        p = [*params, *[0.0] * (7 - len(params))]
        acks = [m for m in d.send(mavlink2.MAVLink_command_long_message(1, 1, cmd, 0, *p))
                if m.get_type() == "COMMAND_ACK"]
        assert acks and acks[0].result == 0, (cmd, acks)

    lat, lon = DEFAULT_HOME.lat_deg, DEFAULT_HOME.lon_deg
    items = [(MavCmd.NAV_WAYPOINT, 0, lat, 0.0)] if flavour is Flavour.ARDUPILOT else []
    items += [(MavCmd.NAV_TAKEOFF, 3, lat, 10.0), (MavCmd.NAV_WAYPOINT, 3, lat + 400 / 111_320, 10.0),
              (MavCmd.NAV_RETURN_TO_LAUNCH, 2, lat, 0.0)]
    out = d.send(mavlink2.MAVLink_mission_count_message(1, 1, len(items), 0))
    for seq, (cmd, frame, la, z) in enumerate(items):
        out = d.send(mavlink2.MAVLink_mission_item_int_message(
            1, 1, seq, frame, cmd, int(seq == 0), 1, 0.0, 0.0, 0.0, 0.0, round(la * 1e7),
            round(lon * 1e7), z, 0))
    assert [m for m in out if m.get_type() == "MISSION_ACK"][-1].type == 0
    if flavour is Flavour.ARDUPILOT:
        command(MavCmd.DO_SET_MODE, 1, CopterMode.GUIDED)
    armed_at = d.now_s
    command(MavCmd.COMPONENT_ARM_DISARM, 1)
    command(MavCmd.MISSION_START, 0, 0)
    for _ in range(400):
        d.advance(1.0)
        if not d.core.truth().armed:
            break
    return d, armed_at, d.now_s


@pytest.mark.parametrize("name,flavour", [("ardupilot", Flavour.ARDUPILOT), ("px4", Flavour.PX4)])
def test_battery_status_means_what_the_firmware_sends(name: str, flavour: Flavour) -> None:
    rec = recorded(name)
    d, armed_at, _ = fly(flavour)
    got = [(t, as_fields(m)) for t, m in d.sent if m.get_type() == "BATTERY_STATUS"]
    assert got, "no BATTERY_STATUS"
    span = got[-1][0] - got[0][0]
    assert len(got) / span == pytest.approx(rec["rate_hz"], rel=0.1), (len(got) / span, rec)
    theirs = {json.dumps(meaning(s), sort_keys=True) for s in rec["samples"]
              if s["armed"] and s["battery_remaining"] < 100}
    ours = {json.dumps(meaning(f), sort_keys=True) for t, f in got
            if t > armed_at + 10 and f["battery_remaining"] < 100}
    assert theirs and ours == theirs, (ours, theirs)
    # The percentage falls while armed, never while disarmed (theirs as ours).
    for samples in ([(s["t_s"], s["armed"], s["battery_remaining"]) for s in rec["samples"]],
                    [(t, armed_at <= t, f["battery_remaining"]) for t, f in got]):
        before = [r for _, a, r in samples if not a]
        assert before and len(set(before)) == 1 and before[0] == 100
        during = [r for _, a, r in samples if a]
        assert all(a >= b for a, b in itertools.pairwise(during))


def test_the_mock_battery_drains_by_time_and_by_distance_flown() -> None:
    slow, _, _ = fly(Flavour.ARDUPILOT, battery_endurance_s=1000.0)
    far, _, _ = fly(Flavour.ARDUPILOT, battery_endurance_s=1000.0, battery_range_m=4000.0)
    status = {"slow": slow.of_type("SYS_STATUS")[-1], "far": far.of_type("SYS_STATUS")[-1]}
    flown = far.core.autopilot.distance_m
    assert flown == pytest.approx(800.0, rel=0.05)
    time_used = far.core.autopilot.flight_time_s / 1000.0
    assert status["slow"].battery_remaining == round(100 * (1 - time_used))
    assert status["far"].battery_remaining == round(100 * (1 - time_used - flown / 4000.0))
    last = far.of_type("BATTERY_STATUS")[-1]
    assert last.battery_remaining == status["far"].battery_remaining
    assert abs(last.current_consumed - (time_used + flown / 4000.0) * 3300) <= 1  # mAh of 3300

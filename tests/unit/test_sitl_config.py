"""Scenario files, configuration errors, the CLI's option handling, and the mock's constants."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock import (
    ConfigError,
    Flavour,
    GeoPosition,
    LocalFrame,
    MavMissionResult,
    VehicleConfig,
    default_fleet,
    load_scenario,
    parse_scenario,
)
from sitl_mock import constants as C
from sitl_mock.cli import _parser, build_config
from sitl_mock.mavlink_vocab import MsgId

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name, n", [("sitl-paper-scenario-1.toml", 4),
                                     ("sitl-paper-scenario-2.toml", 4),
                                     ("sitl-fleet-20.toml", 20)])
def test_shipped_scenarios_load(name, n):
    cfg = load_scenario(ROOT / "config" / name)
    assert len(cfg.vehicles) == n
    assert [v.system_id for v in cfg.vehicles] == list(range(1, n + 1))
    assert cfg.port_of(n) == cfg.base_port + n - 1


def test_paper_scenario_2_has_the_papers_positions_and_variance():
    cfg = load_scenario(ROOT / "config" / "sitl-paper-scenario-2.toml")
    assert [v.start_enu_m[:2] for v in cfg.vehicles] == [(1, 5), (2, 2), (9, 9), (8, 4)]
    assert all(v.cov_enu_m2[0][0] == v.cov_enu_m2[1][1] == 1.25 for v in cfg.vehicles)
    # Placed geodetically around home: D3 = (9, 9) m is 9 m east and north of home.
    frame = LocalFrame(cfg.home)
    p = frame.to_geo(9.0, 9.0, 0.0)
    assert (p.lat_deg - cfg.home.lat_deg) * 111_200 == pytest.approx(9.0, rel=0.01)
    assert frame.to_enu(p.lat_deg, p.lon_deg, p.alt_msl_m) == pytest.approx((9.0, 9.0, 0.0))


def test_unknown_keys_are_named_with_the_file(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[fleet]\nseed = 1\n[[vehicles]]\nsystem_id = 1\nflavor = 'px4'\n")
    with pytest.raises(ConfigError, match=r"bad\.toml.*vehicles\[0\].*flavor"):
        load_scenario(f)


@pytest.mark.parametrize("body, fragment", [
    ("[[vehicles]]\nsystem_id = 1\n[[vehicles]]\nsystem_id = 1\n", "duplicate system_id"),
    ("[[vehicles]]\nsystem_id = 0\n", "system_id"),
    ("[[vehicles]]\nsystem_id = 1\nflavour = 'apm'\n", "flavour"),
    ("[[vehicles]]\nsystem_id = 1\ncov_enu_m2 = [[1,0,0],[0,-1,0],[0,0,1]]\n", "positive definite"),
    ("[[vehicles]]\nsystem_id = 1\n[vehicles.faults]\nmission_reject = 'NOPE'\n", "mission_reject"),
    ("[[vehicles]]\nsystem_id = 1\n[vehicles.faults.uplink]\nloss_probability = 2\n",
     "uplink.*loss_probability"),
    ("[[vehicles]]\nsystem_id = 1\nrates_hz = { GLOBAL_POS = 5.0 }\n", "GLOBAL_POS"),
    ("", "no \\[\\[vehicles\\]\\]"),
])
def test_invalid_scenarios_say_what_is_wrong(tmp_path, body, fragment):
    f = tmp_path / "s.toml"
    f.write_text(body)
    with pytest.raises(ConfigError, match=fragment):
        load_scenario(f)


def test_missing_file_and_bad_toml_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_scenario(tmp_path / "nope.toml")
    (tmp_path / "x.toml").write_text("[fleet\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_scenario(tmp_path / "x.toml")


def test_defaults_apply_and_vehicles_override():
    cfg = parse_scenario({
        "defaults": {"flavour": "ardupilot", "sigma_enu_m": [2.0, 2.0, 3.0]},
        "vehicles": [{"system_id": 1}, {"system_id": 2, "flavour": "px4"}],
    })
    assert [v.flavour for v in cfg.vehicles] == [Flavour.ARDUPILOT, Flavour.PX4]
    assert cfg.vehicles[0].cov_enu_m2[2][2] == 9.0


def test_default_fleet_places_vehicles_on_a_grid_and_ports_follow_sysid():
    cfg = default_fleet(5, base_port=15000)
    pts = {v.start_enu_m for v in cfg.vehicles}
    assert len(pts) == 5
    assert [cfg.port_of(v.system_id) for v in cfg.vehicles] == list(range(15000, 15005))
    with pytest.raises(ConfigError):
        default_fleet(0)


def test_router_port_puts_everyone_on_one_port():
    cfg = default_fleet(3, router_port=14550)
    assert {cfg.port_of(k) for k in (1, 2, 3)} == {14550}


def test_cli_options_build_the_fleet():
    args = _parser().parse_args(["--vehicles", "3", "--base-port", "15100", "--flavour",
                                 "ardupilot", "--seed", "9", "--speedup", "4",
                                 "--home=-35.36,149.16,584", "--boot-time-s", "0"])
    cfg = build_config(args)
    assert len(cfg.vehicles) == 3 and cfg.base_port == 15100 and cfg.seed == 9
    assert cfg.speedup == 4.0 and cfg.home == GeoPosition(lat_deg=-35.36, lon_deg=149.16, alt_msl_m=584.0)
    assert all(v.flavour is Flavour.ARDUPILOT and v.boot_time_s == 0 for v in cfg.vehicles)


def test_cli_scenario_with_overrides():
    args = _parser().parse_args(["--scenario", str(ROOT / "config" / "sitl-paper-scenario-2.toml"),
                                 "--base-port", "16000", "--flavour", "px4"])
    cfg = build_config(args)
    assert cfg.base_port == 16000 and all(v.flavour is Flavour.PX4 for v in cfg.vehicles)


def test_cli_bad_input_exits_2(capsys):
    from sitl_mock.cli import main
    assert main(["--scenario", "/nonexistent/x.toml"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "x.toml" in err
    with pytest.raises(SystemExit) as exc:
        main(["--vehicles", "2", "--home", "north"])
    assert exc.value.code == 2


def test_vehicle_config_rejects_nonsense():
    with pytest.raises(ConfigError, match="error_scale"):
        VehicleConfig(system_id=1, error_scale=0.0)
    with pytest.raises(ConfigError, match="MAV_MISSION_ACCEPTED"):
        from sitl_mock import VehicleFaults
        VehicleFaults(mission_reject=MavMissionResult.ACCEPTED)


# ----------------------------------------------------------------------------- constants

@pytest.mark.parametrize("value", ["MAV_MISSION_DENIED", "DENIED", 14])
def test_mission_reject_by_mavlink_name_member_name_or_number(value):
    cfg = parse_scenario({"vehicles": [{"system_id": 1, "faults": {"mission_reject": value}}]})
    assert cfg.vehicles[0].faults.mission_reject is MavMissionResult.DENIED


def test_every_message_id_has_its_pymavlink_class():
    # VehicleCore builds MsgId.X with a _msg_x method and pymavlink's MAVLink_x_message.
    for member in MsgId:
        cls = getattr(mavlink2, f"MAVLink_{member.name.lower()}_message")
        assert cls.id == member.value


def test_px4_custom_mode_packing():
    # PX4 AUTO.MISSION: main 4 in byte 2, sub 4 in byte 3.
    assert C.px4_custom_mode(C.Px4MainMode.AUTO, C.Px4AutoSubMode.MISSION) == 0x04040000
    assert C.mode_from_custom(Flavour.PX4, 0x04040000) is C.FlightMode.AUTO
    assert C.mode_from_custom(Flavour.ARDUPILOT, 6) is C.FlightMode.RTL


def test_sitl_mock_never_imports_gcs_alloc():
    for path in (ROOT / "sitl_mock").rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            assert not any(n.split(".")[0] == "gcs_alloc" for n in names), path


def test_local_frame_round_trips_and_scales():
    frame = LocalFrame(GeoPosition(lat_deg=-35.363262, lon_deg=149.165237, alt_msl_m=584.0))
    p = frame.to_geo(1000.0, -2000.0, 30.0)
    assert frame.to_enu(p.lat_deg, p.lon_deg, p.alt_msl_m) == pytest.approx((1000.0, -2000.0, 30.0))
    # One degree of latitude is ~111 km.
    q = frame.to_geo(0.0, 111_000.0, 0.0)
    assert q.lat_deg - frame.origin.lat_deg == pytest.approx(1.0, abs=0.01)
    assert math.isfinite(q.lon_deg)

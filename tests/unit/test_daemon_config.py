"""The daemon config: shipped files load, every kind of mistake names the file and the key,
task reloads and diffs, signing settings, and ``gcs-alloc check-config``'s exit codes."""

from __future__ import annotations

import pickle
import re
import subprocess
import sys
import tomllib
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

from gcs_alloc.alloc.confidence import ConfidenceParams
from gcs_alloc.alloc.sigma import SigmaKind
from gcs_alloc.daemon import (
    DaemonSettings,
    FleetMode,
    FrameOrigin,
    GeoTask,
    diff_tasks,
    load_config,
    load_tasks,
    reload_tasks,
)
from gcs_alloc.errors import ConfigError, GcsAllocError
from gcs_alloc.geo import LocalFrame
from gcs_alloc.links import LinkKind, SigningMode
from gcs_alloc.mission import EndAction, MissionTemplate
from gcs_alloc.mission.release import ReleaseAction
from gcs_alloc.supervisor.policy import DEFAULT_MESSAGE_RATES_HZ, StartPolicy, UploadPolicy
from gcs_alloc.telemetry.propagate import PropagationConfig
from gcs_alloc.telemetry.state import RegistryConfig

REPO = Path(__file__).resolve().parents[2]
CONFIG_DIR = REPO / "config"
GCS_ALLOC = REPO / ".venv" / "bin" / "gcs-alloc"
SECRET = bytes(range(1, 33))

BASE = """\
links = ["udpin:127.0.0.1:14540"]

[fleet]
system_ids = [1, 2]

[frame]
origin = "home"
lat_deg = 47.397742
lon_deg = 8.545594
alt_msl_m = 488.0

[[tasks]]
id = "T1"
lat_deg = 47.3978
lon_deg = 8.5457
alt_rel_m = 10.0
"""


def _write(tmp_path: Path, text: str, name: str = "daemon.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _error(tmp_path: Path, text: str) -> ConfigError:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.file == str(path)
    assert str(info.value).startswith(f"{path}: {info.value.key}: ")
    return info.value


# --------------------------------------------------------------------------- shipped files


@pytest.mark.parametrize("path", sorted(CONFIG_DIR.glob("daemon-*.toml")), ids=lambda p: p.name)
def test_every_shipped_daemon_config_loads(path: Path) -> None:
    config = load_config(path)
    assert config.links and config.tasks
    assert config.settings.source_system not in config.fleet.system_ids


def test_shipped_configs_exist() -> None:
    assert {p.name for p in CONFIG_DIR.glob("daemon-*.toml")} >= {
        "daemon-demo.toml", "daemon-example.toml"}


def test_demo_is_the_papers_scenario_2_around_px4_home() -> None:
    config = load_config(CONFIG_DIR / "daemon-demo.toml")
    frame = config.frame.local_frame()
    assert frame == LocalFrame(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
    paper = {"T1": (5.0, 5.0), "T2": (2.5, 10.0), "T3": (10.0, 5.0), "T4": (5.0, 3.0)}
    assert [t.id for t in config.tasks] == list(paper)
    for task in config.tasks:
        enu = frame.to_enu_m(task.lat_deg, task.lon_deg, frame.alt_m + task.alt_rel_m)
        np.testing.assert_allclose(enu[:2], paper[task.id], atol=1e-3)
        assert task.cov_enu_m2 is None  # the paper's tasks are known exactly
    assert config.fleet.system_ids == (1, 2, 3, 4)
    # Vehicle k of the mock fleet sends to 127.0.0.1:(14540 + k - 1).
    assert [link.endpoint.port for link in config.links] == [14540, 14541, 14542, 14543]
    assert all(link.endpoint.kind is LinkKind.UDPIN for link in config.links)


def test_example_sets_every_telemetry_parameter_and_mentions_every_section() -> None:
    path = CONFIG_DIR / "daemon-example.toml"
    doc = tomllib.loads(path.read_text())
    names = {f.name for f in fields(RegistryConfig)} | {f.name for f in fields(PropagationConfig)}
    assert names <= set(doc["telemetry"])
    text = path.read_text()
    for section in ("[daemon]", "[mavlink]", "[[links]]", "[fleet]", "[frame]", "[policy]",
                    "[policy.confidence]", "[policy.sigma]", "[policy.pair_sigma]", "[cost]", "[cost.cruise_speed_m_s]",
                    "[mission]", "[replan]", "[telemetry]", "[telemetry.message_rates_hz]",
                    "[signing]", "[[tasks]]", "tasks_file", "status_file", "sign_outgoing",
                    "accept_unsigned", "key_file", "link_id", "signing =", "[uploads]",
                    "[holds]", "[startup]", "[start]", "[start.command]", "[operator]",
                    "[release]", "[release.command]", "[release.vehicle_action]",
                    "[energy]", "[energy.prior]", "[energy.vehicle]",
                    "[mission_protocol]", "[telemetry.interval_command]",
                    "[telemetry.adaptive]", "auto_start",
                    "start_timeout_s", "verify_after_upload"):
        assert section in text, section


def test_example_values_reach_the_libraries() -> None:
    s = load_config(CONFIG_DIR / "daemon-example.toml").settings
    assert s.engine.policy_config.sigma.kind is SigmaKind.JULIER
    assert s.engine.policy_config.sigma.kappa == 1.0
    assert s.engine.policy_config.pair_sigma.kappa is None
    assert s.registry == RegistryConfig()  # the example spells out the defaults
    assert s.propagation == PropagationConfig()


# --------------------------------------------------------------------------- defaults


def test_minimal_config_defaults(tmp_path: Path) -> None:
    config = load_config(_write(tmp_path, BASE))
    s = config.settings
    assert (s.source_system, s.source_component) == (246, 190)
    assert s.start == StartPolicy() and s.uploads == UploadPolicy()
    assert s.log_dir == tmp_path / "logs"  # relative to the config file
    assert s.status_path is None
    assert config.signing is None
    assert [(ls.mode, ls.link_id) for ls in s.link_signing.values()] == [(SigningMode.OFF, 0)]
    assert [link.signing_mode for link in config.links] == [SigningMode.OFF]
    assert s.template == MissionTemplate()
    assert s.engine.policy == "expected"
    assert s.fleet == frozenset({1, 2}) == config.fleet.allowed_system_ids
    assert s.origin == (47.397742, 8.545594, 488.0)
    assert config.tasks[0].name == "T1"  # name defaults to the id
    assert s.streams.message_rates_hz == DEFAULT_MESSAGE_RATES_HZ
    assert config.tasks_path == config.path
    bare = DaemonSettings(links=s.links, tasks=s.tasks, log_dir=s.log_dir, fleet=s.fleet,
                          origin=s.origin, link_signing=s.link_signing)
    assert s == bare  # every default is the types' own


def test_sections_map_onto_the_libraries(tmp_path: Path) -> None:
    text = BASE + """
[mission]
takeoff_alt_rel_m = 25
acceptance_radius_m = 3
loiter_time_s = 4
end_action = "rtl"
include_takeoff = false

[policy]
name = "monte-carlo"
samples = 500
seed = 7
allocator = "greedy"
framework = true
[policy.confidence]
samples = 64
seed = 3
cost_margin = 0.5
[policy.sigma]
kind = "merwe"
alpha = 0.5

[replan]
period_s = 3
min_improvement = 0.2
min_dwell_s = 0

[telemetry]
staleness_timeout_s = 2.5
user_range_error_m = 3.0
jump_count_for_conflict = 5
[telemetry.message_rates_hz]
GPS_RAW_INT = 0
ATTITUDE = 10
"""
    s = load_config(_write(tmp_path, text)).settings
    assert s.template == MissionTemplate(takeoff_alt_rel_m=25.0, acceptance_radius_m=3.0,
                                         loiter_time_s=4.0, end_action=EndAction.RTL,
                                         include_takeoff=False)
    assert s.engine.acceptance_radius_m == 3.0  # "task done" is the mission's radius
    assert s.engine.policy == "monte-carlo"
    pc = s.engine.policy_config
    assert (pc.samples, pc.seed, pc.allocator) == (500, 7, "greedy")
    assert pc.framework is True
    assert pc.confidence == ConfidenceParams(samples=64, seed=3, cost_margin=0.5)
    assert pc.sigma.kind is SigmaKind.MERWE and pc.sigma.alpha == 0.5
    assert pc.sigma.kappa == 1.0  # the rest of the default framework sigma points
    e = s.engine
    assert (e.replan_period_s, e.min_improvement, e.min_dwell_s) == (3.0, 0.2, 0.0)
    assert s.propagation.staleness_timeout_s == 2.5
    assert s.registry.user_range_error_m == 3.0
    assert s.registry.jump_count_for_conflict == 5
    rates = s.streams.message_rates_hz
    assert "GPS_RAW_INT" not in rates  # 0 drops a default
    assert rates["ATTITUDE"] == 10.0
    assert list(rates)[:2] == ["GLOBAL_POSITION_INT", "GLOBAL_POSITION_INT_COV"]


def test_task_uncertainty_forms(tmp_path: Path) -> None:
    text = BASE + """
[[tasks]]
id = "T2"
lat_deg = 47.3978
lon_deg = 8.5457
alt_rel_m = 10.0
sigma_m = [1.0, 2.0, 3.0]

[[tasks]]
id = "T3"
lat_deg = 47.3978
lon_deg = 8.5457
alt_rel_m = 10.0
cov_enu_m2 = [[2.0, 0.5, 0.0], [0.5, 1.0, 0.0], [0.0, 0.0, 4.0]]

[[tasks]]
id = "T4"
lat_deg = 47.3978
lon_deg = 8.5457
alt_rel_m = 10.0
sigma_m = 3.0

[[tasks]]
id = "T5"
lat_deg = 47.3978
lon_deg = 8.5457
alt_rel_m = 10.0
cov_enu_m2 = [[4.0, 1.0], [1.0, 9.0]]
"""
    config = load_config(_write(tmp_path, text))
    assert config.tasks[0].cov_enu_m2 is None and config.tasks[0].cov_enu_m2_array() is None
    np.testing.assert_array_equal(config.tasks[1].cov_enu_m2_array(), np.diag([1.0, 4.0, 9.0]))
    np.testing.assert_array_equal(config.tasks[2].cov_enu_m2_array()[0], [2.0, 0.5, 0.0])
    # A number is East and North alike, up exact (as before the types were merged).
    np.testing.assert_array_equal(config.tasks[3].cov_enu_m2_array(), np.diag([9.0, 9.0, 0.0]))
    np.testing.assert_array_equal(config.tasks[4].cov_enu_m2_array(2), [[4.0, 1.0], [1.0, 9.0]])
    assert config.tasks[4].cov_enu_m2 == ((4.0, 1.0, 0.0), (1.0, 9.0, 0.0), (0.0, 0.0, 0.0))


def test_discovery_mode_and_first_vehicle_home(tmp_path: Path) -> None:
    text = BASE.replace("system_ids = [1, 2]", 'mode = "discovery"').replace(
        'origin = "home"\nlat_deg = 47.397742\nlon_deg = 8.545594\nalt_msl_m = 488.0',
        'origin = "first-vehicle-home"')
    config = load_config(_write(tmp_path, text))
    assert config.fleet.mode is FleetMode.DISCOVERY
    assert config.fleet.allowed_system_ids is None and config.settings.fleet is None
    assert config.frame.origin is FrameOrigin.FIRST_VEHICLE_HOME
    assert config.frame.local_frame() is None and config.settings.origin is None


def test_older_daemon_keys_are_still_read(tmp_path: Path) -> None:
    text = BASE + "\n[daemon]\nauto_start = true\nstart_timeout_s = 150.0\nverify_after_upload = false\n"
    s = load_config(_write(tmp_path, text)).settings
    assert s.start.auto is True and s.start.exchange.give_up_s == 150.0
    assert s.uploads.verify is False
    err = _error(tmp_path, text + "\n[start]\nauto = false\n")
    assert err.key == "start.auto" and "daemon.auto_start" in err.problem


def test_new_tables_reach_the_policies(tmp_path: Path) -> None:
    text = BASE + """
[daemon]
log_max_mb = 1.5
log_max_minutes = 2
tick_s = 0.05
[uploads]
attempts = 2
[holds]
mission_check_period_s = "none"
[startup]
max_wait_s = 9
[start]
give_up_s = 30
[start.command]
max_resends = 1
[telemetry]
rerequest_s = 1.5
[telemetry.interval_command]
max_resends = 3
[telemetry.adaptive]
enabled = true
low_hz = 0.5
hold_s = 60
[operator]
heartbeat_period_s = "none"
[mission_protocol]
timeout_s = 2.0
[cost]
horizontal = false
"""
    s = load_config(_write(tmp_path, text)).settings
    assert s.log_max_bytes == int(1.5 * 2**20) and s.log_max_age_s == 120.0 and s.tick_s == 0.05
    assert s.uploads.attempts == 2 and s.holds.mission_check_period_s is None
    assert s.startup.max_wait_s == 9.0 and s.start.exchange.give_up_s == 30.0
    assert s.start.exchange.command.max_resends == 1
    # A partial table sits on the default it replaces: the interval command keeps its 0.5 s.
    assert (s.streams.interval_command.max_resends, s.streams.interval_command.ack_timeout_s) == (
        3, 0.5)
    assert s.streams.rerequest_s == 1.5 and s.operator.heartbeat_period_s is None
    adaptive = s.streams.adaptive
    assert (adaptive.enabled, adaptive.low_hz, adaptive.hold_s, adaptive.high_hz) == (
        True, 0.5, 60.0, 5.0)
    assert s.mission_protocol.timeout_s == 2.0 and s.engine.horizontal is False


def test_the_sitl_tests_config_writer_loads(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(REPO / "tests" / "sitl"))
    monkeypatch.setenv("MAVLINK20", "1")
    import fleet as sitl_fleet

    class Fleet:
        links = ("tcp:127.0.0.1:5760", "tcp:127.0.0.1:5770")
        instances = (object(), object())

    tasks = [sitl_fleet.Task("T1", 10.0, 20.0), sitl_fleet.Task("T2", -10.0, 5.0)]
    path = sitl_fleet.write_config(tmp_path / "daemon.toml", Fleet(), tasks,
                                   extra_daemon="log_max_mb = 64")
    config = load_config(path)
    s = config.settings
    assert s.start.auto is True and s.start.exchange.give_up_s == 150.0 and s.uploads.verify
    assert s.fleet == frozenset({1, 2}) and [t.id for t in s.tasks] == ["T1", "T2"]
    assert s.status_path == tmp_path / "status.json" and s.log_max_bytes == 64 * 2**20


# --------------------------------------------------------------------------- errors


CASES = [
    # (replace this, with this, the key path, a piece of the problem)
    ("[fleet]", "[fleeet]", "fleeet", "did you mean 'fleet'"),
    ("lat_deg = 47.3978", "lat_dge = 47.3978", "tasks[0].lat_dge", "did you mean 'lat_deg'"),
    ("lat_deg = 47.3978", "lat_deg = 95.0", "tasks[0].lat_deg", "expected <= 90"),
    ("lat_deg = 47.3978", 'lat_deg = "47.3978"', "tasks[0].lat_deg", "expected a number"),
    ("lat_deg = 47.3978", "lat_deg = nan", "tasks[0].lat_deg", "finite"),
    ("lat_deg = 47.3978\n", "", "tasks[0].lat_deg", "required"),
    ("alt_rel_m = 10.0", "alt_rel_m = 0", "tasks[0].alt_rel_m", "expected > 0"),
    ('id = "T1"', 'id = ""', "tasks[0].id", "must not be empty"),
    ("alt_rel_m = 10.0", "alt_rel_m = 10.0\nsigma_m = 1\ncov_enu_m2 = [[1, 0], [0, 1]]",
     "tasks[0].cov_enu_m2", "not both"),
    ("alt_rel_m = 10.0", "alt_rel_m = 10.0\ncov_enu_m2 = [[1, 2], [0, 1]]",
     "tasks[0].cov_enu_m2", "symmetric"),
    ("alt_rel_m = 10.0", "alt_rel_m = 10.0\ncov_enu_m2 = [[1, 2], [2, 1]]",
     "tasks[0].cov_enu_m2", "positive semi-definite"),
    ("alt_rel_m = 10.0", "alt_rel_m = 10.0\ncov_enu_m2 = [[1, 0, 0], [0, 1]]",
     "tasks[0].cov_enu_m2[0]", "expected 2 numbers"),
    ("alt_rel_m = 10.0", "alt_rel_m = 10.0\nsigma_m = [1, -2]", "tasks[0].sigma_m[1]", ">= 0"),
    ("lon_deg = 8.5457", "lon_deg = 47.3978", "tasks[0]", "lat/lon swapped?"),
    ('links = ["udpin:127.0.0.1:14540"]', "", "links", "required"),
    ('links = ["udpin:127.0.0.1:14540"]', "links = []", "links", "non-empty"),
    ("udpin:127.0.0.1:14540", "udpinn:127.0.0.1:14540", "links[0].connection",
     "unsupported scheme"),
    ("udpin:127.0.0.1:14540", "udpin:127.0.0.1:70000", "links[0].connection", "outside"),
    ("udpin:127.0.0.1:14540", "/dev/ttyUSB0,57600", "links[0].connection", "serial"),
    ('"udpin:127.0.0.1:14540"', '"udpin:127.0.0.1:14540", "udp:127.0.0.1:14540"',
     "links[1].connection", "repeats links[0]"),
    ('"udpin:127.0.0.1:14540"', '{ connection = "udpin:127.0.0.1:14540", signing = "require" }',
     "links[0].signing", "needs a key"),
    ('"udpin:127.0.0.1:14540"', ('"tcp:127.0.0.1:5760", { connection = "tcp:127.0.0.1:5761", '
     "link_id = 0 }"), "links[1].link_id", "its own signing link id"),
    ('"udpin:127.0.0.1:14540"', '{ connection = "udpin:127.0.0.1:14540", speed = 3 }',
     "links[0].speed", "unknown key"),
    ("[fleet]", "[mavlink]\nsystem_id = 2\n[fleet]", "fleet.system_ids[1]",
     "our own mavlink.system_id"),
    ("[fleet]", "[mavlink]\ncomponent_id = 1\n[fleet]", "mavlink.component_id",
     "must not pose as a vehicle"),
    ("[fleet]", "[mavlink]\nsystem_id = 256\n[fleet]", "mavlink.system_id", "[1, 255]"),
    ("system_ids = [1, 2]", 'mode = "discovery"\nsystem_ids = [1]', "fleet.system_ids",
     "not allowed"),
    ("system_ids = [1, 2]", "system_ids = [1, 1]", "fleet.system_ids[1]", "listed twice"),
    ("system_ids = [1, 2]", "system_ids = [0]", "fleet.system_ids[0]", "[1, 255]"),
    ("system_ids = [1, 2]", 'mode = "swarm"', "fleet.mode", "'allowlist', 'discovery'"),
    ("system_ids = [1, 2]", "", "fleet.system_ids", "required"),
    ('origin = "home"', 'origin = "first-vehicle-home"', "frame.lat_deg", "not allowed"),
    ("alt_msl_m = 488.0\n", "", "frame.alt_msl_m", "required"),
    ("[frame]", '[policy]\nname = "best"\n[frame]', "policy.name", "'expected'"),
    ("[frame]", '[policy.sigma]\nkind = "unscented"\n[frame]', "policy.sigma.kind",
     "'merwe', 'julier'"),
    ("[frame]", "[policy.sigma]\nkapa = 1\n[frame]", "policy.sigma.kapa", "did you mean 'kappa'"),
    ("[frame]", "[policy.sigma]\nkind = \"merwe\"\nalpha = -1\n[frame]", "policy.sigma.alpha",
     "> 0"),
    ("[frame]", "[policy]\nsamples = 0\n[frame]", "policy.samples", ">= 1"),
    ("[frame]", "[policy]\nframework = 1\n[frame]", "policy.framework", "true or false"),
    ("[frame]", "[policy.confidence]\nsamples = -1\n[frame]", "policy.confidence.samples",
     ">= 0"),
    ("[frame]", "[policy.confidence]\nsamples = 2.5\n[frame]", "policy.confidence.samples",
     "expected an integer"),
    ("[frame]", "[policy.confidence]\nseed = -3\n[frame]", "policy.confidence.seed", ">= 0"),
    ("[frame]", "[policy.confidence]\ncost_margin = -0.1\n[frame]",
     "policy.confidence.cost_margin", ">= 0"),
    ("[frame]", "[policy.confidence]\nmargin = 0.1\n[frame]", "policy.confidence.margin",
     "did you mean 'cost_margin'"),
    ("[frame]", '[cost]\ntype = "travel_time"\n[frame]', "cost.default_speed_m_s",
     "system id(s) [1, 2]"),
    ("[frame]", "[cost.cruise_speed_m_s]\n7 = 5.0\n[frame]", "cost.cruise_speed_m_s.7",
     "not in fleet.system_ids"),
    ("[frame]", '[cost]\ntype = "energy"\n[frame]', "cost.type", "'distance', 'travel_time'"),
    ("[frame]", '[release]\naction = "brake"\n[frame]', "release.action",
     "'hold', 'rtl', 'land'"),
    ("[frame]", "[release]\nsilent_s = 0\n[frame]", "release.silent_s", "> 0"),
    ("[frame]", '[release.vehicle_action]\n2 = "loiter"\n[frame]', "release.vehicle_action.2",
     "'hold', 'rtl', 'land'"),
    ("[frame]", '[release.vehicle_action]\n9 = "rtl"\n[frame]', "release.vehicle_action.9",
     "not in fleet.system_ids"),
    ("[frame]", "[energy.vehicle.9]\nreserve_pct = 30.0\n[frame]", "energy.vehicle.9",
     "not in fleet.system_ids"),
    ("[frame]", "[energy.vehicle.2]\nper_s = 0.2\n[frame]", "energy.vehicle.2.per_s",
     "did you mean 'per_s_pct'"),
    ("[frame]", "[energy.vehicle]\n2 = 0.2\n[frame]", "energy.vehicle.2",
     "expected a table of [energy.prior]'s keys"),
    ("[frame]", "[energy.vehicle.2]\nper_s_pct = 0.0\n[frame]", "energy.vehicle.2",
     "per_s_pct: expected a number > 0"),
    ("[frame]", '[mission]\nend_action = "loiter"\n[frame]', "mission.end_action",
     "'hold', 'rtl', 'land'"),
    ("[frame]", "[mission]\ntakeoff_alt_rel_m = 0\n[frame]", "mission.takeoff_alt_rel_m", "> 0"),
    ("[frame]", "[replan]\nmin_improvement = 1.5\n[frame]", "replan.min_improvement",
     "fraction in [0, 1)"),
    ("[frame]", "[replan]\nperiod_s = 0\n[frame]", "replan.period_s", "> 0"),
    ("[frame]", "[telemetry]\nfreshness_s = 0\n[frame]", "telemetry.freshness_s", "> 0"),
    ("[frame]", "[telemetry]\nstaleness_timeout_s = 0\n[frame]", "telemetry.staleness_timeout_s",
     "> 0"),
    ("[frame]", "[telemetry]\nuser_range_error = 5\n[frame]", "telemetry.user_range_error",
     "did you mean 'user_range_error_m'"),
    ("[frame]", "[telemetry]\njump_count_for_conflict = 2.5\n[frame]",
     "telemetry.jump_count_for_conflict", "expected an integer"),
    ("[frame]", "[telemetry.message_rates_hz]\nGLOBAL_POSITION_IN = 5\n[frame]",
     "telemetry.message_rates_hz.GLOBAL_POSITION_IN", "did you mean 'GLOBAL_POSITION_INT'"),
    ("[frame]", "[telemetry.message_rates_hz]\nSETUP_SIGNING = 1\n[frame]",
     "telemetry.message_rates_hz.SETUP_SIGNING", "never requested"),
    ("[frame]", "[telemetry.adaptive]\nlow_hz = 6\n[frame]", "telemetry.adaptive.low_hz",
     "expected at most high_hz (5 Hz), got 6"),
    ("[frame]", "[telemetry.adaptive]\np_raise = 0.9\np_lower = 0.5\n[frame]",
     "telemetry.adaptive.p_lower",
     "expected at least p_raise (0.9)"),
    ("[frame]", "[telemetry.adaptive]\nhigh_hz = 0\n[frame]", "telemetry.adaptive.high_hz",
     "expected a rate in (0, 1000] Hz"),
    ("[frame]", "[telemetry.adaptive]\nenabled = true\nlow_hz = 0.3\n[frame]",
     "telemetry.adaptive.low_hz",
     "a vehicle is stale after telemetry.staleness_timeout_s = 5 s: expected at least 0.4 Hz"),
    ("[frame]", "[telemetry.adaptive]\nenabled = true\ncovariance_low_hz = 0.5\n[frame]",
     "telemetry.adaptive.covariance_low_hz",
     "within telemetry.freshness_s = 3 s of its fix: expected at least 0.667 Hz"),
    ("[frame]", "[daemon]\nauto_start = \"yes\"\n[frame]", "daemon.auto_start",
     "expected true or false"),
    ("[frame]", "[signing]\nkey_file = \"absent.key\"\n[frame]", "signing.key_file",
     "no such file"),
    ("[frame]", "[signing]\n[frame]", "signing.key_file", "required"),
    ('links = ["udpin:127.0.0.1:14540"]', ('links = ["udpin:127.0.0.1:14540"]\n'
     'tasks_file = "tasks.toml"'), "tasks", "not both"),
    ("[fleet]\nsystem_ids = [1, 2]", "[fleet]\nsystem_ids = [1, 2]\nlinks = [\"tcp:a:1\"]",
     "fleet.links", "top-level key"),
]


@pytest.mark.parametrize(("old", "new", "key", "problem"), CASES,
                         ids=[f"{c[2]}: {c[3]}" for c in CASES])
def test_each_mistake_names_file_and_key(tmp_path: Path, old: str, new: str, key: str,
                                         problem: str) -> None:
    assert old in BASE
    err = _error(tmp_path, BASE.replace(old, new, 1))
    assert err.key == key
    assert problem in err.problem


def test_toml_syntax_errors_give_line_and_column(tmp_path: Path) -> None:
    err = _error(tmp_path, BASE.replace("[fleet]", "[fleet]\nsystem_ids = [1, 2]"))
    assert re.fullmatch(r"line 5 column \d+", err.key)
    assert err.problem.startswith("invalid TOML: ")
    err = _error(tmp_path, "[fleet\n")
    assert re.fullmatch(r"line 1 column \d+", err.key)


def test_discovery_refuses_an_own_id_a_vehicle_could_have(tmp_path: Path) -> None:
    text = BASE.replace("system_ids = [1, 2]", 'mode = "discovery"').replace(
        "[fleet]", "[mavlink]\nsystem_id = 100\n[fleet]")
    err = _error(tmp_path, text)
    assert err.key == "mavlink.system_id" and ">= 200" in err.problem


def test_second_task_errors_carry_its_index(tmp_path: Path) -> None:
    text = BASE + '\n[[tasks]]\nid = "T1"\nlat_deg = 47.0\nlon_deg = 8.5\nalt_rel_m = 5\n'
    err = _error(tmp_path, text)
    assert err.key == "tasks[1].id" and "tasks[0]" in err.problem


def test_unreadable_and_non_toml_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "absent.toml")
    with pytest.raises(ConfigError, match="is a directory"):
        load_config(tmp_path)
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(binary)


def test_log_dir_that_is_a_file(tmp_path: Path) -> None:
    (tmp_path / "logs").write_text("not a directory")
    err = _error(tmp_path, BASE + '\n[daemon]\nlog_dir = "logs"\n')
    assert err.key == "daemon.log_dir" and "not a directory" in err.problem


def test_log_dir_not_writable(tmp_path: Path) -> None:
    # /proc refuses new directories even to root, so this runs wherever the suite runs (CI is root).
    err = _error(tmp_path, BASE + '\n[daemon]\nlog_dir = "/proc/gcs-alloc-test/logs"\n')
    assert err.key == "daemon.log_dir"
    assert "/proc/gcs-alloc-test/logs" in str(err)


def test_config_error_is_a_gcs_alloc_error_and_pickles() -> None:
    err = ConfigError("f.toml", "tasks[2].lat_deg", "expected <= 90, got 95")
    assert isinstance(err, GcsAllocError)
    again = pickle.loads(pickle.dumps(err))
    assert (again.file, again.key, again.problem) == (err.file, err.key, err.problem)
    assert str(again) == "f.toml: tasks[2].lat_deg: expected <= 90, got 95"


# --------------------------------------------------------------------------- signing


def _signed_config(tmp_path: Path, signing: str, links: str | None = None) -> Path:
    key = tmp_path / "fleet.key"
    key.write_text(SECRET.hex() + "\n")
    key.chmod(0o600)
    text = BASE if links is None else BASE.replace('links = ["udpin:127.0.0.1:14540"]', links)
    return _write(tmp_path, text + f'\n[signing]\nkey_file = "fleet.key"\n{signing}\n')


def test_signing_table_makes_links_require_signatures(tmp_path: Path) -> None:
    config = load_config(_signed_config(tmp_path, ""))
    assert config.signing is not None
    assert config.signing.key is not None and config.signing.key.secret == SECRET
    assert config.signing.key_file == tmp_path / "fleet.key"  # relative to the config file
    link = config.links[0]
    assert link.signing_mode is SigningMode.REQUIRE
    ls = config.settings.link_signing[link.connection]
    assert ls.mode is SigningMode.REQUIRE and ls.key == config.signing.key and ls.signs
    assert ls.link_id == 0


def test_accept_unsigned_and_per_link_override(tmp_path: Path) -> None:
    links = ('links = ["udpin:127.0.0.1:14540", { connection = "tcp:127.0.0.1:5760", '
             'signing = "off", link_id = 9 }]')
    config = load_config(_signed_config(tmp_path, "accept_unsigned = true\nsign_outgoing = false",
                                        links))
    assert [link.signing_mode for link in config.links] == [SigningMode.ACCEPT_UNSIGNED,
                                                            SigningMode.OFF]
    assert config.links[1].link_id == 9
    signing = config.settings.link_signing
    assert signing["udpin:127.0.0.1:14540"].signs is False  # sign_outgoing = false
    assert signing["tcp:127.0.0.1:5760"].key is None
    assert signing["tcp:127.0.0.1:5760"].link_id == 9


def test_malformed_key_file_is_a_config_error(tmp_path: Path) -> None:
    (tmp_path / "fleet.key").write_text("not a key")
    err = _error(tmp_path, BASE + '\n[signing]\nkey_file = "fleet.key"\n')
    assert err.key == "signing.key_file" and "64 hex digits" in err.problem


def test_the_key_never_appears_in_the_config_views(tmp_path: Path) -> None:

    from gcs_alloc.cli.check_config import summary

    config = load_config(_signed_config(tmp_path, ""))
    texts = ["\n".join(summary(config)), repr(config)]
    for text in texts:
        assert SECRET.hex() not in text and SECRET.hex().upper() not in text
        assert str(list(SECRET)) not in text
    assert config.signing is not None and config.signing.key is not None
    assert config.signing.key.fingerprint in texts[0]


# --------------------------------------------------------------------------- task reload and diff


def test_tasks_file_reload_and_diff(tmp_path: Path) -> None:
    tasks = tmp_path / "tasks.toml"
    task = '[[tasks]]\nid = "{id}"\nname = "{name}"\nlat_deg = {lat}\nlon_deg = 8.5457\n' \
           'alt_rel_m = 10.0\n'
    tasks.write_text(task.format(id="A", name="a", lat=47.3978)
                     + task.format(id="B", name="b", lat=47.3979)
                     + task.format(id="C", name="c", lat=47.3980))
    text = BASE.split("[[tasks]]")[0].replace(
        'links = ["udpin:127.0.0.1:14540"]',
        'tasks_file = "tasks.toml"\nlinks = ["udpin:127.0.0.1:14540"]')
    config = load_config(_write(tmp_path, text))
    assert [t.id for t in config.tasks] == ["A", "B", "C"]
    assert config.tasks_path == tasks

    # Edit: A renamed, B moved, C removed, D added.
    tasks.write_text(task.format(id="A", name="renamed", lat=47.3978)
                     + task.format(id="B", name="b", lat=47.3990)
                     + task.format(id="D", name="d", lat=47.3981))
    read = reload_tasks(config)
    new, diff = read.tasks, read.diff
    assert not read.fences_changed
    assert [t.id for t in new] == ["A", "B", "D"]
    assert [t.id for t in diff.added] == ["D"]
    assert [t.id for t in diff.removed] == ["C"]
    assert {c.new.id: c.fields for c in diff.changed} == {"A": ("name",), "B": ("lat_deg",)}
    assert [c.moved for c in diff.changed] == [False, True]
    assert diff.needs_replan and not diff.empty
    assert diff.summary() == "+D -C ~A(name) ~B(lat_deg)"

    # A broken edit is an error naming the tasks file; the caller keeps its tasks.
    tasks.write_text(task.format(id="A", name="a", lat=147.0))
    with pytest.raises(ConfigError) as info:
        reload_tasks(config)
    assert info.value.file == str(tasks) and info.value.key == "tasks[0].lat_deg"
    tasks.write_text("[[tasks]]\nid = 'A'\n[fleet]\n")
    with pytest.raises(ConfigError, match="fleet: unknown key"):
        reload_tasks(config)


def test_load_tasks_reads_a_full_config_too(tmp_path: Path) -> None:
    path = _write(tmp_path, BASE)
    assert load_tasks(path) == load_config(path).tasks


def test_diff_of_identical_sets_is_empty() -> None:
    a = GeoTask(id="T", name="T", lat_deg=47.0, lon_deg=8.0, alt_rel_m=5.0)
    diff = diff_tasks([a], [a])
    assert diff.empty and not diff.needs_replan and diff.unchanged == ("T",)
    assert diff.summary() == "no change"
    renamed = GeoTask(id="T", name="other", lat_deg=47.0, lon_deg=8.0, alt_rel_m=5.0)
    assert not diff_tasks([a], [renamed]).needs_replan


def test_load_config_is_cheap_enough_to_call_on_sighup() -> None:
    import time

    start = time.perf_counter()
    for _ in range(20):
        load_config(CONFIG_DIR / "daemon-example.toml")
    assert (time.perf_counter() - start) / 20 < 0.25  # generous: it measures ~2 ms


# --------------------------------------------------------------------------- check-config


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    exe = [str(GCS_ALLOC)] if GCS_ALLOC.exists() else [sys.executable, "-m", "gcs_alloc.cli.main"]
    return subprocess.run([*exe, *args], capture_output=True, text=True, timeout=60, cwd=REPO)


def test_check_config_ok_prints_a_summary() -> None:
    done = _run("check-config", "config/daemon-demo.toml")
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[0].endswith("daemon-demo.toml: ok")
    assert "allowlist [1, 2, 3, 4]" in done.stdout and "T1, T2, T3, T4" in done.stdout
    assert done.stderr == ""


def test_check_config_error_is_one_line_and_exit_2(tmp_path: Path) -> None:
    path = _write(tmp_path, BASE.replace("lat_deg = 47.3978", "lat_deg = 95.0"))
    done = _run("check-config", str(path))
    assert done.returncode == 2
    assert done.stdout == ""
    assert done.stderr == (f"gcs-alloc check-config: {path}: tasks[0].lat_deg: "
                           "expected <= 90, got 95\n")


@pytest.mark.parametrize("text", ["[fleet\n", "links = 3\n",
                                  BASE + "\n[signing]\nkey_file = 'x'\n"])
def test_check_config_never_prints_a_traceback(tmp_path: Path, text: str) -> None:
    done = _run("check-config", str(_write(tmp_path, text)))
    assert done.returncode == 2
    assert "Traceback" not in done.stderr and len(done.stderr.splitlines()) == 1
    assert done.stderr.startswith("gcs-alloc check-config: ")


def test_check_config_missing_file() -> None:
    done = _run("check-config", "config/no-such-file.toml")
    assert done.returncode == 2
    assert done.stderr == "gcs-alloc check-config: config/no-such-file.toml: file: no such file\n"


def test_other_sub_commands_are_still_there() -> None:
    done = _run("--help")
    assert done.returncode == 0
    for command in ("solve", "paper", "check-config"):
        assert command in done.stdout


def test_the_release_action_is_read_for_the_fleet_and_per_vehicle(tmp_path: Path) -> None:
    text = BASE.replace("[frame]", '[release]\naction = "land"\nsilent_s = "none"\n'
                                   '[release.vehicle_action]\n2 = "rtl"\n[frame]', 1)
    release = load_config(_write(tmp_path, text)).settings.release
    assert release.action is ReleaseAction.LAND and release.silent_s is None
    assert release.action_for(1) is ReleaseAction.LAND
    assert release.action_for(2) is ReleaseAction.RTL


def test_a_vehicles_energy_prior_is_its_own_on_top_of_the_fleets(tmp_path: Path) -> None:
    """``[energy.vehicle.N]``: the keys it gives are its own, the rest the fleet's
    ``[energy.prior]``; check-config says what differs."""
    text = BASE.replace("[frame]", "[energy.prior]\nper_s_pct = 0.2\n"
                                   "[energy.vehicle.2]\nreserve_pct = 30.0\nper_m_pct = 0.01\n"
                                   "[frame]", 1)
    path = _write(tmp_path, text)
    energy = load_config(path).settings.energy
    assert energy.prior_of(1) == energy.prior and energy.prior.per_s_pct == 0.2
    own = energy.prior_of(2)
    assert (own.reserve_pct, own.per_m_pct, own.per_s_pct) == (30.0, 0.01, 0.2)
    done = _run("check-config", str(path))
    assert done.returncode == 0, done.stderr
    assert "vehicle 2: 0.01 %/m, 30 % reserve" in done.stdout

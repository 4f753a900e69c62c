"""Emulated MAVLink vehicles for tests and demos. Imports nothing from gcs_alloc.

A fleet of mock multicopters that speak MAVLink 2 over UDP like ArduPilot or PX4: HEARTBEAT,
position telemetry whose noise is drawn from the covariance they report, the vehicle side of the
mission and parameter protocols, commands, flight in AUTO, and seeded fault injection per vehicle
and direction.

The pieces, from the wire inwards:

* :mod:`sitl_mock.fleet` -- :class:`Fleet`, the only I/O (sockets, a thread, the clock);
* :mod:`sitl_mock.vehicle` -- :class:`VehicleCore`, one vehicle, sans-I/O;
* :mod:`sitl_mock.mission` -- the vehicle side of the mission protocol, sans-I/O;
* :mod:`sitl_mock.params`, :mod:`sitl_mock.sys_status` -- a few real parameters over the
  parameter protocol, and the SYS_STATUS sensor bits, per flavour as the firmware has them;
* :mod:`sitl_mock.flight`, :mod:`sitl_mock.estimator`, :mod:`sitl_mock.faults` -- truth,
  honest noise, link impairments;
* :mod:`sitl_mock.uncertainty` -- what the estimator reports over time (boot, GPS outages,
  resets), fitted to the firmware's SITL;
* :mod:`sitl_mock.config` -- frozen configuration and scenario TOML loading;
* :mod:`sitl_mock.cli` -- ``sitl-mock``.
"""

from .config import (
    DEFAULT_HOME,
    GpsOutage,
    LinkFaults,
    MockFleetConfig,
    SilenceWindow,
    VehicleConfig,
    VehicleFaults,
    default_fleet,
    load_scenario,
    parse_scenario,
)
from .constants import Flavour, FlightMode
from .errors import ConfigError, FleetError, SitlMockError
from .fleet import Fleet, VehicleHandle
from .geo import GeoPosition, LocalFrame
from .mavlink_vocab import MavMissionResult
from .mission import MissionItem, MissionServer
from .uncertainty import EstimatorProfile
from .vehicle import Truth, VehicleCore

__all__ = [
    "DEFAULT_HOME",
    "ConfigError",
    "EstimatorProfile",
    "Flavour",
    "Fleet",
    "FleetError",
    "FlightMode",
    "GeoPosition",
    "GpsOutage",
    "LinkFaults",
    "LocalFrame",
    "MavMissionResult",
    "MissionItem",
    "MissionServer",
    "MockFleetConfig",
    "SilenceWindow",
    "SitlMockError",
    "Truth",
    "VehicleConfig",
    "VehicleCore",
    "VehicleFaults",
    "VehicleHandle",
    "default_fleet",
    "load_scenario",
    "parse_scenario",
]

"""The covariance feed of a recorded firmware transcript, made the way the registry would make it.

Shared by ``tests/unit/test_forecast.py`` and ``benchmarks/forecast.py``. Every vehicle message of
a transcript (``tests/data/transcripts/*.json``, real SITL) is packed as a MAVLink 2 frame, parsed
back (so float32 rounding is the wire's) and decoded by ``gcs_alloc.telemetry.codec``. The latest
sample of each covariance source is kept as the registry keeps it, and after every covariance
message (GLOBAL_POSITION_INT_COV, ODOMETRY, GPS_RAW_INT, ESTIMATOR_STATUS) ``select_covariance``
at that arrival time says which source the vehicle's covariance comes from: that covariance is
fed (once per new sample), and every GPS_RAW_INT is also fed as the receiver's own figure.

``sigma_samples`` gives the truth a forecast is scored against: the 1-sigma per-axis horizontal
and vertical sigma of *every* message that states one, per kind (ODOMETRY's variances,
ESTIMATOR_STATUS's accuracies with the horizontal radial figure divided by sqrt 2 as
``select_covariance`` does, GPS_RAW_INT's h_acc/v_acc).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_alloc.telemetry.codec import (
    EstimatorStatus,
    GlobalPositionCov,
    GpsRaw,
    Odometry,
    TelemetryRejected,
    decode,
)
from gcs_alloc.telemetry.state import (
    CovarianceSource,
    RegistryConfig,
    Sample,
    SourceSamples,
    select_covariance,
)

TRANSCRIPTS = Path(__file__).resolve().parents[1] / "data" / "transcripts"
SOURCE_KINDS = ("GLOBAL_POSITION_INT_COV", "ODOMETRY", "GPS_RAW_INT", "ESTIMATOR_STATUS")


@dataclass(frozen=True, slots=True)
class CovarianceFeed:
    """What the registry would pass for the covariance: the selected source's sample."""

    time_s: float
    cov_enu_m2: NDArray[np.float64]
    source: CovarianceSource


@dataclass(frozen=True, slots=True)
class ReceiverFeed:
    """What the registry would pass for each GPS_RAW_INT (``None`` accuracies: not given)."""

    time_s: float
    fix_type: int
    h_acc_m: float | None
    v_acc_m: float | None


@dataclass(frozen=True, slots=True)
class SigmaSample:
    """One message's own statement of the 1-sigma per-axis uncertainty, metres."""

    time_s: float
    kind: str
    sigma_h_m: float
    sigma_v_m: float | None


def load(name: str) -> dict[str, Any]:
    """The transcript ``name`` (``"px4-boot"``) as parsed JSON."""
    doc: dict[str, Any] = json.loads((TRANSCRIPTS / f"{name}.json").read_text())
    return doc


def _num(v: Any) -> Any:
    if v == "NaN":
        return math.nan
    if isinstance(v, list):
        return [_num(x) for x in v]
    return v


def _wire(kind: str, fields: dict[str, Any]) -> Any:
    """The message as the daemon would get it: built, packed, parsed back."""
    cls = getattr(mavlink2, f"MAVLink_{kind.lower()}_message")
    msg = cls(**{k: _num(v) for k, v in fields.items() if k in cls.fieldnames})
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = mavlink2.MAVLink(None)
    [parsed] = rx.parse_buffer(msg.pack(tx))
    return parsed


def decoded_messages(name: str) -> list[tuple[float, Any]]:
    """(arrival time s, codec value) of every covariance-source message the vehicle sent."""
    out: list[tuple[float, Any]] = []
    for m in load(name)["messages"]:
        if m["from"] != "vehicle" or m["type"] not in SOURCE_KINDS:
            continue
        try:
            value = decode(_wire(m["type"], m["fields"]))
        except TelemetryRejected:
            continue  # the registry would refuse it too
        if value is not None:
            out.append((float(m["t_s"]), value))
    return out


def feed(name: str, config: RegistryConfig | None = None
         ) -> list[CovarianceFeed | ReceiverFeed]:
    """The transcript's feed for a forecaster, in arrival order."""
    cfg = config or RegistryConfig()
    latest: dict[str, Sample[Any]] = {}
    slots = {GlobalPositionCov: "global_position_cov", Odometry: "odometry",
             GpsRaw: "gps_raw", EstimatorStatus: "estimator_status"}
    out: list[CovarianceFeed | ReceiverFeed] = []
    last: tuple[CovarianceSource, float] | None = None
    for t, value in decoded_messages(name):
        latest[slots[type(value)]] = Sample(value=value, time_s=t)
        if isinstance(value, GpsRaw):
            out.append(ReceiverFeed(time_s=t, fix_type=int(value.fix_type),
                                    h_acc_m=value.h_acc_m, v_acc_m=value.v_acc_m))
        cov, source, source_time_s = select_covariance(
            SourceSamples(**latest), ref_time_s=t, config=cfg)
        if last != (source, source_time_s):
            out.append(CovarianceFeed(time_s=source_time_s, cov_enu_m2=cov, source=source))
            last = (source, source_time_s)
    return out


def sigma_samples(name: str) -> list[SigmaSample]:
    """Every statement of sigma in the transcript (see the module docstring), in arrival order."""
    out: list[SigmaSample] = []
    for t, v in decoded_messages(name):
        if isinstance(v, Odometry) and v.pos_cov_m2 is not None:
            c = np.asarray(v.pos_cov_m2)
            out.append(SigmaSample(t, "ODOMETRY", math.sqrt((c[0, 0] + c[1, 1]) / 2.0),
                                   math.sqrt(c[2, 2])))
        elif isinstance(v, EstimatorStatus) and v.pos_horiz_accuracy_m is not None:
            out.append(SigmaSample(t, "ESTIMATOR_STATUS", v.pos_horiz_accuracy_m / math.sqrt(2.0),
                                   v.pos_vert_accuracy_m))
        elif isinstance(v, GpsRaw) and v.h_acc_m is not None:
            out.append(SigmaSample(t, "GPS_RAW_INT", v.h_acc_m, v.v_acc_m))
        elif isinstance(v, GlobalPositionCov) and v.pos_cov_neu_m2 is not None:
            c = np.asarray(v.pos_cov_neu_m2)
            out.append(SigmaSample(t, "GLOBAL_POSITION_INT_COV",
                                   math.sqrt((c[0, 0] + c[1, 1]) / 2.0), math.sqrt(c[2, 2])))
    return out

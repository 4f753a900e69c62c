"""Former home of the telemetry enums, now generated in :mod:`gcs_alloc.mavlink_vocab`.

Kept only as a re-export while ``gcs_alloc.daemon.runner`` imports ``MavAutopilot`` from here;
new code imports from :mod:`gcs_alloc.mavlink_vocab`. ``GpsFixType._2D_FIX``/``_3D_FIX`` are
now ``TYPE_2D_FIX``/``TYPE_3D_FIX`` (the vocabulary's rule for names that start with a digit).
"""

from gcs_alloc.mavlink_vocab import (
    EstimatorStatusFlags,
    GpsFixType,
    MavAutopilot,
    MavEstimatorType,
    MavFrame,
    MavModeFlag,
    MavState,
    MavType,
)

__all__ = [
    "EstimatorStatusFlags",
    "GpsFixType",
    "MavAutopilot",
    "MavEstimatorType",
    "MavFrame",
    "MavModeFlag",
    "MavState",
    "MavType",
]

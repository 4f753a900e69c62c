"""Missions: item values (``items``), task -> items (``planner``), and the sans-I/O
mission-protocol client (``client``), with the MAVLink enums they use (from
``gcs_alloc.mavlink_vocab``). Nothing here does I/O or reads a clock; ``gcs_alloc.links`` runs the
client over a real link.
"""

from gcs_alloc.mavlink_vocab import (
    MavAutopilot,
    MavCmd,
    MavFrame,
    MavMissionResult,
    MavMissionType,
)
from gcs_alloc.mission.client import (
    ClearSucceeded,
    DownloadSucceeded,
    Event,
    FailureReason,
    Fault,
    MissionClient,
    MissionProtocolConfig,
    Operation,
    RoundTripEstimate,
    TransferFailed,
    UploadSucceeded,
)
from gcs_alloc.mission.items import (
    HomePolicy,
    ItemDifference,
    MeaningTolerance,
    MissionItem,
    compare_missions,
    item_from_message,
    item_to_message,
)
from gcs_alloc.mission.planner import (
    EndAction,
    GeoPoint,
    MissionTemplate,
    PlannedMission,
    plan_task_mission,
)

__all__ = [
    "ClearSucceeded",
    "DownloadSucceeded",
    "EndAction",
    "Event",
    "FailureReason",
    "Fault",
    "GeoPoint",
    "HomePolicy",
    "ItemDifference",
    "MavAutopilot",
    "MavCmd",
    "MavFrame",
    "MavMissionResult",
    "MavMissionType",
    "MeaningTolerance",
    "MissionClient",
    "MissionItem",
    "MissionProtocolConfig",
    "MissionTemplate",
    "Operation",
    "PlannedMission",
    "RoundTripEstimate",
    "TransferFailed",
    "UploadSucceeded",
    "compare_missions",
    "item_from_message",
    "item_to_message",
    "plan_task_mission",
]

"""What the supervisor asks its shell to do: frozen values, carried out in the order given.

The supervisor never touches a socket, a file or a clock; each of its entry points leaves
actions in its outbox (``FleetSupervisor.take_actions``). A *job* is work that takes a while on
a vehicle's link — a mission upload, download or clear, or a command exchange: the shell runs it
and reports back with ``job_done(job, result, now_s)`` (and, for an exchange, ``job_progress``
after each step so its events are read as they happen). A job the supervisor cancels is never
reported; a report for a job it no longer knows is ignored.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from gcs_alloc.geo import LocalFrame
from gcs_alloc.mcaplog.foxglove import PlanTask, PlanVehicle
from gcs_alloc.mcaplog.topics import Topic
from gcs_alloc.mission.client import RoundTripEstimate
from gcs_alloc.mission.items import HomePolicy, MissionItem
from gcs_alloc.mission.stored import StorageModel

__all__ = [
    "Action",
    "CancelJob",
    "Clear",
    "Download",
    "Exchange",
    "JobError",
    "LogLocation",
    "LogPlan",
    "Machine",
    "Record",
    "Send",
    "Stop",
    "Tell",
    "Upload",
]


class Machine(Protocol):
    """A sans-I/O exchange with one vehicle (``MissionStarter``, ``CommandExchange``), as the
    shell's ``pump`` drives it."""

    @property
    def done(self) -> bool: ...
    def messages_to_send(self) -> list[Any]: ...
    def next_deadline(self) -> float | None: ...
    def receive_message(self, msg: Any, now_s: float) -> Any: ...
    def handle_timer(self, now_s: float) -> None: ...


@dataclass(frozen=True, slots=True)
class Send:
    """Send ``message`` on the link of ``sysid`` (None: on every link)."""

    message: Any
    sysid: int | None = None


@dataclass(frozen=True, slots=True)
class Tell:
    """Tell the operator's GCS (STATUSTEXT on every link, chunked when long)."""

    text: str
    severity: int


@dataclass(frozen=True, slots=True)
class Record:
    """Write ``message`` to the log on ``topic`` (registered first if new); ``flush``: to disk
    now, not at the next periodic flush (a decision, an upload result)."""

    topic: Topic
    message: Mapping[str, Any]
    flush: bool = False


@dataclass(frozen=True, slots=True, kw_only=True)
class LogLocation:
    """Log a vehicle's position (``foxglove.LocationFix`` on its own topic, stamped by the
    shell with the wall time; ``cov_source`` decides its covariance type) and, with
    ``position_enu_m``, its transform in the local ENU frame and the line to its task
    (``task_enu_m``; None: it has none) in the 3D scene."""

    sysid: int
    compid: int
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    cov_enu_m2: Any
    cov_source: str = "default"
    position_enu_m: tuple[float, float, float] | None = None
    task_enu_m: tuple[float, float, float] | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class LogPlan:
    """Draw decision ``decision_id`` for Foxglove: the plan on the map (``foxglove.GeoJSON``, in
    ``frame``'s lat/lon) and in 3D (``foxglove.SceneUpdate``, stamped by the shell with the wall
    time). Pictures, not records: the shell may make them once the decision's jobs are on their
    way."""

    decision_id: int
    frame: LocalFrame
    vehicles: tuple[PlanVehicle, ...]
    tasks: tuple[PlanTask, ...]


@dataclass(frozen=True, slots=True)
class JobError:
    """A job's result when it ended without one (the link closed, a local error)."""

    detail: str


@dataclass(frozen=True, slots=True)
class Upload:
    """Job: upload ``items`` to ``sysid`` and, with ``verify``, read them back and compare by
    meaning (``home``, ``storage``: how the vehicle keeps them). Result: a ``VerifiedUpload``
    with ``verify``, else the client's ``UploadSucceeded`` / ``TransferFailed``."""

    job: int
    sysid: int
    items: tuple[MissionItem, ...]
    verify: bool
    home: HomePolicy
    storage: StorageModel
    round_trip: RoundTripEstimate = field(compare=False)


@dataclass(frozen=True, slots=True)
class Clear:
    """Job: clear ``sysid``'s mission. Result: ``ClearSucceeded`` / ``TransferFailed``."""

    job: int
    sysid: int
    round_trip: RoundTripEstimate = field(compare=False)


@dataclass(frozen=True, slots=True)
class Download:
    """Job: read ``sysid``'s mission. Result: ``DownloadSucceeded`` / ``TransferFailed``."""

    job: int
    sysid: int
    round_trip: RoundTripEstimate = field(compare=False)


@dataclass(frozen=True, slots=True)
class Exchange:
    """Job: drive ``machine`` (made and read by the supervisor) with ``sysid``'s messages and
    its timers until it is done. Result: None."""

    job: int
    sysid: int
    machine: Machine = field(compare=False)
    what: str = ""


@dataclass(frozen=True, slots=True)
class CancelJob:
    """Stop ``job`` (it is not reported)."""

    job: int


@dataclass(frozen=True, slots=True)
class Stop:
    """The daemon's work is done (``exit_when_done``)."""

    reason: str


Action = (Send | Tell | Record | LogLocation | LogPlan | Upload | Clear | Download | Exchange
          | CancelJob | Stop)

JobAction = Upload | Clear | Download | Exchange
JOB_ACTIONS: Sequence[type] = (Upload, Clear, Download, Exchange)

"""The thin shell that runs a sans-I/O :class:`MissionClient` over a real link and clock.

What this is for: ``await upload_mission(link, target_system, items)`` and its download/clear
siblings, each returning the client's terminal event, and :func:`upload_and_verify`, which reads
the mission back and compares it by meaning (the check the daemon runs after every upload). Several run concurrently on one link (one
per vehicle): each has its own subscriber queue and client, so one dead vehicle delays no other.

What it must not do: protocol decisions. Everything about retries and results is the client's.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Collection, Sequence
from typing import Any, Protocol, cast

from gcs_alloc.errors import LocalProtocolError
from gcs_alloc.links.mavlink_link import MavlinkLink
from gcs_alloc.mavlink_vocab import MavMissionType
from gcs_alloc.mission.client import (
    MISSION_MESSAGES,
    ClearSucceeded,
    DownloadSucceeded,
    Event,
    MissionClient,
    MissionProtocolConfig,
    RoundTripEstimate,
    TransferFailed,
    UploadSucceeded,
)
from gcs_alloc.mission.command import CommandConfig, CommandEvent, CommandExchange
from gcs_alloc.mission.items import HomePolicy, MeaningTolerance, MissionItem
from gcs_alloc.mission.stored import StorageModel, VerifiedUpload, verify_readback

__all__ = [
    "VerifiedUpload",
    "clear_mission",
    "download_mission",
    "pump",
    "run_client",
    "run_command",
    "upload_and_verify",
    "upload_mission",
]


async def run_client(
    link: MavlinkLink,
    client: MissionClient,
    start: Callable[[float], None],
    *,
    clock: Callable[[], float] = time.monotonic,
) -> Event:
    """Subscribe to ``link``, call ``start(now_s)``, and pump ``client`` until its event.

    ``clock`` must be the link's clock (arrival times and deadlines share one time scale).
    """
    until = _UntilEvent(client)
    start(clock())
    await pump(link, until, client.target_system, clock=clock, kinds=MISSION_MESSAGES)
    assert until.event is not None
    return until.event


class _UntilEvent:
    """A :class:`MissionClient` as :func:`pump` drives it: done at its first event, fed only
    while its transfer runs."""

    def __init__(self, client: MissionClient) -> None:
        self.client = client
        self.event: Event | None = None

    @property
    def done(self) -> bool:
        if self.event is None:
            self.event = self.client.next_event()
        return self.event is not None

    def messages_to_send(self) -> list[Any]:
        return self.client.messages_to_send()

    def next_deadline(self) -> float | None:
        return self.client.next_deadline()

    def receive_message(self, msg: Any, now_s: float) -> None:
        if self.client.busy:
            self.client.receive_message(msg, now_s)

    def handle_timer(self, now_s: float) -> None:
        self.client.handle_timer(now_s)


def _client(
    link: MavlinkLink,
    target_system: int,
    target_component: int,
    mission_type: int,
    config: MissionProtocolConfig | None,
    round_trip: RoundTripEstimate | None,
) -> MissionClient:
    return MissionClient(
        own_system=link.source_system,
        own_component=link.source_component,
        target_system=target_system,
        target_component=target_component,
        mission_type=mission_type,
        config=config,
        round_trip=round_trip,
    )


async def upload_mission(
    link: MavlinkLink,
    target_system: int,
    items: Sequence[MissionItem],
    *,
    target_component: int = 1,
    mission_type: int = MavMissionType.MISSION,
    config: MissionProtocolConfig | None = None,
    clock: Callable[[], float] = time.monotonic,
    round_trip: RoundTripEstimate | None = None,
) -> UploadSucceeded | TransferFailed:
    """Upload ``items`` to ``target_system`` over ``link``; the result event (never raises on
    a vehicle's refusal: see ``TransferFailed.to_exception()`` to turn it into an error).

    Pass the vehicle's ``round_trip`` (one object per vehicle, kept by the caller) to every
    transfer of that vehicle, so that each starts with the waits the last one measured."""
    client = _client(link, target_system, target_component, mission_type, config, round_trip)
    event = await run_client(
        link, client, lambda now_s: client.start_upload(items, now_s), clock=clock
    )
    return cast(UploadSucceeded | TransferFailed, event)


async def download_mission(
    link: MavlinkLink,
    target_system: int,
    *,
    target_component: int = 1,
    mission_type: int = MavMissionType.MISSION,
    config: MissionProtocolConfig | None = None,
    clock: Callable[[], float] = time.monotonic,
    round_trip: RoundTripEstimate | None = None,
) -> DownloadSucceeded | TransferFailed:
    """Download the mission of ``target_system`` over ``link``."""
    client = _client(link, target_system, target_component, mission_type, config, round_trip)
    event = await run_client(link, client, client.start_download, clock=clock)
    return cast(DownloadSucceeded | TransferFailed, event)


async def clear_mission(
    link: MavlinkLink,
    target_system: int,
    *,
    target_component: int = 1,
    mission_type: int = MavMissionType.MISSION,
    config: MissionProtocolConfig | None = None,
    clock: Callable[[], float] = time.monotonic,
    round_trip: RoundTripEstimate | None = None,
) -> ClearSucceeded | TransferFailed:
    """Clear the mission of ``target_system`` over ``link`` (MISSION_CLEAR_ALL)."""
    client = _client(link, target_system, target_component, mission_type, config, round_trip)
    event = await run_client(link, client, client.start_clear, clock=clock)
    return cast(ClearSucceeded | TransferFailed, event)


_DEFAULT_TOLERANCE = MeaningTolerance()


async def upload_and_verify(
    link: MavlinkLink,
    target_system: int,
    items: Sequence[MissionItem],
    *,
    home: HomePolicy = HomePolicy.COMPARE,
    storage: StorageModel = StorageModel.EXACT,
    tolerance: MeaningTolerance = _DEFAULT_TOLERANCE,
    target_component: int = 1,
    config: MissionProtocolConfig | None = None,
    clock: Callable[[], float] = time.monotonic,
    round_trip: RoundTripEstimate | None = None,
) -> VerifiedUpload:
    """Upload ``items``, then download and compare by meaning.

    Also reads back after an upload that timed out with every item sent
    (``TransferFailed.maybe_accepted``): a lost final ACK is common on lossy links, and the
    vehicle then usually holds the mission. Use ``home=HomePolicy.VEHICLE_REPORTS`` for
    ArduPilot, which reports its own home at seq 0, and ``storage`` for an autopilot that stores
    less than it is sent (:mod:`gcs_alloc.mission.stored`).
    """
    uploaded = await upload_mission(
        link, target_system, items, target_component=target_component, config=config, clock=clock,
        round_trip=round_trip,
    )
    if isinstance(uploaded, TransferFailed) and not uploaded.maybe_accepted:
        return VerifiedUpload(upload=uploaded, download=None, differences=(), verified=False)
    downloaded = await download_mission(
        link, target_system, target_component=target_component, config=config, clock=clock,
        round_trip=round_trip,
    )
    if isinstance(downloaded, TransferFailed):
        return VerifiedUpload(upload=uploaded, download=downloaded, differences=(), verified=False)
    differences = tuple(verify_readback(items, downloaded.items, model=storage, home=home,
                                        tolerance=tolerance))
    return VerifiedUpload(
        upload=uploaded, download=downloaded, differences=differences, verified=not differences
    )


class _Machine(Protocol):
    """What :func:`pump` drives: a sans-I/O exchange with one vehicle."""

    @property
    def done(self) -> bool: ...
    def messages_to_send(self) -> list[Any]: ...
    def next_deadline(self) -> float | None: ...
    def receive_message(self, msg: Any, now_s: float) -> Any: ...
    def handle_timer(self, now_s: float) -> None: ...


async def pump(
    link: MavlinkLink,
    machine: _Machine,
    target_system: int,
    *,
    clock: Callable[[], float] = time.monotonic,
    on_progress: Callable[[], None] | None = None,
    kinds: Collection[str] | None = None,
) -> None:
    """Feed ``machine`` every message from ``target_system`` (only those of ``kinds``, where
    the machine reads no other) and its timers until it is done; send what it hands back.
    ``on_progress`` runs after each step (to read its events)."""
    queue = link.subscribe(target_system, kinds)
    try:
        while True:
            for msg in machine.messages_to_send():
                link.send(msg)
            if on_progress is not None:
                on_progress()
            if machine.done:
                return
            deadline = machine.next_deadline()
            if deadline is None:
                raise LocalProtocolError(f"{type(machine).__name__} is idle but not done")
            try:
                async with asyncio.timeout(max(0.0, deadline - clock())):
                    received = await queue.get()
            except TimeoutError:
                machine.handle_timer(clock())
                continue
            machine.receive_message(received.msg, received.arrival_s)
            while not queue.empty():
                received = queue.get_nowait()
                machine.receive_message(received.msg, received.arrival_s)
            machine.handle_timer(clock())
    finally:
        link.unsubscribe(queue)


async def run_command(
    link: MavlinkLink,
    target_system: int,
    command: int,
    params: Sequence[float] = (),
    *,
    target_component: int = 1,
    config: CommandConfig | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> CommandEvent:
    """Send one COMMAND_LONG and return its verdict (:mod:`gcs_alloc.mission.command`)."""
    exchange = CommandExchange(
        own_system=link.source_system, own_component=link.source_component,
        target_system=target_system, target_component=target_component, command=command,
        params=params, now_s=clock(), config=config)
    await pump(link, exchange, target_system, clock=clock, kinds=("COMMAND_ACK",))
    event = exchange.next_event()
    assert event is not None
    return event

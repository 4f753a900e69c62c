"""Mission uploads under loss, in virtual time: adaptive waits for a reply vs the spec's 1.5 s.

Our sans-I/O :class:`~gcs_alloc.mission.client.MissionClient` is paired with sitl_mock's sans-I/O
vehicle side (:class:`sitl_mock.mission.MissionServer`, flavour ``px4`` or ``ardupilot``) through
the real codec: every message is packed as a pymavlink ``ardupilotmega`` MAVLink 2 frame, is one
datagram, and is parsed back on the other side. No sockets, no clock, no sleeping: an event queue
holds the datagrams in flight, each delivered ``--latency-ms`` (plus, with ``--jitter-ms``, a
uniform extra delay, so datagrams may be reordered) after it was sent, and each one is lost
i.i.d. with the row's ``--loss`` probability, separately in each direction. Virtual time jumps
from one delivery or deadline (the client's ``next_deadline()``, the vehicle's, which re-requests
a lost item every 0.25 s) to the next.

One seed is one simulated vehicle holding an older mission of the same length. With warm-up
``yes`` it is read once on a clean link first (the daemon's startup read), which gives its
``RoundTripEstimate`` a sample; with ``no`` the upload starts with an empty estimate (so its
first wait is the 1.5 s cap). The one estimate is kept for both transfers. Then one upload of
``--items`` NAV_WAYPOINTs is timed on the lossy link. The loss and jitter of seed ``s`` come from
streams seeded by ``s`` alone (one per direction), so every row sees the same datagram fates.

Columns: *succeeded* (UploadSucceeded); *timed out, vehicle holds it* (TransferFailed with
``maybe_accepted`` and the vehicle's stored mission equal in meaning to the one sent, after the
datagrams still in flight have landed); *failed* (everything else); the median / p95 / max
``duration_s`` of the succeeded uploads (a timed-out one takes at least
``(max_retries + 1) * timeout_s`` = 9 s by construction, the same for both waits); the mean
``retries`` of all uploads. *Succeeded on a re-ACK* counts the succeeded uploads whose first
final ACK was lost and which the vehicle acknowledged again when the client re-sent the last
item (both sitl_mock flavours do that, like PX4; a vehicle that ignores a repeated last item,
as MAVSDK's does, would leave these timed out with the mission held; real ArduPilot NACKs it).

    python benchmarks/mission_loss.py                     # 500 seeds per row, 8 items, 20 ms
    python benchmarks/mission_loss.py --seeds 50 --loss 0,0.3 --jitter-ms 10 --warmup yes

Prints one markdown table; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import heapq
import math
import random
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from uploads import mission as uploads_mission

from gcs_alloc.mission.client import (
    DownloadSucceeded,
    Event,
    MissionClient,
    MissionProtocolConfig,
    RoundTripEstimate,
    TransferFailed,
    UploadSucceeded,
)
from gcs_alloc.mission.items import (
    HomePolicy,
    MissionItem,
    item_from_message,
)
from gcs_alloc.mission.stored import StorageModel, verify_readback
from sitl_mock import Flavour, MissionServer
from sitl_mock import MissionItem as VehicleItem

GCS_SYSTEM, GCS_COMPONENT = 250, 190
VEHICLE_SYSTEM, VEHICLE_COMPONENT = 1, 1
HOME_LAT_DEG, HOME_LON_DEG = 47.397742, 8.545594

WAITS = {"adaptive": MissionProtocolConfig(), "spec": MissionProtocolConfig(min_timeout_s=1.5)}
FLAVOURS = {"px4": Flavour.PX4, "ardupilot": Flavour.ARDUPILOT}
WARMUPS = {"yes": True, "no": False}

#: Steps of one transfer before the harness gives up (a livelock would be a bug in a peer).
_MAX_STEPS = 200_000


#: Directions: GCS -> vehicle, vehicle -> GCS.
UP, DOWN = "up", "down"


@dataclasses.dataclass(frozen=True, slots=True, kw_only=True)
class Outcome:
    """One timed upload."""

    kind: str  # "ok", "held" (timed out, vehicle holds it) or "failed"
    duration_s: float
    retries: int
    first_ack_lost: bool = False  # the vehicle's first final ACK was lost
    vehicle_holds: bool = False  # its stored mission means the one sent, once all is quiet
    detail: str = ""


@dataclasses.dataclass(frozen=True, slots=True, kw_only=True)
class Row:
    flavour: str
    loss: float
    waits: str
    warmup: str
    outcomes: tuple[Outcome, ...]


class VirtualLink:
    """Two simulated directions between one GCS and one vehicle, in virtual time.

    Each datagram is lost with probability ``loss`` and otherwise delivered ``latency_s`` plus
    ``U(0, jitter_s)`` after it was sent. Each direction draws from its own stream, two numbers
    per datagram whether or not they are used, so the k-th datagram of a direction has the same
    fate in every configuration run with the same seed.
    """

    def __init__(self, *, latency_s: float, jitter_s: float, duplicate: float = 0.0) -> None:
        self.latency_s = latency_s
        self.jitter_s = jitter_s
        self.duplicate = duplicate
        self.loss = {UP: 0.0, DOWN: 0.0}
        self._rng = {UP: random.Random(0), DOWN: random.Random(1)}
        # Copies from streams of their own, so that a row without them has the datagrams' fates
        # of the rows before this option existed.
        self._dup_rng = {UP: random.Random(2), DOWN: random.Random(3)}
        self._queue: list[tuple[float, int, str, bytes]] = []
        self._order = 0
        self.sent = {UP: 0, DOWN: 0}
        self.lost = {UP: 0, DOWN: 0}

    def reseed(self, *, seed: int, stream: int, loss: float) -> None:
        """Fresh loss/jitter streams (``stream`` tells phases of one seed apart)."""
        self.loss = {UP: loss, DOWN: loss}
        self._rng = {UP: random.Random(seed * 8 + stream * 2),
                     DOWN: random.Random(seed * 8 + stream * 2 + 1)}
        self._dup_rng = {UP: random.Random(10**9 + seed * 8 + stream * 2),
                         DOWN: random.Random(10**9 + seed * 8 + stream * 2 + 1)}

    def send(self, direction: str, data: bytes, now_s: float) -> bool:
        """Put ``data`` on the wire; returns False if it is lost."""
        rng = self._rng[direction]
        lost = rng.random() < self.loss[direction]
        extra_s = rng.random() * self.jitter_s
        self.sent[direction] += 1
        if lost:
            self.lost[direction] += 1
            return False
        self._order += 1
        arrival_s = now_s + self.latency_s + extra_s
        heapq.heappush(self._queue, (arrival_s, self._order, direction, data))
        dup = self._dup_rng[direction]
        copied, copy_extra_s = dup.random() < self.duplicate, dup.random() * self.jitter_s
        if copied:  # a copy, with a delay of its own (so it may come first, or much later)
            self._order += 1
            heapq.heappush(self._queue, (now_s + self.latency_s + copy_extra_s, self._order,
                                         direction, data))
        return True

    def next_time(self) -> float | None:
        return self._queue[0][0] if self._queue else None

    def pop(self) -> tuple[float, str, bytes]:
        t_s, _, direction, data = heapq.heappop(self._queue)
        return t_s, direction, data


class Pair:
    """A :class:`MissionClient` and a :class:`MissionServer` joined by a :class:`VirtualLink`."""

    def __init__(self, server: MissionServer, link: VirtualLink) -> None:
        self.server = server
        self.link = link
        self.now_s = 0.0
        #: Whether the vehicle's first MAV_MISSION_ACCEPTED ACK in the last :meth:`run` was lost
        #: (None: it sent none).
        self.first_accept_lost: bool | None = None
        self._enc = {
            UP: mavlink2.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT),
            DOWN: mavlink2.MAVLink(None, srcSystem=VEHICLE_SYSTEM, srcComponent=VEHICLE_COMPONENT),
        }
        self._dec = {UP: mavlink2.MAVLink(None), DOWN: mavlink2.MAVLink(None)}

    def _pump(self, client: MissionClient) -> None:
        for msg in client.messages_to_send():
            self.link.send(UP, msg.pack(self._enc[UP]), self.now_s)
        for msg in self.server.messages_to_send():
            carried = self.link.send(DOWN, msg.pack(self._enc[DOWN]), self.now_s)
            if msg.get_type() == "MISSION_ACK" and msg.type == 0 and self.first_accept_lost is None:
                self.first_accept_lost = not carried
        while self.server.next_event() is not None:
            pass

    def run(self, client: MissionClient) -> Event:
        """Run until the client's transfer has ended and the link and vehicle are quiet."""
        result: Event | None = None
        self.first_accept_lost = None
        for _ in range(_MAX_STEPS):
            self._pump(client)
            event = client.next_event()
            if event is not None:
                result = event
            times = [t for t in (self.link.next_time(), client.next_deadline(),
                                 self.server.next_deadline()) if t is not None]
            if not times:
                if result is None:
                    raise RuntimeError("the link went quiet before the transfer ended")
                return result
            self.now_s = max(self.now_s, min(times))
            t_link = self.link.next_time()
            if t_link is not None and t_link <= self.now_s:
                _, direction, data = self.link.pop()  # a delivery before a timer due at once
                for msg in self._dec[direction].parse_buffer(data) or ():
                    if direction == UP:
                        self.server.receive_message(msg, self.now_s)
                    else:
                        client.receive_message(msg, self.now_s)
            else:
                client.handle_timer(self.now_s)
                self.server.handle_timer(self.now_s)
        raise RuntimeError(f"no end after {_MAX_STEPS} steps (t={self.now_s:.3f} s)")

    def stored_mission(self) -> list[MissionItem]:
        """What the vehicle stores, decoded as we would read it (frames as stored)."""
        enc = mavlink2.MAVLink(None, srcSystem=VEHICLE_SYSTEM, srcComponent=VEHICLE_COMPONENT)
        dec = mavlink2.MAVLink(None)
        out = []
        for seq in range(self.server.stored_count):
            data = self.server.stored_item(seq).to_item_int(GCS_SYSTEM, GCS_COMPONENT).pack(enc)
            out.append(item_from_message(dec.parse_buffer(data)[0]))
        return out


@functools.cache
def mission(n: int, alt_m: float) -> tuple[MissionItem, ...]:
    """``uploads.py``'s ``n`` waypoints around home, ``alt_m`` above it (cached: immutable)."""
    return tuple(uploads_mission(n, HOME_LAT_DEG, HOME_LON_DEG, alt_m))


def _vehicle_item(item: MissionItem) -> VehicleItem:
    return VehicleItem(seq=item.seq, frame=int(item.frame), command=int(item.command),
                       current=int(item.current), autocontinue=int(item.autocontinue),
                       param2=item.param2, x_int=item.x, y_int=item.y, z=item.z)


def _home() -> VehicleItem:
    return VehicleItem(seq=0, frame=0, command=16, x_int=round(HOME_LAT_DEG * 1e7),
                       y_int=round(HOME_LON_DEG * 1e7), z=488.0)


def run_seed(*, seed: int, flavour: Flavour, loss: float, config: MissionProtocolConfig,
             warmup: bool, items: int, latency_s: float, jitter_s: float,
             duplicate: float = 0.0) -> Outcome:
    """One simulated vehicle: optional clean read, then one timed upload under loss."""
    server = MissionServer(system_id=VEHICLE_SYSTEM, flavour=flavour, home_item=_home)
    server.store([_vehicle_item(i) for i in mission(items, alt_m=35.0)])  # the older plan
    link = VirtualLink(latency_s=latency_s, jitter_s=jitter_s, duplicate=duplicate)
    pair = Pair(server, link)
    trip = RoundTripEstimate()

    def client() -> MissionClient:
        return MissionClient(own_system=GCS_SYSTEM, own_component=GCS_COMPONENT,
                             target_system=VEHICLE_SYSTEM, target_component=VEHICLE_COMPONENT,
                             config=config, round_trip=trip)

    if warmup:
        link.reseed(seed=seed, stream=1, loss=0.0)
        reader = client()
        reader.start_download(pair.now_s)
        got = pair.run(reader)
        if not isinstance(got, DownloadSucceeded):
            raise RuntimeError(f"seed {seed}: the clean startup read failed: {got}")
    link.reseed(seed=seed, stream=0, loss=loss)
    plan = mission(items, alt_m=20.0)
    uploader = client()
    uploader.start_upload(plan, pair.now_s)
    ended = pair.run(uploader)
    # Compared as the vehicle's firmware stores it (ArduPilot keeps less than it is sent, and
    # seq 0 is its home).
    ardupilot = flavour == Flavour.ARDUPILOT
    held = not verify_readback(
        plan, pair.stored_mission(),
        model=StorageModel.ARDUPILOT if ardupilot else StorageModel.EXACT,
        home=HomePolicy.VEHICLE_REPORTS if ardupilot else HomePolicy.COMPARE)
    first_ack_lost = pair.first_accept_lost is True
    if isinstance(ended, UploadSucceeded):
        if not held:
            return Outcome(kind="failed", duration_s=ended.duration_s, retries=ended.retries,
                           first_ack_lost=first_ack_lost, vehicle_holds=held,
                           detail="ACKed but the vehicle does not hold the mission")
        return Outcome(kind="ok", duration_s=ended.duration_s, retries=ended.retries,
                       first_ack_lost=first_ack_lost, vehicle_holds=held)
    if not isinstance(ended, TransferFailed):
        raise RuntimeError(f"seed {seed}: unexpected event {ended!r}")
    kind = "held" if ended.maybe_accepted and held else "failed"
    return Outcome(kind=kind, duration_s=ended.duration_s, retries=ended.retries,
                   first_ack_lost=first_ack_lost, vehicle_holds=held,
                   detail=f"{ended.reason.value}: {ended.detail}")


def _fmt_s(values: Sequence[float], q: float | None) -> str:
    if not values:
        return "–"
    value = max(values) if q is None else float(np.percentile(values, q))
    return f"{value:.2f}"


def max_of_fleet_ratio(durations: Sequence[float], fleet: int,
                       draws: int = 5000) -> tuple[float, float]:
    """E[max of ``fleet`` independent uploads] / median of one, and the share of fleets where
    that ratio exceeds 5, by a seeded bootstrap over the row's upload times: what 100 uploads at
    once would take against one alone with no contention at all — the floor of
    ``benchmarks/uploads.py``'s ratio (issue 6 asks for at most 5×)."""
    d = np.asarray(durations, dtype=np.float64)
    rng = np.random.default_rng(1)
    ratio = d[rng.integers(0, d.size, size=(draws, fleet))].max(axis=1) / np.median(d)
    return float(ratio.mean()), float((ratio > 5.0).mean())


def table(rows: Sequence[Row], fleet: int = 100) -> list[str]:
    lines = [
        ("| flavour | loss both ways | waits | warm-up read | succeeded | timed out, vehicle "
        "holds it | failed | succeeded on a re-ACK | median / p95 / max time (succeeded) | "
        f"mean retries | max of {fleet} ÷ median (share > 5×) |"),
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ok = [o.duration_s for o in r.outcomes if o.kind == "ok"]
        held = sum(o.kind == "held" for o in r.outcomes)
        failed = sum(o.kind == "failed" for o in r.outcomes)
        times = (f"{_fmt_s(ok, 50)} / {_fmt_s(ok, 95)} / {_fmt_s(ok, None)} s" if ok else "–")
        first_ack_lost = sum(o.kind == "ok" and o.first_ack_lost for o in r.outcomes)
        retries = statistics.mean(o.retries for o in r.outcomes)
        every = [o.duration_s for o in r.outcomes]  # a failed job's time counts: it ends late
        mean_ratio, above = max_of_fleet_ratio(every, fleet)
        lines.append(f"| {r.flavour} | {100 * r.loss:g}% | {r.waits} | {r.warmup} | {len(ok)} | "
                     f"{held} | {failed} | {first_ack_lost} | {times} | {retries:.2f} | "
                     f"{mean_ratio:.1f}× ({100 * above:.0f}%) |")
    return lines


def _csv(text: str, known: dict[str, Any], option: str, p: argparse.ArgumentParser) -> list[str]:
    values = [v.strip() for v in text.split(",") if v.strip()]
    for v in values:
        if v not in known:
            p.error(f"{option}: unknown {v!r}; known: {', '.join(known)}")
    if not values:
        p.error(f"{option}: empty list")
    return values


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=500, help="simulated vehicles per row")
    p.add_argument("--items", type=int, default=8, help="mission items per upload")
    p.add_argument("--latency-ms", type=float, default=20.0, help="one-way latency")
    p.add_argument("--jitter-ms", type=float, default=0.0,
                   help="extra one-way delay, uniform in [0, this]")
    p.add_argument("--duplicate", type=float, default=0.0,
                   help="probability that a datagram is also delivered a second time, with a "
                        "delay of its own (each direction)")
    p.add_argument("--loss", default="0.1,0.2",
                   help="comma-separated loss probabilities per datagram, each direction")
    p.add_argument("--flavours", default="px4,ardupilot",
                   help=f"comma-separated, of {', '.join(FLAVOURS)}")
    p.add_argument("--waits", default="adaptive,spec",
                   help=f"comma-separated, of {', '.join(WAITS)}")
    p.add_argument("--warmup", default="yes,no",
                   help="comma-separated: read the mission on a clean link first (yes) or not (no)")
    args = p.parse_args(argv)
    if args.seeds < 1:
        p.error("--seeds must be >= 1")
    if not 1 <= args.items <= 500:
        p.error("--items must be in 1..500 (the mock vehicle's capacity)")
    if not (args.latency_ms >= 0 and math.isfinite(args.latency_ms)):
        p.error("--latency-ms must be a finite number >= 0")
    if not (args.jitter_ms >= 0 and math.isfinite(args.jitter_ms)):
        p.error("--jitter-ms must be a finite number >= 0")
    if not 0.0 <= args.duplicate < 1.0:
        p.error(f"--duplicate: {args.duplicate} is not a probability in [0, 1)")
    try:
        losses = [float(v) for v in args.loss.split(",")]
    except ValueError:
        p.error(f"--loss: {args.loss!r} is not a comma-separated list of numbers")
    for v in losses:
        if not 0.0 <= v < 1.0:
            p.error(f"--loss: {v} is not a probability in [0, 1)")
    flavours = _csv(args.flavours, FLAVOURS, "--flavours", p)
    waits = _csv(args.waits, WAITS, "--waits", p)
    warmups = _csv(args.warmup, WARMUPS, "--warmup", p)

    command = " ".join(["python benchmarks/mission_loss.py", *(argv if argv is not None
                                                               else sys.argv[1:])])
    print(f"mission_loss: {args.seeds} seeds per row, {args.items} items, one-way latency "
          f"{args.latency_ms:g} ms + U(0, {args.jitter_ms:g}) ms, duplicates "
          f"{100 * args.duplicate:g}%, loss each way "
          f"{', '.join(f'{100 * v:g}%' for v in losses)}; client defaults (timeout 1.5 s, "
          f"5 retries; adaptive floor {WAITS['adaptive'].reply_floor_s:g} s), vehicle re-requests "
          f"after 0.25 s; virtual time; command: `{command.strip()}`")
    print()
    t0 = time.perf_counter()
    rows = []
    notes: list[str] = []
    for flavour in flavours:
        for loss in losses:
            for warmup in warmups:
                for w in waits:
                    outcomes = tuple(
                        run_seed(seed=s, flavour=FLAVOURS[flavour], loss=loss, config=WAITS[w],
                                 warmup=WARMUPS[warmup], items=args.items,
                                 latency_s=args.latency_ms / 1000.0,
                                 jitter_s=args.jitter_ms / 1000.0,
                                 duplicate=args.duplicate)
                        for s in range(args.seeds))
                    rows.append(Row(flavour=flavour, loss=loss, waits=w, warmup=warmup,
                                    outcomes=outcomes))
                    row = f"{flavour} {100 * loss:g}% {w} warm-up {warmup}"
                    odd = sum(o.detail.startswith("ACKed") for o in outcomes)
                    if odd:
                        notes.append(f"{row}: {odd} uploads ACKed although the vehicle does not "
                                     "hold them (counted as failed)")
                    acks = [o.detail for o in outcomes
                            if o.kind == "failed" and o.detail.startswith("error_ack")]
                    if acks:
                        notes.append(f"{row}: {len(acks)} failed on an error ACK (first: "
                                     f"{acks[0]})")
                    lost = sum(o.kind == "failed" and o.vehicle_holds for o in outcomes)
                    if lost:
                        notes.append(f"{row}: {lost} failed uploads (not maybe_accepted) although "
                                     "the vehicle holds the mission")
    for line in table(rows):
        print(line)
    print()
    for note in notes:
        print(f"note: {note}")
    uploads = sum(len(r.outcomes) for r in rows)
    print(f"{uploads} uploads simulated in {time.perf_counter() - t0:.1f} s of wall time")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Seeded impairment of one direction of a link, sans-I/O.

:class:`FaultyLink` takes datagrams with :meth:`submit` and hands them back, possibly dropped,
delayed, duplicated, reordered or with a byte flipped, from :meth:`due` once their delivery time
has come. It works on whole datagrams (bytes), below the MAVLink codec, as a radio would. Every
random draw comes from the ``numpy.random.Generator`` it is given, so a seeded fleet replays the
same impairments for the same traffic. Time is fed by the caller (fleet-relative seconds).
"""

from __future__ import annotations

import heapq
import itertools

import numpy as np

from .config import LinkFaults


class FaultyLink:
    """One direction of one vehicle's link. ``faults`` can be replaced at any time."""

    def __init__(self, faults: LinkFaults, rng: np.random.Generator) -> None:
        self.faults = faults
        self._rng = rng
        self._queue: list[tuple[float, int, bytes]] = []
        self._order = itertools.count()
        self.dropped = 0
        self.corrupted = 0
        self.duplicated = 0

    def submit(self, data: bytes, now_s: float) -> None:
        f = self.faults
        if f.is_clean:
            heapq.heappush(self._queue, (now_s, next(self._order), data))
            return
        if any(w.covers(now_s) for w in f.silences):
            self.dropped += 1
            return
        rng = self._rng
        if f.loss_probability and rng.random() < f.loss_probability:
            self.dropped += 1
            return
        copies = 1
        if f.duplicate_probability and rng.random() < f.duplicate_probability:
            copies = 2
            self.duplicated += 1
        for _ in range(copies):
            payload = data
            if f.corrupt_probability and rng.random() < f.corrupt_probability and payload:
                buf = bytearray(payload)
                i = int(rng.integers(len(buf)))
                buf[i] ^= int(rng.integers(1, 256))
                payload = bytes(buf)
                self.corrupted += 1
            delay = f.latency_s + (f.jitter_s * rng.random() if f.jitter_s else 0.0)
            if f.reorder_probability and rng.random() < f.reorder_probability:
                delay += f.reorder_delay_s
            heapq.heappush(self._queue, (now_s + delay, next(self._order), payload))

    def due(self, now_s: float) -> list[bytes]:
        """Datagrams whose delivery time has come, in delivery order."""
        out = []
        q = self._queue
        while q and q[0][0] <= now_s:
            out.append(heapq.heappop(q)[2])
        return out

    def next_deadline(self) -> float | None:
        return self._queue[0][0] if self._queue else None

    def clear(self) -> None:
        self._queue.clear()

"""Helpers to drive a :class:`~sitl_mock.vehicle.VehicleCore` or
:class:`~sitl_mock.mission.MissionServer` from tests by advancing a clock, without sockets.

:class:`GcsCodec` stamps a message as a GCS (system 255, component 190 by default) would send
it: it is packed and parsed back, so the machine under test sees exactly what the codec gives.
:class:`CoreDriver` runs a core on a manual clock and collects what it sends.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .vehicle import VehicleCore


class GcsCodec:
    """Round-trips messages through the MAVLink 2 codec as if sent by ``(system_id, component_id)``."""

    def __init__(self, system_id: int = 255, component_id: int = 190) -> None:
        self._enc = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._dec = mavlink2.MAVLink(None)

    def __call__(self, msg: Any) -> Any:
        data = msg.pack(self._enc)
        out = self._dec.parse_buffer(data)
        assert out is not None and len(out) == 1
        return out[0]


class CoreDriver:
    """Runs a :class:`VehicleCore` on a manual clock.

    ``sent`` collects ``(t_s, message)`` for everything the core sent (each message packed and
    parsed back, so fields are as a GCS would decode them).
    """

    def __init__(self, core: VehicleCore, *, gcs: GcsCodec | None = None) -> None:
        self.core = core
        self.now_s = core.start_s
        self.gcs = gcs or GcsCodec()
        self.sent: list[tuple[float, Any]] = []
        self._enc = mavlink2.MAVLink(None, srcSystem=core.system_id, srcComponent=1)
        self._dec = mavlink2.MAVLink(None)

    def _collect(self) -> list[Any]:
        out = []
        for msg in self.core.messages_to_send():
            parsed = self._dec.parse_buffer(msg.pack(self._enc))
            assert parsed is not None
            for m in parsed:
                out.append(m)
                self.sent.append((self.now_s, m))
        return out

    def send(self, msg: Any) -> list[Any]:
        """Deliver ``msg`` (from the GCS) now; returns what the core sent in response."""
        self.core.receive_message(self.gcs(msg), self.now_s)
        return self._collect()

    def run_until(self, t_s: float, on_message: Callable[[Any], None] | None = None) -> list[Any]:
        """Advance the clock to ``t_s`` through every deadline; returns the messages sent."""
        out: list[Any] = []
        while True:
            d = self.core.next_deadline()
            if d is None or d > t_s:
                break
            self.now_s = max(self.now_s, d)
            self.core.handle_timer(self.now_s)
            got = self._collect()
            out += got
            if on_message is not None:
                for m in got:
                    on_message(m)
        self.now_s = max(self.now_s, t_s)
        self.core.handle_timer(self.now_s)
        out += self._collect()
        return out

    def advance(self, dt_s: float) -> list[Any]:
        return self.run_until(self.now_s + dt_s)

    def of_type(self, kind: str, since_s: float = float("-inf")) -> list[Any]:
        return [m for t, m in self.sent if m.get_type() == kind and t >= since_s]

"""The live view: foxglove-sdk's WebSocket server inside the daemon, fed what the log gets.

What this is for: an operator opens Foxglove, connects to ``ws://127.0.0.1:8765`` (``[live]``)
and watches the fleet, the plan and the daemon's events while it flies. Every record the shell
writes to the MCAP log is handed to :meth:`LiveView.publish` with the very bytes written, on a
channel of the same topic, schema name and JSON Schema (raw MAVLink packets excepted: they are
for replay, and would take a viewer's bandwidth for nothing it draws). The fixed topics are
advertised at once; per-vehicle ones as they appear.

Backpressure, as foxglove-sdk 0.30.3 does it (read from its source, ``connected_client.rs`` and
``send_lossy.rs``, and measured in ``tests/integration/test_daemon_live.py`` with a viewer that
never reads): ``Channel.log`` never
blocks. Each viewer has its own bounded queue of ``message_backlog_size`` messages
(``LiveSettings.backlog_messages``), drained by its own task into its socket; when the queue of a
slow or dead viewer is full its oldest message is dropped to make room, and no other viewer and
nothing here waits for it. The SDK does not count those drops, so this module counts what it can
see: messages published, and per viewer the messages offered to it (published on a channel it
subscribes); a viewer that reads nothing gets at most its backlog plus what its socket buffers
hold, and loses the rest of what it was offered. A message the SDK refuses (an error raised by
``log``) is counted as dropped here.

What it must not do: import foxglove-sdk before :meth:`LiveView.start` (the daemon imports it
only with ``[live] enabled``: ~40 ms and ~14 MB), decide what is logged, or block.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterable
from typing import Any

from gcs_alloc.daemon.settings import DaemonError, LiveSettings
from gcs_alloc.mcaplog import topics

__all__ = ["LIVE_EXCLUDED_TOPICS", "LiveView"]

log = logging.getLogger(__name__)

LIVE_EXCLUDED_TOPICS = frozenset({topics.RAW_TELEMETRY.name})
"""Logged but not streamed: the raw packets (replay's input, nothing a panel draws)."""


def _listener(view: LiveView) -> Any:
    """A foxglove-sdk ``ServerListener`` that tells ``view`` who subscribes to what (the SDK
    calls it on its own threads)."""
    from foxglove.websocket import ChannelView, Client, ServerListener

    class Listener(ServerListener):
        def on_subscribe(self, client: Client, channel: ChannelView) -> None:
            view._subscribed(int(client.id), int(channel.id), True)

        def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
            view._subscribed(int(client.id), int(channel.id), False)

    return Listener()


class LiveView:
    """The WebSocket server and one channel per topic; see the module docstring.

    Parameters
    ----------
    settings
        Where to listen and each viewer's backlog.
    """

    def __init__(self, settings: LiveSettings) -> None:
        self.settings = settings
        self._server: Any = None
        self._context: Any = None
        self._channels: dict[str, Any] = {}
        self._lock = threading.Lock()
        # client id -> channel ids it subscribes; channel id -> client ids.
        self._by_client: dict[int, set[int]] = {}
        self._by_channel: dict[int, set[int]] = {}
        self._offered: dict[int, int] = {}
        self._clients_seen = 0
        self.messages_published = 0
        self.messages_dropped = 0

    # --- lifecycle ----------------------------------------------------------------------------

    def start(self, topic_list: Iterable[topics.Topic] = topics.STATIC_TOPICS) -> None:
        """Start the server and advertise ``topic_list``. Raises DaemonError (port in use...)."""
        import foxglove  # only now: the daemon without [live] never loads it

        self._foxglove = foxglove
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name="gcs-alloc", host=self.settings.bind, port=self.settings.port,
                context=self._context, server_listener=_listener(self),
                message_backlog_size=self.settings.backlog_messages)
        except (RuntimeError, OSError, ValueError) as exc:  # FoxgloveError comes as RuntimeError
            raise DaemonError(f"[live] {self.settings.bind}:{self.settings.port}: the live "
                              f"view's server did not start ({exc})") from None
        for t in topic_list:
            if t.name not in LIVE_EXCLUDED_TOPICS:
                self._channel(t)
        log.info("live view on ws://%s:%d", self.settings.bind, self.port)

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the server (viewers are disconnected), waiting at most ``timeout_s`` for it (a
        viewer that reads nothing cannot be closed politely); idempotent."""
        server, self._server = self._server, None
        if server is not None:
            stopper = threading.Thread(target=server.stop, name="live view stop", daemon=True)
            stopper.start()
            stopper.join(timeout_s)
            if stopper.is_alive():
                log.warning("live view: the server did not stop within %.1f s", timeout_s)
        for channel in self._channels.values():
            channel.close()
        self._channels.clear()

    @property
    def port(self) -> int:
        """The port listened on (the one chosen when ``port`` was 0)."""
        return int(self._server.port) if self._server is not None else self.settings.port

    # --- the daemon's side --------------------------------------------------------------------

    def _channel(self, topic: topics.Topic) -> Any:
        channel = self._channels.get(topic.name)
        if channel is None:
            fg = self._foxglove
            channel = fg.Channel(
                topic.name, message_encoding=topics.MESSAGE_ENCODING, context=self._context,
                schema=fg.Schema(name=topic.schema_name, encoding=topics.SCHEMA_ENCODING,
                                 data=topic.schema_bytes()))
            self._channels[topic.name] = channel
        return channel

    def publish(self, topic: topics.Topic, data: bytes, log_time_ns: int) -> None:
        """Offer one message (its JSON bytes as logged) to every viewer subscribed to ``topic``.
        Never blocks, never raises."""
        if self._server is None or topic.name in LIVE_EXCLUDED_TOPICS:
            return
        try:
            channel = self._channel(topic)
            channel.log(data, log_time=log_time_ns)
        except (RuntimeError, ValueError, TypeError) as exc:  # never into the daemon's loop
            self.messages_dropped += 1
            if self.messages_dropped == 1 or self.messages_dropped % 1000 == 0:
                log.warning("live view: %s not sent (%d so far): %s", topic.name,
                            self.messages_dropped, exc)
            return
        self.messages_published += 1
        with self._lock:
            for client in self._by_channel.get(channel.id(), ()):
                self._offered[client] = self._offered.get(client, 0) + 1

    def _subscribed(self, client: int, channel: int, on: bool) -> None:
        with self._lock:
            if on:
                if client not in self._by_client:
                    self._clients_seen += 1
                self._by_client.setdefault(client, set()).add(channel)
                self._by_channel.setdefault(channel, set()).add(client)
                self._offered.setdefault(client, 0)
                return
            self._by_client.get(client, set()).discard(channel)
            self._by_channel.get(channel, set()).discard(client)
            if not self._by_client.get(client):
                self._by_client.pop(client, None)
                self._offered.pop(client, None)

    def status(self) -> dict[str, Any]:
        """What the status file says of the live view."""
        with self._lock:
            clients = {str(c): {"subscriptions": len(chs), "messages_offered":
                                self._offered.get(c, 0)} for c, chs in sorted(self._by_client.items())}
            seen = self._clients_seen
        return {
            "url": f"ws://{self.settings.bind}:{self.port}",
            "running": self._server is not None,
            "channels": len(self._channels),
            "clients": len(clients),
            "clients_seen": seen,
            "per_client": clients,
            "messages_published": self.messages_published,
            "messages_dropped": self.messages_dropped,
            "backlog_messages_per_client": self.settings.backlog_messages,
            "note": "a viewer more than backlog_messages behind loses its oldest messages "
                    "(foxglove-sdk drops them per viewer and does not count them)",
        }

"""Watching a run while it happens: the run log's channels served over the Foxglove WebSocket
protocol (the SDK's server), for Foxglove's "Open connection" (ws://HOST:PORT).

    python -m sigma.fleet_sim --live          # port 8765
    python -m sigma.fleet_sim --live 9000 --backend hardware --config bridge.yaml

The server binds to localhost unless told otherwise (`--live-host 0.0.0.0` to watch from
another machine on a trusted network: the protocol has no authentication).
"""

from __future__ import annotations

import threading

import foxglove
from foxglove import Channel
from foxglove.websocket import ChannelView, Client

DEFAULT_PORT = 8765
"""`--live`'s port when none is given: the Foxglove WebSocket default."""


class _Listener:
    """The server's callbacks (its threads): a subscription raises the flag."""

    def __init__(self, flag: threading.Event) -> None:
        self._flag = flag

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self._flag.set()


class LiveView:
    """A Foxglove WebSocket server with its own logging context; `Recorder(live=...)` writes
    every channel to it as well as to the file."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1",
                 name: str = "sigma-fleet") -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"--live: port {port} is not in 0..65535")
        from .recorder import LIVE_TOPICS, make_channel

        self.context = foxglove.Context()
        self._subscribed = threading.Event()
        # Every channel a run writes exists before a viewer can connect, so the viewer sees
        # them all in its first advertisement: a channel declared while a viewer is connected
        # can be advertised before the server routes subscriptions to it (measured: "attempted
        # to subscribe to unknown channel", and /scene never reached the viewer, in 1 of 5
        # runs).
        self.channels: dict[str, Channel] = {t: make_channel(t, self.context)
                                             for t in LIVE_TOPICS}
        try:
            self.server = foxglove.start_server(
                name=name, host=host, port=port, context=self.context,
                server_listener=_Listener(self._subscribed))
        except Exception as exc:  # the SDK raises its own error type for a busy port
            raise OSError(f"--live: cannot serve on {host}:{port}: {exc}") from None
        self.host = host

    @property
    def port(self) -> int:
        """The port served (the one the OS chose when asked for port 0)."""
        return self.server.port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def take_subscribed(self) -> bool:
        """True once after any viewer subscribed to a channel."""
        if self._subscribed.is_set():
            self._subscribed.clear()
            return True
        return False

    def close(self) -> None:
        self.server.stop()
        for ch in self.channels.values():
            ch.close()

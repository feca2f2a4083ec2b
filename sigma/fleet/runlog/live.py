"""Watching a run while it happens: the run log's channels served over the Foxglove WebSocket
protocol (the SDK's server), for Foxglove's "Open connection" (ws://HOST:PORT).

    python -m sigma.fleet_sim --live          # port 8765
    python -m sigma.fleet_sim --live 9000 --backend hardware --config bridge.yaml

The server binds to localhost unless told otherwise (`--live-host 0.0.0.0` to watch from
another machine on a trusted network: the protocol has no authentication).
"""

from __future__ import annotations

import math
import sys
import threading
import time

import foxglove
from foxglove import Channel
from foxglove.websocket import Capability, ChannelView, Client, ServerListener

from .channels import LIVE_TOPICS, make_channel

DEFAULT_PORT = 8765
"""`--live`'s port when none is given: the Foxglove WebSocket default."""


class _Listener(ServerListener):
    """The server's callbacks (its threads): a subscription notes its channel's topic; the
    others are the SDK's no-ops (a listener without them made the server log "Callback failed"
    on every unsubscription)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._topics: set[str] = set()

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self._lock:
            self._topics.add(channel.topic)

    def take(self) -> set[str]:
        """The topics subscribed to since the last call."""
        with self._lock:
            topics, self._topics = self._topics, set()
        return topics


def linger_seconds(value: float | None) -> float:
    """`--live-linger`'s value: None gives its default, until Ctrl-C (inf) from a terminal,
    whose user can press it, 0 from a script, which cannot; ValueError for a negative or
    NaN value."""
    if value is None:
        return math.inf if sys.stdin.isatty() else 0.0
    if not value >= 0:  # NaN too
        raise ValueError(f"--live-linger {value}: must be a number of seconds >= 0 (inf: until "
                         f"Ctrl-C)")
    return value


class LiveView:
    """A Foxglove WebSocket server with its own logging context: one of the recorder's sinks
    (`sigma.fleet.runlog.mcapfile.Sink`), beside the file. Its owner closes it (a viewer still
    sees the run's last state after the run ends)."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1",
                 name: str = "sigma-fleet") -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"--live: port {port} is not in 0..65535")
        self.context = foxglove.Context()
        self._listener = _Listener()
        # Every channel a run writes exists before a viewer can connect, so the viewer sees
        # them all in its first advertisement: a channel declared while a viewer is connected
        # can be advertised before the server routes subscriptions to it (measured: "attempted
        # to subscribe to unknown channel", and /scene never reached the viewer, in 1 of 5
        # runs).
        self.channels: dict[str, Channel] = {t: make_channel(t, self.context)
                                             for t in LIVE_TOPICS}
        try:
            # Time: the server tells viewers the run's clock (the messages' log times, which
            # are simulated time in simulation), so that a viewer's clock keeps the run's
            # pace, slower or faster than real time (`--pace`).
            self.server = foxglove.start_server(
                name=name, host=host, port=port, context=self.context,
                server_listener=self._listener, capabilities=[Capability.Time])
        except Exception as exc:  # the SDK raises its own error type for a busy port
            raise OSError(f"--live: cannot serve on {host}:{port}: {exc}") from None
        self.host = host
        self._clock_ns = -1
        self._last: dict[str, tuple[int, bytes]] = {}
        """The last message of every topic, for a viewer that connects after the run."""

    @property
    def port(self) -> int:
        """The port served (the one the OS chose when asked for port 0)."""
        return self.server.port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        ch = self.channels.get(topic)
        if ch is None:  # the bridge's channels, declared when a hardware run first writes
            ch = self.channels[topic] = make_channel(topic, self.context)
        ch.log(data, log_time=log_time_ns)
        self._last[topic] = (log_time_ns, data)
        if log_time_ns > self._clock_ns:  # the run's clock moved: tell the viewers
            self._clock_ns = log_time_ns
            self.server.broadcast_time(log_time_ns)

    def replay_wanted(self) -> set[str]:
        """The topics a viewer subscribed to since the last call: what it needs again of the
        channels written once or now and then. Only those: a viewer's subscription to one
        channel resends that channel, not every channel to every viewer. (To that viewer
        alone it cannot: the SDK's `Channel.log(sink_id=)` addresses a sink, and the SDK
        0.30 tells a server's listener a client's id, which is not its sink's; measured.)"""
        return self._listener.take()

    def resend_last(self, topics: set[str] | None = None) -> None:
        """Log the last message of each of `topics` (None: every topic) again (after the run,
        when a viewer subscribes: the recorder that replays latched data while the run goes
        is closed)."""
        for topic, (log_time_ns, data) in list(self._last.items()):
            if topics is None or topic in topics:
                self.channels[topic].log(data, log_time=log_time_ns)

    def answer_subscriptions(self) -> None:
        """Send the last message of each topic a viewer subscribed to since the last call
        (what a viewer that came late missed of the channels written once or now and then)."""
        wanted = self.replay_wanted()
        if wanted:
            self.resend_last(wanted)

    def linger(self, seconds: float, what: str = "the run is over") -> None:
        """Keep serving the last state (and the latched map, scene and plan for a viewer that
        connects now) for `seconds` (inf: until Ctrl-C), or until Ctrl-C."""
        if seconds <= 0:
            return
        until = "until Ctrl-C" if math.isinf(seconds) else f"for {seconds:g} s (or until Ctrl-C)"
        print(f"live: {what}; {self.url} serves its last state {until}", flush=True)
        end = time.monotonic() + seconds
        try:
            while time.monotonic() < end:
                self.answer_subscriptions()
                time.sleep(0.1)
        except KeyboardInterrupt:
            pass

    def flush(self) -> None:
        pass  # the server sends as it is given

    def finish(self, summary: dict | None) -> None:
        pass  # the server stays up until `close`

    def close(self) -> None:
        self.server.stop()
        for ch in self.channels.values():
            ch.close()

"""Foxglove channels, made on first use, in one SDK context: the binding between our
topics and a sink (the live WebSocket server, or an MCAP file being written).

A channel is typed by what is first logged on it: a ``foxglove.messages`` class gets
the SDK's own channel of that schema (protobuf, as Foxglove's panels expect), a JSON
schema a JSON channel. A shell: logging hands bytes to the SDK's sinks.
"""

from __future__ import annotations

from typing import Any

import foxglove
import foxglove.channels

from server.viz.messages import nanoseconds

Kind = type | dict[str, Any]


class Topics:
    """Our topics in one context (never the SDK's global one: a server and an export
    must not see each other's channels)."""

    def __init__(self, context: foxglove.Context) -> None:
        self.context = context
        self._channels: dict[str, Any] = {}

    def channel(self, topic: str, kind: Kind) -> Any:
        """The topic's channel, made (and so advertised) if it is not yet."""
        found = self._channels.get(topic)
        if found is None:
            if isinstance(kind, dict):
                found = foxglove.Channel(topic, schema=kind, context=self.context)
            else:
                made = getattr(foxglove.channels, f"{kind.__name__}Channel")
                found = made(topic, context=self.context)
            self._channels[topic] = found
        return found

    def wanted(self, topic: str, kind: Kind) -> bool:
        """Whether anyone takes the topic now (a subscriber, a file): a message that
        nobody takes is not even built."""
        return bool(self.channel(topic, kind).has_sinks())

    def log(self, topic: str, message: Any, t_s: float) -> None:
        """Log a ``foxglove.messages`` message at ``t_s`` (Unix s, its log time)."""
        self.channel(topic, type(message)).log(message, log_time=nanoseconds(t_s))

    def log_json(self, topic: str, schema: dict[str, Any], message: Any, t_s: float) -> None:
        """Log a JSON message (a dict) on a channel of ``schema`` (a JSON schema)."""
        self.channel(topic, schema).log(message, log_time=nanoseconds(t_s))

    def close(self) -> None:
        for channel in self._channels.values():
            channel.close()
        self._channels.clear()

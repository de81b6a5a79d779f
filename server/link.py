"""What a Session knows of its UGV's command link: the one record of it.

The Session owns it and alone writes it, from the connection's events and the UGV's
acknowledgements. Each Navigator it makes reads it (a new map, and so a new Navigator,
changes nothing about the link: a Navigator that kept a copy once drove a UGV with
commands it refused).
"""

from __future__ import annotations

from dataclasses import dataclass

from server.errors import LinkTooSlow


@dataclass
class LinkState:
    up: bool = True  # whether commands reach the UGV (the connection is open)
    # Whether the UGV acts on our commands yet: until its clock sync has completed a
    # first exchange it refuses each one as unsynced (ugv_client.intake), so moving
    # commands are held back and the predictor is never told of motion that cannot
    # happen.
    synced: bool = True
    too_slow: LinkTooSlow | None = None  # the UGV refuses the commands as too old
    command_delay_s: float = 0.0  # how late a command acts once sent: half a round trip

"""The server's data in Foxglove's schemas: live over the Foxglove WebSocket protocol
(:mod:`server.viz.live`) and recorded as MCAP (:mod:`server.viz.recording`), both from
the one set of conversions in :mod:`server.viz.messages`."""

"""netem: a user-space TCP proxy that delays traffic the way ``tc qdisc ... netem`` does.

This machine's kernel has no netem qdisc, so, as toxiproxy does, the delay is injected
by a proxy between the client and the upstream server. The package is a tool beside the
system, and imports only ``shared`` and third-party packages:

- ``units``: the settings (``ProxyConfig``) and the tc-style units they are written in;
- ``schedule``: when each chunk may leave (pure: the harness's ``DelayModel``);
- ``proxy``: the asyncio pumps and the listening socket (``NetemProxy``);
- ``control``: the HTTP control API (FastAPI, served by uvicorn in the proxy's loop);
- ``command``: the ``ispace netem`` command line.
"""

"""``ispace netem``: a TCP proxy that delays traffic like ``tc qdisc ... netem``.

ispace netem --upstream HOST:PORT [--listen HOST:PORT] [--control HOST:PORT]
             [--delay 150ms] [--jitter 20ms] [--correlation 25%]
             [--distribution uniform|normal|pareto|paretonormal]
             [--rate 1mbit] [--loss 1%] [--loss-stall 200ms]
             [--reverse-delay ... --reverse-jitter ... (upstream -> client)] [--seed N]

The forward options shape client -> upstream; each ``--reverse-*`` option shapes
upstream -> client and defaults to its forward value, so one set of options gives a
symmetric link. Settings can be changed while running through the control API.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from typing import Any, get_args

from netem.proxy import MAX_PROXY_CONNECTIONS, NetemProxy
from netem.units import (
    DirectionConfig,
    Endpoint,
    ProxyConfig,
    format_address,
    parse_duration,
    parse_endpoint,
    parse_percentage,
    parse_rate,
    validated,
)
from shared.delay import Distribution
from shared.errors import InvalidParameter

DISTRIBUTIONS: tuple[str, ...] = get_args(Distribution)
UNLIMITED_RATES = ("none", "unlimited")

# (option name, help, default) for the settings that exist once per direction
_DIRECTION_OPTIONS = (
    ("delay", "added delay: 150ms, 0.15s, 150 (= ms)", "0ms"),
    ("jitter", "delay variation, same units as --delay", "0ms"),
    ("correlation", "jitter correlation with the previous chunk: 25%% or 0.25", "0%"),
    ("distribution", f"jitter distribution: {', '.join(DISTRIBUTIONS)}", "uniform"),
    ("rate", "bandwidth cap: 1mbit, 500kbit (bits/s), 100kbps (bytes/s); 'none'", "none"),
    ("loss", "chunk loss probability, paid as a retransmission stall: 1%% or 0.01", "0%"),
    ("loss-stall", "stall per lost chunk (a TCP retransmission timeout)", "200ms"),
)


def register(sub: Any) -> None:
    p = sub.add_parser(
        "netem",
        help="run a TCP proxy that adds netem-style delay, jitter, rate and loss",
        description=(
            "Forward TCP connections to --upstream, delaying each direction like "
            "'tc qdisc ... netem'. Byte order is kept: jitter becomes head-of-line "
            "blocking. GET/POST the control address to read or change settings live."
        ),
    )
    p.add_argument("--upstream", required=True, help="where to forward, HOST:PORT")
    p.add_argument("--listen", default="127.0.0.1:0", help="proxy address (port 0 = any free)")
    p.add_argument("--control", default="127.0.0.1:0", help="control API address (0 = free)")
    p.add_argument("--seed", type=int, default=0, help="random seed for delays and loss")
    p.add_argument(
        "--max-connections",
        type=int,
        default=MAX_PROXY_CONNECTIONS,
        help=f"clients served at once; more are closed (default {MAX_PROXY_CONNECTIONS})",
    )
    for name, text, default in _DIRECTION_OPTIONS:
        p.add_argument(f"--{name}", default=default, help=f"client->upstream {text}")
    for name, text, _ in _DIRECTION_OPTIONS:
        p.add_argument(
            f"--reverse-{name}", default=None, help=f"upstream->client {text} (default: --{name})"
        )
    p.set_defaults(run=run_command)


def direction_from_args(args: argparse.Namespace, prefix: str = "") -> DirectionConfig:
    """One direction's settings from the options named ``{prefix}delay`` etc.; a
    ``reverse_`` option that was not given falls back to its forward value."""

    def option(name: str) -> str:
        value = getattr(args, f"{prefix}{name}", None)
        return str(getattr(args, name) if value is None else value)

    distribution = option("distribution").lower()
    if distribution not in DISTRIBUTIONS:
        raise InvalidParameter(
            f"unknown distribution {distribution!r}; use one of {', '.join(DISTRIBUTIONS)}"
        )
    rate = option("rate")
    data = {
        "delay": {
            "delay_s": parse_duration(option("delay")),
            "jitter_s": parse_duration(option("jitter")),
            "correlation": parse_percentage(option("correlation")),
            "distribution": distribution,
        },
        "rate_bps": None if rate.strip().lower() in UNLIMITED_RATES else parse_rate(rate),
        "loss": parse_percentage(option("loss")),
        "loss_stall_s": parse_duration(option("loss_stall")),
    }
    return validated(DirectionConfig, data)


def config_from_args(args: argparse.Namespace) -> ProxyConfig:
    """The whole proxy configuration from parsed options; ``InvalidParameter`` if bad."""
    host, port = parse_endpoint(args.upstream)
    return ProxyConfig(
        upstream=Endpoint(host=host, port=port),
        client_to_upstream=direction_from_args(args),
        upstream_to_client=direction_from_args(args, "reverse_"),
    )


def run_command(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    listen = parse_endpoint(args.listen, allow_port_zero=True)
    control = parse_endpoint(args.control, allow_port_zero=True)
    if args.seed < 0:
        raise InvalidParameter(f"--seed must not be negative, got {args.seed}")
    if args.max_connections < 1:
        raise InvalidParameter(f"--max-connections must be at least 1, got {args.max_connections}")
    asyncio.run(_serve(config, listen, control, args.seed, args.max_connections))
    return 0


async def _serve(
    config: ProxyConfig,
    listen: tuple[str, int],
    control: tuple[str, int],
    seed: int,
    max_connections: int,
) -> None:
    """Run until interrupted (Ctrl-C cancels this, and the proxies close cleanly)."""
    # Imported here, not at the top: FastAPI and uvicorn are only needed once the proxy
    # runs, so ``ispace netem --help`` and option errors stay quick.
    from netem.control import ControlServer

    proxy = NetemProxy(
        config,
        listen_host=listen[0],
        listen_port=listen[1],
        seed=seed,
        max_connections=max_connections,
    )
    async with proxy, ControlServer(proxy, control[0], control[1]) as api:
        up = config.upstream
        print(
            f"netem: listening on {format_address(proxy.listen_host, proxy.listen_port)} "
            f"-> {format_address(up.host, up.port)}, control {api.url}",
            flush=True,
        )
        await asyncio.Event().wait()


if __name__ == "__main__":  # pragma: no cover - run as ``python -m netem.command``
    parser = argparse.ArgumentParser(prog="netem")
    register(parser.add_subparsers(dest="command", required=True))
    parsed = parser.parse_args(["netem", *sys.argv[1:]])
    try:
        sys.exit(parsed.run(parsed))
    except InvalidParameter as err:
        print(f"netem: error: {err}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        sys.exit(130)

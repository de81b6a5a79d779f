"""Settings validation and the tc-style units of the CLI."""

from __future__ import annotations

import pytest

from netem.units import (
    DirectionConfig,
    Endpoint,
    ProxyConfig,
    format_address,
    parse_duration,
    parse_endpoint,
    parse_percentage,
    parse_rate,
    updated_config,
    validated,
)
from shared.errors import InvalidParameter


def test_negative_delay_and_unknown_distribution_are_rejected() -> None:
    with pytest.raises(InvalidParameter, match=r"delay\.delay_s: .*greater than or equal to 0"):
        validated(DirectionConfig, {"delay": {"delay_s": -0.1}})
    with pytest.raises(InvalidParameter, match=r"delay\.distribution: .*'normal'"):
        validated(DirectionConfig, {"delay": {"distribution": "gaussian"}})
    with pytest.raises(InvalidParameter, match=r"loss: .*less than or equal to 1"):
        validated(DirectionConfig, {"loss": 1.01})


@pytest.mark.parametrize(
    ("text", "seconds"),
    [
        ("150ms", 0.15),
        ("0.15s", 0.15),
        ("150", 0.15),
        ("1.2s", 1.2),
        ("2sec", 2.0),
        ("10msecs", 0.01),
        ("500us", 0.0005),
        ("0", 0.0),
        (" 20MS ", 0.02),
    ],
)
def test_parse_duration_accepts_tc_units(text: str, seconds: float) -> None:
    assert parse_duration(text) == pytest.approx(seconds)


@pytest.mark.parametrize("text", ["", "ms", "abc", "-5ms", "10 parsecs", "1e999s", "1.2.3s"])
def test_parse_duration_rejects_bad_values(text: str) -> None:
    with pytest.raises(InvalidParameter, match=r"duration|time unit"):
        parse_duration(text)


@pytest.mark.parametrize(
    ("text", "fraction"),
    [("25%", 0.25), ("0.25", 0.25), ("100%", 1.0), ("0", 0.0), ("1.5%", 0.015)],
)
def test_parse_percentage_accepts_percent_and_fraction(text: str, fraction: float) -> None:
    assert parse_percentage(text) == pytest.approx(fraction)


@pytest.mark.parametrize("text", ["25", "150%", "-1%", "x%", "5 percent", ""])
def test_parse_percentage_rejects_bad_values(text: str) -> None:
    with pytest.raises(InvalidParameter, match="percentage"):
        parse_percentage(text)


@pytest.mark.parametrize(
    ("text", "bytes_per_s"),
    [
        ("1mbit", 125_000.0),
        ("1Mbit", 125_000.0),
        ("500kbit", 62_500.0),
        ("100kbps", 100_000.0),
        ("8", 1.0),  # a bare rate is bits per second, as in tc
        ("1kibit", 128.0),
        ("1mibps", 1024.0**2),
        ("2.5gbit", 312_500_000.0),
    ],
)
def test_parse_rate_follows_tc_units(text: str, bytes_per_s: float) -> None:
    assert parse_rate(text) == pytest.approx(bytes_per_s)


@pytest.mark.parametrize("text", ["fast", "0kbit", "-1mbit", "10furlongs", "mbit"])
def test_parse_rate_rejects_bad_values(text: str) -> None:
    with pytest.raises(InvalidParameter, match="rate"):
        parse_rate(text)


def test_parse_endpoint() -> None:
    assert parse_endpoint("127.0.0.1:8000") == ("127.0.0.1", 8000)
    assert parse_endpoint("[::1]:9") == ("::1", 9)
    assert parse_endpoint("localhost:0", allow_port_zero=True) == ("localhost", 0)
    for bad in ["nohost", "h:70000", "h:0", ":80", "a:b:80"]:
        with pytest.raises(InvalidParameter, match=r"address|port"):
            parse_endpoint(bad)


def test_format_address_reads_back() -> None:
    for host, port in (("127.0.0.1", 80), ("::1", 9), ("localhost", 0)):
        assert parse_endpoint(format_address(host, port), allow_port_zero=True) == (host, port)


def test_updates_merge_ignore_counters_and_keep_the_upstream() -> None:
    current = ProxyConfig(
        upstream=Endpoint(host="127.0.0.1", port=9),
        client_to_upstream=DirectionConfig.model_validate({"delay": {"jitter_s": 0.01}}),
    )
    new = updated_config(
        current, {"client_to_upstream": {"delay": {"delay_s": 0.3}}, "counters": {"x": 1}}
    )
    assert new.client_to_upstream.delay.delay_s == 0.3
    assert new.client_to_upstream.delay.jitter_s == 0.01
    assert new.upstream_to_client == current.upstream_to_client
    with pytest.raises(InvalidParameter, match="upstream"):
        updated_config(current, {"upstream": {"host": "127.0.0.1", "port": 10}})
    with pytest.raises(InvalidParameter, match="object"):
        updated_config(current, [1, 2])

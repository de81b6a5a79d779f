"""The one UGV id rule: 1 to 32 ASCII letters, digits, - or _, the same wherever an id is
accepted (the rule itself, its pattern as pydantic and the OpenAPI document use it, and
the UGV's settings). The server's endpoints are checked in tests/server/api/test_routes.py."""

from __future__ import annotations

from typing import Annotated

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import Field, TypeAdapter, ValidationError

from shared.errors import InvalidParameter, InvalidUGVId
from shared.ids import UGV_ID_PATTERN, check_ugv_id, is_ugv_id

GOOD = ["ugv1", "a", "A-b_9", "x" * 32, "-", "_", "0"]
BAD = [
    "",
    "x" * 33,
    "ugvé",
    "ugv 1",
    "ugv/1",
    "ugv1\n",
    "\nugv1",
    "ugv.1",
    "ügv",
    "٣",
    "\uff55\uff47\uff56",
]
PATTERN = TypeAdapter(Annotated[str, Field(pattern=UGV_ID_PATTERN)])


def pattern_accepts(value: str) -> bool:
    try:
        PATTERN.validate_python(value)
    except ValidationError:
        return False
    return True


@pytest.mark.parametrize("value", GOOD)
def test_ids_the_rule_accepts(value: str) -> None:
    assert check_ugv_id(value) == value
    assert is_ugv_id(value) and pattern_accepts(value)


@pytest.mark.parametrize("value", BAD)
def test_ids_the_rule_refuses_with_a_typed_error(value: str) -> None:
    with pytest.raises(InvalidUGVId, match="1 to 32 ASCII letters") as refused:
        check_ugv_id(value)
    assert isinstance(refused.value, InvalidParameter)
    assert not is_ugv_id(value) and not pattern_accepts(value)


def test_the_refusal_is_short_ascii_whatever_the_id() -> None:
    """It may be a WebSocket close reason: at most 123 bytes."""
    for value in ("é" * 1000, "\x00" * 50, "x" * 10_000):
        with pytest.raises(InvalidUGVId) as refused:
            check_ugv_id(value)
        message = str(refused.value)
        assert message.isascii() and len(message.encode()) <= 120


@given(st.text(max_size=40))
def test_the_pattern_and_the_check_agree(value: str) -> None:
    # pydantic's regex engine is not Python's: "$" before a final newline, say
    assert pattern_accepts(value) == is_ugv_id(value)


@given(st.text(alphabet="abcXYZ019-_é ", max_size=40))
def test_the_pattern_and_the_check_agree_near_the_edges(value: str) -> None:
    assert pattern_accepts(value) == is_ugv_id(value)


def test_the_ugv_refuses_a_bad_id_in_its_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    """In one line, before it connects (``ispace ugv`` prints typed errors as such)."""
    from ugv_client.process import UGVSettings

    assert UGVSettings(id="ugv_2").id == "ugv_2"
    with pytest.raises(InvalidUGVId, match="'ugv\\\\xe9' is not one"):
        UGVSettings(id="ugvé")
    monkeypatch.setenv("ISPACE_UGV_ID", "x" * 33)
    with pytest.raises(InvalidUGVId):
        UGVSettings()

"""What a process makes of the server's close: a refused token ends it, a busy id (or
any other passing refusal) is retried, whatever words the reason has."""

from __future__ import annotations

import pytest

from shared.startup import POLICY_VIOLATION, TOKEN_REFUSED, close_refused_for_good


def test_the_token_close_code_is_refused_for_good() -> None:
    assert close_refused_for_good(TOKEN_REFUSED, "a valid token is required")
    assert close_refused_for_good(TOKEN_REFUSED, "")


def test_an_old_servers_token_refusal_is_still_understood() -> None:
    assert close_refused_for_good(POLICY_VIOLATION, "a valid token is required")
    assert close_refused_for_good(POLICY_VIOLATION, "a valid token is required (?token=...)")


@pytest.mark.parametrize(
    "reason",
    [
        "UGV token1 is already connected",
        "UGV my-token is already connected",
        "marker 3 is carried by the connected UGV token",
        "the peer did not take its messages (token bucket)",
    ],
)
def test_a_busy_id_whose_reason_names_a_token_is_retried(reason: str) -> None:
    assert not close_refused_for_good(POLICY_VIOLATION, reason)


def test_other_codes_are_retried() -> None:
    assert not close_refused_for_good(1000, "a valid token is required")
    assert not close_refused_for_good(None, "")
    assert not close_refused_for_good(1011, "token")

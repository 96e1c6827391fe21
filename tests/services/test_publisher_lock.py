"""Tests of services/publisher_lock.py: the rules, on plain strings and times (no bus)."""

import pytest

from tmsbot.services.publisher_lock import (
    TOKENLESS_HOLD_NS,
    LiveSessions,
    PublisherLock,
    parse_token,
    session_of,
    token_key,
)

KEY = "tmsbot/bench/camera/depth"
S = 1_000_000_000


def lock_with(*tokens: tuple[str, str]) -> tuple[PublisherLock, LiveSessions]:
    sessions = LiveSessions()
    for chunk, zid in tokens:
        sessions.token(token_key("bench", chunk, zid), alive=True)
    return PublisherLock(KEY, "camera", sessions), sessions


def test_token_keys_and_sources_name_the_session():
    assert parse_token(token_key("bench", "camera", "ab12")) == ("camera", "ab12")
    assert parse_token("tmsbot/bench/camera/depth") is None
    assert session_of("EntityGlobalId { zid: 5a0f, eid: 7 }") == "5a0f"
    assert session_of("local:EntityGlobalId { zid: 5a0f, eid: 9 }") == "5a0f"
    assert session_of("anonymous") == "anonymous"


def test_the_first_session_owns_the_key_while_its_token_lives():
    lock, sessions = lock_with(("camera", "aa"), ("tool", "bb"))
    first = lock.check("aa", 0)
    assert first.admitted and first.changed and lock.owner == "aa"
    refused = lock.check("bb", 100 * S)  # however long: the token decides
    assert not refused.admitted and refused.detail.startswith(f"second publisher on {KEY}")
    assert lock.check("aa", 101 * S).admitted
    sessions.token(token_key("bench", "camera", "aa"), alive=False)
    taken = lock.check("bb", 102 * S)
    assert taken.admitted and taken.changed and "token is gone" in taken.detail
    assert lock.owner == "bb" and not lock.contested


def test_a_tokenless_owner_holds_only_while_it_is_heard():
    lock, _ = lock_with(("tool", "bb"))
    assert lock.check("anonymous", 0).admitted
    assert not lock.check("bb", TOKENLESS_HOLD_NS).admitted
    assert lock.check("anonymous", TOKENLESS_HOLD_NS).admitted
    assert lock.check("bb", 2 * TOKENLESS_HOLD_NS + 1).admitted
    assert lock.owner == "bb" and lock.refused_sessions == {"bb"} and not lock.contested


@pytest.mark.parametrize("owner_token", [None, "tool"])
def test_the_producer_takes_its_key_from_a_session_without_its_token_contested(owner_token):
    tokens = [("camera", "cc")] + ([(owner_token, "xx")] if owner_token else [])
    lock, _ = lock_with(*tokens)
    assert lock.check("xx", 0).admitted
    verdict = lock.check("cc", 1)
    assert verdict.admitted and verdict.changed and verdict.contested
    assert "record contested" in verdict.detail
    assert lock.owner == "cc" and lock.contested
    assert not lock.check("xx", 2).admitted


def test_two_sessions_holding_the_producer_token_contest_the_key_once():
    lock, _ = lock_with(("camera", "c1"), ("camera", "c2"))
    assert lock.check("c1", 0).admitted
    second = lock.check("c2", 1)
    assert not second.admitted and second.contested and lock.contested
    again = lock.check("c2", 2)
    assert not again.admitted and not again.contested  # said once
    assert lock.owner == "c1"

"""CBBA's consensus: every row of the decision table (Choi, Brunet and How 2009, Table I)."""

from __future__ import annotations

import pytest

from d2caf.allocation.cbba_consensus import NO_BID, Action, Bid, apply, outbids, resolve

I, K, M, N = 1, 2, 3, 4  # noqa: E741 - the paper's names
"""Receiver i, sender k, and two other members m and n."""

NEWER = {M: 100.0, N: 100.0}  # the sender's news of m and n is newer ...
OLDER = {M: 50.0, N: 50.0}  # ... or older than the receiver's (75 s)
MINE_TIMES = {M: 75.0, N: 75.0, K: 75.0}
GOOD, BAD = 10, 20  # done ticks: 10 is the better bid


def case(theirs: Bid, mine: Bid, sender_times: dict[int, float]) -> Action:
    return resolve(I, K, theirs, mine, sender_times, MINE_TIMES)


@pytest.mark.parametrize(
    ("row", "theirs", "mine", "sender_times", "expected"),
    [
        # 1. the sender says it wins
        ("1a k outbids i", Bid(K, GOOD), Bid(I, BAD), {}, Action.UPDATE),
        ("1a i outbids k", Bid(K, BAD), Bid(I, GOOD), {}, Action.LEAVE),
        ("1b i believed k", Bid(K, BAD), Bid(K, GOOD), {}, Action.UPDATE),
        ("1c newer news of m", Bid(K, BAD), Bid(M, GOOD), NEWER, Action.UPDATE),
        ("1c k outbids m", Bid(K, GOOD), Bid(M, BAD), OLDER, Action.UPDATE),
        ("1c neither", Bid(K, BAD), Bid(M, GOOD), OLDER, Action.LEAVE),
        ("1d i knew none", Bid(K, BAD), NO_BID, {}, Action.UPDATE),
        # 2. the sender says i wins
        ("2a", Bid(I, GOOD), Bid(I, GOOD), {}, Action.LEAVE),
        ("2b", Bid(I, GOOD), Bid(K, BAD), {}, Action.RESET),
        ("2c newer news of m", Bid(I, GOOD), Bid(M, BAD), NEWER, Action.RESET),
        ("2c older news of m", Bid(I, GOOD), Bid(M, BAD), OLDER, Action.LEAVE),
        ("2d", Bid(I, GOOD), NO_BID, {}, Action.LEAVE),
        # 3. the sender says a third member m wins
        ("3a newer and better", Bid(M, GOOD), Bid(I, BAD), NEWER, Action.UPDATE),
        ("3a newer, worse", Bid(M, BAD), Bid(I, GOOD), NEWER, Action.LEAVE),
        ("3a older, better", Bid(M, GOOD), Bid(I, BAD), OLDER, Action.LEAVE),
        ("3b newer news of m", Bid(M, BAD), Bid(K, GOOD), NEWER, Action.UPDATE),
        ("3b older news of m", Bid(M, BAD), Bid(K, GOOD), OLDER, Action.RESET),
        ("3c newer", Bid(M, BAD), Bid(M, GOOD), NEWER, Action.UPDATE),
        ("3c older", Bid(M, BAD), Bid(M, GOOD), OLDER, Action.LEAVE),
        ("3d both newer", Bid(M, BAD), Bid(N, GOOD), NEWER, Action.UPDATE),
        ("3d m newer, better", Bid(M, GOOD), Bid(N, BAD), {M: 100.0, N: 50.0}, Action.UPDATE),
        ("3d m newer, worse", Bid(M, BAD), Bid(N, GOOD), {M: 100.0, N: 50.0}, Action.LEAVE),
        ("3d n newer, m older", Bid(M, GOOD), Bid(N, BAD), {M: 50.0, N: 100.0}, Action.RESET),
        ("3d both older", Bid(M, GOOD), Bid(N, BAD), OLDER, Action.LEAVE),
        ("3e newer", Bid(M, BAD), NO_BID, NEWER, Action.UPDATE),
        ("3e older", Bid(M, BAD), NO_BID, OLDER, Action.LEAVE),
        # 4. the sender knows no winner
        ("4a", NO_BID, Bid(I, GOOD), {}, Action.LEAVE),
        ("4b", NO_BID, Bid(K, GOOD), {}, Action.UPDATE),
        ("4c newer news of m", NO_BID, Bid(M, GOOD), NEWER, Action.UPDATE),
        ("4c older news of m", NO_BID, Bid(M, GOOD), OLDER, Action.LEAVE),
        ("4d", NO_BID, NO_BID, {}, Action.LEAVE),
    ],
)
def test_each_row_of_the_decision_table(
    row: str, theirs: Bid, mine: Bid, sender_times: dict[int, float], expected: Action
) -> None:
    assert case(theirs, mine, sender_times) is expected, row


def test_a_bid_is_earlier_done_then_lower_id_and_beats_none() -> None:
    assert outbids(Bid(3, 10), Bid(1, 11))
    assert outbids(Bid(1, 10), Bid(3, 10)) and not outbids(Bid(3, 10), Bid(1, 10))
    assert outbids(Bid(5, 999), NO_BID) and not outbids(NO_BID, Bid(5, 999))
    assert not outbids(Bid(2, 10), Bid(2, 10))  # strict: a bid does not beat itself


def test_the_actions_change_the_belief_as_named() -> None:
    theirs, mine = Bid(K, GOOD), Bid(I, BAD)
    assert apply(Action.UPDATE, theirs, mine) == theirs
    assert apply(Action.RESET, theirs, mine) == NO_BID
    assert apply(Action.LEAVE, theirs, mine) == mine

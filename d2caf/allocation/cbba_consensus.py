"""CBBA's consensus (phase 2): the decision table by which a member merges what a teammate
believes of each task's winner into what it believes itself.

After Choi, Brunet and How, "Consensus-Based Decentralized Auctions for Robust Task Allocation",
IEEE Transactions on Robotics 25(4), 2009, Table I. Receiver ``i`` hears sender ``k``; for one
task ``j`` each has a winner (``z``, 0 for none) and that winner's bid (``y``), and each keeps, per
member ``m``, the time ``s_m`` of the newest news it has that came from ``m``. The table says to
**update** (take the sender's winner and bid), **reset** (no winner) or **leave** (keep one's own).

Here a bid is when the winner would be done with the task, in ticks of :data:`TICK_S`: the
earlier the better, the lower vehicle id on a tie (:func:`outbids`), so that every member ranks
any two bids alike. Pure: no clock, no I/O.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass

__all__ = ["NO_BID", "TICK_S", "Action", "Bid", "apply", "outbids", "resolve"]

TICK_S = 8.0
"""The resolution of a bid on the link (``d2caf.CbbaBid.done_tick``)."""


@dataclass(frozen=True)
class Bid:
    """A task's winner as one member believes it: ``winner`` (0: none) and when it would be done
    with the task, ``done_tick`` (in :data:`TICK_S`; meaningless without a winner)."""

    winner: int
    done_tick: int = 0

    @property
    def none(self) -> bool:
        return self.winner == 0


NO_BID = Bid(0, 0)
"""No winner known."""


def outbids(a: Bid, b: Bid) -> bool:
    """Whether bid ``a`` beats ``b``: any bid beats none; then the earlier done, then the lower
    vehicle id (a strict order: two members never both beat each other)."""
    if a.none:
        return False
    if b.none:
        return True
    return (a.done_tick, a.winner) < (b.done_tick, b.winner)


class Action(enum.StrEnum):
    """What the receiver does with its own belief about one task."""

    UPDATE = "update"
    RESET = "reset"
    LEAVE = "leave"


def resolve(
    receiver: int,
    sender: int,
    theirs: Bid,
    mine: Bid,
    sender_times: Mapping[int, float],
    my_times: Mapping[int, float],
) -> Action:
    """The row of Table I (Choi et al. 2009) for one task: ``theirs`` is what ``sender`` (k)
    believes, ``mine`` what ``receiver`` (i) believes; ``sender_times`` / ``my_times`` are the
    times of the newest news from each member (missing: never)."""
    times = _Times(sender_times, my_times)
    z_k, z_i = theirs.winner, mine.winner
    if z_k == sender:
        return _sender_wins(receiver, sender, theirs, mine, times)
    if z_k == receiver:
        if z_i == sender:
            return Action.RESET
        if z_i in (receiver, 0):
            return Action.LEAVE
        return Action.RESET if times.newer(z_i) else Action.LEAVE
    if z_k == 0:
        if z_i == sender:
            return Action.UPDATE
        if z_i in (receiver, 0):
            return Action.LEAVE
        return Action.UPDATE if times.newer(z_i) else Action.LEAVE
    return _third_party_wins(receiver, sender, theirs, mine, times)


@dataclass(frozen=True)
class _Times:
    sender: Mapping[int, float]
    mine: Mapping[int, float]

    def newer(self, member: int) -> bool:
        """s_km > s_im: the sender's news of ``member`` is newer than the receiver's."""
        return self.sender.get(member, -math.inf) > self.mine.get(member, -math.inf)

    def older(self, member: int) -> bool:
        """s_im > s_km."""
        return self.mine.get(member, -math.inf) > self.sender.get(member, -math.inf)


def _sender_wins(receiver: int, sender: int, theirs: Bid, mine: Bid, times: _Times) -> Action:
    """Rows where the sender says it wins the task itself."""
    z_i = mine.winner
    if z_i == receiver:
        return Action.UPDATE if outbids(theirs, mine) else Action.LEAVE
    if z_i in (sender, 0):
        return Action.UPDATE
    return Action.UPDATE if times.newer(z_i) or outbids(theirs, mine) else Action.LEAVE


def _third_party_wins(receiver: int, sender: int, theirs: Bid, mine: Bid, times: _Times) -> Action:
    """Rows where the sender says a third member m wins the task."""
    m, z_i = theirs.winner, mine.winner
    if z_i == receiver:
        return Action.UPDATE if times.newer(m) and outbids(theirs, mine) else Action.LEAVE
    if z_i == sender:
        return Action.UPDATE if times.newer(m) else Action.RESET
    if z_i in (m, 0):
        return Action.UPDATE if times.newer(m) else Action.LEAVE
    n = z_i  # a fourth member
    if times.newer(m) and (times.newer(n) or outbids(theirs, mine)):
        return Action.UPDATE
    if times.newer(n) and times.older(m):
        return Action.RESET
    return Action.LEAVE


def apply(action: Action, theirs: Bid, mine: Bid) -> Bid:
    """The receiver's belief after ``action``."""
    if action is Action.UPDATE:
        return theirs
    if action is Action.RESET:
        return NO_BID
    return mine

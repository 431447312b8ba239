"""Ad hoc coalition forming (paper II.A.5): a synchronisation state until the squad agrees on its size.

Each instance believes the squad has ``1 + (members heard, by any message, within
member_timeout_s)`` members (at most 64). While *synchronising* it suspends task execution and
broadcasts a Sync (its id, capability bits, believed squad size) every ``sync_period_s``. Any
instance that overhears a squad size other than its own belief, hears a new member or loses
one enters synchronisation; it leaves once every Sync it overheard during the last
``consensus_window_s`` agreed with its belief and the belief itself did not change in that
window. ``max_sync_s`` bounds a synchronisation whatever happens, so that members that can
never agree do not suspend the squad for ever.

The state table (``belief``: the believed squad size; ``quiet_s``: when the current window
without disagreement began; in a state, the first row that applies)::

    state          event                                   action                        next
    -------------  --------------------------------------  ----------------------------  -------------
    (not started)  first call                              enter ("start")               synchronising
    steady         a new member heard                      enter ("new_member")          synchronising
    steady         a member expired (timeout)              enter ("member_expired")      synchronising
    steady         Sync, squad_size != belief, and not     enter ("size_mismatch")       synchronising
                   within holdoff_s after a timeout
    steady         any other Sync or message               -                             steady
    synchronising  a new member heard / a member expired   quiet_s = now, Sync due now   synchronising
    synchronising  Sync, squad_size != belief              quiet_s = now                 synchronising
    synchronising  step, now - entered >= max_sync_s       leave ("timeout"),            steady
                                                           holdoff until now + holdoff_s
    synchronising  step, now - quiet_s >= window           leave ("consensus")           steady
    synchronising  step, a Sync is due                     emit it, next due in a period synchronising

    enter: entered = quiet_s = now, a Sync is due now.

Details that matter:

* A window without any Sync heard is agreement: an instance alone leaves after one window.
* A change of belief is announced at once, not at the next period: a queue that keeps only the
  newest Sync then never sends a size its sender no longer believes in. So once every belief
  agrees, an instance leaves within ``consensus_window_s`` of the last disagreeing Sync it
  receives, i.e. a window plus the frames already in flight.
* A member expires once silent for *more* than ``member_timeout_s``: one heard again exactly
  at its timeout never left.
* After a timeout, mismatching Syncs are ignored for ``holdoff_s`` (default ``max_sync_s``):
  members that can never agree would otherwise pull each other back into synchronisation for
  ever. A change of the own belief still enters at once.
* Consensus needs every member to hear every other directly: the belief counts members heard.
  In a squad that is not fully connected (A and C out of range, B hears both) the beliefs
  differ for good; each synchronisation ends by ``"timeout"``, reported as such
  (:meth:`Coalition.take_transitions`). A member that hears nothing is no such case: it hears
  no disagreement, leaves after a window, and the others a window after its last Sync.

Sans-I/O: the caller feeds what it heard (:meth:`Coalition.on_heard` for every message,
:meth:`Coalition.on_sync` for Syncs), calls :meth:`Coalition.step` and broadcasts the Sync
messages it returns (as ``d2caf.Sync``); time is always an argument and must not go back.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, TypeGuard

from d2caf.errors import ConfigError, UsageError
from d2caf.link.frame_config import MAX_ID_BITS
from d2caf.numbers import is_finite

__all__ = [
    "MAX_SQUAD_SIZE",
    "Coalition",
    "CoalitionState",
    "CoalitionTransition",
    "TransitionCause",
]

MAX_SQUAD_SIZE = 1 << MAX_ID_BITS
"""The largest squad a Sync can state at the widest frame ids (64 at 6-bit ids, which no
squad on them exceeds: 63 instances)."""

TransitionCause = Literal[
    "start", "new_member", "member_expired", "size_mismatch", "consensus", "timeout"
]


class CoalitionState(enum.StrEnum):
    """Whether the instance works (steady) or forms the squad (synchronising: tasks suspended)."""

    STEADY = "steady"
    SYNCHRONISING = "synchronising"


@dataclass(frozen=True)
class CoalitionTransition:
    """The instance entered ``state`` at ``time_s`` because of ``cause``.

    ``squad_size`` is the belief at that moment. On leaving synchronisation, ``duration_s`` is
    how long it lasted; ``cause`` ``"timeout"`` means it ended without consensus.
    """

    time_s: float
    state: CoalitionState
    cause: TransitionCause
    squad_size: int
    duration_s: float | None = None
    detail: str = ""


def _is_real(value: object) -> bool:
    return not isinstance(value, bool) and is_finite(value)


def _is_int(value: object) -> TypeGuard[int]:
    return isinstance(value, int) and not isinstance(value, bool)


class Coalition:
    """The synchronisation protocol of one instance (see the module docstring for the table).

    ``sync_period_s``: interval between Syncs while synchronising. ``consensus_window_s``
    (>= ``sync_period_s``): how long every overheard Sync must agree before leaving.
    ``member_timeout_s`` (> ``sync_period_s``): a member not heard for longer than this no
    longer counts. ``max_sync_s`` (> ``consensus_window_s``): the longest a synchronisation lasts.
    ``holdoff_s``: after a timeout, how long mismatching Syncs are ignored.
    """

    def __init__(
        self,
        local_id: int,
        capability_bits: int,
        *,
        sync_period_s: float,
        consensus_window_s: float,
        member_timeout_s: float,
        max_sync_s: float,
        holdoff_s: float | None = None,
        start_synchronising: bool = True,
    ) -> None:
        if not _is_int(local_id) or local_id < 0:
            raise ConfigError(f"local_id: must be an instance id >= 0, got {local_id!r}")
        holdoff_s = _checked_timing(
            sync_period_s, consensus_window_s, member_timeout_s, max_sync_s, holdoff_s
        )
        self.local_id = local_id
        self.capability_bits = self._checked_bits(capability_bits)
        self.sync_period_s = float(sync_period_s)
        self.consensus_window_s = float(consensus_window_s)
        self.member_timeout_s = float(member_timeout_s)
        self.max_sync_s = float(max_sync_s)
        self.holdoff_s = float(holdoff_s)
        self._start_synchronising = start_synchronising
        self._started = False
        self._now_s = -math.inf
        self._state = CoalitionState.STEADY
        self._members: dict[int, float] = {}  # id -> last heard
        self._sizes: dict[int, int] = {}  # id -> squad size of its last Sync
        self._entered_s = -math.inf
        self._quiet_s = -math.inf
        self._next_sync_s = math.inf
        self._holdoff_until_s = -math.inf
        self._transitions: list[CoalitionTransition] = []

    # -- views ----------------------------------------------------------------------------------
    @property
    def state(self) -> CoalitionState:
        return self._state

    @property
    def suspended(self) -> bool:
        """Whether task execution is suspended (the instance is synchronising)."""
        return self._state is CoalitionState.SYNCHRONISING

    @property
    def squad_size(self) -> int:
        """The believed squad size: this instance plus the members heard within the timeout."""
        return min(MAX_SQUAD_SIZE, 1 + len(self._members))

    def members(self) -> dict[int, float]:
        """The members counted now: id -> when last heard (as of the last call)."""
        return dict(self._members)

    def reported_sizes(self) -> dict[int, int]:
        """The squad size each member stated in its last Sync heard."""
        return dict(self._sizes)

    def sync_message(self) -> dict[str, Any]:
        """The Sync this instance would send now (a ``d2caf.Sync`` message)."""
        return {
            "sender": self.local_id,
            "capability_bits": self.capability_bits,
            "squad_size": self.squad_size,
            "synchronising": self.suspended,
        }

    def take_transitions(self) -> list[CoalitionTransition]:
        """The state changes since the last call (for logs and the world model)."""
        taken, self._transitions = self._transitions, []
        return taken

    def next_event_s(self) -> float:
        """When :meth:`step` next has something to do (a Sync, a timeout, an expiry).

        ``-inf`` before the first call (the instance starts at once), ``inf`` if nothing is due.
        """
        if not self._started:
            return -math.inf
        # the first instant at which a member is silent for more than the timeout
        times = [
            math.nextafter(heard_s + self.member_timeout_s, math.inf)
            for heard_s in self._members.values()
        ]
        if self.suspended:
            times += [
                self._next_sync_s,
                self._quiet_s + self.consensus_window_s,
                self._entered_s + self.max_sync_s,
            ]
        return min(times, default=math.inf)

    # -- inputs ---------------------------------------------------------------------------------
    def set_capabilities(self, capability_bits: int) -> None:
        """The vehicle's capabilities changed (they ride in the next Sync)."""
        self.capability_bits = self._checked_bits(capability_bits)

    def on_heard(self, source: int, now_s: float) -> None:
        """Any message from ``source`` was heard at ``now_s``: it is a member for a while."""
        if not _is_int(source) or source < 0:
            raise UsageError(f"source must be an instance id >= 0, got {source!r}")
        self._advance(now_s)
        if source == self.local_id:
            return  # our own frame echoed back
        known = source in self._members
        self._members[source] = now_s
        if not known:
            self._belief_changed(now_s, "new_member", f"heard {source}")

    def on_sync(self, message: Mapping[str, Any], now_s: float) -> None:
        """A Sync (``sender``, ``capability_bits``, ``squad_size``, ``synchronising``) was heard."""
        sender = message.get("sender")
        size = message.get("squad_size")
        if not _is_int(sender) or sender < 0 or not _is_int(size) or size < 1:
            raise UsageError(f"not a Sync message: {dict(message)!r}")
        self.on_heard(sender, now_s)
        if sender == self.local_id:
            return
        self._sizes[sender] = size
        if size == self.squad_size:
            return
        if self.suspended:
            self._quiet_s = now_s
        elif now_s >= self._holdoff_until_s:
            belief = self.squad_size
            self._enter(now_s, "size_mismatch", f"{sender} says {size}, we believe {belief}")

    def step(self, now_s: float) -> list[dict[str, Any]]:
        """Expire members, leave synchronisation if it is over; the Syncs to broadcast now."""
        self._advance(now_s)
        if self.suspended:
            if now_s - self._entered_s >= self.max_sync_s:
                self._leave(now_s, "timeout", "no consensus within max_sync_s")
                self._holdoff_until_s = now_s + self.holdoff_s
            elif now_s - self._quiet_s >= self.consensus_window_s:
                self._leave(now_s, "consensus", "")
        if self.suspended and now_s >= self._next_sync_s:
            self._next_sync_s = now_s + self.sync_period_s
            return [self.sync_message()]
        return []

    # -- internals --------------------------------------------------------------------------------
    def _checked_bits(self, capability_bits: int) -> int:
        if not _is_int(capability_bits) or capability_bits < 0:
            raise UsageError(f"capability_bits must be an integer >= 0, got {capability_bits!r}")
        return capability_bits

    def _advance(self, now_s: float) -> None:
        if not _is_real(now_s):
            raise UsageError(f"now_s must be a finite time, got {now_s!r}")
        if now_s < self._now_s:
            raise UsageError(f"time went backwards: {now_s} s after {self._now_s} s")
        self._now_s = now_s
        if not self._started:
            self._started = True
            if self._start_synchronising:
                self._enter(now_s, "start", "joining")
        # "More than": a member heard again exactly at its timeout never left.
        expired = [
            m for m, heard_s in self._members.items() if now_s - heard_s > self.member_timeout_s
        ]
        for member in expired:
            del self._members[member]
            self._sizes.pop(member, None)
        if expired:
            names = ", ".join(map(str, sorted(expired)))
            self._belief_changed(now_s, "member_expired", f"not heard: {names}")

    def _belief_changed(self, now_s: float, cause: TransitionCause, detail: str) -> None:
        if self.suspended:
            self._quiet_s = now_s
            self._next_sync_s = now_s  # announce the new belief at once
        else:
            self._enter(now_s, cause, detail)

    def _enter(self, now_s: float, cause: TransitionCause, detail: str) -> None:
        self._state = CoalitionState.SYNCHRONISING
        self._entered_s = self._quiet_s = self._next_sync_s = now_s
        self._transitions.append(
            CoalitionTransition(now_s, self._state, cause, self.squad_size, detail=detail)
        )

    def _leave(self, now_s: float, cause: TransitionCause, detail: str) -> None:
        self._state = CoalitionState.STEADY
        self._next_sync_s = math.inf
        self._transitions.append(
            CoalitionTransition(
                now_s, self._state, cause, self.squad_size, now_s - self._entered_s, detail
            )
        )


def _checked_timing(
    sync_period_s: float,
    consensus_window_s: float,
    member_timeout_s: float,
    max_sync_s: float,
    holdoff_s: float | None,
) -> float:
    """Refuse timings that cannot reach consensus; return the hold-off (default: max_sync_s)."""
    for name, value in (
        ("sync_period_s", sync_period_s),
        ("consensus_window_s", consensus_window_s),
        ("member_timeout_s", member_timeout_s),
        ("max_sync_s", max_sync_s),
    ):
        if not _is_real(value) or value <= 0:
            raise ConfigError(f"{name}: must be a finite number > 0, got {value!r}")
    if consensus_window_s < sync_period_s:
        raise ConfigError(
            f"consensus_window_s: {consensus_window_s} is shorter than sync_period_s"
            f" {sync_period_s}: a window must see at least one Sync of every member"
        )
    if member_timeout_s <= sync_period_s:
        raise ConfigError(
            f"member_timeout_s: {member_timeout_s} must exceed sync_period_s {sync_period_s}"
            " (members would expire between their Syncs)"
        )
    if max_sync_s <= consensus_window_s:
        raise ConfigError(
            f"max_sync_s: {max_sync_s} must exceed consensus_window_s {consensus_window_s}"
        )
    if holdoff_s is None:
        holdoff_s = max_sync_s
    if not _is_real(holdoff_s) or holdoff_s < 0:
        raise ConfigError(f"holdoff_s: must be a finite number >= 0, got {holdoff_s!r}")
    return holdoff_s

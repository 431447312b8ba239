"""Outgoing queues and the frame builder's choice: what rides in the next frame, and why not the rest.

Each message type (its codec key, e.g. ``"d2caf.Status"``) has a :class:`QueuePolicy`: a base
priority, a time to live, a queue limit and an ack policy. :meth:`OutgoingQueues.select` picks
the messages of one frame body so as to maximise their total score within its bits, and names a
:class:`Reason` for every queued message it leaves out. Time is always an argument (``now_s``);
nothing here reads a clock, so the simulator and a vehicle run the same decisions.

The score (after Goby's DCCL queues, where a type's priority grows with the time since it last
had the link)::

    score  = priority * (1 + wait_s / ttl_s)
    wait_s = now_s - (the later of: when the type was last sent,
                                    when a message arrived to find the type's queue empty)

All messages of one type share its score: a type that keeps losing the link to higher priorities
gains one base priority per ttl of waiting, until it wins. A type that simply had nothing to say
does not bank credit (its clock starts when its queue fills again).

Life of a message: :meth:`~OutgoingQueues.push` → (:meth:`~OutgoingQueues.select` →
:meth:`~OutgoingQueues.mark_sent`)… It leaves the queue when it is sent (no ack policy), when
its ack arrives (:meth:`~OutgoingQueues.acknowledge`), when its ttl passes (``EXPIRED``) or when
its type's queue overflows (``QUEUE_FULL``). Losses go to a bounded log (:meth:`dropped`), to
unbounded counters (:meth:`drop_counts`) and, once, into the next selection's ``unsent``.
"""

from __future__ import annotations

import enum
from collections import Counter, deque
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any, Literal

from d2caf.errors import ConfigError, UsageError
from d2caf.link.frame_config import BROADCAST as _BROADCAST
from d2caf.link.knapsack import EXACT_LIMIT, knapsack
from d2caf.numbers import is_finite

__all__ = [
    "BROADCAST",
    "Dropped",
    "Keep",
    "OutgoingQueues",
    "QueuePolicy",
    "Queued",
    "Reason",
    "Selection",
]

BROADCAST = _BROADCAST
"""The destination that means every instance on a link of 6-bit ids (the frame header's all-ones
address); a stream of another id width queues its own
(:attr:`d2caf.link.frames.FrameCodec.broadcast`)."""

Keep = Literal["newest", "oldest"]
"""Which messages a full queue keeps when another one arrives."""

_SCORE_UNIT = 1 << 40
# Scores are quantised to integers relative to the best one, so ties are exact, not float luck.
_DROPPED_LOG = 256


class Reason(enum.StrEnum):
    """Why a queued message is not in a frame (or why it left the queue unsent)."""

    EXPIRED = "expired"
    """Its ttl passed: it left the queue and will never be sent (it may have been sent, unacked)."""
    QUEUE_FULL = "queue_full"
    """It left the queue unsent: its type's ``max_queued`` was reached (see ``QueuePolicy.keep``)."""
    WAITING_ACK = "waiting_ack"
    """It was sent and waits for its ack; it is resent ``resend_after_s`` after its last sending."""
    BLACKOUT = "blackout"
    """The link is in a blackout: no frame goes out, nothing was considered."""
    TOO_BIG = "too_big"
    """It is larger than the whole body capacity of this frame: it could not fit even alone."""
    NOT_THIS_DESTINATION = "not_this_destination"
    """It is addressed elsewhere; this frame goes to another destination (one per frame)."""
    NO_ROOM = "no_room"
    """It fits an empty frame but not in the bits the chosen, higher-scoring messages left."""


def _is_real(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


@dataclass(frozen=True)
class QueuePolicy:
    """How the messages of one type wait, age and leave. Validated on construction.

    ``priority``: base score (> 0) of a message of this type that has not waited.
    ``ttl_s``: how long a message may wait or be resent; past it, it is dropped as ``EXPIRED``.
    ``max_queued``: messages of this type held at once; beyond it ``keep`` decides which go.
    ``ack``: whether a sent message waits for an ack (by frame counter) before it leaves.
    ``resend_after_s``: with ``ack``, an unacked message is sent again after this, until ttl.
    ``keep``: when full, ``"newest"`` drops the oldest queued one (status-like types want the
    latest), ``"oldest"`` refuses the newcomer (commands that must go out in order).
    """

    priority: float = 1.0
    ttl_s: float = 300.0
    max_queued: int = 8
    ack: bool = False
    resend_after_s: float = 60.0
    keep: Keep = "newest"

    def __post_init__(self) -> None:
        for name in ("priority", "ttl_s", "resend_after_s"):
            value = getattr(self, name)
            if not _is_real(value) or not is_finite(value) or value <= 0:
                raise ConfigError(f"{name}: must be a finite number > 0, got {value!r}")
        if not isinstance(self.max_queued, int) or isinstance(self.max_queued, bool):
            raise ConfigError(f"max_queued: must be an integer >= 1, got {self.max_queued!r}")
        if self.max_queued < 1:
            raise ConfigError(f"max_queued: must be an integer >= 1, got {self.max_queued!r}")
        if not isinstance(self.ack, bool):
            raise ConfigError(f"ack: must be true or false, got {self.ack!r}")
        if self.keep not in ("newest", "oldest"):
            raise ConfigError(f"keep: must be 'newest' or 'oldest', got {self.keep!r}")

    @classmethod
    def from_config(cls, data: Mapping[str, Any], *, path: str = "queue") -> QueuePolicy:
        """Build from a configuration mapping; errors start with ``path`` and the field name."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"{path}: must be a mapping, got {type(data).__name__}")
        known = [f.name for f in fields(cls)]
        for name in data:
            if name not in known:
                raise ConfigError(f"{path}.{name}: unknown field; known: {', '.join(known)}")
        try:
            return cls(**data)
        except ConfigError as exc:
            raise ConfigError(f"{path}.{exc}") from None


@dataclass(frozen=True)
class Queued:
    """A snapshot of one queued message."""

    id: int
    key: str
    value: Any
    """The message itself, as pushed (what the codec of ``key`` encodes)."""
    size_bits: int
    destination: int
    pushed_s: float
    expires_s: float
    """It may be sent while ``now_s <= expires_s``."""
    ack: bool
    times_sent: int = 0
    last_sent_s: float | None = None


@dataclass(frozen=True)
class Dropped:
    """A message that left the queue unsent or unacknowledged, and why."""

    id: int
    key: str
    reason: Reason
    at_s: float
    destination: int
    size_bits: int
    times_sent: int
    """Non-zero for an ack-policy message that went out but was never acknowledged."""


@dataclass(frozen=True)
class Selection:
    """What goes into the next frame body, and why every other queued message does not.

    ``chosen`` is in push order (oldest first) and all of it goes to ``destination``.
    ``unsent`` has a reason for every message queued and not chosen, and for every message
    dropped since the previous selection (``EXPIRED``, ``QUEUE_FULL``; also in ``dropped``).
    ``scores`` holds the score of every message that competed for the space (chosen, ``NO_ROOM``
    and ``NOT_THIS_DESTINATION``). ``exact`` is false when the greedy fallback chose.
    """

    now_s: float
    capacity_bits: int
    blackout: bool
    destination: int | None
    chosen: tuple[Queued, ...]
    unsent: Mapping[int, Reason]
    scores: Mapping[int, float]
    dropped: tuple[Dropped, ...]
    exact: bool = True

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(item.id for item in self.chosen)

    @property
    def used_bits(self) -> int:
        return sum(item.size_bits for item in self.chosen)

    @property
    def free_bits(self) -> int:
        return self.capacity_bits - self.used_bits

    @property
    def total_score(self) -> float:
        return sum(self.scores[item.id] for item in self.chosen)


@dataclass
class _Entry:
    id: int
    key: str
    value: Any
    size_bits: int
    destination: int
    pushed_s: float
    policy: QueuePolicy
    times_sent: int = 0
    last_sent_s: float | None = None
    frames: list[int] = field(default_factory=list)

    @property
    def expires_s(self) -> float:
        return self.pushed_s + self.policy.ttl_s

    def waiting_ack(self, now_s: float) -> bool:
        return (
            self.last_sent_s is not None and now_s < self.last_sent_s + self.policy.resend_after_s
        )

    def snapshot(self) -> Queued:
        return Queued(
            id=self.id,
            key=self.key,
            value=self.value,
            size_bits=self.size_bits,
            destination=self.destination,
            pushed_s=self.pushed_s,
            expires_s=self.expires_s,
            ack=self.policy.ack,
            times_sent=self.times_sent,
            last_sent_s=self.last_sent_s,
        )


def _check_time(now_s: float) -> None:
    if not _is_real(now_s) or not is_finite(now_s):
        raise UsageError(f"now_s must be a finite number of seconds, got {now_s!r}")


class OutgoingQueues:
    """The outgoing queues of one link, keyed by message key, and the frame builder's choice.

    ``policies`` gives the policy of each key; other keys get ``default``. Up to ``exact_limit``
    competing messages the choice is an exact 0/1 knapsack over bits; beyond, greedy by score per
    bit. ``dropped_log`` bounds the log of dropped messages (the counters are not bounded).

    :meth:`push`, :meth:`select`, :meth:`acknowledge` and :meth:`expire` first drop what has
    expired by their ``now_s``, so a message's fate depends on the times of events only, not on
    the order the shell happens to call them in.
    """

    def __init__(
        self,
        policies: Mapping[str, QueuePolicy] | None = None,
        default: QueuePolicy = QueuePolicy(),  # frozen, so one shared default is safe
        *,
        exact_limit: int = EXACT_LIMIT,
        dropped_log: int = _DROPPED_LOG,
    ) -> None:
        policies = {} if policies is None else policies
        for key, policy in policies.items():
            if not isinstance(key, str) or not key:
                raise ConfigError(f"policies: keys must be message keys, got {key!r}")
            if not isinstance(policy, QueuePolicy):
                raise ConfigError(f"policies[{key!r}]: must be a QueuePolicy, got {policy!r}")
        if not isinstance(default, QueuePolicy):
            raise ConfigError(f"default: must be a QueuePolicy, got {default!r}")
        if exact_limit < 0:
            raise ConfigError(f"exact_limit: must be >= 0, got {exact_limit!r}")
        if dropped_log < 0:
            raise ConfigError(f"dropped_log: must be >= 0, got {dropped_log!r}")
        self._policies = dict(policies)
        self._default = default
        self._exact_limit = exact_limit
        self._next_id = 1
        self._entries: dict[int, _Entry] = {}  # insertion order is id order
        self._by_key: dict[str, dict[int, None]] = {}  # ordered sets of ids, oldest first
        self._by_frame: dict[int, list[int]] = {}
        self._since_s: dict[str, float] = {}  # start of each type's wait (see the module doc)
        self._reasons: dict[int, Reason] = {}
        self._log: deque[Dropped] = deque(maxlen=dropped_log)
        self._unreported: list[Dropped] = []
        self._counts: Counter[tuple[str, Reason]] = Counter()

    # -- policies and scores ----------------------------------------------------------------------
    def policy(self, key: str) -> QueuePolicy:
        """The policy that applies to messages of ``key``."""
        return self._policies.get(key, self._default)

    def score(self, key: str, *, now_s: float) -> float:
        """The score a message of type ``key`` has at ``now_s`` (the rule in the module doc)."""
        policy = self.policy(key)
        since_s = self._since_s.get(key, now_s)
        # max(): a clock stepped backwards must not give a type less than its base priority
        return policy.priority * (1.0 + max(0.0, now_s - since_s) / policy.ttl_s)

    # -- the queue --------------------------------------------------------------------------------
    def push(
        self,
        key: str,
        value: Any,
        *,
        size_bits: int,
        now_s: float,
        destination: int = BROADCAST,
    ) -> int:
        """Queue one message; returns its id (ids only grow).

        ``size_bits`` is its exact encoded size (``codec.bit_size(value)``). If its type's queue
        is full, ``keep="newest"`` drops the oldest one and ``keep="oldest"`` drops this one at
        once; either way the dropped message is logged as ``QUEUE_FULL``.
        """
        if not isinstance(key, str) or not key:
            raise UsageError(f"key must be a message key, got {key!r}")
        if not isinstance(size_bits, int) or isinstance(size_bits, bool) or size_bits < 1:
            raise UsageError(f"{key}: size_bits must be an integer >= 1, got {size_bits!r}")
        if not isinstance(destination, int) or isinstance(destination, bool) or destination < 0:
            raise UsageError(f"{key}: destination must be an instance id >= 0, got {destination!r}")
        _check_time(now_s)
        self._expire(now_s)
        policy = self.policy(key)
        entry = _Entry(self._next_id, key, value, size_bits, destination, now_s, policy)
        self._next_id += 1
        same = self._by_key.setdefault(key, {})
        if len(same) >= policy.max_queued:
            if policy.keep == "oldest":
                self._record(entry, Reason.QUEUE_FULL, now_s)
                return entry.id
            while len(same) >= policy.max_queued:
                self._remove(self._entries[next(iter(same))], Reason.QUEUE_FULL, now_s)
        elif not same:
            self._since_s[key] = now_s
        self._entries[entry.id] = entry
        same[entry.id] = None
        return entry.id

    def expire(self, now_s: float) -> list[int]:
        """Drop every message whose ttl has passed by ``now_s``; returns their ids.

        They are logged (:meth:`dropped`) and reported as ``EXPIRED`` in the next selection.
        """
        _check_time(now_s)
        return self._expire(now_s)

    def select(
        self,
        now_s: float,
        capacity_bits: int,
        *,
        blackout: bool = False,
        destination: int | None = None,
    ) -> Selection:
        """Choose the messages of the next frame body of ``capacity_bits``.

        Maximises the total score of messages of one destination: ``destination`` if given,
        else whichever destination's best set scores most. Among equal totals the set with the
        best messages wins (higher score, then higher priority, then older). Every message left
        out gets one reason, the first that applies of: ``WAITING_ACK``, ``BLACKOUT``,
        ``TOO_BIG``, ``NOT_THIS_DESTINATION``, ``NO_ROOM``. Nothing is marked sent here.
        """
        _check_time(now_s)
        if not isinstance(capacity_bits, int) or isinstance(capacity_bits, bool):
            raise UsageError(f"capacity_bits must be an integer, got {capacity_bits!r}")
        if capacity_bits < 0:
            raise UsageError(f"capacity_bits must be >= 0, got {capacity_bits!r}")
        self._expire(now_s)
        dropped = tuple(self._unreported)
        self._unreported.clear()
        unsent: dict[int, Reason] = {item.id: item.reason for item in dropped}
        candidates: list[_Entry] = []
        for entry in self._entries.values():
            reason = _left_out(entry, now_s, capacity_bits, blackout, destination)
            if reason is None:
                candidates.append(entry)
            else:
                unsent[entry.id] = reason
        scores = {entry.id: self.score(entry.key, now_s=now_s) for entry in candidates}
        chosen, target, exact = self._choose(candidates, scores, capacity_bits)
        if destination is not None:
            target = destination
        chosen_ids = {entry.id for entry in chosen}
        for entry in candidates:
            if entry.id not in chosen_ids:
                same_target = entry.destination == target
                unsent[entry.id] = Reason.NO_ROOM if same_target else Reason.NOT_THIS_DESTINATION
        self._reasons = {i: r for i, r in unsent.items() if i in self._entries}
        return Selection(
            now_s=now_s,
            capacity_bits=capacity_bits,
            blackout=blackout,
            destination=target,
            chosen=tuple(entry.snapshot() for entry in sorted(chosen, key=lambda e: e.id)),
            unsent=MappingProxyType(unsent),
            scores=MappingProxyType(scores),
            dropped=dropped,
            exact=exact,
        )

    def mark_sent(self, selection: Selection, *, frame_counter: int, now_s: float) -> None:
        """Record that ``selection`` went out in frame ``frame_counter`` at ``now_s``.

        Each sent type's wait restarts. Messages without ack leave the queue; ack-policy ones
        wait for :meth:`acknowledge` of this frame (or of an earlier one they rode in) and are
        resent after ``resend_after_s``. Messages that left the queue since the selection are
        skipped. Frame counters must not repeat within a ttl.
        """
        _check_time(now_s)
        for item in selection.chosen:
            entry = self._entries.get(item.id)
            if entry is None or frame_counter in entry.frames:
                continue
            self._since_s[entry.key] = now_s
            if entry.policy.ack:
                entry.times_sent += 1
                entry.last_sent_s = now_s
                entry.frames.append(frame_counter)
                self._by_frame.setdefault(frame_counter, []).append(entry.id)
                self._reasons[entry.id] = Reason.WAITING_ACK
            else:
                self._remove(entry, None, now_s)

    def acknowledge(self, frame_counter: int, *, now_s: float) -> list[int]:
        """The frame ``frame_counter`` was received: its ack-policy messages are done.

        Returns their ids (ascending); they leave the queue. An ack that arrives after a
        message's ttl finds it already dropped as ``EXPIRED``.
        """
        _check_time(now_s)
        self._expire(now_s)
        ids = self._by_frame.pop(frame_counter, [])
        done = sorted(i for i in ids if i in self._entries)
        for i in done:
            self._remove(self._entries[i], None, now_s)
        return done

    # -- views ----------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, message_id: object) -> bool:
        return message_id in self._entries

    def pending(self) -> tuple[Queued, ...]:
        """Every queued message (waiting or sent and waiting for its ack), oldest first."""
        return tuple(entry.snapshot() for entry in self._entries.values())

    def reasons(self) -> dict[int, Reason]:
        """The latest reason of every queued message left out of a selection or waiting for ack.

        Messages pushed since the last selection, and not yet considered, have none.
        """
        return dict(self._reasons)

    def dropped(self) -> tuple[Dropped, ...]:
        """The most recent messages that left the queue unsent or unacked, oldest first."""
        return tuple(self._log)

    def drop_counts(self) -> dict[tuple[str, Reason], int]:
        """How many messages of each key were dropped for each reason, since the start."""
        return dict(self._counts)

    # -- internals --------------------------------------------------------------------------------
    def _expire(self, now_s: float) -> list[int]:
        gone = [e for e in self._entries.values() if now_s > e.expires_s]
        for entry in gone:
            self._remove(entry, Reason.EXPIRED, now_s)
        return [entry.id for entry in gone]

    def _remove(self, entry: _Entry, reason: Reason | None, now_s: float) -> None:
        del self._entries[entry.id]
        del self._by_key[entry.key][entry.id]
        self._reasons.pop(entry.id, None)
        for counter in entry.frames:
            riders = self._by_frame.get(counter)
            if riders is not None:
                riders.remove(entry.id)
                if not riders:
                    del self._by_frame[counter]
        if reason is not None:
            self._record(entry, reason, now_s)

    def _record(self, entry: _Entry, reason: Reason, now_s: float) -> None:
        item = Dropped(
            id=entry.id,
            key=entry.key,
            reason=reason,
            at_s=now_s,
            destination=entry.destination,
            size_bits=entry.size_bits,
            times_sent=entry.times_sent,
        )
        self._log.append(item)
        self._unreported.append(item)
        self._counts[entry.key, reason] += 1

    def _choose(
        self, candidates: list[_Entry], scores: Mapping[int, float], capacity_bits: int
    ) -> tuple[list[_Entry], int | None, bool]:
        """The best set of one destination, that destination, and whether the solver was exact."""
        if not candidates:
            return [], None, True
        top = max(scores.values())
        units = {i: max(1, round(s / top * _SCORE_UNIT)) for i, s in scores.items()}
        # preference order: higher score, then higher priority, then older
        ranked = sorted(candidates, key=lambda e: (-units[e.id], -e.policy.priority, e.id))
        rank = {entry.id: n for n, entry in enumerate(ranked)}
        groups: dict[int, list[_Entry]] = {}
        for entry in ranked:
            groups.setdefault(entry.destination, []).append(entry)
        best: tuple[int, int] | None = None
        result: tuple[list[_Entry], int | None, bool] = ([], None, True)
        for target, group in groups.items():
            sizes = [entry.size_bits for entry in group]
            values = [units[entry.id] for entry in group]
            picked, exact = knapsack(sizes, values, capacity_bits, self._exact_limit)
            chosen = [group[n] for n in picked]
            # the larger total wins; on a tie, the set holding the most preferred message
            key = (sum(values[n] for n in picked), -min(rank[e.id] for e in chosen))
            if best is None or key > best:
                best, result = key, (chosen, target, exact)
        return result


def _left_out(
    entry: _Entry, now_s: float, capacity_bits: int, blackout: bool, destination: int | None
) -> Reason | None:
    """Why ``entry`` cannot be in the next frame whatever else is chosen (None: it can)."""
    if entry.waiting_ack(now_s):
        return Reason.WAITING_ACK
    if blackout:
        return Reason.BLACKOUT
    if entry.size_bits > capacity_bits:
        return Reason.TOO_BIG
    if destination is not None and entry.destination != destination:
        return Reason.NOT_THIS_DESTINATION
    return None

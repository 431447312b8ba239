"""CBBA, the consensus-based bundle algorithm, as a peer allocator (plugin ``cbba``).

After Choi, Brunet and How, "Consensus-Based Decentralized Auctions for Robust Task Allocation",
IEEE Transactions on Robotics 25(4), 2009. Each member alternates two phases:

1. **Bundle construction.** It adds to its bundle, one at a time and up to ``max_bundle``, the
   task with the best marginal score among those on which its score beats the winning bid it
   knows, inserting each at the best place of its path. The score is **when the vehicle would be
   done** with the task, its path so far included (earlier is better; ticks of 8 s): a
   makespan-oriented score (the member that would be free soonest wins, as the min-min auction
   does), not a sum of costs, which would load the fastest vehicle with everything. It has the
   diminishing marginal gain the paper's convergence needs: with straight-line transits
   (triangle inequality) and work times that are not negative, inserting a task into a longer
   path (the same path with more tasks, in the same order) never finishes it earlier.
2. **Consensus.** What a teammate believes of each task's winner is merged by the paper's
   decision table (:mod:`d2caf.allocation.cbba_consensus`); a member outbid on a task of its
   bundle drops it and every task it added after it (their scores counted on it).

A member starts the first task of its path once it has held it for ``settle_periods`` (its
teammates have heard its bid), and then claims it with the usual ``TaskUpdate``: a held task
leaves the auction, and the TaskManager's merge order settles two claims made at once. So does a
task a live teammate's Status says it runs, whatever the bundles said: the claim may be lost.

**On the link** (``d2caf.CbbaBundle``, ``d2caf.CbbaWinners``): a member sends its own bundle
(up to three bids, each a task id and a done time quantised to 8 s: at most 11 bytes) when it
changed, again when a teammate's bundle shows it missed it (it bids for a task the own bundle
wins with a better bid), then every ``refresh_periods``, and never more often than every
``min_send_periods``. The bundle is the sender's whole claim: a task it no
longer lists it no longer wins. When a bundle heard contradicts a better bid of a third member,
the hearer relays that bid (``CbbaWinners``, at most two, with the age of its news), at the same
bounded rate. Messages are idempotent (a repeat changes nothing), may be lost (the refresh says
it again), and a member not heard within ``alive_periods`` loses its bids.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from d2caf.adapter import Prediction
from d2caf.allocation.base import (
    HELD_STATES,
    TRACE_RECORDS,
    AllocationView,
    Allocator,
    AllocatorMessage,
    Decision,
    DecisionKind,
    needs_doing,
)
from d2caf.allocation.cbba_consensus import NO_BID, TICK_S, Bid, apply, outbids, resolve
from d2caf.allocation.solo import keep_or_leave
from d2caf.errors import ConfigError, D2cafError, DecodeError
from d2caf.parameters import Parameter, Parameters, declares
from d2caf.tasks import Task, TaskId
from d2caf.validation import Integer, Real

__all__ = [
    "BUNDLE_KEY",
    "CBBA_PARAMETERS",
    "WINNERS_KEY",
    "CbbaAllocator",
    "cbba_allocator",
    "message_bits",
    "tick_from_wire",
]

BUNDLE_KEY = "d2caf.CbbaBundle"
WINNERS_KEY = "d2caf.CbbaWinners"
_TICK_WRAP = 2048
"""``done_tick`` is sent modulo this (11 bits): a window of 2048 x 8 s, about 4.5 h."""
_TICK_BEHIND = 512
"""A tick heard is placed within [now - 512, now + 1536) ticks: an hour behind, 3.4 h ahead."""
_MAX_WINNERS = 2
_AGE_MAX_S = 450.0
_HEADER_BITS = 5
_COUNT_BITS = 2
_BID_BITS = 27
_WINNER_BITS = _BID_BITS + 6 + 4


def message_bits(key: str, message: Mapping[str, Any]) -> int:
    """The encoded size in bits of a CBBA message (its header included), as the d2caf codec set
    packs it: what the testbed counts."""
    if key == BUNDLE_KEY:
        return _HEADER_BITS + _COUNT_BITS + _BID_BITS * len(message["bids"])
    return _HEADER_BITS + _COUNT_BITS + _WINNER_BITS * len(message["winners"])


def tick_of(time_s: float) -> int:
    """The squad-clock tick of a time."""
    return math.ceil(time_s / TICK_S)


def tick_from_wire(wire: int, now_s: float) -> int:
    """The tick a ``done_tick`` heard at ``now_s`` stands for (see :data:`_TICK_BEHIND`)."""
    now_tick = tick_of(now_s)
    return now_tick - _TICK_BEHIND + (wire - now_tick + _TICK_BEHIND) % _TICK_WRAP


def _wire(tick: int, now_s: float) -> int:
    """A tick as sent: clamped into the window a receiver can place, modulo the wrap."""
    now_tick = tick_of(now_s)
    tick = min(max(tick, now_tick - _TICK_BEHIND + 1), now_tick + _TICK_WRAP - _TICK_BEHIND - 1)
    return tick % _TICK_WRAP


@dataclass
class _Heard:
    """A CBBA message as heard: its sender, the time, and its winners per task; ``whole``: it is
    the sender's bundle (every task it wins); ``times``: when each winner's news is from."""

    source: int
    now_s: float
    beliefs: dict[TaskId, Bid]
    whole: bool
    times: dict[int, float] = field(default_factory=dict)


def _decode(source: int, key: str, message: Mapping[str, Any], now_s: float) -> _Heard | None:
    beliefs: dict[TaskId, Bid] = {}
    times: dict[int, float] = {source: now_s}
    if key == BUNDLE_KEY:
        for bid in message["bids"]:
            task_id = TaskId.from_message(bid["task_id"])
            beliefs[task_id] = Bid(source, tick_from_wire(int(bid["done_tick"]), now_s))
        return _Heard(source, now_s, beliefs, True, times)
    if key != WINNERS_KEY:
        return None
    for entry in message["winners"]:
        winner = int(entry["winner"])
        bid = entry["bid"]
        task_id = TaskId.from_message(bid["task_id"])
        tick = tick_from_wire(int(bid["done_tick"]), now_s)
        beliefs[task_id] = Bid(winner, tick) if winner else NO_BID
        if winner and winner != source:
            age_s = float(entry.get("age_s") or 0.0)
            times[winner] = max(times.get(winner, -math.inf), now_s - age_s)
    return _Heard(source, now_s, beliefs, False, times)


class CbbaAllocator(Allocator):
    """CBBA (see the module documentation)."""

    key = "cbba"
    message_keys = frozenset({BUNDLE_KEY, WINNERS_KEY})

    def __init__(
        self,
        *,
        max_bundle: int = 3,
        alive_periods: float = 6.0,
        settle_periods: float = 0.25,
        min_send_periods: float = 0.5,
        refresh_periods: float = 5.0,
        repeat_periods: float | None = None,
        warmup_periods: float = 0.0,
        give_up_factor: float = 3.0,
        trace_records: int = 64,
    ) -> None:
        super().__init__(trace_records=trace_records)
        self.max_bundle = max_bundle
        self.alive_periods = alive_periods
        self.settle_periods = settle_periods
        self.min_send_periods = min_send_periods
        self.refresh_periods = refresh_periods
        self.repeat_periods = repeat_periods
        self.warmup_periods = warmup_periods
        self.give_up_factor = give_up_factor
        self.beliefs: dict[TaskId, Bid] = {}
        """Per task, its winner and winning bid as this member believes them."""
        self.times: dict[int, float] = {}
        """Per member, when the newest news from it was heard."""
        self.bundle: list[TaskId] = []
        """The own bundle, in the order the tasks were added."""
        self.path: list[TaskId] = []
        """The same tasks in the order the vehicle would do them."""
        self._me = 0
        self._period_s = 60.0
        self._first_s: float | None = None
        self._won_s: dict[TaskId, float] = {}
        self._inbox: list[_Heard] = []
        self._relay: dict[TaskId, None] = {}
        """Tasks whose winner to relay (a dict: in the order asked for)."""
        self._sent_bundle: tuple[tuple[TaskId, int], ...] | None = None
        self._sent_s = -math.inf
        self._repeat_due_s: float | None = None
        self._relay_sent_s = -math.inf
        self._predicted: dict[TaskId, float] = {}

    # -- the link ----------------------------------------------------------------------------------
    def hear(self, source: int, key: str, message: Mapping[str, Any], now_s: float) -> None:
        """A bundle or relayed winners of ``source``: kept until the next decision (it needs the
        own id, known from the view). A malformed one is refused whole, with what is wrong."""
        try:
            heard = _decode(source, key, message, now_s)
        except (KeyError, TypeError, ValueError, D2cafError) as exc:
            raise DecodeError(f"{key} from {source}: malformed: {exc!r}") from exc
        if heard is not None:
            self._inbox.append(heard)

    def outgoing(self, now_s: float) -> list[AllocatorMessage]:
        out: list[AllocatorMessage] = []
        gap_s = self.min_send_periods * self._period_s
        current = tuple((task_id, self.beliefs[task_id].done_tick) for task_id in self.bundle)
        changed = current != self._sent_bundle
        due = (
            changed
            or (self._repeat_due_s is not None and now_s >= self._repeat_due_s)
            or (bool(current) and now_s - self._sent_s >= self.refresh_periods * self._period_s)
        )
        if due and now_s - self._sent_s >= gap_s and self._first_s is not None:
            bids = [
                {"task_id": task_id.to_message(), "done_tick": _wire(tick, now_s)}
                for task_id, tick in current
            ]
            message = {"bids": bids}
            out.append(AllocatorMessage(BUNDLE_KEY, message, message_bits(BUNDLE_KEY, message)))
            repeat = self.repeat_periods
            self._repeat_due_s = (
                now_s + repeat * self._period_s if changed and repeat is not None else None
            )
            self._sent_bundle, self._sent_s = current, now_s
        if self._relay and now_s - self._relay_sent_s >= gap_s:
            relay = self._relay_message(now_s)
            if relay is not None:
                out.append(relay)
                self._relay_sent_s = now_s
        return out

    def _relay_message(self, now_s: float) -> AllocatorMessage | None:
        """The winners to relay, as believed now (a belief that changed since the relay was
        asked for is said as it is now; one that became the own bid or none is not said)."""
        winners: list[dict[str, Any]] = []
        for task_id in list(self._relay):
            if len(winners) == _MAX_WINNERS:
                break
            del self._relay[task_id]
            bid = self.beliefs.get(task_id, NO_BID)
            if bid.none or bid.winner == self._me:
                continue
            news_s = self.times.get(bid.winner, now_s)
            winners.append(
                {
                    "bid": {
                        "task_id": task_id.to_message(),
                        "done_tick": _wire(bid.done_tick, now_s),
                    },
                    "winner": bid.winner,
                    "age_s": min(_AGE_MAX_S, max(0.0, now_s - news_s)),
                }
            )
        if not winners:
            return None
        message = {"winners": winners}
        return AllocatorMessage(WINNERS_KEY, message, message_bits(WINNERS_KEY, message))

    # -- deciding ------------------------------------------------------------------------------------
    def decide(self, view: AllocationView) -> list[Decision]:
        now, me = view.now_s, view.vehicle_id
        self._me, self._period_s = me, view.announcement_period_s
        if self._first_s is None:
            self._first_s = now
        self._consensus(self._live(view), now)
        live = self._live(view)  # with the senders just heard
        biddable = self._prune(view, live)
        out: list[Decision] = []
        running = view.running_task
        if running is not None:
            decision = self._keep_or_leave(view, running)
            out.append(decision)
            if decision.kind is not DecisionKind.KEEP:
                running = None
        self._build(view, biddable, running)
        if running is None and self.path:
            start = self._start(view, live)
            if start is not None:
                out.append(start)
        return out

    def _live(self, view: AllocationView) -> set[int]:
        window_s = self.alive_periods * view.announcement_period_s
        live = {
            mate.vehicle_id
            for mate in view.teammates
            if mate.alive and view.now_s - mate.last_heard_s <= window_s
        }
        return live | {
            member
            for member, heard_s in self.times.items()
            if view.now_s - heard_s <= window_s and member != view.vehicle_id
        }

    def _consensus(self, live: set[int], now_s: float) -> None:
        """Merge every message heard since the last decision, in the order heard."""
        me = self._me
        for heard in self._inbox:
            sender_times = dict(heard.times)
            tasks = set(heard.beliefs)
            if heard.whole:  # the bundle is the sender's whole claim
                tasks |= {t for t, bid in self.beliefs.items() if bid.winner == heard.source}
            for task_id in sorted(tasks):
                theirs = heard.beliefs.get(task_id, NO_BID)
                mine = self.beliefs.get(task_id, NO_BID)
                after = apply(
                    resolve(me, heard.source, theirs, mine, sender_times, self.times), theirs, mine
                )
                self._set(task_id, after)
                if (
                    theirs.winner == heard.source
                    and not after.none
                    and after.winner not in (heard.source, me)
                    and (after.winner in live or after.winner in self.times)
                ):
                    # the sender missed a better bid: tell it (the own bundle tells it ours)
                    self._relay[task_id] = None
                elif theirs.winner == heard.source and after.winner == me:
                    self._repeat_due_s = now_s  # it missed the own bundle: say it again
            for member, news_s in sender_times.items():
                if member != me:
                    self.times[member] = max(self.times.get(member, -math.inf), news_s)
        self._inbox.clear()
        self._release(now_s)

    def _set(self, task_id: TaskId, bid: Bid) -> None:
        if bid.none:
            self.beliefs.pop(task_id, None)
        else:
            self.beliefs[task_id] = bid

    def _release(self, now_s: float) -> None:
        """Outbid on a task of the bundle: drop it and every task added after it (the paper's
        release: their scores were counted on it)."""
        for index, task_id in enumerate(self.bundle):
            if self.beliefs.get(task_id, NO_BID).winner != self._me:
                for later in self.bundle[index + 1 :]:
                    if self.beliefs.get(later, NO_BID).winner == self._me:
                        self.beliefs.pop(later, None)
                dropped = set(self.bundle[index:])
                self.bundle = self.bundle[:index]
                self.path = [t for t in self.path if t not in dropped]
                self.trace.event(
                    now_s,
                    task_id,
                    "outbid",
                    f"outbid: released {len(dropped)} task(s) of the bundle",
                )
                return

    def _prune(self, view: AllocationView, live: set[int]) -> dict[TaskId, Task]:
        """Forget what is out of the auction (done, held by a live member, unknown) and the bids
        of members gone silent; the tasks the own vehicle could bid on."""
        me = view.vehicle_id
        biddable: dict[TaskId, Task] = {}
        out_of_auction: set[TaskId] = set()
        # a live teammate's Status saying it runs a task is a claim too: its TaskUpdate (sent
        # once) may be lost, and a bundle no longer lists the task its sender started
        running_elsewhere = {
            mate.current_task
            for mate in view.teammates
            if mate.current_task is not None and mate.vehicle_id in live
        }
        for task in view.tasks:
            held = task.state in HELD_STATES and task.vehicle is not None
            if (
                not needs_doing(task)
                or (held and (task.vehicle in live or task.vehicle == me))
                or task.id in running_elsewhere
            ):
                out_of_auction.add(task.id)
                continue
            prediction = view.own_predictions.get(task.id)
            if (
                task.task_type in view.capabilities
                and prediction is not None
                and prediction.feasible
            ):
                biddable[task.id] = task
        for task_id, bid in list(self.beliefs.items()):
            if task_id in out_of_auction or (bid.winner != me and bid.winner not in live):
                del self.beliefs[task_id]
        for task_id in list(self.bundle):
            if task_id not in biddable:
                self.beliefs.pop(task_id, None)
        self.bundle = [t for t in self.bundle if t in biddable]
        self.path = [t for t in self.path if t in biddable]
        return biddable

    def _keep_or_leave(self, view: AllocationView, running: TaskId) -> Decision:
        decision = keep_or_leave(
            view,
            running,
            self._predicted,
            give_up_factor=self.give_up_factor,
            noun="",
            kept="cbba: on it",
        )
        return decision if decision.kind is DecisionKind.KEEP else self._log(view.now_s, decision)

    # -- phase 1 --------------------------------------------------------------------------------------
    def _build(
        self, view: AllocationView, biddable: Mapping[TaskId, Task], running: TaskId | None
    ) -> None:
        """Add tasks to the bundle while one scores better than its winning bid."""
        origin = _Origin.of(view, running, self._predicted)
        if origin is None:
            return
        legs = _Legs(view, origin)
        while len(self.bundle) < self.max_bundle:
            best: tuple[Bid, TaskId, int] | None = None
            for task_id, task in biddable.items():
                if task_id in self.bundle:
                    continue
                placed = legs.best_insertion(self.path, task, biddable)
                if placed is None:
                    continue
                done_s, position = placed
                score = Bid(self._me, tick_of(done_s))
                if not outbids(score, self.beliefs.get(task_id, NO_BID)):
                    continue
                if best is None or (score.done_tick, task_id) < (best[0].done_tick, best[1]):
                    best = (score, task_id, position)
            if best is None:
                return
            score, task_id, position = best
            self.bundle.append(task_id)
            self.path.insert(position, task_id)
            self.beliefs[task_id] = score
            self._won_s[task_id] = view.now_s
            self.trace.event(
                view.now_s,
                task_id,
                "bid",
                f"bid: done at {score.done_tick * TICK_S:.0f} s, place {position}",
            )

    def _start(self, view: AllocationView, live: set[int]) -> Decision | None:
        now, period = view.now_s, view.announcement_period_s
        if self._first_s is None or now - self._first_s < self.warmup_periods * period:
            return None  # listen first: hear the squad's bids before acting on one's own
        first = self.path[0]
        won_s = self._won_s.get(first, now)
        if live and now - won_s < self.settle_periods * period:
            return None  # let the teammates hear the bid, and outbid it if they can
        prediction = view.own_predictions[first]
        self._predicted[first] = prediction.duration_s
        self.bundle.remove(first)
        self.path.pop(0)
        self.beliefs.pop(first, None)
        reason = (
            f"cbba: first of its path ({len(self.path)} more), done in "
            f"{prediction.duration_s:.0f} s, {len(live)} live teammate(s)"
        )
        return self._log(now, Decision(DecisionKind.START, first, reason, prediction.duration_s))


@dataclass(frozen=True)
class _Origin:
    """Where and when the own vehicle's path starts: here and now, or where and when the running
    task ends."""

    east_m: float
    north_m: float
    time_s: float

    @staticmethod
    def of(
        view: AllocationView, running: TaskId | None, predicted: Mapping[TaskId, float]
    ) -> _Origin | None:
        if view.own_position is None:
            return None
        if running is None:
            return _Origin(view.own_position[0], view.own_position[1], view.now_s)
        task = view.task(running)
        if task is None:
            return None
        started = view.own_progress.started_s
        left_s = predicted.get(running, 0.0) - (0.0 if started is None else view.now_s - started)
        return _Origin(task.east_m, task.north_m, view.now_s + max(0.0, left_s))


class _Legs:
    """Leg durations of the own vehicle's path, from the view's predictions and estimate."""

    def __init__(self, view: AllocationView, origin: _Origin) -> None:
        self.view = view
        self.origin = origin
        self._cache: dict[tuple[TaskId | None, TaskId], float] = {}

    def leg_s(self, start: Task | None, task: Task) -> float:
        key = (None if start is None else start.id, task.id)
        cached = self._cache.get(key)
        if cached is not None:
            return cached
        view, origin = self.view, self.origin
        prediction: Prediction | None
        if start is None and origin.time_s == view.now_s:
            prediction = view.own_predictions.get(task.id)
        elif view.estimate is not None:
            east, north = (
                (origin.east_m, origin.north_m) if start is None else (start.east_m, start.north_m)
            )
            prediction = view.estimate(view.vehicle_id, east, north, task)
        else:
            prediction = None
        value = (
            prediction.duration_s if prediction is not None and prediction.feasible else math.inf
        )
        self._cache[key] = value
        return value

    def best_insertion(
        self, path: Sequence[TaskId], task: Task, tasks: Mapping[TaskId, Task]
    ) -> tuple[float, int] | None:
        """When the path would end with ``task`` inserted at its best place, and that place."""
        stops = [tasks[t] for t in path]
        best: tuple[float, int] | None = None
        for position in range(len(stops) + 1):
            order = [*stops[:position], task, *stops[position:]]
            total, previous = self.origin.time_s, None
            for stop in order:
                total += self.leg_s(previous, stop)
                previous = stop
            if math.isfinite(total) and (best is None or total < best[0]):
                best = (total, position)
        return best


CBBA_PARAMETERS = Parameters(
    Parameter(
        "max_bundle",
        Integer(at_least=1, at_most=3),
        3,
        "tasks a member bids for at once (at most 3: one CbbaBundle)",
    ),
    Parameter(
        "alive_periods",
        Real(above=0),
        6.0,
        "a member not heard within this many periods loses its bids",
    ),
    Parameter(
        "settle_periods",
        Real(at_least=0),
        0.25,
        "a task is started once held this long in the bundle",
    ),
    Parameter(
        "min_send_periods",
        Real(above=0),
        0.5,
        "at most one CbbaBundle (and one CbbaWinners) per this many periods",
    ),
    Parameter(
        "refresh_periods",
        Real(above=0),
        5.0,
        "an unchanged bundle is said again every this many periods",
    ),
    Parameter(
        "repeat_periods",
        Real(above=0),
        None,
        "a changed bundle is said once more this many periods later (none: only when a "
        "teammate's bundle shows it missed it)",
    ),
    Parameter(
        "warmup_periods",
        Real(at_least=0),
        0.0,
        "a member that just started listens this long before it starts a task",
    ),
    Parameter(
        "give_up_factor",
        Real(above=1),
        3.0,
        "give a task up when it takes this many times its prediction",
    ),
    TRACE_RECORDS,
)
"""The parameters of the ``cbba`` plugin (windows are multiples of the announcement period)."""


@declares(CBBA_PARAMETERS)
def cbba_allocator(params: Mapping[str, Any]) -> CbbaAllocator:
    """Plugin ``cbba`` (:data:`CBBA_PARAMETERS`)."""
    values = CBBA_PARAMETERS.validate(params, "allocator", error=ConfigError)
    return CbbaAllocator(**values)

"""The discrete-event simulation kernel: a virtual clock, an event heap, seeded streams, a log.

A :class:`Simulation` runs callbacks at virtual times. Events are kept in a heap ordered by
``(time, sequence)``; the sequence number is the order of scheduling, so events due at the same
time run in the order they were scheduled, every time. :meth:`Simulation.run` goes as fast as
the CPU allows, or paced at ``pace`` times real time: the only place a wall clock is read, and
the clock and the sleep are parameters so that tests inject their own.

Randomness: :meth:`Simulation.rng` gives one ``random.Random`` per component name, seeded from a
hash of the scenario seed and the name, so that adding a component (or drawing more numbers in
one) does not change the draws of another. Together with the ordering rule, a scenario and a
seed give the same :meth:`Simulation.event_log` every time.
"""

from __future__ import annotations

import hashlib
import heapq
import math
import random
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from d2caf.errors import UsageError
from d2caf.numbers import is_finite

__all__ = ["EventHandle", "LogRecord", "Simulation", "derive_seed"]


def derive_seed(seed: int, component: str) -> int:
    """A 64-bit seed for ``component``'s stream, independent of every other name's."""
    digest = hashlib.sha256(f"d2caf-sitl:{seed}:{component}".encode()).digest()
    return int.from_bytes(digest[:8], "big")


@dataclass(frozen=True)
class LogRecord:
    """One entry of the event log: when, what kind, and the fields given."""

    time_s: float
    kind: str
    fields: Mapping[str, Any]

    def as_tuple(self) -> tuple[float, str, dict[str, Any]]:
        return (self.time_s, self.kind, dict(self.fields))


class EventHandle:
    """A scheduled event (one-shot or periodic); :meth:`cancel` stops it."""

    __slots__ = ("cancelled", "label", "period_s", "start_s")

    def __init__(self, label: str, period_s: float | None, start_s: float) -> None:
        self.label = label
        self.period_s = period_s
        self.start_s = start_s
        self.cancelled = False

    def cancel(self) -> None:
        self.cancelled = True

    def __repr__(self) -> str:
        state = " cancelled" if self.cancelled else ""
        return f"<EventHandle {self.label!r}{state}>"


# heap entry: (time, sequence, handle, callback, occurrence index of a periodic event)
_Entry = tuple[float, int, EventHandle, Callable[[], object], int]


def _check_time(value: float, name: str) -> None:
    if isinstance(value, bool) or not is_finite(value):
        raise UsageError(f"{name}: {value!r} is not a finite number")


class Simulation:
    """A virtual clock and an event queue; see the module documentation.

    ``trace=True`` logs every event run (kind ``"event"`` with its label), which makes the log
    an exact record of the schedule.
    """

    def __init__(self, seed: int = 0, *, trace: bool = False) -> None:
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise UsageError(f"seed: {seed!r} is not an integer")
        self.seed = seed
        self.trace = trace
        self._now = 0.0
        self._heap: list[_Entry] = []
        self._sequence = 0
        self._streams: dict[str, random.Random] = {}
        self._log: list[LogRecord] = []
        self._stopped = False
        self.events_run = 0

    # -- clock and queue --------------------------------------------------------------------------
    @property
    def now_s(self) -> float:
        """The virtual time, seconds since the start of the run."""
        return self._now

    @property
    def pending(self) -> int:
        """Events in the queue (cancelled ones included until they come due)."""
        return len(self._heap)

    def next_event_s(self) -> float | None:
        """The time of the next live event, or ``None``."""
        while self._heap and self._heap[0][2].cancelled:
            heapq.heappop(self._heap)
        return self._heap[0][0] if self._heap else None

    def _push(
        self, at_s: float, handle: EventHandle, callback: Callable[[], object], k: int
    ) -> None:
        heapq.heappush(self._heap, (float(at_s), self._sequence, handle, callback, k))
        self._sequence += 1

    def schedule(
        self, at_s: float, callback: Callable[[], object], *, label: str = ""
    ) -> EventHandle:
        """Run ``callback()`` at virtual time ``at_s`` (not in the past)."""
        _check_time(at_s, "at_s")
        if at_s < self._now:
            raise UsageError(f"at_s: {at_s} is before the present time {self._now}")
        handle = EventHandle(label, None, float(at_s))
        self._push(at_s, handle, callback, 0)
        return handle

    def after(
        self, delay_s: float, callback: Callable[[], object], *, label: str = ""
    ) -> EventHandle:
        """Run ``callback()`` ``delay_s`` seconds from now."""
        _check_time(delay_s, "delay_s")
        if delay_s < 0:
            raise UsageError(f"delay_s: {delay_s} is negative")
        return self.schedule(self._now + delay_s, callback, label=label)

    def every(
        self,
        period_s: float,
        callback: Callable[[], object],
        *,
        label: str = "",
        start_s: float = 0.0,
    ) -> EventHandle:
        """Run ``callback()`` at ``start_s + k * period_s`` for k = 0, 1, ... until cancelled.

        Times are computed from ``k`` (not accumulated), so they do not drift. A ``start_s`` in
        the past starts at the first occurrence not before now.
        """
        _check_time(period_s, "period_s")
        _check_time(start_s, "start_s")
        if period_s <= 0:
            raise UsageError(f"period_s: {period_s} is not positive")
        k = 0 if start_s >= self._now else math.ceil((self._now - start_s) / period_s)
        handle = EventHandle(label, float(period_s), float(start_s))
        self._push(start_s + k * period_s, handle, callback, k)
        return handle

    def stop(self) -> None:
        """Make the current :meth:`run` return after the event being run."""
        self._stopped = True

    # -- running ----------------------------------------------------------------------------------
    def run(
        self,
        until_s: float,
        *,
        pace: float | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], object] = time.sleep,
    ) -> int:
        """Run every event due at or before ``until_s``; then the clock reads ``until_s``.

        With ``pace=N`` the run waits so that virtual time advances ``N`` times as fast as
        ``clock()`` (seconds); without it, ``clock`` and ``sleep`` are never called. Returns the
        number of events run. A :meth:`stop` from a callback ends the run early, the clock
        staying at that event's time.
        """
        _check_time(until_s, "until_s")
        if until_s < self._now:
            raise UsageError(f"until_s: {until_s} is before the present time {self._now}")
        if pace is not None:
            _check_time(pace, "pace")
            if pace <= 0:
                raise UsageError(f"pace: {pace} is not positive")
        wall0 = clock() if pace is not None else 0.0
        virtual0 = self._now
        self._stopped = False
        count = 0
        while not self._stopped:
            at = self.next_event_s()
            if at is None or at > until_s:
                break
            if pace is not None:
                self._wait(wall0 + (at - virtual0) / pace, clock, sleep)
            self._run_one()
            count += 1
        if not self._stopped:
            if pace is not None:
                self._wait(wall0 + (until_s - virtual0) / pace, clock, sleep)
            self._now = float(until_s)
        return count

    @staticmethod
    def _wait(
        wall_target: float, clock: Callable[[], float], sleep: Callable[[float], object]
    ) -> None:
        delay = wall_target - clock()
        if delay > 0:
            sleep(delay)

    def _run_one(self) -> None:
        at, _, handle, callback, k = heapq.heappop(self._heap)
        self._now = at
        if handle.period_s is not None:
            self._push(handle.start_s + (k + 1) * handle.period_s, handle, callback, k + 1)
        if self.trace:
            self.log("event", label=handle.label)
        self.events_run += 1
        callback()

    # -- randomness and the log ---------------------------------------------------------------------
    def rng(self, component: str) -> random.Random:
        """The random stream of ``component`` (the same object on every call)."""
        if not isinstance(component, str) or not component:
            raise UsageError(f"component: {component!r} is not a non-empty name")
        stream = self._streams.get(component)
        if stream is None:
            stream = self._streams[component] = random.Random(derive_seed(self.seed, component))
        return stream

    def log(self, kind: str, **fields: Any) -> LogRecord:
        """Append a record ``(now_s, kind, fields)`` to the event log."""
        record = LogRecord(self._now, kind, MappingProxyType(dict(fields)))
        self._log.append(record)
        return record

    def event_log(self) -> list[LogRecord]:
        """Every record logged so far, in order (a copy)."""
        return list(self._log)

    def log_digest(self) -> str:
        """A SHA-256 of the log's text: equal logs give equal digests."""
        text = "\n".join(f"{r.time_s!r} {r.kind} {sorted(r.fields.items())!r}" for r in self._log)
        return hashlib.sha256(text.encode()).hexdigest()

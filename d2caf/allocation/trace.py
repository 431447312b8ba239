"""The motivation trace: why a vehicle took, yielded or gave up each task.

Per task it keeps the last ``max_records`` motivation samples (the value and the factors that
made it) and the last ``max_records`` events (take, yield, give up, keep, reset ...) with their
reasons; memory is bounded. :meth:`MotivationTrace.explain` prints one task's story.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field

from d2caf.errors import UsageError
from d2caf.tasks import TaskId

__all__ = ["MotivationRecord", "MotivationTrace", "TraceEvent"]


@dataclass(frozen=True)
class MotivationRecord:
    """One motivation sample: ``motivation`` after the update at ``time_s``.

    ``impatience_per_s`` is the rate used; ``mode`` is ``"slow(k=2)"``, ``"fast"`` or ``"-"``;
    ``factors`` are the multiplicative factors (sensory_feedback, activity_suppression,
    impatience_reset, acquiescence), each 0 or 1."""

    time_s: float
    task_id: TaskId
    motivation: float
    impatience_per_s: float
    mode: str
    factors: Mapping[str, int] = field(default_factory=dict)
    note: str = ""


@dataclass(frozen=True)
class TraceEvent:
    """A decision or a notable change (``kind``: start, keep, yield, give_up, reset, solo ...)."""

    time_s: float
    task_id: TaskId
    kind: str
    reason: str


class MotivationTrace:
    """Bounded per-task history of motivation samples and events."""

    def __init__(self, *, max_records: int = 64) -> None:
        if max_records < 1:
            raise UsageError(f"max_records must be >= 1, got {max_records}")
        self.max_records = max_records
        self._records: dict[TaskId, deque[MotivationRecord]] = {}
        self._events: dict[TaskId, deque[TraceEvent]] = {}

    def record(self, record: MotivationRecord) -> None:
        """Add a sample; one equal to the last but for its time is not kept (a steady state
        would push the history out)."""
        records = self._records.setdefault(record.task_id, deque(maxlen=self.max_records))
        if records:
            last = records[-1]
            if (last.motivation, last.impatience_per_s, last.mode, last.factors, last.note) == (
                record.motivation,
                record.impatience_per_s,
                record.mode,
                record.factors,
                record.note,
            ):
                return
        records.append(record)

    def event(self, time_s: float, task_id: TaskId, kind: str, reason: str) -> None:
        events = self._events.setdefault(task_id, deque(maxlen=self.max_records))
        events.append(TraceEvent(time_s, task_id, kind, reason))

    def records(self, task_id: TaskId) -> list[MotivationRecord]:
        return list(self._records.get(task_id, ()))

    def events(self, task_id: TaskId | None = None) -> list[TraceEvent]:
        """One task's events, or every task's in time order."""
        if task_id is not None:
            return list(self._events.get(task_id, ()))
        merged = [e for events in self._events.values() for e in events]
        return sorted(merged, key=lambda e: (e.time_s, e.task_id))

    def task_ids(self) -> list[TaskId]:
        return sorted(set(self._records) | set(self._events))

    def __iter__(self) -> Iterator[TraceEvent]:
        return iter(self.events())

    def explain(self, task_id: TaskId, *, samples: int = 12) -> str:
        """One task's story: its events (every take/yield/give-up and why) and its last
        ``samples`` motivation samples with the factors."""
        lines = [f"task {task_id}:"]
        events = self.events(task_id)
        records = self.records(task_id)
        if not events and not records:
            return f"task {task_id}: nothing recorded"
        if events:
            lines.append("  decisions:")
            lines.extend(f"    t={e.time_s:9.1f}s  {e.kind:<8} {e.reason}" for e in events)
        if records:
            lines.append(
                "  motivation (last samples):   m        rate/s  mode        "
                "sense supp reset acq  note"
            )
            for r in records[-samples:]:
                f = r.factors
                lines.append(
                    f"    t={r.time_s:9.1f}s  {r.motivation:9.3f}  {r.impatience_per_s:8.5f}  "
                    f"{r.mode:<10}  {f.get('sensory_feedback', '-'):>5} "
                    f"{f.get('activity_suppression', '-'):>4} {f.get('impatience_reset', '-'):>5} "
                    f"{f.get('acquiescence', '-'):>3}  {r.note}"
                )
        return "\n".join(lines)

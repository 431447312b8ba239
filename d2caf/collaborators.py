"""The CollaboratorManager (paper Fig. 5): who else is in the squad, what they report, what they can do.

No collaborator is known a priori (paper II): every message heard makes its source one, and a
message that names another ``sender`` (a gateway speaking for a detached vehicle) makes that
sender one too. Only messages that name their ``sender`` (Status, Sync) describe it. Each :class:`Collaborator` is an immutable snapshot of what was last heard:
status (position, speed, energy, current task), capability bits (they vary in time, paper
III.D), the squad size it believes in, first and last heard.

Liveness is a matter of time since a collaborator was last heard::

    alive   now - last_heard <  stale_after_s
    stale   stale_after_s <= now - last_heard < lost_after_s
    lost    lost_after_s  <= now - last_heard

The manager is sans-I/O: :meth:`CollaboratorManager.heard` and :meth:`CollaboratorManager.step`
take the time and return :class:`CollaboratorChange` records (subject ``"collaborator:<id>"``,
cause, new state as plain data) for the world model to store; nothing here reads a clock.

What a *foreign* squad member would need for a task (paper III.D: the own vehicle is asked
through its adapter; others are estimated) is costed by the allocation from these records with
the same plan geometry as the adapters (:func:`d2caf.allocation.base.teammate_predictions`).
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Literal, TypeGuard

from d2caf.errors import ConfigError, UsageError
from d2caf.numbers import is_finite

__all__ = [
    "ChangeCause",
    "Collaborator",
    "CollaboratorChange",
    "CollaboratorManager",
    "Liveness",
]

ChangeCause = Literal["discovered", "revived", "capabilities", "status", "heard", "stale", "lost"]
"""Why a collaborator's record changed; one per record, the first that applies in this order."""

# Fields of any message that describe its sender (Status has them all, Sync some).
_TRACKED = (
    "east_m",
    "north_m",
    "depth_m",
    "heading_deg",
    "speed_mps",
    "energy_pct",
    "current_task",
    "capability_bits",
    "squad_size",
)


# Fields that change with every message: not reported as ``changed``.
_BOOKKEEPING = frozenset({"last_heard_s", "messages_heard", "last_key"})


class Liveness(enum.StrEnum):
    """How recently a collaborator was heard, against the manager's two timeouts."""

    ALIVE = "alive"
    STALE = "stale"
    """Not heard for ``stale_after_s``: still a member, its status may be out of date."""
    LOST = "lost"
    """Not heard for ``lost_after_s``: no longer counted as a member (kept for history)."""


def _is_real(value: object) -> bool:
    return not isinstance(value, bool) and is_finite(value)


def _is_id(value: object) -> TypeGuard[int]:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


@dataclass(frozen=True)
class Collaborator:
    """What this instance knows of one other squad member, as of ``last_heard_s``.

    ``None`` means never reported. Times are the receiver's clock (seconds). ``last_status`` is
    the last status message (``status_keys`` of the manager) as decoded; ``current_task`` is
    ``None`` when the last status said it was idle.
    """

    id: int
    first_heard_s: float
    last_heard_s: float
    messages_heard: int = 0
    last_key: str = ""
    last_status: dict[str, Any] | None = None
    status_s: float | None = None
    """When ``last_status`` was heard."""
    east_m: float | None = None
    north_m: float | None = None
    depth_m: float | None = None
    heading_deg: float | None = None
    speed_mps: float | None = None
    energy_pct: float | None = None
    current_task: dict[str, Any] | None = None
    capability_bits: int | None = None
    """One bit per task type it can do now (the task dictionary numbers the bits)."""
    capabilities_changed_s: float | None = None
    """When ``capability_bits`` last took a new value (first report included)."""
    squad_size: int | None = None
    """The squad size it believes in (from its Status or Sync)."""

    @property
    def subject(self) -> str:
        """The world model's name for this collaborator: ``"collaborator:<id>"``."""
        return f"collaborator:{self.id}"

    def has_capability(self, bit: int) -> bool:
        """Whether capability ``bit`` is set (``False`` while capabilities are unknown)."""
        return self.capability_bits is not None and bool(self.capability_bits >> bit & 1)

    def as_dict(self) -> dict[str, Any]:
        """Plain data (JSON-compatible): every field, nested messages copied."""
        return {
            "id": self.id,
            "first_heard_s": self.first_heard_s,
            "last_heard_s": self.last_heard_s,
            "messages_heard": self.messages_heard,
            "last_key": self.last_key,
            "last_status": _copy(self.last_status),
            "status_s": self.status_s,
            "east_m": self.east_m,
            "north_m": self.north_m,
            "depth_m": self.depth_m,
            "heading_deg": self.heading_deg,
            "speed_mps": self.speed_mps,
            "energy_pct": self.energy_pct,
            "current_task": _copy(self.current_task),
            "capability_bits": self.capability_bits,
            "capabilities_changed_s": self.capabilities_changed_s,
            "squad_size": self.squad_size,
        }

    @classmethod
    def from_dict(cls, state: Mapping[str, Any]) -> Collaborator:
        """The inverse of :meth:`as_dict` (a world model reopening its store); extra keys ignored."""
        try:
            values = {name: state[name] for name in cls.__dataclass_fields__ if name in state}
            collaborator = cls(**values)
        except TypeError as exc:
            raise UsageError(f"not a collaborator state: {exc}") from None
        if not _is_id(collaborator.id):
            raise UsageError(f"not a collaborator state: id {collaborator.id!r}")
        return replace(
            collaborator,
            last_status=_copy(collaborator.last_status),
            current_task=_copy(collaborator.current_task),
        )


def _copy(message: Mapping[str, Any] | None) -> dict[str, Any] | None:
    # Decoded messages nest dicts (current_task.task_id); records must not share them.
    if message is None:
        return None
    return {k: _copy(v) if isinstance(v, Mapping) else v for k, v in message.items()}


@dataclass(frozen=True)
class CollaboratorChange:
    """One change for the world model: ``subject`` is now ``state``, because of ``cause``.

    ``changed`` names the fields of ``state`` that took a new value (``last_heard_s``,
    ``messages_heard`` and ``last_key`` are left out: they change with every message). ``state`` also holds
    ``liveness`` as of ``time_s``.
    """

    subject: str
    time_s: float
    cause: ChangeCause
    state: dict[str, Any]
    changed: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        return {
            "subject": self.subject,
            "time_s": self.time_s,
            "cause": self.cause,
            "changed": list(self.changed),
            "state": _copy(self.state),
        }


# --------------------------------------------------------------------------- prediction


# --------------------------------------------------------------------------- the manager


@dataclass
class _Entry:
    collaborator: Collaborator
    reported: Liveness = field(default=Liveness.ALIVE)  # the liveness last recorded


class CollaboratorManager:
    """Discovers collaborators from every message heard and tracks their status and liveness.

    ``stale_after_s`` and ``lost_after_s`` (> ``stale_after_s``) are the liveness timeouts.
    Messages of ``status_keys`` are kept
    whole as a collaborator's ``last_status``; from every message that names its ``sender``,
    the fields that describe it (position, speed, energy, current task, capability bits, squad
    size) are taken.
    """

    def __init__(
        self,
        local_id: int,
        *,
        stale_after_s: float,
        lost_after_s: float,
        status_keys: Iterable[str] = ("d2caf.Status",),
    ) -> None:
        if not _is_id(local_id):
            raise ConfigError(f"local_id: must be an instance id >= 0, got {local_id!r}")
        if not _is_real(stale_after_s) or stale_after_s <= 0:
            raise ConfigError(f"stale_after_s: must be a finite number > 0, got {stale_after_s!r}")
        if not _is_real(lost_after_s) or lost_after_s <= stale_after_s:
            raise ConfigError(
                f"lost_after_s: must be a finite number > stale_after_s ({stale_after_s}),"
                f" got {lost_after_s!r}"
            )
        self.local_id = local_id
        self.stale_after_s = float(stale_after_s)
        self.lost_after_s = float(lost_after_s)
        self.status_keys = frozenset(status_keys)
        self._entries: dict[int, _Entry] = {}

    # -- input --------------------------------------------------------------------------------
    def heard(
        self, source: int, key: str, message: Mapping[str, Any], now_s: float
    ) -> list[CollaboratorChange]:
        """A message of ``key`` from ``source`` arrived at ``now_s``: update and report changes.

        ``source`` is who transmitted it (the frame's source); it is discovered or refreshed
        whatever the message. The fields that describe a vehicle (position, speed, energy,
        current task, capability bits, squad size) are taken only from a message that names its
        ``sender`` (Status, Sync), and go to that sender: a gateway relaying a detached
        vehicle's Status refreshes itself and updates the vehicle. Nothing is recorded about
        this instance itself, nor from its own frames echoed back. Returns one record per
        collaborator touched.
        """
        if not _is_id(source):
            raise UsageError(f"source must be an instance id >= 0, got {source!r}")
        if not _is_real(now_s):
            raise UsageError(f"now_s must be a finite time, got {now_s!r}")
        if source == self.local_id:
            return []  # our own frame echoed back by the medium
        sender = message.get("sender")
        # Only a message that names its sender describes it (a Task's position is the task's).
        described = sender if _is_id(sender) else None
        changes = [self._update(source, key, message, described == source, now_s)]
        if described is not None and described not in (source, self.local_id):
            changes.append(self._update(described, key, message, True, now_s))
        return changes

    def step(self, now_s: float) -> list[CollaboratorChange]:
        """Liveness transitions (to stale, to lost) that happened by ``now_s`` and not yet reported."""
        changes = []
        for entry in self._entries.values():
            liveness = self._liveness(entry.collaborator, now_s)
            if liveness != entry.reported and liveness is not Liveness.ALIVE:
                entry.reported = liveness
                cause: ChangeCause = "stale" if liveness is Liveness.STALE else "lost"
                changes.append(self._record(entry.collaborator, now_s, cause, ("liveness",)))
        return changes

    def restore(self, states: Iterable[Mapping[str, Any]]) -> None:
        """Take back collaborators saved as :meth:`Collaborator.as_dict` (a reopened world model)."""
        for state in states:
            collaborator = Collaborator.from_dict(state)
            if collaborator.id != self.local_id:
                self._entries[collaborator.id] = _Entry(collaborator, Liveness.ALIVE)

    # -- queries --------------------------------------------------------------------------------
    def get(self, collaborator_id: int) -> Collaborator | None:
        """The collaborator with this id, or ``None`` if it was never heard."""
        entry = self._entries.get(collaborator_id)
        return None if entry is None else entry.collaborator

    def liveness(self, collaborator_id: int, now_s: float) -> Liveness:
        """Alive, stale or lost at ``now_s``; an id never heard is a :class:`UsageError`."""
        entry = self._entries.get(collaborator_id)
        if entry is None:
            raise UsageError(f"collaborator {collaborator_id} was never heard")
        return self._liveness(entry.collaborator, now_s)

    def members(self, now_s: float, *, include_stale: bool = True) -> list[Collaborator]:
        """Collaborators that are not lost at ``now_s`` (alive only, unless ``include_stale``), by id."""
        allowed = {Liveness.ALIVE, Liveness.STALE} if include_stale else {Liveness.ALIVE}
        return [
            entry.collaborator
            for _, entry in sorted(self._entries.items())
            if self._liveness(entry.collaborator, now_s) in allowed
        ]

    def collaborators(self) -> list[Collaborator]:
        """Every collaborator ever heard (lost ones included), by id."""
        return [entry.collaborator for _, entry in sorted(self._entries.items())]

    def next_event_s(self) -> float | None:
        """When :meth:`step` will next have a liveness transition to report, or ``None``."""
        times = []
        for entry in self._entries.values():
            heard_s = entry.collaborator.last_heard_s
            if entry.reported is Liveness.ALIVE:
                times.append(heard_s + self.stale_after_s)
            elif entry.reported is Liveness.STALE:
                times.append(heard_s + self.lost_after_s)
        return min(times, default=None)

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, collaborator_id: object) -> bool:
        return collaborator_id in self._entries

    # -- internals --------------------------------------------------------------------------------
    def _liveness(self, collaborator: Collaborator, now_s: float) -> Liveness:
        silent_s = now_s - collaborator.last_heard_s
        if silent_s < self.stale_after_s:
            return Liveness.ALIVE
        return Liveness.STALE if silent_s < self.lost_after_s else Liveness.LOST

    def _update(
        self, ident: int, key: str, message: Mapping[str, Any], describes: bool, now_s: float
    ) -> CollaboratorChange:
        entry = self._entries.get(ident)
        if entry is None:
            old = Collaborator(id=ident, first_heard_s=now_s, last_heard_s=now_s)
            entry = self._entries[ident] = _Entry(old)
            revived = False
        else:
            old = entry.collaborator
            revived = self._liveness(old, now_s) is not Liveness.ALIVE
        # Messages may be handed over slightly out of order: last heard never goes back.
        values: dict[str, Any] = {
            "last_heard_s": max(old.last_heard_s, now_s),
            "messages_heard": old.messages_heard + 1,
            "last_key": key,
        }
        if describes:
            for name in _TRACKED:
                if name in message:
                    value = message[name]
                    values[name] = _copy(value) if isinstance(value, Mapping) else value
            if key in self.status_keys:
                values["last_status"] = _copy(message)
                values["status_s"] = now_s
            bits = values.get("capability_bits", old.capability_bits)
            if bits != old.capability_bits:
                values["capabilities_changed_s"] = now_s
        new = replace(old, **values)
        entry.collaborator = new
        entry.reported = Liveness.ALIVE
        changed = tuple(
            name
            for name in values
            if name not in _BOOKKEEPING and getattr(old, name) != values[name]
        )
        cause: ChangeCause
        if old.messages_heard == 0:
            cause = "discovered"
        elif revived:
            cause = "revived"
        elif "capability_bits" in changed:
            cause = "capabilities"
        elif key in self.status_keys and describes:
            cause = "status"
        else:
            cause = "heard"
        return self._record(new, now_s, cause, changed)

    def _record(
        self, collaborator: Collaborator, now_s: float, cause: ChangeCause, changed: tuple[str, ...]
    ) -> CollaboratorChange:
        state = collaborator.as_dict()
        state["liveness"] = str(self._liveness(collaborator, now_s))
        return CollaboratorChange(collaborator.subject, now_s, cause, state, changed)

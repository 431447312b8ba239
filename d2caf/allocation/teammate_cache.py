"""Teammates kept from one allocation step to the next.

Every allocation step turns the instance's collaborator records into
:class:`~d2caf.allocation.base.Teammate` values (:func:`~d2caf.allocation.base.teammates_from`);
in a squad of fifty that is fifty capability sets and task ids parsed per step, although most
records did not change since the last one. A :class:`~d2caf.collaborators.Collaborator` is
frozen and replaced whenever anything of it changes, so a record that is the very object seen
last time, with the same liveness at ``now_s``, gives the same teammate: :class:`TeammateCache`
keeps it, and recomputes only the others, with :func:`teammates_from` itself.
"""

from __future__ import annotations

from collections.abc import Iterable

from d2caf.allocation.base import Teammate, teammates_from
from d2caf.collaborators import Collaborator
from d2caf.errors import UsageError
from d2caf.tasks import TaskDictionary

__all__ = ["TeammateCache"]


class TeammateCache:
    """:func:`teammates_from` with a fixed dictionary, window and exclusions, recomputing only
    the records that changed since the last call."""

    def __init__(
        self,
        dictionary: TaskDictionary,
        *,
        alive_within_s: float,
        exclude: Iterable[int] = (),
    ) -> None:
        if not alive_within_s > 0:
            raise UsageError(f"alive_within_s must be > 0, got {alive_within_s!r}")
        self.dictionary = dictionary
        self.alive_within_s = alive_within_s
        self.exclude = frozenset(exclude)
        self._kept: dict[int, tuple[Collaborator, bool, Teammate | None]] = {}
        self.misses = 0
        """Records turned into teammates afresh (the others came from the cache)."""

    def teammates(self, collaborators: Iterable[Collaborator], now_s: float) -> list[Teammate]:
        """What ``teammates_from(collaborators, dictionary, now_s, ...)`` returns."""
        out: list[Teammate] = []
        seen: set[int] = set()
        for c in collaborators:
            if c.id in self.exclude:
                continue
            seen.add(c.id)
            alive = now_s - c.last_heard_s < self.alive_within_s
            kept = self._kept.get(c.id)
            if kept is None or kept[0] is not c or kept[1] != alive:
                self.misses += 1
                made = teammates_from(
                    (c,), self.dictionary, now_s, alive_within_s=self.alive_within_s
                )
                kept = self._kept[c.id] = (c, alive, made[0] if made else None)
            if kept[2] is not None:
                out.append(kept[2])
        for gone in self._kept.keys() - seen:
            del self._kept[gone]
        return sorted(out, key=lambda t: t.vehicle_id)

"""Idempotent injects: a client that retries ``tasks.inject`` after a timeout gets the task its
first call made, not a second one.

The client names each inject it means once with an ``idempotency_key`` (any text it chooses, up
to :data:`MAX_KEY_CHARS` characters: a UUID, or the operator's name and a counter). The server
remembers the last :data:`KEYS_KEPT` keys with the parameters they came with and the task they
made, for as long as it runs. A retry with the same key and the same parameters answers the task
as it is now; the same key with other parameters is refused (``-32003``), so a key reused by
mistake never stands for two different tasks. Keys live in memory: an instance restarted between
the call and its retry has forgotten them (``tasks.list`` then tells whether the first call
took).
"""

from __future__ import annotations

import json
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any

from d2caf.errors import UsageError
from d2caf.operator import RefusedError

__all__ = ["KEYS_KEPT", "MAX_KEY_CHARS", "InjectKeys"]

KEYS_KEPT = 4096
"""How many keys a server remembers (the oldest is forgotten first)."""
MAX_KEY_CHARS = 128


class InjectKeys:
    """Which task each idempotency key made, and with what parameters (the newest ones)."""

    def __init__(self, kept: int = KEYS_KEPT) -> None:
        self._kept = kept
        self._made: OrderedDict[str, tuple[str, str]] = OrderedDict()

    @staticmethod
    def check(key: str) -> str:
        if len(key) > MAX_KEY_CHARS:
            raise UsageError(
                f"idempotency_key: {len(key)} characters, more than the {MAX_KEY_CHARS} it takes"
            )
        return key

    def made(self, key: str, params: Mapping[str, Any]) -> str | None:
        """The id of the task ``key`` made, or ``None`` if it made none; :class:`RefusedError`
        when it came with other parameters."""
        found = self._made.get(key)
        if found is None:
            return None
        task_id, earlier = found
        if earlier != _canonical(params):
            raise RefusedError(
                f"idempotency_key: {key!r} made task {task_id} with other parameters "
                f"({earlier}); a new task needs a new key"
            )
        self._made.move_to_end(key)
        return task_id

    def remember(self, key: str, params: Mapping[str, Any], task_id: str) -> None:
        self._made[key] = (task_id, _canonical(params))
        self._made.move_to_end(key)
        while len(self._made) > self._kept:
            self._made.popitem(last=False)


def _canonical(params: Mapping[str, Any]) -> str:
    return json.dumps(params, sort_keys=True, default=str)

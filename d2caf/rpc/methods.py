"""The operator interface's methods: what each one takes, and which error code answers what.

Every method reads or acts on one instance through its
:class:`~d2caf.operator.OperatorService`; every parameter is declared with what it takes
(:class:`~d2caf.rpc.protocol.Param`), so integers are range-checked and numbers checked finite at
the boundary, before the instance sees them, and ``rpc.methods`` lists the ranges.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from d2caf.errors import D2cafError, UsageError
from d2caf.operator import (
    MAX_EVENT_SEQ,
    MAX_HISTORY,
    MAX_PARAMETER,
    MAX_PRIORITY,
    LimitError,
    OperatorService,
    RefusedError,
    UnknownTaskError,
)
from d2caf.rpc.idempotency import InjectKeys
from d2caf.rpc.protocol import (
    INVALID_PARAMS,
    LIMIT_REACHED,
    NOT_FOUND,
    REFUSED,
    SERVER_ERROR,
    ErrorCodes,
    Param,
)
from d2caf.tasks import TaskState
from d2caf.validation import Choice, Integer, MappingOf, Real, Text

__all__ = ["OPERATOR_ERROR_CODES", "MethodSpec", "operator_methods"]

OPERATOR_ERROR_CODES: ErrorCodes = (
    (LimitError, LIMIT_REACHED),
    (UnknownTaskError, NOT_FOUND),
    (RefusedError, REFUSED),
    (UsageError, INVALID_PARAMS),
    (D2cafError, SERVER_ERROR),
)
"""The operator service's exceptions and the codes that answer them (most specific first)."""

_NUMBER = Param(Real())
_STRING = Param(Text())
_OPTIONAL_STRING = Param(Text(), nullable=True)
_LIMIT = Param(Integer(at_least=1, at_most=MAX_HISTORY))


@dataclass(frozen=True)
class MethodSpec:
    """One method of the operator interface, ready for :meth:`Dispatcher.register`."""

    name: str
    fn: Callable[..., Any]
    writes: bool = False
    params: Mapping[str, Param] = field(default_factory=dict)


def operator_methods(service: OperatorService, now_s: Callable[[], float]) -> list[MethodSpec]:
    """The methods serving ``service`` at the time ``now_s()`` gives (the last poll's)."""

    def status() -> dict[str, Any]:
        """The instance, its squad size and its agents' vehicles."""
        return service.status(now_s())

    def collaborators() -> list[dict[str, Any]]:
        """Every collaborator heard, with its liveness."""
        return service.collaborators(now_s())

    def tasks_list(state: str | None = None) -> list[dict[str, Any]]:
        """Every task known here (only those in ``state`` if given)."""
        return service.tasks(state)

    def tasks_get(task_id: str) -> dict[str, Any]:
        """One task by id ("creator/sequence")."""
        return service.task(task_id)

    inject_keys = InjectKeys()

    def tasks_inject(
        task_type: str,
        east_m: float,
        north_m: float,
        priority: int = 3,
        area: Mapping[str, Any] | None = None,
        parameter: int | None = None,
        idempotency_key: str | None = None,
    ) -> dict[str, Any]:
        """Create a task here; it is recorded, then sent to the squad. A call retried with the
        same ``idempotency_key`` gets the task the first one made (as it is now)."""
        asked = {"task_type": task_type, "east_m": east_m, "north_m": north_m,
                 "priority": priority, "area": area, "parameter": parameter}  # fmt: skip
        if idempotency_key is not None:
            earlier = inject_keys.made(InjectKeys.check(idempotency_key), asked)
            if earlier is not None:
                return service.task(earlier)
        made = service.inject(
            task_type,
            east_m,
            north_m,
            now_s=now_s(),
            priority=priority,
            area=area,
            parameter=parameter,
        )
        if idempotency_key is not None:
            inject_keys.remember(idempotency_key, asked, str(made["id"]))
        return made

    def tasks_cancel(task_id: str) -> dict[str, Any]:
        """Cancel a task that is not done or cancelled."""
        return service.cancel(task_id, now_s=now_s())

    def history(
        since_s: float = 0, subject: str | None = None, limit: int = 1000
    ) -> list[dict[str, Any]]:
        """World-model events since a time (of one subject if given)."""
        return service.history(since_s, subject, limit)

    def events(after_seq: int = 0, limit: int = 1000) -> dict[str, Any]:
        """World-model events after a sequence number, and the number to ask from next."""
        seq, found = service.events_since(after_seq, limit=limit)
        return {"seq": seq, "events": found}

    def no_go_add(
        name: str,
        east_min_m: float,
        north_min_m: float,
        east_max_m: float,
        north_max_m: float,
        top_m: float | None = None,
        bottom_m: float | None = None,
    ) -> dict[str, Any]:
        """Keep this instance's plans out of a box (within a depth band) from now on."""
        bounds = {"east_min_m": east_min_m, "north_min_m": north_min_m}
        bounds.update(east_max_m=east_max_m, north_max_m=north_max_m)
        band = {k: v for k, v in (("top_m", top_m), ("bottom_m", bottom_m)) if v is not None}
        return service.add_no_go({"name": name, **bounds, **band})

    def link_stats() -> dict[str, Any]:
        """Per stream: frames and bytes sent, received, refused and lost."""
        return service.link_stats(now_s())

    tree, waterspace = _view_methods(service, now_s)
    return [
        MethodSpec("instance.status", status),
        MethodSpec("collaborators.list", collaborators),
        MethodSpec(
            "tasks.list",
            tasks_list,
            params={"state": Param(Choice(*(s.value for s in TaskState)), nullable=True)},
        ),
        MethodSpec("tasks.get", tasks_get, params={"task_id": _STRING}),
        tree,
        MethodSpec(
            "tasks.inject",
            tasks_inject,
            writes=True,
            params={
                "task_type": _STRING,
                "east_m": _NUMBER,
                "north_m": _NUMBER,
                "priority": Param(Integer(at_least=0, at_most=MAX_PRIORITY)),
                "area": Param(MappingOf(Real()), nullable=True),
                "parameter": Param(Integer(at_least=0, at_most=MAX_PARAMETER), nullable=True),
                "idempotency_key": _OPTIONAL_STRING,
            },
        ),
        MethodSpec("tasks.cancel", tasks_cancel, writes=True, params={"task_id": _STRING}),
        MethodSpec(
            "world.history",
            history,
            params={"since_s": _NUMBER, "subject": _OPTIONAL_STRING, "limit": _LIMIT},
        ),
        MethodSpec(
            "world.events",
            events,
            params={
                "after_seq": Param(Integer(at_least=0, at_most=MAX_EVENT_SEQ)),
                "limit": _LIMIT,
            },
        ),
        MethodSpec("link.stats", link_stats),
        waterspace,
        MethodSpec(
            "waterspace.no_go.add",
            no_go_add,
            writes=True,
            params={
                "name": _STRING,
                **{k: _NUMBER for k in ("east_min_m", "north_min_m", "east_max_m", "north_max_m")},
                "top_m": Param(Real(), nullable=True),
                "bottom_m": Param(Real(), nullable=True),
            },
        ),
    ]


def _view_methods(service: OperatorService, now_s: Callable[[], float]) -> list[MethodSpec]:
    """``tasks.tree`` and ``waterspace.status`` (:mod:`d2caf.operator_views`)."""

    def tasks_tree() -> list[dict[str, Any]]:
        """Every task tree: each root composite task with its children (state derived)."""
        return service.task_tree()

    def waterspace_status() -> dict[str, Any]:
        """Live reservations, no-go zones, depth limits, conflicts and counts."""
        return service.waterspace(now_s())

    return [
        MethodSpec("tasks.tree", tasks_tree),
        MethodSpec("waterspace.status", waterspace_status),
    ]

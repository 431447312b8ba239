"""The operator's view of one instance (paper III.E): what the RPC server and the web page serve.

:class:`OperatorService` is part of the functional core: it reads the :class:`Application` and
performs the operator's two actions (inject a task, cancel a task) through it; it does no I/O and
reads no clock (every method that needs the time takes ``now_s``). Every answer is plain JSON data
(dicts, lists, strings, numbers, ``None``), ready to be serialised by a shell.

Arguments come from outside (an RPC client, a web form) and are checked here with
:mod:`d2caf.validation`: a bad one raises :class:`~d2caf.errors.UsageError` whose message starts
with the parameter's name (``priority: expected a whole number in 0..7, got 9``; a call with
several bad arguments names each, one per line). Subclasses say more: :class:`UnknownTaskError`
(no such task here), :class:`RefusedError` (the task exists but its state forbids the action, or
the instance has no tasks at all) and :class:`LimitError` (the instance holds as many tasks as a
task id can number).

A shell that logs every commit passes ``on_recorded``: it is called with the world-model sequence
number of each event the operator's actions recorded, as soon as they are durable.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, TypeVar

from d2caf.app import Application
from d2caf.errors import CodecError, ConfigError, PluginError, UsageError
from d2caf.operator_views import task_tree, waterspace_view
from d2caf.tasks import (
    MAX_SEQUENCE,
    TASK_KEY,
    TASK_UPDATE_KEY,
    Task,
    TaskArea,
    TaskDictionary,
    TaskId,
    TaskState,
)
from d2caf.validation import Choice, Integer, Kind, Node, Real, Text
from d2caf.waterspace_config import add_no_go, zone_document
from d2caf.world import Event

__all__ = [
    "MAX_EVENT_SEQ",
    "MAX_HISTORY",
    "MAX_PARAMETER",
    "MAX_PRIORITY",
    "LimitError",
    "OperatorService",
    "RefusedError",
    "UnknownTaskError",
    "event_dict",
]

MAX_HISTORY = 10_000
"""The most events one :meth:`OperatorService.history` or :meth:`events_since` call returns."""
MAX_PRIORITY = 7
"""The highest task priority (the ``priority`` field of ``d2caf.Task``, 3 bits)."""
MAX_PARAMETER = 1023
"""The highest task parameter (the ``parameter`` field of ``d2caf.Task``, 10 bits)."""
MAX_EVENT_SEQ = 2**63 - 1
"""The highest world-model sequence number (a store's 64-bit signed integer)."""
_AREA_KEYS = frozenset({"width_m", "length_m", "orientation_deg"})
T = TypeVar("T")


class UnknownTaskError(UsageError):
    """The task id is well formed but this instance knows no such task."""


class RefusedError(UsageError):
    """The action is refused as things stand (a terminal task, an instance without tasks)."""


class LimitError(RefusedError):
    """The instance holds as many tasks as it can create: a task id numbers at most
    ``MAX_SEQUENCE + 1`` tasks per creator."""


def event_dict(seq: int, event: Event) -> dict[str, Any]:
    """One world-model event as plain data, with its sequence number."""
    return {
        "seq": seq,
        "time_s": event.time_s,
        "kind": event.kind,
        "subject": event.subject,
        "data": dict(event.data),
        "source": event.source,
        "cause": event.cause,
    }


_REAL = Real()
_TEXT = Text()
_LIMIT = Integer(at_least=1, at_most=MAX_HISTORY)
_SEQ = Integer(at_least=0, at_most=MAX_EVENT_SEQ)
_PRIORITY = Integer(at_least=0, at_most=MAX_PRIORITY)
_PARAMETER = Integer(at_least=0, at_most=MAX_PARAMETER)
_SIDE = Real(at_least=0)
_STATE = Choice(*(state.value for state in TaskState))


def _read(kind: Kind[T], name: str, value: object) -> T:
    return kind.validate(value, name, error=UsageError)


def _task_id(value: object) -> TaskId:
    text = _read(_TEXT, "task_id", value)
    try:
        return TaskId.parse(text)
    except UsageError:
        raise UsageError(f"task_id: {text!r} is not a task id 'creator/sequence'") from None


def _area_sides(node: Node) -> tuple[float, float, float] | None:
    """(width_m, length_m, orientation_deg) of an ``area`` argument; ``None`` when none."""
    if not node.given:
        return None
    area = node.mapping(known=_AREA_KEYS)
    return (
        area["width_m"].read(_SIDE),
        area["length_m"].read(_SIDE),
        area["orientation_deg"].read(_REAL, default=0.0),
    )


class OperatorService:
    """Status, collaborators, tasks, history and link statistics of one instance; inject, cancel."""

    def __init__(self, app: Application, *, on_recorded: Callable[[int], None] | None = None):
        self.app = app
        self.on_recorded = on_recorded

    # -- reading -------------------------------------------------------------------------------
    def status(self, now_s: float) -> dict[str, Any]:
        """The instance and its agents: each vehicle's task, phase, progress and last status;
        how many received messages a subscriber failed on."""
        now_s = _read(_REAL, "now_s", now_s)
        app = self.app
        agents = []
        for agent in app.agents:
            progress = agent.adapter.progress
            vehicle = agent.adapter.status
            agents.append(
                {
                    "name": agent.name,
                    "vehicle_id": agent.vehicle_id,
                    "task_id": None if progress.task_id is None else str(progress.task_id),
                    "phase": progress.phase.value,
                    "progress_pct": progress.progress_pct,
                    "status": None
                    if vehicle is None
                    else {
                        "east_m": vehicle.east_m,
                        "north_m": vehicle.north_m,
                        "depth_m": vehicle.depth_m,
                        "heading_deg": vehicle.heading_deg,
                        "speed_mps": vehicle.speed_mps,
                        "energy_pct": vehicle.energy_pct,
                    },
                }
            )
        return {
            "id": app.id,
            "name": app.config.name,
            "topside": app.config.topside,
            "time_s": now_s,
            "squad_size": app.coalition.squad_size,
            "agents": agents,
            # messages a subscriber of this instance failed on (link.stats has them per stream)
            "subscriber_errors": sum(s.subscriber_errors for s in app.comms.stats().values()),
        }

    def collaborators(self, now_s: float) -> list[dict[str, Any]]:
        """Every collaborator ever heard, by id, with ``liveness``, ``age_s`` (since heard) and
        ``link`` (:meth:`~d2caf.comms.CommunicationsManager.peer_links`, with ``frame_age_s``;
        ``None`` when no frame carried it)."""
        now_s = _read(_REAL, "now_s", now_s)
        manager = self.app.collaborators
        links = self.app.comms.peer_links()
        out = []
        for collaborator in manager.collaborators():
            entry = collaborator.as_dict()
            entry["liveness"] = str(manager.liveness(collaborator.id, now_s))
            entry["age_s"] = max(0.0, now_s - collaborator.last_heard_s)
            link = links.get(collaborator.id)
            if link is not None and link["last_frame_s"] is not None:
                link["frame_age_s"] = max(0.0, now_s - link["last_frame_s"])
            entry["link"] = link
            out.append(entry)
        return out

    def tasks(self, state: str | None = None) -> list[dict[str, Any]]:
        """Every task this instance knows (``state``: only those in that state), by id."""
        wanted: TaskState | None = None
        if state is not None:
            wanted = TaskState(_read(_STATE, "state", state))
        if self.app.tasks is None:
            return []
        return [
            task.as_dict()
            for task in sorted(self.app.tasks.tasks, key=lambda t: t.id)
            if wanted is None or task.state is wanted
        ]

    def task(self, task_id: str) -> dict[str, Any]:
        """One task, by its id ``"creator/sequence"``."""
        return self._known(_task_id(task_id)).as_dict()

    def task_tree(self) -> list[dict[str, Any]]:
        """Every task tree known here: each root composite task with its ``children``
        (:func:`d2caf.operator_views.task_tree`); its state and progress follow its children."""
        return task_tree(self.app)

    def waterspace(self, now_s: float) -> dict[str, Any]:
        """Live reservations, no-go zones, depth limits, conflicts and counts of this instance
        (:func:`d2caf.operator_views.waterspace_view`)."""
        return waterspace_view(self.app, _read(_REAL, "now_s", now_s))

    def history(
        self, since_s: float = 0, subject: str | None = None, limit: int = 1000
    ) -> list[dict[str, Any]]:
        """The world-model events with ``time_s >= since_s`` (of ``subject`` only, if given), in
        recording order; at most ``limit`` (1..10000) of them, the first ones."""
        args = Node.root({"since_s": since_s, "subject": subject, "limit": limit})
        since = args["since_s"].read(_REAL)
        args["subject"].read(_TEXT, default=None)
        count = args["limit"].read(_LIMIT)
        args.problems.raise_if_any(UsageError)
        found = self.app.world.store.events(subject=subject, since_s=since, limit=count)
        return [event_dict(seq, event) for seq, event in found]

    def link_stats(self, now_s: float) -> dict[str, Any]:
        """Per stream: totals, per-minute traffic, and mean bytes sent per minute (last 10 min)."""
        now_s = _read(_REAL, "now_s", now_s)
        out: dict[str, Any] = {}
        for name, stats in self.app.comms.stats().items():
            entry = stats.as_dict()
            entry["bytes_sent_per_minute"] = stats.bytes_sent_per_minute(now_s)
            out[name] = entry
        return out

    def events_since(self, seq: int, *, limit: int = 1000) -> tuple[int, list[dict[str, Any]]]:
        """World-model events after sequence number ``seq`` (0: from the start), at most
        ``limit``; with the number to ask from next time (the store's last one when nothing
        is left, so a client that missed expired events catches up)."""
        args = Node.root({"seq": seq, "limit": limit})
        after = args["seq"].read(_SEQ)
        count = args["limit"].read(_LIMIT)
        args.problems.raise_if_any(UsageError)
        found = self.app.world.since(after, limit=count)
        if not found:
            return self.app.world.last_seq(), []
        return found[-1][0], [event_dict(s, event) for s, event in found]

    # -- acting ----------------------------------------------------------------------------------
    def inject(
        self,
        task_type: str,
        east_m: float,
        north_m: float,
        *,
        now_s: float,
        priority: int = 3,
        area: Mapping[str, Any] | None = None,
        parameter: int | None = None,
    ) -> dict[str, Any]:
        """Create a task here (recorded, then sent to the squad); the new task."""
        args = Node.root(
            {
                "now_s": now_s,
                "task_type": task_type,
                "east_m": east_m,
                "north_m": north_m,
                "priority": priority,
                "area": area,
                "parameter": parameter,
            }
        )
        now_s = args["now_s"].read(_REAL)
        kind = args["task_type"].read(_TEXT)
        east = args["east_m"].read(_REAL)
        north = args["north_m"].read(_REAL)
        rank = args["priority"].read(_PRIORITY)
        sides = _area_sides(args["area"])
        value = args["parameter"].read(_PARAMETER, default=None)
        args.problems.raise_if_any(UsageError)  # every problem of the call at once
        shape = None if sides is None else TaskArea(*sides)
        tasks = self.app.tasks
        if tasks is None:
            raise RefusedError("task_type: this instance has no task dictionary (no tasks here)")
        dictionary = tasks.dictionary
        if kind not in dictionary.names:
            raise UsageError(f"task_type: {kind!r} is not one of {', '.join(dictionary.names)}")
        problem = dictionary.check_definition(kind, shape, value)
        if problem:
            raise UsageError(f"{'area' if 'area' in problem else 'parameter'}: {problem}")
        self._check_encodable(
            Task(TaskId(0, 0), kind, east, north, shape, rank, now_s, value), dictionary
        )
        self._check_carried(TASK_KEY)
        mark = self._mark()
        try:
            task = self.app.inject_task(
                kind,
                east,
                north,
                now_s=now_s,
                priority=rank,
                area=shape,
                parameter=value,
            )
        except ConfigError as exc:
            raise RefusedError(str(exc)) from exc
        except UsageError as exc:  # every argument was checked: what is left is the id space
            if self._own_task_count() > MAX_SEQUENCE:
                raise LimitError(
                    f"this instance holds {self._own_task_count()} tasks it created, the most "
                    f"a task id can number (creator/sequence, sequence 0..{MAX_SEQUENCE}): "
                    "no new task can be created here"
                ) from exc
            raise
        self._report_recorded(mark)
        return task.as_dict()

    def cancel(self, task_id: str, *, now_s: float) -> dict[str, Any]:
        """Cancel a task that is not done or cancelled (recorded, then announced)."""
        now_s = _read(_REAL, "now_s", now_s)
        known = self._known(_task_id(task_id))
        if known.state.terminal:
            raise RefusedError(f"task_id: task {known.id} is {known.state}: it cannot be cancelled")
        self._check_carried(TASK_UPDATE_KEY)
        mark = self._mark()
        try:
            task = self.app.cancel_task(known.id, now_s=now_s)
        except (UsageError, ConfigError) as exc:
            raise RefusedError(f"task_id: {exc}") from exc
        self._report_recorded(mark)
        return task.as_dict()

    def add_no_go(self, zone: Mapping[str, Any]) -> dict[str, Any]:
        """A no-go zone for this instance's plans from now on (``d2caf.waterspace_config``)."""
        if self.app.waterspace is None:
            raise RefusedError("this instance has no waterspace section: no zone to keep")
        return zone_document(add_no_go(self.app.waterspace, dict(zone)))

    def _mark(self) -> int | None:
        return None if self.on_recorded is None else self.app.world.last_seq()

    def _report_recorded(self, mark: int | None) -> None:
        if self.on_recorded is not None and mark is not None:
            for seq, _event in self.app.world.since(mark):
                self.on_recorded(seq)

    def _own_task_count(self) -> int:
        tasks = self.app.tasks
        if tasks is None:
            return 0
        own = {task.id for task in tasks.tasks if task.id.creator == tasks.local_id}
        own.update(i for i in tasks.pending_ids() if i.creator == tasks.local_id)
        return len(own)

    def _check_encodable(self, task: Task, dictionary: TaskDictionary) -> None:
        # refused before anything is created: a task that cannot go on the air must not exist
        try:
            codec = self.app.registry.find_codec(TASK_KEY)
        except PluginError:
            return  # no d2caf.Task codec here: nothing will be sent
        try:
            codec.bit_size(dictionary.to_message(task))
        except CodecError as exc:
            raise UsageError(str(exc)) from None

    def _check_carried(self, key: str) -> None:
        # the application records before it sends: a change no link carries must not be made
        if not any(stream.carries(key) for stream in self.app.comms.streams().values()):
            raise RefusedError(
                f"no stream of this instance carries {key}: the squad would not hear"
            )

    def _known(self, task_id: TaskId) -> Task:
        tasks = self.app.tasks
        task = None if tasks is None else tasks.get(task_id)
        if task is None:
            raise UnknownTaskError(f"task_id: no task {task_id} here")
        return task

"""Task dictionaries: the task types of a domain (a ``d2caf.tasks`` plugin, e.g. MCM) and their
mapping to and from the ``d2caf.Task`` message."""

from __future__ import annotations

from collections.abc import Collection, Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from d2caf.errors import DecodeError, PluginError, UsageError
from d2caf.tasks.decomposition import AreaSplit, Decomposition
from d2caf.tasks.model import Geometry, Task, TaskArea
from d2caf.tasks.states import TASK_KEY, TaskId
from d2caf.tasks.time_of_day import clock_s_from_time_of_day, time_of_day_s
from d2caf.tasks.values import finite_float, message_field

__all__ = ["TASK_TYPE_WIRE_NAMES", "Spawn", "TaskDictionary", "TaskType"]

_MAX_TYPE_CODE = 15  # d2caf.Task.task_type is a 4-bit open enum
_MAX_CAPABILITY_BIT = 7  # capability_bits of d2caf.Status/d2caf.Sync is 8 bits

TASK_TYPE_WIRE_NAMES: tuple[str, ...] = ("survey", "reacquire", "identify", "neutralize")
"""Names the ``d2caf.Task.task_type`` enum gives to codes 0..3 (d2caf.yaml); other codes decode as
ints. A dictionary maps its own types to codes; these names only say which code a string means."""


@dataclass(frozen=True)
class Spawn:
    """A task type that a finished task creates.

    ``when`` is an outcome label the finished task must report (e.g. ``"mine_like"``); None
    means always. With ``needs_capable_vehicle`` the new task is created only when some vehicle
    known to the squad has the capability bit of its type.
    """

    task_type: str
    when: str | None = None
    needs_capable_vehicle: bool = False


@dataclass(frozen=True)
class TaskType:
    """One type of a task dictionary.

    ``code`` is its code in the ``d2caf.Task.task_type`` enum (0..15); ``capability_bit`` is the
    bit ``k`` of ``capability_bits`` (``d2caf.Status``/``d2caf.Sync``) a vehicle sets when it can do
    this type now; ``parameter``/``parameter_unit`` say what the one integer parameter means
    (None: the type takes none). ``decomposition`` makes the type composite: a task of it is
    done through its children (:mod:`d2caf.tasks.decomposition`), never by one vehicle.
    ``concurrent`` names the types a vehicle may hold at the same time as one of this type (its
    plan then folds them in, :mod:`d2caf.agent_tasks`); the relation must be declared on both
    sides.
    """

    name: str
    code: int
    capability_bit: int
    geometry: Geometry
    parameter: str | None = None
    parameter_unit: str | None = None
    spawns: tuple[Spawn, ...] = ()
    description: str = ""
    decomposition: Decomposition | None = None
    concurrent: frozenset[str] = frozenset()

    @property
    def capability_mask(self) -> int:
        return 1 << self.capability_bit


class TaskDictionary:
    """The task types of a domain (the ``d2caf.tasks`` plugin), and their mapping to ``d2caf.Task``.

    The dictionary is checked when it is built: unique names and codes, codes in 0..15,
    capability bits in 0..7, spawned types defined; a malformed one raises ``PluginError``.
    """

    def __init__(self, name: str, types: Iterable[TaskType], *, description: str = "") -> None:
        self.name = name
        self.description = description
        self._by_name: dict[str, TaskType] = {}
        self._by_code: dict[int, TaskType] = {}
        for task_type in types:
            where = f"task dictionary {name!r}, type {task_type.name!r}"
            if task_type.name in self._by_name:
                raise PluginError(f"{where}: defined twice")
            if not 0 <= task_type.code <= _MAX_TYPE_CODE:
                raise PluginError(f"{where}: code {task_type.code} is not in 0..{_MAX_TYPE_CODE}")
            if task_type.code in self._by_code:
                other = self._by_code[task_type.code].name
                raise PluginError(f"{where}: code {task_type.code} is already {other!r}")
            if not 0 <= task_type.capability_bit <= _MAX_CAPABILITY_BIT:
                raise PluginError(
                    f"{where}: capability bit {task_type.capability_bit} is not in "
                    f"0..{_MAX_CAPABILITY_BIT}"
                )
            self._by_name[task_type.name] = task_type
            self._by_code[task_type.code] = task_type
        for task_type in self._by_name.values():
            for spawn in task_type.spawns:
                if spawn.task_type not in self._by_name:
                    raise PluginError(
                        f"task dictionary {name!r}, type {task_type.name!r}: spawns unknown "
                        f"type {spawn.task_type!r}; known: {', '.join(self._by_name)}"
                    )

        for task_type in self._by_name.values():
            self._check_decomposition(task_type)
            self._check_concurrent(task_type)

    def _check_concurrent(self, task_type: TaskType) -> None:
        where = f"task dictionary {self.name!r}, type {task_type.name!r}"
        unknown = sorted(set(task_type.concurrent) - set(self._by_name))
        if unknown:
            raise PluginError(
                f"{where}: declares concurrent unknown types {', '.join(unknown)}; "
                f"known: {', '.join(self._by_name)}"
            )
        for name in sorted(task_type.concurrent):
            other = self._by_name[name]
            if task_type.decomposition is not None or other.decomposition is not None:
                composite = task_type.name if task_type.decomposition is not None else name
                raise PluginError(
                    f"{where}: declares concurrent {name!r}, but {composite!r} is composite "
                    "(no vehicle holds a composite task)"
                )
            if task_type.name not in other.concurrent:
                raise PluginError(
                    f"{where}: declares concurrent {name!r}, but {name!r} does not declare "
                    f"{task_type.name!r} back (a compatibility holds both ways: add "
                    f"{task_type.name!r} to the concurrent types of {name!r})"
                )

    def _check_decomposition(self, task_type: TaskType) -> None:
        rule = task_type.decomposition
        if rule is None:
            return
        where = f"task dictionary {self.name!r}, type {task_type.name!r}"
        named = set(rule.adopts)
        if isinstance(rule, AreaSplit):
            named.add(rule.child_type)
            if task_type.geometry is not Geometry.AREA:
                raise PluginError(f"{where}: an area split needs an area type")
        unknown = sorted(named - set(self._by_name))
        if unknown:
            raise PluginError(
                f"{where}: its decomposition names unknown types {', '.join(unknown)}; "
                f"known: {', '.join(self._by_name)}"
            )

    def concurrent(self, first: str, second: str) -> bool:
        """Whether a vehicle may hold a task of type ``first`` and one of ``second`` at once
        (False for a type unknown here)."""
        kind = self._by_name.get(first)
        return kind is not None and second in kind.concurrent

    def decomposition(self, task_type: str) -> Decomposition | None:
        """The decomposition of ``task_type`` (None: a type unknown here, or not composite)."""
        kind = self._by_name.get(task_type)
        return None if kind is None else kind.decomposition

    def __repr__(self) -> str:
        return f"TaskDictionary({self.name!r}, {list(self._by_name)})"

    def __iter__(self) -> Iterator[TaskType]:
        return iter(self._by_name.values())

    def __len__(self) -> int:
        return len(self._by_name)

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def __getitem__(self, name: str) -> TaskType:
        try:
            return self._by_name[name]
        except KeyError:
            raise UsageError(
                f"task dictionary {self.name!r} has no type {name!r}; "
                f"known: {', '.join(self._by_name)}"
            ) from None

    @property
    def names(self) -> list[str]:
        return list(self._by_name)

    def by_code(self, code: int) -> TaskType | None:
        return self._by_code.get(code)

    def capability_bits(self, names: Iterable[str]) -> int:
        """The ``capability_bits`` of a vehicle that can do these types."""
        bits = 0
        for name in names:
            bits |= self[name].capability_mask
        return bits

    def can_do(self, task_type: str, capability_bits: int) -> bool:
        """Whether a vehicle announcing ``capability_bits`` can do ``task_type``."""
        return bool(capability_bits & self[task_type].capability_mask)

    def follow_ups(
        self, task_type: str, *, outcomes: Collection[str] = (), squad_capability_bits: int = 0
    ) -> list[TaskType]:
        """The types a finished ``task_type`` spawns, given the outcome labels it reported and
        the OR of the capability bits of every vehicle known to the squad."""
        spawned = []
        for spawn in self[task_type].spawns:
            if spawn.when is not None and spawn.when not in outcomes:
                continue
            child = self._by_name[spawn.task_type]
            if spawn.needs_capable_vehicle and not squad_capability_bits & child.capability_mask:
                continue
            spawned.append(child)
        return spawned

    def check_definition(self, task_type: str, area: TaskArea | None, parameter: int | None) -> str:
        """Why a definition does not fit this dictionary ("" when it does)."""
        kind = self._by_name.get(task_type)
        if kind is None:
            return f"type {task_type!r} is not in task dictionary {self.name!r} ({', '.join(self._by_name)})"
        if kind.geometry is Geometry.AREA and area is None:
            return f"{task_type} is an area task: it needs an area"
        if kind.geometry is Geometry.POINT and area is not None:
            return f"{task_type} is a point task: it takes no area"
        if parameter is not None and kind.parameter is None:
            return f"{task_type} takes no parameter (got {parameter})"
        return ""

    def to_message(self, task: Task, *, utc_offset_s: float = 0.0) -> dict[str, Any]:
        """The ``d2caf.Task`` form of a task's definition.

        ``created_s`` (instance clock) becomes ``created_time_of_day_s`` through
        :func:`time_of_day_s`; the area orientation is folded into [0, 180) (:meth:`TaskArea.folded`).
        """
        kind = self[task.task_type]
        area: dict[str, float] | None = None
        if task.area is not None:
            area = {
                "width_m": task.area.width_m,
                "length_m": task.area.length_m,
                "orientation_deg": task.area.folded().orientation_deg,
            }
        type_value: str | int = (
            TASK_TYPE_WIRE_NAMES[kind.code] if kind.code < len(TASK_TYPE_WIRE_NAMES) else kind.code
        )
        return {
            "task_id": task.id.to_message(),
            "task_type": type_value,
            "east_m": task.east_m,
            "north_m": task.north_m,
            "area": area,
            "priority": task.priority,
            "created_time_of_day_s": time_of_day_s(task.created_s, utc_offset_s=utc_offset_s),
            "parameter": task.parameter,
            "parent": None if task.parent is None else task.parent.to_message(),
        }

    def from_message(
        self, message: Mapping[str, Any], *, now_s: float, utc_offset_s: float = 0.0
    ) -> Task:
        """The task a ``d2caf.Task`` dict defines, open in epoch 0.

        ``created_s`` is placed on this instance's clock with :func:`clock_s_from_time_of_day`
        (nearest to ``now_s``). A message this dictionary cannot read raises ``DecodeError``.
        """
        task_id = TaskId.from_message(message_field(message, "task_id", TASK_KEY))
        where = f"{TASK_KEY} {task_id}"
        raw_type = message_field(message, "task_type", where)
        kind = self._type_of(raw_type)
        if kind is None:
            known = ", ".join(f"{t.name}={t.code}" for t in self)
            raise DecodeError(
                f"{where}: task type {raw_type!r} is not in task dictionary {self.name!r} ({known})"
            )
        try:
            area = _area_of(message.get("area"))  # read first: its error is the one reported
            parameter = message.get("parameter")
            parameter = None if parameter is None else int(parameter)
            parent = _parent_of(task_id, message)
            task = Task(
                id=task_id,
                task_type=kind.name,
                east_m=finite_float(message_field(message, "east_m", where)),
                north_m=finite_float(message_field(message, "north_m", where)),
                area=area,
                priority=int(message_field(message, "priority", where)),
                created_s=clock_s_from_time_of_day(
                    float(message_field(message, "created_time_of_day_s", where)),
                    now_s=now_s,
                    utc_offset_s=utc_offset_s,
                ),
                parameter=parameter,
                updated_s=now_s,
                parent=parent,
                composite=kind.decomposition is not None,
            )
        # UsageError is a ValueError; int(inf) and float(10**400) overflow
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise DecodeError(f"{where}: {exc}") from exc
        problem = self.check_definition(task.task_type, task.area, task.parameter)
        if problem:
            raise DecodeError(f"{where}: {problem}")
        return task

    def _type_of(self, value: Any) -> TaskType | None:
        if isinstance(value, str):
            if value in TASK_TYPE_WIRE_NAMES:
                return self._by_code.get(TASK_TYPE_WIRE_NAMES.index(value))
            return self._by_name.get(value)  # a dictionary name, e.g. from a JSON client
        if isinstance(value, int):
            return self._by_code.get(value)
        return None


def _parent_of(task_id: TaskId, message: Mapping[str, Any]) -> TaskId | None:
    # the parent a d2caf.Task names; the caller turns errors into DecodeError
    parent = message.get("parent")
    if parent is None:
        return None
    parent_id = TaskId.from_message(parent)
    if parent_id == task_id:
        raise ValueError("the task names itself as its parent")
    return parent_id


def _area_of(area_message: Any) -> TaskArea | None:
    # the area of a d2caf.Task (None: a point task); the caller turns errors into DecodeError
    if area_message is None:
        return None
    return TaskArea(
        float(area_message["width_m"]),
        float(area_message["length_m"]),
        float(area_message["orientation_deg"]),
    )

"""Implicit reservations: what the squad derives from a held task and its vehicle's band at no
byte, what is still said and how compactly, and that any order of what is heard gives the same
reservations (d2caf.waterspace_implicit, d2caf.waterspace)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hypothesis import given
from hypothesis import strategies as st

from d2caf.adapter import Prediction, TaskPhase, TaskProgress, VehicleStatus
from d2caf.mcm_tasks import MCM_TASKS
from d2caf.plans import PlanParams
from d2caf.tasks import Task, TaskManager
from d2caf.waterspace import RESERVATION_KEY, Waterspace, WaterspaceSettings, footprint_of
from d2caf.waterspace_geometry import DepthBand
from d2caf.waterspace_implicit import BAND_COPIES, WHOLE_COLUMN, box_within, implied_box
from d2caf_codecs.sets import d2caf_message_set

CODEC = d2caf_message_set()["Reservation"]
SETTINGS = WaterspaceSettings()
PERIOD_S = 60.0


@dataclass
class FakeAdapter:
    plan_params: PlanParams = field(default_factory=PlanParams)
    progress: TaskProgress = field(default_factory=TaskProgress)

    @property
    def status(self) -> VehicleStatus:
        return VehicleStatus(0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 100.0)


@dataclass
class FakeAgent:
    name: str
    vehicle_id: int
    adapter: FakeAdapter = field(default_factory=FakeAdapter)


@dataclass
class Mate:
    last_heard_s: float
    current_task: dict[str, Any] | None = None
    id: int = 2


@dataclass
class Mates:
    known: dict[int, Mate] = field(default_factory=dict)

    def get(self, collaborator_id: int) -> Mate | None:
        return self.known.get(collaborator_id)

    def collaborators(self) -> list[Mate]:
        return list(self.known.values())


class Instance:
    """One instance with one vehicle, its own task list, a link to the others."""

    def __init__(
        self,
        vehicle: int,
        params: PlanParams | None = None,
        settings: WaterspaceSettings = SETTINGS,
    ) -> None:
        self.tasks = TaskManager(MCM_TASKS, vehicle)
        self.agent = FakeAgent(f"v{vehicle}", vehicle, FakeAdapter(params or PlanParams()))
        self.space = Waterspace(settings, PERIOD_S, tasks=self.tasks)
        self.vehicle = vehicle

    def hear(self, key: str, message: dict[str, Any], source: int, now_s: float) -> None:
        self.space.heard_from(source, now_s)
        if key == RESERVATION_KEY:
            self.space.heard(CODEC.decode(CODEC.encode(message)), now_s, source=source)
        elif key == "d2caf.Task":
            self.tasks.merge_task(message, source=source, now_s=now_s)
        else:
            self.tasks.merge_update(message, source=source, now_s=now_s)


class Link:
    def __init__(self, *instances: Instance) -> None:
        self.instances = {i.vehicle: i for i in instances}
        self.sent: list[tuple[int, str, dict[str, Any]]] = []

    def say(self, source: int, key: str, message: dict[str, Any], now_s: float) -> None:
        self.sent.append((source, key, message))
        for vehicle, instance in self.instances.items():
            if vehicle != source:
                instance.hear(key, message, source, now_s)

    def create(self, source: int, east_m: float, north_m: float) -> Task:
        made = self.instances[source].tasks.create("reacquire", east_m, north_m, now_s=0.0)
        self.say(source, "d2caf.Task", made.message, 0.0)
        return made.task

    def run(self, vehicle: int, task: Task, now_s: float) -> None:
        instance = self.instances[vehicle]
        for step in (instance.tasks.claim, instance.tasks.start):
            transition = step(task.id, now_s=now_s, vehicle=vehicle)
            self.say(vehicle, transition.key, transition.message, now_s)
        instance.agent.adapter.progress = TaskProgress(
            task.id, TaskPhase.RUNNING, remaining_s=600.0
        )

    def finish(self, vehicle: int, task: Task, now_s: float) -> None:
        instance = self.instances[vehicle]
        transition = instance.tasks.complete(task.id, now_s=now_s, vehicle=vehicle)
        self.say(vehicle, transition.key, transition.message, now_s)
        instance.agent.adapter.progress = TaskProgress()

    def step(self, now_s: float) -> list[tuple[int, dict[str, Any]]]:
        said = []
        for vehicle, instance in self.instances.items():
            for key, message in instance.space.step(now_s, [instance.agent], instance.tasks):
                said.append((vehicle, message))
                self.say(vehicle, key, message, now_s)
        for vehicle in self.instances:  # every instance's Status, every period
            for other, instance in self.instances.items():
                if other != vehicle:
                    instance.space.heard_from(vehicle, now_s)
        return said


def feasible(instance: Instance, task: Task, now_s: float) -> bool:
    prediction = {task.id: Prediction(True, 300.0, 10.0)}
    screened = instance.space.screen(
        instance.vehicle, prediction, instance.tasks.tasks, PlanParams(), now_s
    )
    return screened[task.id].feasible


def test_the_first_tasks_say_their_band_compactly_and_the_next_in_that_band_cost_nothing() -> None:
    link = Link(Instance(2), Instance(3))
    zeroth, first = link.create(3, 100.0, 100.0), link.create(3, 500.0, 500.0)
    second, near_second = link.create(3, 900.0, 500.0), link.create(3, 930.0, 500.0)
    link.run(2, zeroth, 0.0)
    said = link.step(0.0)
    assert len(said) == 1 and said[0][1].get("box") is None  # the box follows from the task
    assert len(CODEC.encode(said[0][1])) == 7
    assert len(link.step(PERIOD_S)) == 1  # said once more: a lost frame must not hide it
    assert link.step(2 * PERIOD_S) == []
    link.finish(2, zeroth, 150.0)
    link.run(2, first, 160.0)  # the band has gone out twice: a third time, on a lossy link
    assert len(link.step(160.0)) == 1
    link.finish(2, first, 300.0)
    link.run(2, second, 310.0)
    assert link.step(310.0) == []  # the claim and the band said before: nothing to send
    peer = link.instances[3]
    assert not feasible(peer, near_second, 320.0)
    held = peer.space.live(320.0)
    assert [(r.vehicle, r.task_id) for r in held] == [(2, second.id)]
    mine = footprint_of(second, PlanParams(), SETTINGS)
    assert (held[0].box, held[0].band) == (mine.box, mine.band)
    assert link.instances[2].space.counts.implicit == 1
    assert link.instances[2].space.counts.sent >= BAND_COPIES
    link.finish(2, second, 400.0)
    assert link.step(400.0) == [] and feasible(peer, near_second, 410.0)


def test_a_band_the_squad_knows_for_the_task_type_costs_no_message_at_all() -> None:
    usual = WaterspaceSettings(depth_by_task_type=(("reacquire", 10.0),))
    link = Link(Instance(2, settings=usual), Instance(3, settings=usual))
    task, near = link.create(3, 500.0, 500.0), link.create(3, 530.0, 500.0)
    link.run(2, task, 0.0)
    assert link.step(0.0) == [] and link.step(PERIOD_S) == []
    peer = link.instances[3]
    (held,) = peer.space.live(70.0)
    assert held.band == footprint_of(task, PlanParams(depth_m=10.0), usual).band
    assert not feasible(peer, near, 70.0)
    # another depth than the usual one is said
    deep = Link(Instance(2, PlanParams(depth_m=30.0), usual), Instance(3, settings=usual))
    other = deep.create(3, 500.0, 500.0)
    deep.run(2, other, 0.0)
    (said,) = deep.step(0.0)
    assert said[1]["top_m"] == 26.0


def test_a_box_larger_than_the_implied_one_is_said_with_its_box() -> None:
    wide = PlanParams(inspect_box_m=120.0)
    link = Link(Instance(2, wide), Instance(3))
    task, near = link.create(3, 500.0, 500.0), link.create(3, 560.0, 500.0)
    link.run(2, task, 0.0)
    said = link.step(0.0)
    assert said[0][1]["box"] is not None and len(CODEC.encode(said[0][1])) == 12
    own = footprint_of(task, wide, SETTINGS)
    assert link.instances[3].space.live(1.0)[0].box == own.box
    assert not feasible(link.instances[3], near, 1.0)


def test_a_band_said_before_its_task_is_heard_is_placed_when_the_task_comes() -> None:
    holder, peer = Instance(2), Instance(3)
    made = holder.tasks.create("reacquire", 500.0, 500.0, now_s=0.0)
    holder.tasks.claim(made.task.id, now_s=0.0, vehicle=2)
    holder.agent.adapter.progress = TaskProgress(made.task.id, TaskPhase.RUNNING, remaining_s=9.0)
    (key, message), *_ = holder.space.step(0.0, [holder.agent], holder.tasks)
    peer.hear(key, message, 2, 1.0)  # the claim and the task itself were lost
    assert peer.space.live(1.0) == []
    peer.hear("d2caf.Task", made.message, 2, 30.0)
    peer.space.step(31.0, [peer.agent], peer.tasks)
    (held,) = peer.space.live(32.0)
    assert held.task_id == made.task.id and held.band == DepthBand(6.0, 14.0)


def test_a_vehicle_that_said_no_band_holds_the_whole_column_while_it_is_heard() -> None:
    mates = Mates({2: Mate(0.0, {"task_id": {"creator": 3, "sequence": 1}})})
    peer = Instance(3)
    peer.space.collaborators = mates
    claimed = peer.tasks.create("reacquire", 500.0, 500.0, now_s=0.0).task
    named = peer.tasks.create("reacquire", 900.0, 500.0, now_s=0.0).task  # sequence 1
    peer.tasks.claim(claimed.id, now_s=0.0, vehicle=2)
    # the merged claim, and the task its Status names (its claim was lost): both held
    held = peer.space.live(10.0)
    assert [(r.task_id, r.band) for r in held] == [
        (claimed.id, WHOLE_COLUMN),
        (named.id, WHOLE_COLUMN),
    ]
    lifetime_s = SETTINGS.lifetime_periods * PERIOD_S
    assert peer.space.live(lifetime_s + 1.0) == []  # not heard for a lifetime: expired


def test_the_implied_box_holds_the_holders_own_footprint_with_default_params() -> None:
    tasks = TaskManager(MCM_TASKS, 1)
    for task_type in ("reacquire", "identify", "neutralize"):
        task = tasks.create(task_type, 123.0, -77.0, now_s=0.0).task
        own = footprint_of(task, PlanParams(depth_m=10.0), SETTINGS)
        implied = implied_box(task, own.band, SETTINGS)
        assert implied is not None and box_within(own.box, implied)
        assert Waterspace(SETTINGS, PERIOD_S).live(0.0) == []  # a bare manager derives nothing


# -- the merge, with implicit reservations ---------------------------------------------------------
def _script() -> tuple[list[tuple[str, dict[str, Any], int, float]], set[tuple[int, Any]]]:
    """What two vehicles (2, 3) of a squad say: tasks, claims, starts, ends, reservations; and
    the reservations held at the end."""
    link = Link(Instance(2), Instance(3, PlanParams(depth_m=20.0, inspect_box_m=60.0)))
    tasks = [link.create(3, 500.0 + 40.0 * k, 500.0) for k in range(5)]
    link.run(2, tasks[0], 10.0)
    link.run(3, tasks[1], 10.0)
    link.step(10.0)
    link.step(70.0)
    link.finish(2, tasks[0], 100.0)
    link.run(2, tasks[2], 110.0)
    link.step(110.0)
    link.instances[3].agent.adapter.plan_params = PlanParams(depth_m=30.0)
    link.run(3, tasks[3], 120.0)  # 3 holds two now, the second in another band: said
    link.step(120.0)
    link.finish(3, tasks[3], 200.0)
    link.run(3, tasks[4], 210.0)  # in the band said last: implied
    link.step(210.0)
    script = [(key, m, source, 10.0 * k) for k, (source, key, m) in enumerate(link.sent)]
    return script, {(2, tasks[2].id), (3, tasks[1].id), (3, tasks[4].id)}


SCRIPT, HELD = _script()
END_S = 10.0 * len(SCRIPT)


@given(
    st.permutations(range(len(SCRIPT))),
    st.lists(st.integers(0, len(SCRIPT) - 1), max_size=len(SCRIPT)),
)
def test_implicit_reservations_are_the_same_in_any_order_and_with_duplicates(
    order: list[int], copies: list[int]
) -> None:
    def observer(sequence: list[int]) -> list[Any]:
        watcher = Instance(7)
        for index in sequence:
            key, message, source, heard_s = SCRIPT[index]
            watcher.hear(key, message, source, heard_s)
        watcher.space.step(END_S, [watcher.agent], watcher.tasks)
        return watcher.space.live(END_S)

    expected = observer(list(range(len(SCRIPT))))
    assert {(r.vehicle, r.task_id) for r in expected} == HELD
    bands = {r.task_id.sequence: r.band for r in expected if r.vehicle == 3}
    assert bands == {1: DepthBand(16.0, 24.0), 4: DepthBand(26.0, 34.0)}
    assert observer(list(order) + list(copies)) == expected

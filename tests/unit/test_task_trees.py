"""Task trees: decomposition of a composite task, parent/child state, the parent link on the wire,
and convergence of concurrent decompositions (d2caf.tasks.decomposition, d2caf.decomposer)."""

from __future__ import annotations

import dataclasses
import math
import random
from collections.abc import Iterable, Sequence
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from d2caf.allocation.base import needs_doing
from d2caf.decomposer import Decomposer
from d2caf.errors import DecodeError, PluginError, UsageError
from d2caf.mcm_tasks import MCM_TASKS
from d2caf.plans import PerformanceModel, PlanParams, predict_task
from d2caf.tasks import (
    TASK_KEY,
    TASK_UPDATE_KEY,
    Geometry,
    Task,
    TaskArea,
    TaskDictionary,
    TaskId,
    TaskManager,
    TaskState,
    TaskTransition,
    TaskType,
)
from d2caf.tasks.decomposition import (
    MAX_DERIVED_CHILDREN,
    AreaSplit,
    Worker,
    derived_id,
    tree_progress,
    tree_state,
)
from d2caf_codecs.sets import d2caf_message_set

S = TaskState
Heard = tuple[str, dict[str, Any], int]
CODECS = d2caf_message_set()
AREA = TaskArea(2000.0, 1500.0)
SURVEYORS = (
    Worker(1, frozenset({"survey"}), 2.0),
    Worker(6, frozenset({"survey"}), 1.5),
    Worker(2, frozenset({"reacquire", "identify"}), 1.5),
)


def clearance(tasks: TaskManager, now_s: float = 100.0) -> TaskTransition:
    return tasks.create(
        "clearance", 1000.0, 750.0, now_s=now_s, area=AREA, priority=4, parameter=180
    )


def wire(message: dict[str, Any]) -> dict[str, Any]:
    """A d2caf.Task as a peer hears it: through the codec."""
    codec = CODECS["Task"]
    decoded: dict[str, Any] = codec.decode(codec.encode(message))
    return decoded


def deliver(tasks: TaskManager, heard: Iterable[Heard], now_s: float = 200.0) -> None:
    for key, message, source in heard:
        tasks.merge(key, message, source=source, now_s=now_s)


# -- the split --------------------------------------------------------------------------------
def test_survey_boxes_have_whole_lanes_in_proportion_to_the_cruise_speeds() -> None:
    tasks = TaskManager(MCM_TASKS, 5)
    parent = clearance(tasks).task
    boxes = [t.task for t in tasks.decompose(parent.id, SURVEYORS, now_s=110.0)]
    assert [b.id for b in boxes] == [TaskId(5, 1), TaskId(5, 2)]
    assert all(b.parent == parent.id and b.task_type == "survey" for b in boxes)
    # 2000 m at most 180 m apart: 12 lanes of 166.7 m, 7 for the 2.0 m/s vehicle and 5 for 1.5
    assert [b.area.width_m for b in boxes if b.area] == [1164.0, 832.0]
    assert [(b.east_m, b.north_m) for b in boxes] == [(584.0, 750.0), (1584.0, 750.0)]
    assert all(b.area is not None and b.area.length_m == 1500.0 for b in boxes)
    assert {b.parameter for b in boxes} == {180}
    assert {b.priority for b in boxes} == {4} and {b.created_s for b in boxes} == {100.0}
    # the boxes cover the parent: side by side, at most the wire's 4 m apart
    left, right = boxes
    assert left.area is not None and right.area is not None
    assert left.east_m - left.area.width_m / 2 == pytest.approx(0.0, abs=4.0)
    gap_m = (right.east_m - right.area.width_m / 2) - (left.east_m + left.area.width_m / 2)
    assert 0.0 <= gap_m <= 4.0
    assert right.east_m + right.area.width_m / 2 == pytest.approx(2000.0, abs=4.0)


def finish_times(boxes: Sequence[Task], workers: Sequence[Worker]) -> list[float]:
    surveyors = [
        w for w in sorted(workers, key=lambda w: w.vehicle_id) if "survey" in w.capabilities
    ]
    times = []
    for box, worker in zip(boxes, surveyors, strict=True):
        model = PerformanceModel(cruise_speed_mps=worker.cruise_speed_mps)
        start = (box.east_m, box.north_m)  # from its box: the survey legs alone
        plan = PlanParams(survey_lane_spacing_m=float(box.parameter or 180))
        times.append(predict_task(box, start, model, plan).duration_s)
    return times


@settings(max_examples=60)
@given(
    st.lists(st.floats(0.8, 3.0), min_size=2, max_size=4),
    st.floats(800, 4000),
    st.floats(600, 3000),
)
def test_the_boxes_take_about_as_long_as_each_other(
    speeds: list[float], width_m: float, length_m: float
) -> None:
    workers = [Worker(i + 1, frozenset({"survey"}), speed) for i, speed in enumerate(speeds)]
    lanes = math.ceil(width_m / 100.0)
    if lanes < 3 * len(workers):
        return  # too few lanes to share finely: whole lanes cannot balance
    tasks = TaskManager(MCM_TASKS, 3)
    parent = tasks.create(
        "clearance", 0.0, 0.0, now_s=0.0, area=TaskArea(width_m, length_m), parameter=100
    ).task
    boxes = [t.task for t in tasks.decompose(parent.id, workers, now_s=0.0)]
    times = finish_times(boxes, workers)
    # each box is within one lane (and its turn) of its share: two lanes apart at most
    lane_s = [(length_m + 200.0) / w.cruise_speed_mps for w in workers]
    assert max(times) - min(times) <= 2 * max(lane_s)


def test_the_split_is_a_pure_function_of_the_parent_and_the_table() -> None:
    rule = MCM_TASKS["clearance"].decomposition
    assert isinstance(rule, AreaSplit)
    parent = clearance(TaskManager(MCM_TASKS, 5)).task
    assert rule.split(parent, SURVEYORS) == rule.split(parent, list(reversed(SURVEYORS)))
    assert rule.split(parent, [w for w in SURVEYORS if "survey" not in w.capabilities]) == []
    twelve = [Worker(i, frozenset({"survey"}), 1.5) for i in range(12)]
    assert len(rule.split(parent, twelve)) == MAX_DERIVED_CHILDREN


def test_a_rotated_clearance_is_split_across_its_width() -> None:
    tasks = TaskManager(MCM_TASKS, 5)
    parent = tasks.create(
        "clearance", 0.0, 0.0, now_s=0.0, area=TaskArea(1000.0, 600.0, 90.0), parameter=100
    ).task
    workers = [Worker(1, frozenset({"survey"}), 1.5), Worker(2, frozenset({"survey"}), 1.5)]
    boxes = [t.task for t in tasks.decompose(parent.id, workers, now_s=0.0)]
    # legs run east-west (90 deg): the width is north-south, so the boxes are one above the other
    assert [(b.east_m, b.north_m) for b in boxes] == [(0.0, 250.0), (0.0, -250.0)]
    assert all(b.area == TaskArea(500.0, 600.0, 90.0) for b in boxes)


# -- the tree's state -------------------------------------------------------------------------
def child(state: S, progress_pct: float = 0.0) -> Task:
    return Task(
        TaskId(1, 1), "survey", 0, 0, None, 0, 0.0, None, state=state, progress_pct=progress_pct
    )


@pytest.mark.parametrize(
    ("own", "children", "expected"),
    [
        (None, [], S.OPEN),
        (None, [S.OPEN, S.OPEN], S.OPEN),
        (None, [S.OPEN, S.CLAIMED], S.ACTIVE),
        (None, [S.DONE, S.OPEN], S.ACTIVE),
        (None, [S.DONE, S.CANCELLED], S.DONE),
        (None, [S.DONE, S.DONE], S.DONE),
        (None, [S.CANCELLED, S.CANCELLED], S.CANCELLED),
        (None, [S.FAILED, S.DONE], S.FAILED),
        (None, [S.ABANDONED, S.CANCELLED], S.FAILED),
        (None, [S.FAILED, S.ACTIVE], S.ACTIVE),
        (S.CANCELLED, [S.ACTIVE], S.CANCELLED),
        (S.ACTIVE, [S.DONE], S.DONE),  # a parent's own status other than a cancel is not its state
    ],
)
def test_a_parent_state_follows_its_children(own: S | None, children: list[S], expected: S) -> None:
    assert tree_state(own, [child(state) for state in children]) is expected


def test_progress_is_weighted_by_the_predicted_durations() -> None:
    rule = AreaSplit()
    big = dataclasses.replace(child(S.ACTIVE, 50.0), area=TaskArea(300, 1000), parameter=100)
    small = dataclasses.replace(child(S.DONE), area=TaskArea(100, 1000), parameter=100)
    gone = dataclasses.replace(child(S.CANCELLED), area=TaskArea(900, 1000), parameter=100)
    assert tree_progress(rule, [big, small, gone]) == pytest.approx((3 * 50 + 1 * 100) / 4)
    assert tree_progress(rule, []) == 0.0


def test_a_parent_follows_its_children_through_their_lives() -> None:
    tasks = TaskManager(MCM_TASKS, 5)
    parent = clearance(tasks).task
    assert parent.composite and parent.state is S.OPEN and not needs_doing(parent)
    one, two = (t.task.id for t in tasks.decompose(parent.id, SURVEYORS, now_s=110.0))
    tasks.claim(one, now_s=120.0, vehicle=1)
    tasks.start(one, now_s=121.0, vehicle=1)
    assert tasks.tasks[parent.id].state is S.ACTIVE
    tasks.report_progress(one, 50.0, now_s=130.0, vehicle=1)
    assert 0.0 < tasks.tasks[parent.id].progress_pct < 50.0
    tasks.complete(one, now_s=140.0, vehicle=1)
    tasks.claim(two, now_s=150.0, vehicle=6)
    tasks.start(two, now_s=151.0, vehicle=6)
    tasks.complete(two, now_s=160.0, vehicle=6)
    assert tasks.tasks[parent.id].state is S.DONE
    assert tasks.tasks[parent.id].progress_pct == 100.0
    # a contact's follow-up joins the finished clearance: it has work again
    reacquire = tasks.create("reacquire", 300.0, 200.0, now_s=170.0, parameter=7).task
    assert reacquire.parent == parent.id
    assert tasks.tasks[parent.id].state is S.ACTIVE


def test_a_composite_task_is_never_claimed() -> None:
    tasks = TaskManager(MCM_TASKS, 5)
    parent = clearance(tasks).task
    with pytest.raises(UsageError, match="composite: its children are done, not it"):
        tasks.claim(parent.id, now_s=1.0, vehicle=2)


def test_cancelling_a_parent_cancels_its_open_children_and_leaves_the_finished() -> None:
    tasks = TaskManager(MCM_TASKS, 5)
    parent = clearance(tasks).task
    one, two = (t.task.id for t in tasks.decompose(parent.id, SURVEYORS, now_s=110.0))
    tasks.claim(one, now_s=120.0, vehicle=1)
    tasks.start(one, now_s=121.0, vehicle=1)
    tasks.complete(one, now_s=122.0, vehicle=1)
    follow = tasks.create("reacquire", 300.0, 200.0, now_s=130.0, parameter=7).task
    done = tasks.cancel_tree(parent.id, now_s=140.0, vehicle=5)
    assert [t.task.id for t in done] == [parent.id, two, follow.id]
    assert all(t.key == TASK_UPDATE_KEY and t.message["state"] == "cancelled" for t in done)
    assert tasks.tasks[one].state is S.DONE
    assert tasks.tasks[parent.id].state is S.CANCELLED
    # nothing joins a cancelled tree; and it is not decomposed again
    assert tasks.create("reacquire", 310.0, 210.0, now_s=150.0).task.parent is None
    assert tasks.decompose(parent.id, SURVEYORS, now_s=160.0) == []


def test_follow_ups_join_the_clearance_whose_area_holds_them() -> None:
    tasks = TaskManager(MCM_TASKS, 5)
    parent = clearance(tasks).task
    inside = tasks.create("identify", 1999.0, 1.0, now_s=1.0, parameter=3).task
    outside = tasks.create("reacquire", 2100.0, 700.0, now_s=2.0, parameter=4).task
    survey = tasks.create("survey", 500.0, 500.0, now_s=3.0, area=TaskArea(10, 10)).task
    assert inside.parent == parent.id
    assert outside.parent is None and survey.parent is None  # survey is not adopted
    assert [t.id for t in tasks.children(parent.id)] == [inside.id]
    with pytest.raises(UsageError, match="its parent 9/9 is not known here"):
        tasks.create("reacquire", 0.0, 0.0, now_s=4.0, parent=TaskId(9, 9))


def test_a_creator_leaves_the_sequence_numbers_of_derived_children_free() -> None:
    tasks = TaskManager(MCM_TASKS, 5)
    parent = clearance(tasks).task
    after = tasks.create("reacquire", 5000.0, 0.0, now_s=1.0).task
    assert after.id == TaskId(5, parent.id.sequence + MAX_DERIVED_CHILDREN + 1)
    # and so does a restarted one, from its records
    again = TaskManager(MCM_TASKS, 5)
    again.restore([parent.as_dict()])
    assert again.create("reacquire", 5000.0, 0.0, now_s=2.0).task.id == after.id


def test_a_restored_manager_derives_the_same_tree() -> None:
    tasks = TaskManager(MCM_TASKS, 5)
    parent = clearance(tasks).task
    one, _ = (t.task.id for t in tasks.decompose(parent.id, SURVEYORS, now_s=110.0))
    tasks.claim(one, now_s=120.0, vehicle=1)
    tasks.start(one, now_s=121.0, vehicle=1)
    records = [t.as_dict() for t in tasks.tasks]
    again = TaskManager(MCM_TASKS, 7)
    again.restore(reversed(records))
    assert list(again.tasks) == list(tasks.tasks)
    assert again.tasks[parent.id].state is S.ACTIVE
    assert again.is_decomposed(parent.id)


# -- the wire ---------------------------------------------------------------------------------
def test_the_parent_link_travels_and_costs_what_the_spec_says() -> None:
    creator = TaskManager(MCM_TASKS, 5)
    parent = clearance(creator)
    boxes = creator.decompose(parent.task.id, SURVEYORS, now_s=110.0)
    follow = TaskManager(MCM_TASKS, 2)
    deliver(follow, [(TASK_KEY, wire(parent.message), 5)])
    reacquire = follow.create("reacquire", 300.0, 200.0, now_s=130.0, parameter=7)
    codec = CODECS["Task"]
    # the clearance: 1 presence bit more than before; a box and an adopted point 17 more
    assert codec.bit_size(parent.message) == 113
    assert [codec.bit_size(b.message) for b in boxes] == [129, 129]
    assert len(codec.encode(boxes[0].message)) == 17 == codec.max_bytes
    assert codec.bit_size(reacquire.message) == 102
    peer = TaskManager(MCM_TASKS, 9)
    heard = [parent, *boxes, reacquire]
    deliver(peer, [(TASK_KEY, wire(t.message), t.task.id.creator) for t in reversed(heard)])
    assert [t.id for t in peer.children(parent.task.id)] == [
        reacquire.task.id,  # 2/0
        boxes[0].task.id,
        boxes[1].task.id,
    ]
    assert peer.tasks[parent.task.id].composite
    same = [dataclasses.replace(t, created_s=0.0) for t in peer.tasks if t.id.creator == 5]
    assert same == [dataclasses.replace(t, created_s=0.0) for t in creator.tasks]


def test_a_task_that_names_itself_as_its_parent_is_refused() -> None:
    message = clearance(TaskManager(MCM_TASKS, 5)).message
    message = {**message, "parent": message["task_id"]}
    with pytest.raises(DecodeError, match="names itself as its parent"):
        MCM_TASKS.from_message(wire(message), now_s=0.0)


def test_a_cycle_of_parent_links_heard_does_not_hang() -> None:
    tasks = TaskManager(MCM_TASKS, 5)
    one = clearance(tasks).message
    two = {**one, "task_id": {"creator": 6, "sequence": 0}, "parent": one["task_id"]}
    one = {**one, "parent": two["task_id"]}
    peer = TaskManager(MCM_TASKS, 9)
    deliver(peer, [(TASK_KEY, wire(two), 6), (TASK_KEY, wire(one), 5)])
    assert {t.state for t in peer.tasks} == {S.OPEN}


def test_a_decomposition_naming_unknown_types_is_refused() -> None:
    kind = TaskType("clear", 0, 0, Geometry.AREA, decomposition=AreaSplit(child_type="sweep"))
    with pytest.raises(PluginError, match="its decomposition names unknown types sweep"):
        TaskDictionary("x", [kind])
    point = TaskType("clear", 0, 0, Geometry.POINT, decomposition=AreaSplit(child_type="clear"))
    with pytest.raises(PluginError, match="an area split needs an area type"):
        TaskDictionary("x", [point])


# -- convergence ------------------------------------------------------------------------------
def history(rnd: random.Random, decomposers: int) -> list[Heard]:
    """A clearance created on 5, decomposed concurrently by ``decomposers`` instances that
    heard it, then its children worked on by their vehicles, one after another."""
    creator = TaskManager(MCM_TASKS, 5)
    made = clearance(creator)
    pool: list[Heard] = [(TASK_KEY, wire(made.message), 5)]
    instances = [creator] + [TaskManager(MCM_TASKS, 10 + i) for i in range(decomposers - 1)]
    for tasks in instances[1:]:
        deliver(tasks, pool)
    for tasks in instances:
        for t in tasks.decompose(made.task.id, SURVEYORS, now_s=rnd.uniform(100, 200)):
            pool.append((TASK_KEY, wire(t.message), tasks.local_id))
    worker = instances[-1]
    children = [derived_id(made.task.id, k) for k in (1, 2)]
    for child_id, vehicle in zip(children, (1, 6), strict=True):
        for action in [worker.claim, worker.start, worker.complete][: rnd.randint(0, 3)]:
            made_now = action(child_id, now_s=300.0, vehicle=vehicle)
            pool.append((TASK_UPDATE_KEY, made_now.message, 2))
    last = worker.tasks[children[1]]
    if not last.state.terminal and rnd.random() < 0.3:
        pool.append((TASK_UPDATE_KEY, worker.cancel(last.id, now_s=400.0).message, 3))
    if not worker.tasks[made.task.id].state.terminal and rnd.random() < 0.3:
        pool.extend(
            (TASK_UPDATE_KEY, t.message, 5) for t in worker.cancel_tree(made.task.id, now_s=500.0)
        )
    return pool


@settings(max_examples=200)
@given(st.integers(1, 3), st.randoms(use_true_random=False))
def test_concurrent_decompositions_and_updates_merge_to_one_tree_in_any_order(
    decomposers: int, rnd: random.Random
) -> None:
    pool = history(rnd, decomposers)
    views = []
    for local_id in (40, 41, 42):
        heard = pool + [rnd.choice(pool) for _ in range(rnd.randint(0, len(pool)))]
        rnd.shuffle(heard)
        tasks = TaskManager(MCM_TASKS, local_id)
        deliver(tasks, heard)
        views.append((list(tasks.tasks), tasks.pending_ids()))
    first, pending = views[0]
    assert pending == []
    assert [t.task_type for t in first] == ["clearance", "survey", "survey"]  # one set of children
    for other in views[1:]:
        assert other == views[0]
    parent, boxes = first[0], first[1:]
    said = {
        (m["task_id"]["sequence"], m.get("state")) for key, m, _ in pool if key == TASK_UPDATE_KEY
    }
    if (0, "cancelled") in said:
        assert parent.state is S.CANCELLED
    elif all(box.state is S.DONE for box in boxes):
        assert (parent.state, parent.progress_pct) == (S.DONE, 100.0)
    elif all(box.state is S.OPEN for box in boxes):
        assert (parent.state, parent.progress_pct) == (S.OPEN, 0.0)
    elif any(box.state is S.ACTIVE for box in boxes):
        assert parent.state is S.ACTIVE


# -- the decomposer -----------------------------------------------------------------------------
class _NoCollaborators:
    def collaborators(self) -> list[Any]:
        return []


def test_the_creator_decomposes_at_once_and_another_instance_after_its_grace() -> None:
    creator = TaskManager(MCM_TASKS, 5)
    made = clearance(creator)
    peer = TaskManager(MCM_TASKS, 6)
    deliver(peer, [(TASK_KEY, wire(made.message), 5)])
    own, other = Decomposer(5, grace_s=120.0), Decomposer(6, grace_s=120.0)
    own.workers = other.workers = SURVEYORS
    none: Any = _NoCollaborators()
    assert len(own.step(creator, [], none, now_s=100.0)) == 2
    assert own.step(creator, [], none, now_s=101.0) == []  # once
    assert other.step(peer, [], none, now_s=100.0) == []
    assert other.step(peer, [], none, now_s=219.0) == []
    late = other.step(peer, [], none, now_s=221.0)
    assert [t.task for t in late] == [
        dataclasses.replace(t, updated_s=221.0) for t in creator.tasks if not t.composite
    ]


@dataclasses.dataclass
class _Heard:
    id: int
    capability_bits: int | None


class _Collaborators:
    def __init__(self, *heard: _Heard) -> None:
        self.heard = list(heard)

    def collaborators(self) -> list[_Heard]:
        return self.heard


def test_without_a_table_the_creator_waits_and_splits_for_the_surveyors_it_heard() -> None:
    tasks = TaskManager(MCM_TASKS, 5)
    parent = clearance(tasks).task
    decomposer = Decomposer(5, grace_s=120.0)
    survey_bit = MCM_TASKS["survey"].capability_mask
    heard: Any = _Collaborators(_Heard(3, survey_bit), _Heard(4, 0), _Heard(9, None))
    assert decomposer.step(tasks, [], heard, now_s=100.0) == []  # waits for the squad's Status
    heard.heard.append(_Heard(8, survey_bit | MCM_TASKS["reacquire"].capability_mask))
    boxes = [t.task for t in decomposer.step(tasks, [], heard, now_s=221.0)]
    # two surveyors at one default speed: 12 lanes, 6 each
    assert [b.area.width_m for b in boxes if b.area] == [1000.0, 1000.0]
    assert all(b.parent == parent.id for b in boxes)

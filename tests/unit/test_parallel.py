"""Parallel execution: declared compatibilities, an agent holding two tasks, the combined cost,
the allocators' fold rule, and a teammate's claim heard beside its running task."""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import pytest
import yaml

from d2caf.adapter import Poll, Prediction, TaskProgress, VehicleAdapter, VehicleStatus
from d2caf.agent import Agent
from d2caf.allocation.base import AllocationView, DecisionKind, Teammate
from d2caf.allocation.lalliance import LAllianceAllocator
from d2caf.allocation.lalliance_plan import heard_on_tasks
from d2caf.allocation.parallel import fold_decisions, held_beside
from d2caf.config import parse_config
from d2caf.errors import AdapterError, ConfigError, PluginError
from d2caf.mcm_tasks import MCM_TASKS
from d2caf.plans import PerformanceModel, PlanParams, plan_end, predict_folded, predict_task
from d2caf.tasks import Geometry, Task, TaskDictionary, TaskId, TaskManager, TaskState, TaskType
from d2caf.tasks.decomposition import AreaSplit
from d2caf_sitl.layout import plan_squad
from d2caf_sitl.scenario import load_scenario, scenario_file

# -- the dictionary's declarations -------------------------------------------------------------


def _types(**concurrent: frozenset[str]) -> list[TaskType]:
    names = ("scan", "relay", "photo")
    return [
        TaskType(name, code, code, Geometry.POINT, concurrent=concurrent.get(name, frozenset()))
        for code, name in enumerate(names)
    ]


def test_a_declaration_holds_both_ways() -> None:
    fields = TaskDictionary("fields", _types(scan=frozenset({"relay"}), relay=frozenset({"scan"})))
    assert fields.concurrent("scan", "relay") and fields.concurrent("relay", "scan")
    assert not fields.concurrent("scan", "photo") and not fields.concurrent("scan", "scan")
    assert not fields.concurrent("nothing", "scan")


def test_a_one_sided_declaration_is_refused_naming_the_missing_side() -> None:
    with pytest.raises(PluginError) as caught:
        TaskDictionary("fields", _types(scan=frozenset({"relay"})))
    message = str(caught.value)
    assert "type 'scan': declares concurrent 'relay'" in message
    assert "'relay' does not declare 'scan' back" in message


def test_an_unknown_concurrent_type_is_refused() -> None:
    with pytest.raises(PluginError, match=r"'photo': declares concurrent unknown types sonar"):
        TaskDictionary("fields", _types(photo=frozenset({"sonar"})))


def test_a_composite_type_cannot_be_concurrent() -> None:
    types = [
        TaskType("scan", 0, 0, Geometry.AREA, concurrent=frozenset({"field"})),
        TaskType(
            "field",
            1,
            1,
            Geometry.AREA,
            decomposition=AreaSplit(child_type="scan"),
            concurrent=frozenset({"scan"}),
        ),
    ]
    with pytest.raises(PluginError, match="'field' is composite"):
        TaskDictionary("fields", types)


def test_the_mcm_dictionary_ships_reacquire_beside_identify() -> None:
    assert MCM_TASKS.concurrent("reacquire", "identify")
    assert MCM_TASKS.concurrent("identify", "reacquire")
    for other in ("survey", "neutralize", "clearance"):
        assert not MCM_TASKS.concurrent("reacquire", other)
        assert not MCM_TASKS.concurrent(other, "identify")


# -- the combined cost --------------------------------------------------------------------------


def _task(manager: TaskManager, kind: str, east_m: float, north_m: float, **kw: Any) -> Task:
    return manager.create(
        kind, east_m, north_m, now_s=0.0, parameter=kw.pop("parameter", 1), **kw
    ).task


def test_the_folded_plan_flies_each_secondary_from_where_the_one_before_ends() -> None:
    tasks = TaskManager(MCM_TASKS, local_id=1)
    reacquire = _task(tasks, "reacquire", 400.0, 300.0)
    identify = _task(tasks, "identify", 700.0, 700.0, parameter=2)
    near = _task(tasks, "identify", 400.0, 300.0, parameter=3)
    model, params = PerformanceModel(cruise_speed_mps=2.0), PlanParams()
    assert plan_end(reacquire, params) == (400.0, 300.0)  # the box ends where it started
    folded = predict_folded(250.0, reacquire, [identify, near], model, params)
    # 500 m out to the identify and 500 m back, at 2 m/s, and two holds of 300 s
    assert folded.feasible and folded.duration_s == pytest.approx(
        250.0 + 250.0 + 300.0 + 250.0 + 300.0
    )
    alone = predict_task(identify, (400.0, 300.0), model, params)
    assert predict_folded(0.0, reacquire, [identify], model, params).energy_wh == alone.energy_wh
    # the same contact: no trip at all, only the identify's hold after the reacquire's dwell
    assert predict_folded(0.0, reacquire, [near], model, params).duration_s == 300.0


def test_the_folded_plan_is_refused_when_it_would_eat_the_reserve() -> None:
    tasks = TaskManager(MCM_TASKS, local_id=1)
    reacquire = _task(tasks, "reacquire", 0.0, 0.0)
    far = _task(tasks, "identify", 20000.0, 0.0, parameter=2)
    folded = predict_folded(0.0, reacquire, [far], PerformanceModel(), energy_left_wh=10.0)
    assert not folded.feasible and "Wh left" in folded.reason


# -- an agent holding two tasks -----------------------------------------------------------------


class HoldAdapter(VehicleAdapter):
    """A vehicle on station that costs tasks with the shared plans and finishes on our word."""

    def __init__(self, capabilities: frozenset[str]) -> None:
        super().__init__(vehicle_id=2, name="reacq")
        self.performance = PerformanceModel(cruise_speed_mps=1.0)
        self.plan_params = PlanParams()
        self.can = capabilities
        self.started: list[TaskId] = []
        self.finish = False

    def capabilities(self, now_s: float) -> frozenset[str]:
        return self.can

    def predict(self, task: Task, now_s: float) -> Prediction:
        return predict_task(task, (0.0, 0.0), self.performance, self.plan_params)

    def start_task(self, task: Task, now_s: float) -> None:
        self.started.append(task.id)
        self.finish = False

    def stop_task(self, now_s: float) -> None:
        pass

    def poll(self, now_s: float) -> Poll:
        status = VehicleStatus(now_s, 0.0, 0.0, 10.0, 0.0, 0.0, 90.0)
        return Poll(status, progress_pct=50.0, remaining_s=100.0, finished=self.finish)


def _agent(
    parallel: bool = True, can: frozenset[str] = frozenset({"reacquire", "identify", "neutralize"})
) -> tuple[Agent, TaskManager]:
    adapter = HoldAdapter(can)
    agent = Agent("reacq", 2, adapter, MCM_TASKS, parallel=parallel)
    return agent, TaskManager(MCM_TASKS, local_id=2)


def test_an_agent_holds_a_compatible_task_beside_the_running_one_and_both_complete() -> None:
    agent, tasks = _agent()
    reacquire = _task(tasks, "reacquire", 100.0, 0.0)
    identify = _task(tasks, "identify", 100.0, 0.0, parameter=2)
    agent.execute(reacquire.id, tasks, now_s=1.0)
    agent.step(2.0, tasks, 2)  # the vehicle reports: 100 s left
    claim, start = agent.fold(identify.id, tasks, now_s=3.0)
    # announced done when the combined plan is: what is left of the reacquire, then the hold
    assert claim.task.remaining_s == pytest.approx(100.0 + 300.0)
    assert start.task.state is TaskState.ACTIVE and start.task.vehicle == 2
    assert [t.id for t in agent.held(tasks)] == [reacquire.id, identify.id]
    status = agent.status_message(4.0, 2, tasks)
    assert status is not None and status["current_task"]["task_id"] == reacquire.id.to_message()

    adapter = agent.adapter
    assert isinstance(adapter, HoldAdapter)
    adapter.finish = True
    done = agent.step(10.0, tasks, 2)
    assert [t.task.id for t in done.transitions] == [reacquire.id]
    assert tasks.tasks[reacquire.id].state is TaskState.DONE
    assert adapter.started == [reacquire.id, identify.id]  # flown at once, on the same pass
    assert agent.adapter.progress.task_id == identify.id and agent.secondaries == []
    adapter.finish = True
    agent.step(20.0, tasks, 2)
    assert tasks.tasks[identify.id].state is TaskState.DONE


def test_an_agent_refuses_an_incompatible_pair() -> None:
    agent, tasks = _agent()
    reacquire = _task(tasks, "reacquire", 100.0, 0.0)
    neutralize = _task(tasks, "neutralize", 100.0, 0.0, parameter=2)
    other = _task(tasks, "reacquire", 200.0, 0.0, parameter=3)
    agent.execute(reacquire.id, tasks, now_s=1.0)
    with pytest.raises(AdapterError, match="neutralize is not concurrent with reacquire"):
        agent.fold(neutralize.id, tasks, now_s=2.0)
    with pytest.raises(AdapterError, match="reacquire is not concurrent with reacquire"):
        agent.fold(other.id, tasks, now_s=2.0)
    assert tasks.tasks[neutralize.id].state is TaskState.OPEN and agent.secondaries == []


@pytest.mark.parametrize(
    ("setting", "why"),
    [
        ("off", "parallel execution is off"),
        ("idle", "runs no task"),
        ("incapable", "cannot do identify"),
        ("held", "claimed by vehicle 5"),
    ],
)
def test_an_agent_refuses_a_fold_it_cannot_hold(setting: str, why: str) -> None:
    can = (
        frozenset({"reacquire"}) if setting == "incapable" else frozenset({"reacquire", "identify"})
    )
    agent, tasks = _agent(parallel=setting != "off", can=can)
    reacquire = _task(tasks, "reacquire", 100.0, 0.0)
    identify = _task(tasks, "identify", 100.0, 0.0, parameter=2)
    if setting != "idle":
        agent.execute(reacquire.id, tasks, now_s=1.0)
    if setting == "held":
        tasks.claim(identify.id, now_s=1.5, vehicle=5)
    with pytest.raises(AdapterError, match=why):
        agent.fold(identify.id, tasks, now_s=2.0)


def test_a_secondary_taken_by_another_is_let_go() -> None:
    agent, tasks = _agent()
    reacquire = _task(tasks, "reacquire", 100.0, 0.0)
    identify = _task(tasks, "identify", 100.0, 0.0, parameter=2)
    agent.execute(reacquire.id, tasks, now_s=1.0)
    agent.fold(identify.id, tasks, now_s=2.0)
    tasks.abandon(identify.id, now_s=3.0, vehicle=2)  # a takeover: abandoned for us, reopened
    tasks.reopen(identify.id, now_s=3.0, vehicle=4)
    tasks.claim(identify.id, now_s=3.0, vehicle=4)
    adapter = agent.adapter
    assert isinstance(adapter, HoldAdapter)
    adapter.finish = True
    agent.step(10.0, tasks, 2)
    assert adapter.started == [reacquire.id] and agent.secondaries == []
    assert not agent.adapter.busy


# -- the allocators' rule ---------------------------------------------------------------------


def _view(
    tasks: list[Task], teammates: list[Teammate], theirs: dict[tuple[int, TaskId], Prediction]
) -> AllocationView:
    return AllocationView(
        now_s=100.0,
        vehicle_id=2,
        tasks=tasks,
        own_predictions={},
        own_progress=TaskProgress(),
        teammates=teammates,
        teammate_predictions=theirs,
        announcement_period_s=60.0,
        capabilities=frozenset({"reacquire", "identify"}),
        concurrent=MCM_TASKS.concurrent,
    )


def _mate(vehicle_id: int, current: TaskId | None = None, progress_pct: float = 0.0) -> Teammate:
    return Teammate(
        vehicle_id,
        0.0,
        0.0,
        frozenset({"reacquire", "identify"}),
        90.0,
        current,
        progress_pct,
        99.0,
        True,
        status_s=99.0,
    )


def test_a_task_is_folded_in_when_the_combined_plan_beats_every_teammate() -> None:
    tasks = TaskManager(MCM_TASKS, local_id=2)
    identify = _task(tasks, "identify", 100.0, 0.0)
    busy = tasks.claim(
        _task(tasks, "reacquire", 0.0, 0.0, parameter=2).id,
        now_s=1.0,
        vehicle=3,
        remaining_s=1000.0,
    ).task
    view = _view(
        list(tasks.tasks),
        [_mate(3, busy.id, progress_pct=50.0)],
        {(3, identify.id): Prediction(True, 400.0)},
    )
    # vehicle 3 is free in 500 s and then needs 400 s: 900 s; folded here, 700 s
    decisions = fold_decisions(view, {identify.id: Prediction(True, 700.0)})
    assert [(d.kind, d.task_id) for d in decisions] == [(DecisionKind.FOLD, identify.id)]
    assert "vehicle 3 in 900 s" in decisions[0].reason
    # folded, 750 s: within the margin of vehicle 3's 900 s, so better left to it
    assert fold_decisions(view, {identify.id: Prediction(True, 750.0)}) == []
    # an idle teammate does it in 400 s
    idle = _view(list(tasks.tasks), [_mate(3)], {(3, identify.id): Prediction(True, 400.0)})
    assert fold_decisions(idle, {identify.id: Prediction(True, 700.0)}) == []
    # nobody else can: folded
    alone = _view(list(tasks.tasks), [], {})
    assert [d.task_id for d in fold_decisions(alone, {identify.id: Prediction(True, 700.0)})] == [
        identify.id
    ]
    assert fold_decisions(alone, {identify.id: Prediction(False, math.inf)}) == []


def test_a_teammates_claim_stands_beside_the_running_task_its_status_names() -> None:
    tasks = TaskManager(MCM_TASKS, local_id=2)
    reacquire = _task(tasks, "reacquire", 0.0, 0.0)
    identify = _task(tasks, "identify", 100.0, 0.0, parameter=2)
    neutralize = _task(tasks, "neutralize", 100.0, 0.0, parameter=3)
    for task in (reacquire, identify, neutralize):
        tasks.claim(task.id, now_s=10.0, vehicle=3)
    # its Status (heard at 99 s, after the claims) names the reacquire
    mate = _mate(3, reacquire.id)
    known = {t.id: t for t in tasks.tasks}
    view = _view(list(tasks.tasks), [mate], {})
    assert held_beside(view, known, mate, known[identify.id])
    assert not held_beside(view, known, mate, known[neutralize.id])
    assert set(heard_on_tasks(view, known)[3]) == {reacquire.id, identify.id}
    serial = AllocationView(**{**view.__dict__, "concurrent": None})
    assert set(heard_on_tasks(serial, known)[3]) == {reacquire.id}
    # the running one done: the vehicle now flies the identify, before its Status says so
    tasks.start(reacquire.id, now_s=20.0, vehicle=3)
    tasks.complete(reacquire.id, now_s=30.0, vehicle=3)
    known = {t.id: t for t in tasks.tasks}
    assert held_beside(view, known, mate, known[identify.id])
    tasks.start(neutralize.id, now_s=20.0, vehicle=3)
    tasks.abandon(neutralize.id, now_s=30.0, vehicle=3)
    known = {t.id: t for t in tasks.tasks}
    lost = _mate(3, neutralize.id)
    assert not held_beside(view, known, lost, known[identify.id])  # not concurrent, let go


# -- the switch -------------------------------------------------------------------------------


def test_parallel_execution_is_a_switch_of_the_allocator_section() -> None:
    document: dict[str, Any] = {"instance": {"id": 1}, "allocator": {"kind": "lalliance"}}
    assert parse_config(document).parallel is False
    document["allocator"]["parallel"] = True
    config = parse_config(document)
    assert config.parallel is True and "parallel" not in config.allocator.params  # type: ignore[union-attr]


def test_parallel_execution_is_a_switch_of_the_scenario() -> None:
    document = yaml.safe_load(scenario_file("small_mission").read_text())
    assert load_scenario(document).parallel is False
    document["allocation"] = {"parallel": True}
    assert load_scenario(document).parallel is True
    document["allocation"] = {"parallel": "sometimes", "serial": True}
    with pytest.raises(ConfigError) as caught:
        load_scenario(document)
    assert "allocation.parallel" in str(caught.value) and "allocation.serial" in str(caught.value)


def _decide_until(allocator: Any, make_view: Any, until_s: float) -> list[Any]:
    started = []
    for now_s in range(100, int(until_s), 10):
        started += [
            d for d in allocator.decide(make_view(float(now_s))) if d.kind is DecisionKind.START
        ]
    return started


@pytest.mark.parametrize("parallel", [True, False])
def test_lalliance_waits_on_a_teammates_task_held_beside_its_running_one(parallel: bool) -> None:
    tasks = TaskManager(MCM_TASKS, local_id=3)
    reacquire = _task(tasks, "reacquire", 500.0, 0.0)
    identify = _task(tasks, "identify", 500.0, 0.0, parameter=2)
    tasks.claim(reacquire.id, now_s=10.0, vehicle=3, remaining_s=300.0)
    tasks.start(reacquire.id, now_s=10.0, vehicle=3)
    tasks.claim(identify.id, now_s=20.0, vehicle=3, remaining_s=900.0)  # folded in at 20 s
    tasks.start(identify.id, now_s=20.0, vehicle=3)

    def view(now_s: float) -> AllocationView:
        mate = Teammate(
            3, 500.0, 0.0, frozenset({"reacquire", "identify"}), 90.0, reacquire.id,
            40.0, now_s - 5.0, True, status_s=now_s - 5.0,
        )  # fmt: skip
        return AllocationView(
            now_s=now_s,
            vehicle_id=2,
            tasks=list(tasks.tasks),
            own_predictions={identify.id: Prediction(True, 700.0)},
            own_progress=TaskProgress(),
            teammates=[mate],
            teammate_predictions={(3, identify.id): Prediction(True, 300.0)},
            announcement_period_s=60.0,
            capabilities=frozenset({"identify"}),
            concurrent=MCM_TASKS.concurrent if parallel else None,
        )

    started = _decide_until(LAllianceAllocator(), view, 700.0)
    if parallel:  # heard on it: δ_slow, θ reached only after φ (the announced 900 s, + margin)
        assert started == []
    else:  # the Status names the reacquire only: nobody seems on the identify, taken over
        assert [d.task_id for d in started][:1] == [identify.id]


def test_after_a_restart_the_agent_takes_up_the_primary_and_holds_the_secondary_again() -> None:
    agent, tasks = _agent()
    identify = _task(tasks, "identify", 100.0, 0.0, parameter=2)  # first in the task list
    reacquire = _task(tasks, "reacquire", 100.0, 0.0)
    agent.execute(reacquire.id, tasks, now_s=1.0)
    agent.step(2.0, tasks, 2)
    agent.fold(identify.id, tasks, now_s=3.0)
    tasks.report_progress(reacquire.id, 50.0, now_s=4.0, vehicle=2, remaining_s=100.0)
    restarted, _ = _agent()  # a new agent, the same world model
    restarted.step(10.0, tasks, 2)
    assert restarted.adapter.progress.task_id == reacquire.id
    assert restarted.secondaries == [identify.id]


def test_a_secondarys_start_rides_again_with_the_next_two_statuses() -> None:
    agent, tasks = _agent()
    agent.status_period_s = 60.0
    reacquire = _task(tasks, "reacquire", 100.0, 0.0)
    identify = _task(tasks, "identify", 100.0, 0.0, parameter=2)
    agent.execute(reacquire.id, tasks, now_s=1.0)
    agent.step(2.0, tasks, 2)  # a Status: nothing held beside yet
    _, start = agent.fold(identify.id, tasks, now_s=3.0)

    def updates(now_s: float) -> list[dict[str, Any]]:
        return [m for key, m in agent.step(now_s, tasks, 2).messages if key == "d2caf.TaskUpdate"]

    assert updates(30.0) == []  # no Status due: nothing
    assert updates(62.0) == [start.message] and updates(122.0) == [start.message]
    assert updates(182.0) == []  # twice is enough
    assert start.message["state"] == "active" and start.message["remaining_s"] > 0


def test_a_parallel_scenario_turns_it_on_in_every_instance_of_the_process_squad(
    tmp_path: Path,
) -> None:
    path = scenario_file("small_mission")
    document = yaml.safe_load(path.read_text())
    channel = document["channel"]
    ports = itertools.count(21000)
    for parallel in (False, True):
        document["allocation"] = {"parallel": parallel}
        layout = plan_squad(
            load_scenario(document),
            scenario_path=path,
            channel_document=channel,
            workdir=tmp_path,
            time_scale=20.0,
            epoch=1000.0,
            ports=lambda: next(ports),
            salt=7,
            python="python3",
        )
        configs = [
            yaml.safe_load(layout.files[tmp_path / f"{name}.yaml"]) for name in layout.instances()
        ]
        with_agents = [c for c in configs if c.get("agents")]
        assert with_agents
        assert all(c["allocator"].get("parallel", False) is parallel for c in with_agents)

"""Task trees at sea: the squad's worker table from the instance configuration, the tree's
derived state in the world model (recorded, read back on restart, shown by ``d2caf log``), and
a parent's cancel reaching children the canceller never heard of."""

from __future__ import annotations

import json
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from d2caf.app import Application
from d2caf.cli_log import history_of
from d2caf.config import RpcConfig, parse_config
from d2caf.errors import ConfigError
from d2caf.mcm_tasks import MCM_TASKS
from d2caf.operator import OperatorService
from d2caf.rpc import RpcServer
from d2caf.runtime.sqlite_store import SQLiteStore
from d2caf.tasks import TaskArea, TaskId, TaskManager, TaskState
from d2caf.tasks.decomposition import Worker
from d2caf.transport import IdealMedium, MediumHub
from d2caf.worker_table import workers_document
from d2caf_sitl.clearance import squad_workers
from d2caf_sitl.scenario import load_scenario, scenario_file

TABLE = [
    {"vehicle_id": 8, "capabilities": ["survey"], "cruise_speed_mps": 1.5},
    {"vehicle_id": 7, "capabilities": ["survey"], "cruise_speed_mps": 2.0},
    {"vehicle_id": 9, "capabilities": ["reacquire", "identify"], "cruise_speed_mps": 1.5},
]
CLEARANCE = {
    "task_type": "clearance",
    "east_m": 1000.0,
    "north_m": 750.0,
    "area": {"width_m": 2000.0, "length_m": 1500.0},
    "parameter": 180,
}


def document(instance: int, workers: Any = TABLE, store: Path | None = None) -> dict[str, Any]:
    world = {"store": "memory"} if store is None else {"store": "sqlite", "path": str(store)}
    doc: dict[str, Any] = {
        "instance": {"id": instance, "name": f"i{instance}"},
        "task_dictionary": "mcm",
        "status_period_s": 30,
        "world": world,
        "streams": {
            "acoustic": {
                "transport": {"kind": "broker", "endpoint": "tcp://127.0.0.1:1"},
                "frame": {"auth_key_hex": "cd" * 16},
            }
        },
    }
    if workers is not None:
        doc["workers"] = workers
    return doc


def run_until(
    apps: tuple[Application, ...], done: Any, start_s: float, limit_s: float = 900.0
) -> float:
    now_s = start_s
    while now_s < start_s + limit_s:
        for app in apps:
            app.step(now_s)
        if done():
            return now_s
        now_s += 1.0
    raise AssertionError(f"not within {limit_s} s")


def call(server: RpcServer, method: str, params: Any) -> Any:
    request = {"jsonrpc": "2.0", "method": method, "params": params, "id": 1}
    reply = server.dispatcher.handle(json.dumps(request).encode(), authenticated=True)
    assert reply is not None
    answer = json.loads(reply)
    assert "result" in answer, answer
    return answer["result"]


# -- the worker table ---------------------------------------------------------------------------
def test_the_workers_section_is_the_decomposers_table_in_vehicle_id_order() -> None:
    config = parse_config(document(1), "i1.yaml")
    assert config.workers == (
        Worker(7, frozenset({"survey"}), 2.0),
        Worker(8, frozenset({"survey"}), 1.5),
        Worker(9, frozenset({"reacquire", "identify"}), 1.5),
    )
    app = Application.build(config)
    try:
        assert app.decomposer.workers == config.workers
    finally:
        app.close()
    assert parse_config(document(1, workers=None), "i1.yaml").workers is None


def test_every_problem_of_the_workers_section_is_named_with_its_key_path() -> None:
    wrong = [
        {"vehicle_id": 7, "capabilities": ["survey", "sweeping"], "cruise_speed_mps": 2.0},
        {"vehicle_id": 7, "capabilities": ["survey"], "cruise_speed_mps": 1.0},
        {"vehicle_id": 70, "capabilities": ["survey"], "cruise_speed_mps": 0},
        {"vehicle_id": 3, "capabilities": ["survey"], "speed": 1.0},
    ]
    with pytest.raises(ConfigError) as caught:
        parse_config(document(1, workers=wrong), "i1.yaml")
    text = str(caught.value)
    assert "workers[0].capabilities[1]: 'sweeping' is not a task type of the dictionary" in text
    assert "workers[1].vehicle_id: vehicle 7 is listed twice" in text
    assert "workers[2].vehicle_id: expected a whole number in 0..62, got 70" in text
    assert "workers[2].cruise_speed_mps: expected a finite number > 0, got 0" in text
    assert "workers[3].speed: unknown key" in text
    assert "workers[3].cruise_speed_mps: missing" in text


def test_the_squads_table_written_in_every_configuration_reads_back_as_the_scenarios() -> None:
    scenario = load_scenario(scenario_file("clearance"))
    table = squad_workers(scenario)
    read = parse_config(document(1, workers=workers_document(table)), "i1.yaml").workers
    assert read is not None and sorted(table, key=lambda w: w.vehicle_id) == list(read)


def _decompose(
    workers: Any, local_id: int, heard: Any = None
) -> tuple[TaskManager, list[Any], Any]:
    tasks = TaskManager(MCM_TASKS, local_id=local_id)
    if heard is None:
        made = tasks.create(
            "clearance", 1000.0, 750.0, now_s=0.0, area=TaskArea(2000.0, 1500.0), parameter=180
        )
        heard = made.message
    else:
        tasks.merge_task(heard, source=1, now_s=1.0)
    parent = TaskId.from_message(heard["task_id"])
    return tasks, [t.message for t in tasks.decompose(parent, workers, now_s=2.0)], heard


def test_two_instances_whose_tables_list_the_squad_differently_make_the_same_boxes() -> None:
    config = parse_config(document(1), "i1.yaml").workers
    assert config is not None
    reordered = list(reversed(config))  # another order, and its own agents listed last
    _, mine, parent = _decompose(config, 1)
    _, theirs, _ = _decompose(reordered, 2, heard=parent)
    assert mine == theirs
    assert [m["area"]["width_m"] for m in mine] == [1164.0, 832.0]  # 7 and 5 lanes


def test_two_instances_with_different_tables_that_decompose_at_once_converge() -> None:
    # one instance's table is stale (survey vehicle 8 at the default speed, a third surveyor)
    stale = [Worker(7, frozenset({"survey"}), 2.0), Worker(8, frozenset({"survey"}), 1.0),
             Worker(10, frozenset({"survey"}), 1.5)]  # fmt: skip
    table = [Worker(7, frozenset({"survey"}), 2.0), Worker(8, frozenset({"survey"}), 1.5)]
    first, mine, parent = _decompose(table, 1)
    second, theirs, _ = _decompose(stale, 2, heard=parent)
    assert mine != theirs  # they did disagree
    for message in theirs:
        first.merge_task(message, source=2, now_s=3.0)
    for message in mine:
        second.merge_task(message, source=1, now_s=3.0)
    parent_id = TaskId.from_message(parent["task_id"])
    assert first.children(parent_id) == second.children(parent_id)  # one set, on both


# -- the tree in the world model ----------------------------------------------------------------
@pytest.fixture
def pair(tmp_path: Path) -> Iterator[tuple[RpcServer, Application, Application, MediumHub]]:
    hub = MediumHub(IdealMedium())
    ops = Application.build(
        parse_config(document(1, store=tmp_path / "ops.sqlite"), "i1.yaml"),
        transports={"acoustic": hub.transport(1)},
    )
    peer = Application.build(
        parse_config(document(2), "i2.yaml"), transports={"acoustic": hub.transport(2)}
    )
    rpc = RpcServer(OperatorService(ops), RpcConfig(f"inproc://trees-{uuid.uuid4().hex}"))
    try:
        yield rpc, ops, peer, hub
    finally:
        rpc.close()
        ops.close()
        peer.close()


def _work(app: Application, box: TaskId, vehicle: int, now_s: float, *, done: bool) -> None:
    # a vehicle of ``app`` works a box: recorded, then sent, as its agent would
    tasks = app.tasks
    assert tasks is not None
    steps = [tasks.claim(box, now_s=now_s, vehicle=vehicle)]
    steps.append(tasks.start(box, now_s=now_s, vehicle=vehicle))
    if done:
        steps.append(tasks.complete(box, now_s=now_s, vehicle=vehicle))
    for step in steps:
        app.comms.send(step.key, step.message, now_s=now_s)


def test_the_store_records_the_trees_state_and_a_restart_and_the_log_read_it_back(
    pair: tuple[RpcServer, Application, Application, MediumHub], tmp_path: Path
) -> None:
    rpc, ops, peer, hub = pair
    created = call(rpc, "tasks.inject", CLEARANCE)
    parent = TaskId.parse(created["id"])
    assert peer.tasks is not None and ops.tasks is not None
    run_until((ops, peer), lambda: len(peer.tasks.children(parent)) == 2, 0.0)  # type: ignore[union-attr]
    first, second = (b.id for b in peer.tasks.children(parent))
    _work(peer, first, 7, 100.0, done=True)
    _work(peer, second, 8, 100.0, done=False)
    run_until((ops, peer), lambda: ops.tasks.get(second).state is TaskState.ACTIVE, 101.0)  # type: ignore[union-attr]
    stored = ops.world.tasks()[f"task:{parent}"]
    assert stored["state"] == "active" and 50.0 < stored["progress_pct"] < 100.0
    assert ops.world.tasks()[f"task:{first}"]["parent"] == str(parent)
    history = ops.world.history(f"task:{parent}")
    assert [e.data["state"] for e in history][:2] == ["open", "open"]
    assert history[-1].cause == "its children changed"
    # the RPC gives the parent link of every child
    listed = {t["id"]: t for t in call(rpc, "tasks.list", {})}
    assert listed[str(first)]["parent"] == str(parent) and listed[str(parent)]["parent"] is None
    ops.close()
    # a restarted instance, on its store alone, is where the tree was
    again = Application.build(
        parse_config(document(1, store=tmp_path / "ops.sqlite"), "i1.yaml"),
        transports={"acoustic": hub.transport(11)},
    )
    try:
        assert again.tasks is not None
        view = again.tasks.get(parent)
        assert view is not None and view.state is TaskState.ACTIVE
        assert view.progress_pct == pytest.approx(stored["progress_pct"])
        assert [c.id for c in again.tasks.children(parent)] == [first, second]
    finally:
        again.close()
    with SQLiteStore(tmp_path / "ops.sqlite") as store:
        log = history_of("ops.sqlite", [event for _, event in store.events()])
    tree = [(depth, row["task"], row["parent"]) for depth, row in log.task_tree()]
    assert tree[:3] == [(0, str(parent), None), (1, str(first), str(parent)),
                        (1, str(second), str(parent))]  # fmt: skip
    assert log.as_dict(["tasks"])["tasks"][0]["composite"] is True


def test_cancelling_a_parent_cancels_on_every_instance_a_child_the_canceller_never_heard(
    pair: tuple[RpcServer, Application, Application, MediumHub], tmp_path: Path
) -> None:
    rpc, ops, peer, hub = pair
    created = call(rpc, "tasks.inject", CLEARANCE)
    parent = TaskId.parse(created["id"])
    assert peer.tasks is not None and ops.tasks is not None
    run_until((ops, peer), lambda: len(peer.tasks.children(parent)) == 2, 0.0)  # type: ignore[union-attr]
    now_s = 200.0
    # the peer's sonar finds a contact inside the clearance: a child the operator's instance
    # has not heard when the operator cancels the clearance there
    contact = peer.inject_task("reacquire", 400.0, 300.0, now_s=now_s, parameter=3)
    assert contact.parent == parent and ops.tasks.get(contact.id) is None
    call(rpc, "tasks.cancel", {"task_id": str(parent)})

    def everything_cancelled() -> bool:
        return all(
            app.tasks is not None
            and (task := app.tasks.get(child)) is not None
            and task.state is TaskState.CANCELLED
            for app in (ops, peer)
            for child in (parent, contact.id, *(b.id for b in peer.tasks.children(parent)))  # type: ignore[union-attr]
        )

    run_until((ops, peer), everything_cancelled, now_s + 1.0)
    assert peer.world.tasks()[f"task:{contact.id}"]["state"] == "cancelled"
    assert peer.world.history(f"task:{contact.id}")[-1].cause == "its parent cancelled"
    ops.close()
    again = Application.build(
        parse_config(document(1, store=tmp_path / "ops.sqlite"), "i1.yaml"),
        transports={"acoustic": hub.transport(12)},
    )
    try:
        assert again.tasks is not None
        for task_id in (parent, contact.id):
            known = again.tasks.get(task_id)
            assert known is not None and known.state is TaskState.CANCELLED
    finally:
        again.close()


def test_an_instance_says_when_the_children_it_hears_are_not_what_its_table_makes() -> None:
    hub = MediumHub(IdealMedium())
    stale = [dict(TABLE[0], cruise_speed_mps=1.0), *TABLE[1:]]
    apps = [
        Application.build(parse_config(document(i, workers=table), f"i{i}.yaml"),
                          transports={"acoustic": hub.transport(i)})
        for i, table in ((1, TABLE), (2, TABLE), (3, stale))
    ]  # fmt: skip
    try:
        creator, same, other = apps
        creator.inject_task("clearance", 1000.0, 750.0, now_s=0.0, area=TaskArea(2000.0, 1500.0),
                            parameter=180)  # fmt: skip
        problems: dict[int, list[str]] = {1: [], 2: [], 3: []}
        now_s = 0.0
        while now_s < 300.0 and not problems[3]:
            for app in apps:
                problems[app.id] += app.step(now_s).errors
            now_s += 1.0
        assert problems[1] == problems[2] == []
        (problem,) = problems[3]
        assert "not what this instance's worker table makes" in problem
        assert other.tasks is not None and same.tasks is not None
        parent = other.tasks.composite_ids()[0]
        assert other.tasks.children(parent) == same.tasks.children(parent)  # the creator's
    finally:
        for app in apps:
            app.close()

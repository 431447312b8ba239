"""A clearance through an instance: injected over the operator interface, decomposed by the
Application, heard by a peer, cancelled with its tree; the clearance scenario's pieces."""

from __future__ import annotations

import json
import uuid
from collections.abc import Iterator
from typing import Any

import pytest
import yaml

from d2caf.app import Application
from d2caf.config import RpcConfig, parse_config
from d2caf.errors import ConfigError
from d2caf.operator import OperatorService
from d2caf.rpc import RpcServer
from d2caf.tasks import TaskArea, TaskId, TaskState
from d2caf.tasks.decomposition import Worker
from d2caf.transport import IdealMedium, MediumHub
from d2caf_sitl.clearance import squad_workers
from d2caf_sitl.scenario import load_scenario, scenario_file


def document(instance: int) -> dict[str, Any]:
    return {
        "instance": {"id": instance, "name": f"i{instance}"},
        "task_dictionary": "mcm",
        "status_period_s": 30,
        "streams": {
            "acoustic": {
                "transport": {"kind": "broker", "endpoint": "tcp://127.0.0.1:1"},
                "frame": {"auth_key_hex": "cd" * 16},
            }
        },
    }


@pytest.fixture
def squad() -> Iterator[tuple[RpcServer, Application, Application]]:
    hub = MediumHub(IdealMedium())
    ops, peer = (
        Application.build(
            parse_config(document(i), f"i{i}.yaml"), transports={"acoustic": hub.transport(i)}
        )
        for i in (1, 2)
    )
    rpc = RpcServer(OperatorService(ops), RpcConfig(f"inproc://clearance-{uuid.uuid4().hex}"))
    try:
        yield rpc, ops, peer
    finally:
        rpc.close()
        ops.close()
        peer.close()


def call(server: RpcServer, method: str, params: Any) -> Any:
    request = {"jsonrpc": "2.0", "method": method, "params": params, "id": 1}
    reply = server.dispatcher.handle(json.dumps(request).encode(), authenticated=True)
    assert reply is not None
    answer = json.loads(reply)
    assert "result" in answer, answer
    return answer["result"]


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


def test_one_rpc_call_injects_a_clearance_that_the_squad_decomposes_and_cancels_whole(
    squad: tuple[RpcServer, Application, Application],
) -> None:
    rpc, ops, peer = squad
    workers = [Worker(7, frozenset({"survey"}), 2.0), Worker(8, frozenset({"survey"}), 1.5)]
    ops.decomposer.workers = peer.decomposer.workers = workers
    params = {
        "task_type": "clearance",
        "east_m": 1000.0,
        "north_m": 750.0,
        "area": {"width_m": 2000.0, "length_m": 1500.0},
        "parameter": 180,
    }
    created = call(rpc, "tasks.inject", params)
    parent = TaskId.parse(created["id"])
    assert created["composite"] is True and created["state"] == "open"
    assert peer.tasks is not None and ops.tasks is not None
    tasks = peer.tasks
    run_until((ops, peer), lambda: len(tasks.children(parent)) == 2, 0.0)
    boxes = tasks.children(parent)
    assert [b.task_type for b in boxes] == ["survey", "survey"]
    assert [b.area.width_m for b in boxes if b.area] == [1164.0, 832.0]
    assert tasks.get(parent) is not None and tasks.is_decomposed(parent)
    # the peer made none of its own: it heard the creator's before its grace ran out
    assert all(b.id.creator == 1 for b in boxes)
    listed = call(rpc, "tasks.list", {})
    assert {t["id"] for t in listed} >= {str(parent), *(str(b.id) for b in boxes)}
    call(rpc, "tasks.cancel", {"task_id": str(parent)})
    run_until(
        (ops, peer),
        lambda: all(b.state is TaskState.CANCELLED for b in tasks.children(parent)),
        1000.0,
    )
    assert tasks.tasks[parent].state is TaskState.CANCELLED


def test_a_peer_decomposes_a_clearance_whose_creator_fell_silent(
    squad: tuple[RpcServer, Application, Application],
) -> None:
    _, ops, peer = squad
    peer.decomposer.workers = [Worker(7, frozenset({"survey"}), 2.0)]
    # the creator knows no surveyor: it cannot split, and so says nothing more of it
    ops.decomposer.workers = []
    parent = ops.inject_task(
        "clearance", 0.0, 0.0, now_s=0.0, area=TaskArea(400.0, 300.0), parameter=100
    ).id
    assert peer.tasks is not None
    tasks = peer.tasks
    heard_s = run_until((ops, peer), lambda: tasks.get(parent) is not None, 0.0)
    done_s = run_until((ops, peer), lambda: tasks.is_decomposed(parent), heard_s)
    assert done_s - heard_s >= peer.decomposer.grace_s - 1.0
    (box,) = tasks.children(parent)
    assert box.id == TaskId(1, parent.sequence + 1) and box.area is not None


def test_the_clearance_scenario_gives_one_clearance_to_two_surveyors_and_three_protocols() -> None:
    scenario = load_scenario(scenario_file("clearance"))
    assert scenario.mission == "clearance"
    surveyors = [w for w in squad_workers(scenario) if "survey" in w.capabilities]
    assert [(w.vehicle_id, w.cruise_speed_mps) for w in surveyors] == [(1, 2.0), (2, 1.5)]
    reacquirers = [v for v in scenario.vehicles if v.role == "reacquire"]
    assert sorted(v.adapter for v in reacquirers) == ["can", "ccl", "mavlink"]
    assert load_scenario(scenario_file("default")).mission == "survey"


def test_a_scenario_with_an_unknown_mission_is_refused() -> None:
    text = scenario_file("default").read_text(encoding="utf-8") + "\nmission: sweep\n"
    with pytest.raises(ConfigError, match="mission"):
        load_scenario(yaml.safe_load(text))

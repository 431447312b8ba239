"""The operator's views of task trees and waterspace (``d2caf.operator_views``), through the
OperatorService and the RPC methods ``tasks.tree`` and ``waterspace.status``, and in the topside
state: built by a real topside instance's TaskManager and Waterspace from the messages a squad
would send (a clearance decomposed, its boxes worked, reservations heard)."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from types import SimpleNamespace
from typing import Any

import pytest

from d2caf.adapter import TaskPhase, TaskProgress
from d2caf.app import Application
from d2caf.config import parse_config
from d2caf.mcm_tasks import MCM_TASKS
from d2caf.operator import OperatorService
from d2caf.plans import PlanParams
from d2caf.rpc import Dispatcher
from d2caf.rpc.methods import OPERATOR_ERROR_CODES, operator_methods
from d2caf.tasks import TaskId, TaskManager
from d2caf.tasks.decomposition import Worker
from d2caf.topside import TopsideServer
from d2caf.transport import IdealMedium, MediumHub
from d2caf.waterspace import Reservation, WaterspaceSettings, footprint_of

STATUS_PERIOD_S = 60.0
LIFETIME_S = 12 * STATUS_PERIOD_S  # the default lifetime_periods
WORKERS = [Worker(1, frozenset({"survey"}), 2.0), Worker(6, frozenset({"survey"}), 1.5)]


def build(waterspace: dict[str, Any] | None) -> Application:
    document: dict[str, Any] = {
        "instance": {"id": 9, "name": "topside"},
        "task_dictionary": "mcm",
        "status_period_s": STATUS_PERIOD_S,
        "streams": {
            "acoustic": {
                "transport": {"kind": "broker", "endpoint": "tcp://127.0.0.1:1"},
                "frame": {"auth_key_hex": "ab" * 16},
            }
        },
    }
    if waterspace is not None:
        document["waterspace"] = waterspace
    hub = MediumHub(IdealMedium())
    return Application.build(
        parse_config(document, "topside.yaml"), transports={"acoustic": hub.transport(9)}
    )


ZONE = {
    "name": "cable",
    "east_min_m": -20,
    "north_min_m": -100,
    "east_max_m": 20,
    "north_max_m": 400,
}


@pytest.fixture
def app() -> Iterator[Application]:
    made = build({"no_go": [ZONE]})
    yield made
    made.close()


def clearance_with_boxes(app: Application) -> tuple[TaskId, TaskId, TaskId]:
    """A clearance injected here and decomposed into two boxes; box 1 run by vehicle 1 (40 %),
    box 2 done by vehicle 6, as their instances' updates say."""
    tasks = app.tasks
    assert tasks is not None
    made = OperatorService(app).inject(
        "clearance", 1000.0, 750.0, now_s=0.0, area={"width_m": 2000, "length_m": 1500},
        parameter=180,
    )  # fmt: skip
    parent = TaskId.parse(made["id"])
    announced = [tasks.dictionary.to_message(tasks.tasks[parent])]
    boxes = []
    for transition in tasks.decompose(parent, WORKERS, now_s=1.0):
        announced.append(transition.message)
        boxes.append(transition.task.id)
    work = {1: (boxes[0], ("claim", "start")), 6: (boxes[1], ("claim", "start", "complete"))}
    for vehicle, (box, steps) in work.items():
        peer = TaskManager(MCM_TASKS, vehicle)
        for message in announced:
            peer.merge_task(message, source=9, now_s=2.0)
        for step in steps:
            sent = getattr(peer, step)(box, now_s=10.0, vehicle=vehicle)
            tasks.merge_update(sent.message, source=vehicle, now_s=11.0)
        if vehicle == 1:
            sent = peer.report_progress(box, 40.0, now_s=20.0, vehicle=vehicle)
            tasks.merge_update(sent.message, source=vehicle, now_s=21.0)
    return parent, boxes[0], boxes[1]


def reserve(app: Application, vehicle: int, task_id: TaskId, *, depth_m: float, now_s: float,
            ends_in_s: float) -> Reservation:  # fmt: skip
    """What ``vehicle``'s instance would send when it starts ``task_id``, heard here."""
    assert app.tasks is not None and app.waterspace is not None
    task = app.tasks.tasks[task_id]
    needs = footprint_of(task, PlanParams(depth_m=depth_m), WaterspaceSettings())
    held = Reservation(vehicle, task_id, needs.box, needs.band, task.priority,
                       ends_s=now_s + ends_in_s, expires_s=now_s + LIFETIME_S)  # fmt: skip
    heard = app.waterspace.heard(held.message(now_s), now_s, source=vehicle)
    assert heard is not None
    return heard


def test_the_tree_has_the_clearance_its_boxes_and_the_state_its_manager_derives(
    app: Application,
) -> None:
    parent, first, second = clearance_with_boxes(app)
    assert app.tasks is not None
    contact = app.tasks.create("reacquire", 600.0, 500.0, now_s=30.0, parameter=4).task
    loose = app.tasks.create("reacquire", 5000.0, 500.0, now_s=31.0, parameter=5).task
    tree = OperatorService(app).task_tree()
    assert [root["id"] for root in tree] == [str(parent)]
    root = tree[0]
    derived = app.tasks.tasks[parent]  # the TaskManager's view (d2caf.tasks.trees)
    assert root["state"] == derived.state.value == "active"
    assert root["progress_pct"] == pytest.approx(derived.progress_pct)
    assert 40.0 < root["progress_pct"] < 100.0
    assert root["composite"] and root["parent"] is None
    children = {c["id"]: c for c in root["children"]}
    assert list(children) == [str(first), str(second), str(contact.id)]
    assert (children[str(first)]["state"], children[str(first)]["vehicle"]) == ("active", 1)
    assert children[str(first)]["progress_pct"] == 40.0
    assert (children[str(second)]["state"], children[str(second)]["vehicle"]) == ("done", 6)
    assert children[str(contact.id)]["task_type"] == "reacquire"
    assert all(c["parent"] == str(parent) and c["children"] == [] for c in children.values())
    assert all(c["id"] != str(loose.id) for c in children.values())  # outside the area
    # the parent cancelled: the tree says so, its open children with it, the done box stays done
    OperatorService(app).cancel(str(parent), now_s=40.0)
    root = OperatorService(app).task_tree()[0]
    states = {c["id"]: c["state"] for c in root["children"]}
    assert root["state"] == "cancelled"
    assert states == {str(first): "cancelled", str(second): "done", str(contact.id): "cancelled"}


def test_an_instance_without_tasks_or_trees_has_an_empty_tree() -> None:
    app = build(None)
    try:
        service = OperatorService(app)
        assert service.task_tree() == []
        service.inject("survey", 0.0, 0.0, now_s=0.0, area={"width_m": 10, "length_m": 10})
        assert service.task_tree() == []  # a survey is no composite task
    finally:
        app.close()


def test_live_reservations_with_their_lifetime_no_go_zones_and_conflicts(app: Application) -> None:
    _, first, _ = clearance_with_boxes(app)
    assert app.tasks is not None
    contact = app.tasks.create("reacquire", 600.0, 500.0, now_s=30.0, parameter=4).task
    now_s = 100.0
    box = reserve(app, 1, first, depth_m=20.0, now_s=now_s, ends_in_s=5000.0)
    inside = reserve(app, 2, contact.id, depth_m=20.0, now_s=now_s, ends_in_s=900.0)
    view = OperatorService(app).waterspace(now_s + 60.0)
    assert view["managed"] and view["enabled"]
    held = {(r["vehicle"], r["task_id"]): r for r in view["reservations"]}
    assert set(held) == {(1, str(first)), (2, str(contact.id))}
    one = held[(1, str(first))]
    assert (one["east_min_m"], one["north_max_m"]) == (box.box.east_min_m, box.box.north_max_m)
    assert (one["top_m"], one["bottom_m"]) == (16.0, 24.0)  # 20 m and 3 m each way, on the grid
    assert one["ends_in_s"] == pytest.approx(5000.0 - 60.0)
    assert one["expires_in_s"] == pytest.approx(LIFETIME_S - 60.0) and not one["own"]
    assert view["no_go"] == [{**ZONE, "top_m": 0.0, "bottom_m": 11000.0}]
    # the reacquisition inside box 1 at its depth: the yield rule keeps vehicle 1 (lower id)
    assert inside.band.overlaps(box.band)
    assert view["conflicts"] == [
        {"keeps": {"vehicle": 1, "task_id": str(first)},
         "yields": {"vehicle": 2, "task_id": str(contact.id)}}
    ]  # fmt: skip
    # vehicle 1's instance keeps talking, vehicle 2's falls silent: its reservation expires
    app.waterspace.heard_from(1, now_s + LIFETIME_S)
    later = OperatorService(app).waterspace(now_s + LIFETIME_S + 10.0)
    assert [(r["vehicle"], r["task_id"]) for r in later["reservations"]] == [(1, str(first))]
    assert later["reservations"][0]["expires_in_s"] == pytest.approx(LIFETIME_S - 10.0)
    assert later["conflicts"] == []


class StandIn:
    """What Waterspace.step reads of an agent: its vehicle's id, task progress and status."""

    def __init__(self, vehicle_id: int, task_id: TaskId) -> None:
        self.name = f"auv-{vehicle_id}"
        self.vehicle_id = vehicle_id
        self.adapter = SimpleNamespace(
            progress=TaskProgress(task_id, TaskPhase.RUNNING, remaining_s=600.0), status=None
        )


def test_an_own_vehicles_reservation_never_expires_while_held(app: Application) -> None:
    clearance_with_boxes(app)
    assert app.tasks is not None and app.waterspace is not None
    contact = app.tasks.create("reacquire", 600.0, 500.0, now_s=30.0, parameter=4).task
    app.tasks.claim(contact.id, now_s=31.0, vehicle=3)
    app.tasks.start(contact.id, now_s=32.0, vehicle=3)
    sent = app.waterspace.step(40.0, [StandIn(3, contact.id)], app.tasks)
    assert len(sent) == 1  # the reservation this instance's vehicle makes
    view = OperatorService(app).waterspace(40.0 + 10 * LIFETIME_S)
    (only,) = [r for r in view["reservations"] if r["vehicle"] == 3]
    assert only["own"] and only["expires_s"] is None and only["expires_in_s"] is None
    assert only["ends_in_s"] == 0.0  # its window is over: it overran, and is still held
    assert json.loads(json.dumps(view, allow_nan=False)) == view


def test_without_a_waterspace_section_nothing_is_managed() -> None:
    app = build(None)
    try:
        view = OperatorService(app).waterspace(0.0)
        assert view == {"managed": False, "enabled": False, "reservations": [], "no_go": [],
                        "depth_limits": None, "conflicts": [], "counts": None}  # fmt: skip
    finally:
        app.close()


def test_with_reservations_off_no_go_zones_are_still_shown() -> None:
    app = build({"enabled": False, "no_go": [ZONE]})
    try:
        view = OperatorService(app).waterspace(0.0)
        assert view["managed"] and not view["enabled"] and view["reservations"] == []
        assert [zone["name"] for zone in view["no_go"]] == ["cable"]
    finally:
        app.close()


def test_the_rpc_methods_and_the_page_state_carry_both_views(app: Application) -> None:
    parent, first, _ = clearance_with_boxes(app)
    reserve(app, 1, first, depth_m=20.0, now_s=100.0, ends_in_s=5000.0)
    service = OperatorService(app)
    dispatcher = Dispatcher(error_codes=OPERATOR_ERROR_CODES)
    for method in operator_methods(service, lambda: 150.0):
        dispatcher.register(method.name, method.fn, writes=method.writes, params=method.params)

    def call(method: str) -> Any:
        request = {"jsonrpc": "2.0", "method": method, "id": 1}
        reply = dispatcher.handle(json.dumps(request).encode())
        assert reply is not None
        return json.loads(reply)["result"]

    assert call("tasks.tree") == service.task_tree()
    assert call("waterspace.status") == service.waterspace(150.0)
    listed = {m["name"]: m for m in call("rpc.methods")}
    assert not listed["tasks.tree"]["writes"] and not listed["waterspace.status"]["writes"]
    state = TopsideServer(lambda: service, lambda: 150.0).state()
    assert state["task_tree"][0]["id"] == str(parent)
    assert state["waterspace"]["reservations"][0]["task_id"] == str(first)
    types = {t["name"]: t for t in state["task_types"]}
    assert types["clearance"]["composite"] and not types["survey"]["composite"]
    assert (types["clearance"]["parameter"], types["clearance"]["parameter_unit"]) == (
        "lane spacing", "m",
    )  # fmt: skip
    assert types["reacquire"]["parameter_unit"] is None
    assert math.isfinite(state["waterspace"]["reservations"][0]["expires_in_s"])

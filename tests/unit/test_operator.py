"""The OperatorService: the operator's view of an instance, as plain JSON data; inject and cancel."""

from __future__ import annotations

import copy
import json
from collections.abc import Mapping
from typing import Any

import pytest

from d2caf.adapter import Poll, Prediction, VehicleAdapter, VehicleStatus
from d2caf.app import Application
from d2caf.config import parse_config
from d2caf.errors import UsageError
from d2caf.operator import OperatorService, RefusedError, UnknownTaskError
from d2caf.plugins import PluginRegistry
from d2caf.tasks import Task
from d2caf.transport import IdealMedium, MediumHub


class StillAdapter(VehicleAdapter):
    """A vehicle that stays where it is and never finishes a task."""

    def __init__(self, params: Mapping[str, Any], *, vehicle_id: int, name: str) -> None:
        super().__init__(vehicle_id=vehicle_id, name=name)

    def capabilities(self, now_s: float) -> frozenset[str]:
        return frozenset({"reacquire"})

    def predict(self, task: Task, now_s: float) -> Prediction:
        return Prediction(True, 600.0)

    def start_task(self, task: Task, now_s: float) -> None:
        pass

    def stop_task(self, now_s: float) -> None:
        pass

    def poll(self, now_s: float) -> Poll:
        return Poll(VehicleStatus(now_s, 10.0, -20.0, 5.0, 90.0, 1.5, 80.0), progress_pct=10.0)


BASE: dict[str, Any] = {
    "task_dictionary": "mcm",
    "streams": {
        "acoustic": {
            "transport": {"kind": "broker", "endpoint": "tcp://127.0.0.1:1"},
            "frame": {"auth_key_hex": "cd" * 16},
        }
    },
    "status_period_s": 10,
    "collaborators": {"stale_after_s": 30, "lost_after_s": 120},
}


def build(node: int, hub: MediumHub, *, agent: bool = False) -> Application:
    plugins = PluginRegistry()
    plugins.register("adapters", "still", StillAdapter, origin="test_operator")
    document = copy.deepcopy(BASE)
    document["instance"] = {"id": node, "name": f"n{node}"}
    if agent:
        document["agents"] = [{"name": "auv", "vehicle_id": node, "adapter": "still"}]
    config = parse_config(document, f"n{node}.yaml", plugins=plugins)
    return Application.build(config, plugins=plugins, transports={"acoustic": hub.transport(node)})


@pytest.fixture
def hub() -> MediumHub:
    return MediumHub(IdealMedium())


@pytest.fixture
def service(hub: MediumHub) -> OperatorService:
    return OperatorService(build(1, hub))


def test_status_names_the_instance_and_each_agents_vehicle(hub: MediumHub) -> None:
    app = build(2, hub, agent=True)
    service = OperatorService(app)
    before = service.status(0.0)
    assert before["agents"][0]["status"] is None  # nothing heard from the vehicle yet
    app.step(1.0)
    status = service.status(1.0)
    json.dumps(status)
    assert (status["id"], status["name"], status["topside"], status["time_s"]) == (
        2,
        "n2",
        False,
        1.0,
    )
    assert status["squad_size"] >= 1
    (agent,) = status["agents"]
    assert (agent["name"], agent["vehicle_id"], agent["task_id"], agent["phase"]) == (
        "auv",
        2,
        None,
        "idle",
    )
    assert agent["status"] == {
        "east_m": 10.0,
        "north_m": -20.0,
        "depth_m": 5.0,
        "heading_deg": 90.0,
        "speed_mps": 1.5,
        "energy_pct": 80.0,
    }


def test_status_counts_the_messages_a_subscriber_failed_on(hub: MediumHub) -> None:
    vehicle, topside = build(2, hub, agent=True), build(3, hub)
    failures: list[str] = []

    def broken(key: str, message: Any) -> None:
        failures.append(key)
        raise RuntimeError("a plugin's bug")

    topside.registry.subscribe("d2caf.Status", broken)
    service = OperatorService(topside)
    assert service.status(0.0)["subscriber_errors"] == 0
    now = 0.0
    while not failures and now < 120.0:
        now += 0.5
        vehicle.step(now)
        topside.step(now)
    assert failures, "no status heard"
    assert service.status(now)["subscriber_errors"] == len(failures)
    assert service.link_stats(now)["acoustic"]["subscriber_errors"] == len(failures)
    assert topside.collaborators.get(2) is not None  # the instance itself went on


def test_a_topside_instance_has_no_agents(service: OperatorService) -> None:
    status = service.status(5.0)
    assert status["topside"] is True
    assert status["agents"] == []


def test_inject_records_and_lists_the_task(service: OperatorService) -> None:
    made = service.inject("reacquire", 400.0, -120.0, now_s=8.0, priority=5, parameter=17)
    json.dumps(made)
    assert (made["task_type"], made["state"], made["priority"], made["parameter"]) == (
        "reacquire",
        "open",
        5,
        17,
    )
    assert service.tasks() == [made]
    assert service.task(made["id"]) == made
    assert service.tasks(state="open") == [made]
    assert service.tasks(state="done") == []
    assert f"task:{made['id']}" in service.app.world.tasks()


def test_inject_an_area_task(service: OperatorService) -> None:
    made = service.inject(
        "survey",
        0.0,
        0.0,
        now_s=0.0,
        area={"width_m": 200, "length_m": 400, "orientation_deg": 30},
        parameter=20,
    )
    assert made["area"] == {"width_m": 200.0, "length_m": 400.0, "orientation_deg": 30.0}


@pytest.mark.parametrize(
    ("arguments", "parameter"),
    [
        ({"task_type": "sweep"}, "task_type"),
        ({"task_type": 3}, "task_type"),
        ({"east_m": "far"}, "east_m"),
        ({"east_m": float("nan")}, "east_m"),
        ({"north_m": True}, "north_m"),
        ({"east_m": 40000.0}, "east_m"),
        ({"priority": 9}, "priority"),
        ({"priority": 2.5}, "priority"),
        ({"parameter": -1}, "parameter"),
        ({"parameter": "x"}, "parameter"),
        ({"area": {"width_m": 10, "length_m": 10}}, "area"),
        ({"task_type": "survey"}, "area"),
        ({"task_type": "survey", "area": {"width_m": 10}}, "area.length_m"),
        ({"task_type": "survey", "area": {"width_m": 1, "length_m": 1, "x": 1}}, "area.x"),
        ({"task_type": "survey", "area": {"width_m": -1, "length_m": 1}}, "area.width_m"),
        ({"task_type": "survey", "area": {"width_m": 9000, "length_m": 1}}, "area.width_m"),
        ({"task_type": "survey", "area": [1, 2]}, "area"),
        ({"now_s": None}, "now_s"),
    ],
)
def test_a_bad_inject_names_the_parameter_and_changes_nothing(
    service: OperatorService, arguments: dict[str, Any], parameter: str
) -> None:
    call: dict[str, Any] = {"task_type": "reacquire", "east_m": 1.0, "north_m": 2.0, "now_s": 0.0}
    call.update(arguments)
    seq = service.app.world.last_seq()
    with pytest.raises(UsageError) as error:
        service.inject(**call)
    assert str(error.value).startswith(f"{parameter}:"), str(error.value)
    assert service.tasks() == []
    assert service.app.world.last_seq() == seq


def test_cancel_a_task_then_cancel_is_refused(service: OperatorService) -> None:
    made = service.inject("identify", 5.0, 5.0, now_s=0.0)
    cancelled = service.cancel(made["id"], now_s=4.0)
    assert cancelled["state"] == "cancelled"
    assert service.task(made["id"])["state"] == "cancelled"
    with pytest.raises(RefusedError, match=r"^task_id: .*cancelled"):
        service.cancel(made["id"], now_s=5.0)


@pytest.mark.parametrize("task_id", ["1/99", "63/0"])
def test_an_unknown_task_is_not_found(service: OperatorService, task_id: str) -> None:
    with pytest.raises(UnknownTaskError, match=r"^task_id: no task"):
        service.task(task_id)
    with pytest.raises(UnknownTaskError):
        service.cancel(task_id, now_s=0.0)


@pytest.mark.parametrize("task_id", ["", "3", "a/b", "65536/1", "1/5000", 17, None])
def test_a_malformed_task_id_is_a_usage_error(service: OperatorService, task_id: Any) -> None:
    with pytest.raises(UsageError, match=r"^task_id: ") as error:
        service.task(task_id)
    assert not isinstance(error.value, UnknownTaskError)


def test_a_bad_state_filter_names_the_states(service: OperatorService) -> None:
    with pytest.raises(
        UsageError, match=r"^state: expected one of open, claimed, .*, got .finished."
    ):
        service.tasks(state="finished")
    with pytest.raises(UsageError, match=r"^state: "):
        service.tasks(state=3)  # type: ignore[arg-type]


def test_history_since_a_time_of_one_subject_with_a_limit(service: OperatorService) -> None:
    first = service.inject("identify", 5.0, 5.0, now_s=0.0)
    second = service.inject("identify", 6.0, 6.0, now_s=10.0)
    service.cancel(first["id"], now_s=20.0)
    every = service.history()
    assert [event["subject"] for event in every] == [
        f"task:{first['id']}",
        f"task:{second['id']}",
        f"task:{first['id']}",
    ]
    assert [event["time_s"] for event in service.history(since_s=10.0)] == [10.0, 20.0]
    mine = service.history(subject=f"task:{first['id']}")
    assert [event["data"]["state"] for event in mine] == ["open", "cancelled"]
    assert len(service.history(limit=1)) == 1
    assert mine[0]["seq"] < mine[1]["seq"]
    json.dumps(every)


@pytest.mark.parametrize(
    ("arguments", "parameter"),
    [
        ({"since_s": "yesterday"}, "since_s"),
        ({"limit": 0}, "limit"),
        ({"limit": 10_001}, "limit"),
        ({"limit": 1.5}, "limit"),
        ({"subject": ""}, "subject"),
        ({"subject": 4}, "subject"),
    ],
)
def test_bad_history_arguments_name_the_parameter(
    service: OperatorService, arguments: dict[str, Any], parameter: str
) -> None:
    with pytest.raises(UsageError, match=rf"^{parameter}: "):
        service.history(**arguments)


def test_events_since_gives_each_event_once(service: OperatorService) -> None:
    seq, events = service.events_since(0)
    assert (seq, events) == (0, [])
    made = service.inject("identify", 5.0, 5.0, now_s=0.0)
    seq, events = service.events_since(seq)
    assert [event["subject"] for event in events] == [f"task:{made['id']}"]
    assert events[0]["kind"] == "task" and seq == events[0]["seq"]
    assert service.events_since(seq) == (seq, [])
    service.cancel(made["id"], now_s=1.0)
    later, events = service.events_since(seq)
    assert later > seq and [event["data"]["state"] for event in events] == ["cancelled"]
    assert service.events_since(later + 50) == (later, [])  # a client ahead resynchronises
    with pytest.raises(UsageError, match=r"^seq: "):
        service.events_since("0")  # type: ignore[arg-type]


def test_collaborators_carry_liveness_and_link_stats_count_frames(hub: MediumHub) -> None:
    topside, auv = build(1, hub), build(2, hub, agent=True)
    service = OperatorService(topside)
    assert service.collaborators(0.0) == []
    for now_s in range(0, 12):
        auv.step(float(now_s))
        topside.step(float(now_s))
    heard = service.collaborators(12.0)
    assert [entry["id"] for entry in heard] == [2]
    assert heard[0]["liveness"] == "alive" and heard[0]["east_m"] == 10.0
    assert service.collaborators(12.0 + 60.0)[0]["liveness"] == "stale"
    assert service.collaborators(12.0 + 600.0)[0]["liveness"] == "lost"
    json.dumps(heard)
    stats = service.link_stats(12.0)
    assert list(stats) == ["acoustic"]
    assert stats["acoustic"]["frames_received"] >= 1
    assert "bytes_sent_per_minute" in stats["acoustic"]
    assert OperatorService(auv).link_stats(12.0)["acoustic"]["frames_sent"] >= 1


def test_no_change_is_made_that_no_link_would_carry() -> None:
    app = Application.build(parse_config({"instance": {"id": 1}, "task_dictionary": "mcm"}))
    service = OperatorService(app)
    with pytest.raises(RefusedError, match=r"no stream of this instance carries d2caf\.Task"):
        service.inject("identify", 1.0, 1.0, now_s=0.0)
    assert service.tasks() == [] and app.world.last_seq() == 0


def test_an_instance_without_tasks_refuses_to_inject() -> None:
    service = OperatorService(Application.build(parse_config({"instance": {"id": 1}})))
    assert service.tasks() == []
    with pytest.raises(RefusedError, match=r"^task_type: this instance has no task dictionary"):
        service.inject("identify", 1.0, 1.0, now_s=0.0)


def test_a_call_with_several_bad_arguments_names_each(service: OperatorService) -> None:
    with pytest.raises(UsageError) as error:
        service.inject("", "east", 2.0, now_s=0.0, priority=9, area={"width_m": "w"})
    assert str(error.value).splitlines() == [
        "task_type: expected non-empty text, got ''",
        "east_m: expected a finite number, got 'east'",
        "priority: expected a whole number in 0..7, got 9",
        "area.width_m: expected a finite number >= 0, got 'w'",
        "area.length_m: missing",
    ]
    assert service.tasks() == []

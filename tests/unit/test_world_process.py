"""The world process of ``d2caf squad`` never stops for an instance that does not answer.

The instances are stand-ins for their JSON-RPC clients (no process, no socket): an instance is up
or down as the test says. A task the world cannot inject anywhere waits and goes in at a later
poll; the mission is not complete while it waits; mission time starts at the mission's start. A
reacquisition done while the world did not see its end (a poll missed, or the world starved on
a loaded machine) is classified at its contact, not where the vehicle was last seen on the way.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from d2caf.errors import TransportError
from d2caf_sitl import world_process
from d2caf_sitl.mcm_world import Contact
from d2caf_sitl.world_process import WorldProcess

MISSION = Path(__file__).parents[2] / "sitl" / "d2caf_sitl" / "scenarios" / "small_mission.yaml"


class _Instances:
    """Which stand-in instances answer, and the tasks injected into each."""

    def __init__(self) -> None:
        self.up: set[str] = set()
        self.injected: dict[str, list[dict[str, Any]]] = {}
        self.listed: list[dict[str, Any]] = []  # more tasks every instance up lists


def _client_class(instances: _Instances) -> type:
    class StandIn:
        def __init__(self, endpoint: str, timeout_s: float = 2.0) -> None:
            self.name = endpoint.removeprefix("standin://")

        def call(self, method: str, params: Any = None) -> Any:
            if self.name not in instances.up:
                raise TransportError(f"{self.name}: no answer")
            if method == "tasks.inject":
                tasks = instances.injected.setdefault(self.name, [])
                tasks.append(dict(params))
                return {"id": f"{len(instances.injected)}/{len(tasks) - 1}", **params}
            if method == "tasks.list":
                return [
                    {"id": f"{i + 1}/{j}", "state": "open"}
                    for i, (name, tasks) in enumerate(instances.injected.items())
                    if name in instances.up
                    for j in range(len(tasks))
                ] + instances.listed
            return {"agents": []}  # instance.status

        def close(self) -> None:
            pass

    return StandIn


@pytest.fixture
def instances(monkeypatch: pytest.MonkeyPatch) -> _Instances:
    known = _Instances()
    monkeypatch.setattr(world_process, "RpcClient", _client_class(known))
    monkeypatch.setattr(world_process, "_DOWN_RETRY_S", 0.0)
    return known


def _world(tmp_path: Path) -> WorldProcess:
    names = ("gateway-1", "survey-1", "topside")
    return WorldProcess(
        {
            "scenario": str(MISSION),
            "seed": 2,
            "time_scale": 40.0,
            "epoch": 0.0,
            "broker": "tcp://127.0.0.1:9",
            "instances": {
                name: {"rpc": f"standin://{name}", "node": i + 1, "agents": False}
                for i, name in enumerate(names)
            },
            "vehicles": {},
            "mission_instance": "gateway-1",
            "lane_spacing_m": 180.0,
            "sensor_period_s": 10.0,
            "state_path": str(tmp_path / "state.json"),
        }
    )


def test_a_task_for_an_instance_that_is_down_waits_and_goes_in_later(
    tmp_path: Path, instances: _Instances
) -> None:
    world = _world(tmp_path)
    world.start_mission()  # nobody answers: no crash, the survey waits
    state = world.state()
    assert state["tasks"] == {} and state["waiting_injections"] == 1
    assert state["clock_zero_s"] is not None and 0.0 <= world.now_s() < 1000.0
    world.poll()
    assert world.state()["mission_complete_s"] is None  # nothing done: a task waits
    instances.up.add("topside")  # the operator's instance is still down: any that answers
    world.poll()
    assert [t["task_type"] for t in instances.injected["topside"]] == ["survey"]
    state = world.state()
    assert state["waiting_injections"] == 0
    assert [t["type"] for t in state["tasks"].values()] == ["survey"]
    assert state["mission_complete_s"] is None  # the survey is open


def test_the_operator_instance_takes_the_survey_when_it_answers(
    tmp_path: Path, instances: _Instances
) -> None:
    instances.up.update({"gateway-1", "topside"})
    world = _world(tmp_path)
    world.start_mission()
    assert [t["task_type"] for t in instances.injected["gateway-1"]] == ["survey"]
    assert "topside" not in instances.injected
    assert world.state()["waiting_injections"] == 0


@pytest.mark.parametrize("last_seen", [(0.0, 100.0, 0.0), None], ids=["on-the-way", "never"])
def test_a_reacquisition_done_unseen_is_classified_at_its_contact(
    tmp_path: Path, instances: _Instances, last_seen: tuple[float, float, float] | None
) -> None:
    instances.up.update({"gateway-1", "survey-1", "topside"})
    world = _world(tmp_path)
    mine = next(obj for obj in world.world.objects if obj.is_mine)  # small_mission: p_correct 1
    contact = Contact(1, mine.east_m + 2.0, mine.north_m, mine.id, 100.0)
    world.contacts.append(contact)
    world._record("9/0", "reacquire", contact)
    if last_seen is not None:  # far from the mine: its dwell fell between two polls
        world._last_on_task["9/0"] = ("survey-1", "reacq-1", last_seen)
    instances.listed.append({"id": "9/0", "state": "done"})
    world.poll()
    identifies = [
        t for ts in instances.injected.values() for t in ts if t["task_type"] == "identify"
    ]
    assert len(identifies) == 1, instances.injected
    assert (identifies[0]["east_m"], identifies[0]["north_m"]) == (contact.east_m, contact.north_m)
    assert world.state()["mission_complete_s"] is None  # the identify is open

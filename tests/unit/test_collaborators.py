"""The CollaboratorManager: discovery from any message, liveness, capabilities."""

from __future__ import annotations

import itertools
import math
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from d2caf.collaborators import Collaborator, CollaboratorManager, Liveness
from d2caf.errors import ConfigError, UsageError
from d2caf_codecs.sets import d2caf_message_set


def manager(**changes: Any) -> CollaboratorManager:
    values: dict[str, Any] = {"stale_after_s": 60.0, "lost_after_s": 300.0}
    values.update(changes)
    return CollaboratorManager(1, **values)


def status(sender: int, **changes: Any) -> dict[str, Any]:
    value: dict[str, Any] = {
        "sender": sender,
        "time_of_day_s": 3600.0,
        "east_m": 0.0,
        "north_m": 0.0,
        "depth_m": 10.0,
        "heading_deg": 90.0,
        "speed_mps": 2.0,
        "energy_pct": 80,
        "current_task": None,
        "capability_bits": 0b10,
        "squad_size": 3,
    }
    value.update(changes)
    return value


def sync(sender: int, bits: int, size: int) -> dict[str, Any]:
    return {"sender": sender, "capability_bits": bits, "squad_size": size, "synchronising": True}


TASK = {
    "task_id": {"creator": 2, "sequence": 7},
    "task_type": "reacquire",
    "east_m": 1200.0,
    "north_m": 1600.0,
    "area": None,
    "priority": 3,
    "created_time_of_day_s": 3600.0,
    "parameter": None,
}


# --------------------------------------------------------------------------- discovery


def test_none_is_known_a_priori_and_any_message_discovers_its_source() -> None:
    m = manager()
    assert len(m) == 0 and m.get(5) is None and m.members(0.0) == []
    [change] = m.heard(5, "d2caf.Task", TASK, 10.0)  # a Task has no sender field
    assert change.subject == "collaborator:5"
    assert (change.time_s, change.cause) == (10.0, "discovered")
    assert change.state["id"] == 5 and change.state["liveness"] == "alive"
    assert change.state["capability_bits"] is None  # a Task says nothing of its sender
    found = m.get(5)
    assert found is not None and 5 in m
    assert (found.first_heard_s, found.last_heard_s, found.last_key) == (10.0, 10.0, "d2caf.Task")
    assert found.east_m is None  # the task's position is not the sender's


def test_a_status_sets_the_whole_record_and_is_reported_as_status() -> None:
    m = manager()
    codec = d2caf_message_set()["Status"]
    task = {"task_id": {"creator": 4, "sequence": 3}, "progress_pct": 40.0}
    decoded = codec.decode(codec.encode(status(4, east_m=100.0, current_task=task)))
    m.heard(4, "d2caf.Sync", sync(4, 0b10, 2), 0.0)
    [change] = m.heard(4, "d2caf.Status", decoded, 20.0)
    assert change.cause == "status"
    assert set(change.changed) >= {"east_m", "depth_m", "current_task", "last_status", "squad_size"}
    found = m.get(4)
    assert found is not None
    assert (found.east_m, found.depth_m, found.speed_mps, found.energy_pct) == (
        100.0,
        10.0,
        2.0,
        80,
    )
    assert found.current_task == task and found.squad_size == 3
    assert found.last_status == decoded and found.status_s == 20.0
    assert found.messages_heard == 2


def test_a_record_does_not_share_state_with_the_message_or_later_records() -> None:
    m = manager()
    message = status(4, current_task={"task_id": {"creator": 4, "sequence": 1}, "progress_pct": 0})
    [first] = m.heard(4, "d2caf.Status", message, 0.0)
    message["current_task"]["task_id"]["sequence"] = 99
    m.heard(4, "d2caf.Status", status(4, east_m=5.0), 1.0)
    assert first.state["current_task"]["task_id"]["sequence"] == 1
    assert first.state["east_m"] == 0.0
    found = m.get(4)
    assert found is not None and found.current_task is None  # idle now
    assert first.as_dict()["state"] == first.state and first.as_dict()["subject"] == first.subject


def test_its_own_messages_are_ignored_and_a_gateway_speaks_for_its_vehicle() -> None:
    m = manager()
    assert m.heard(1, "d2caf.Status", status(1), 0.0) == []
    # a gateway buoy (9) relays the status of a detached vehicle (12)
    gateway, vehicle = m.heard(9, "d2caf.Status", status(12, east_m=40.0), 5.0)
    assert (gateway.subject, vehicle.subject) == ("collaborator:9", "collaborator:12")
    assert gateway.state["east_m"] is None and gateway.state["last_status"] is None
    assert vehicle.state["east_m"] == 40.0 and vehicle.cause == "discovered"
    # a message about this instance, relayed by another, only says the relay is alive
    [relay] = m.heard(9, "d2caf.Status", status(1), 6.0)
    assert relay.subject == "collaborator:9" and 1 not in m


def test_capabilities_change_over_time_and_each_change_is_recorded() -> None:
    m = manager()
    m.heard(3, "d2caf.Sync", sync(3, 0b01, 2), 0.0)
    [same] = m.heard(3, "d2caf.Sync", sync(3, 0b01, 2), 10.0)
    assert same.cause == "heard" and same.changed == ()
    [changed] = m.heard(3, "d2caf.Sync", sync(3, 0b11, 2), 20.0)
    assert changed.cause == "capabilities"
    assert set(changed.changed) == {"capability_bits", "capabilities_changed_s"}
    found = m.get(3)
    assert found is not None
    assert found.capability_bits == 0b11 and found.capabilities_changed_s == 20.0
    assert found.has_capability(1) and not found.has_capability(2)
    assert found.last_status is None  # a Sync is not a status
    [lost_one] = m.heard(3, "d2caf.Status", status(3, capability_bits=0b01), 30.0)
    assert lost_one.cause == "capabilities"
    now = m.get(3)
    assert now is not None and not now.has_capability(1)


# --------------------------------------------------------------------------- liveness


def test_liveness_goes_alive_stale_lost_by_the_timeouts_and_back() -> None:
    m = manager()
    m.heard(2, "d2caf.Status", status(2), 100.0)
    assert m.liveness(2, 159.9) is Liveness.ALIVE
    assert m.liveness(2, 160.0) is Liveness.STALE
    assert m.liveness(2, 399.9) is Liveness.STALE
    assert m.liveness(2, 400.0) is Liveness.LOST
    assert m.next_event_s() == 160.0
    assert m.step(159.0) == []
    [stale] = m.step(200.0)
    assert (stale.cause, stale.state["liveness"], stale.changed) == (
        "stale",
        "stale",
        ("liveness",),
    )
    assert m.step(210.0) == []  # reported once
    assert m.next_event_s() == 400.0
    [lost] = m.step(400.0)
    assert (lost.cause, lost.state["liveness"]) == ("lost", "lost")
    assert m.next_event_s() is None
    [back] = m.heard(2, "d2caf.Sync", sync(2, 0b10, 3), 500.0)
    assert (back.cause, back.state["liveness"]) == ("revived", "alive")
    assert m.liveness(2, 500.0) is Liveness.ALIVE


def test_a_collaborator_silent_past_both_timeouts_is_reported_lost_directly() -> None:
    m = manager()
    m.heard(2, "d2caf.Status", status(2), 0.0)
    assert [c.cause for c in m.step(1000.0)] == ["lost"]


def test_members_are_those_not_lost_and_stale_ones_only_if_asked() -> None:
    m = manager()
    m.heard(2, "d2caf.Status", status(2), 0.0)
    m.heard(3, "d2caf.Status", status(3), 100.0)
    m.heard(4, "d2caf.Status", status(4), 300.0)
    assert [c.id for c in m.members(350.0)] == [3, 4]  # 2 is lost, 3 stale
    assert [c.id for c in m.members(350.0, include_stale=False)] == [4]
    assert [c.id for c in m.collaborators()] == [2, 3, 4]


def test_last_heard_never_goes_back_when_messages_come_late() -> None:
    m = manager()
    m.heard(2, "d2caf.Status", status(2), 50.0)
    m.heard(2, "d2caf.Task", TASK, 40.0)
    found = m.get(2)
    assert found is not None and found.last_heard_s == 50.0


@given(
    events=st.lists(
        st.tuples(st.booleans(), st.floats(0.0, 200.0, allow_nan=False)), min_size=1, max_size=30
    )
)
def test_liveness_follows_the_time_since_last_heard(events: list[tuple[bool, float]]) -> None:
    m = manager(stale_after_s=20.0, lost_after_s=50.0)
    now_s, last_heard_s = 0.0, 0.0
    m.heard(2, "d2caf.Status", status(2), 0.0)
    reported: list[str] = []
    for is_heard, gap_s in events:
        now_s += gap_s
        if is_heard:
            m.heard(2, "d2caf.Sync", sync(2, 1, 2), now_s)
            last_heard_s = now_s
            reported.append("heard")
        else:
            reported += [change.cause for change in m.step(now_s)]
        silent_s = now_s - last_heard_s
        expected = "alive" if silent_s < 20.0 else ("stale" if silent_s < 50.0 else "lost")
        assert m.liveness(2, now_s) == expected
    # between two hearings a transition is reported at most once, and lost never before stale
    for before, after in itertools.pairwise(reported):
        assert not (before == after != "heard")
        assert (before, after) != ("lost", "stale")


def test_an_unknown_id_and_bad_arguments_are_usage_errors() -> None:
    m = manager()
    with pytest.raises(UsageError, match="never heard"):
        m.liveness(7, 0.0)
    with pytest.raises(UsageError, match="source"):
        m.heard(-1, "d2caf.Task", TASK, 0.0)
    with pytest.raises(UsageError, match="now_s"):
        m.heard(2, "d2caf.Task", TASK, math.nan)


@pytest.mark.parametrize(
    ("changes", "name"),
    [
        ({"stale_after_s": 0.0}, "stale_after_s"),
        ({"stale_after_s": math.inf}, "stale_after_s"),
        ({"lost_after_s": 60.0}, "lost_after_s"),
        ({"lost_after_s": "soon"}, "lost_after_s"),
    ],
)
def test_bad_timeouts_name_the_setting(changes: dict[str, Any], name: str) -> None:
    with pytest.raises(ConfigError, match=f"^{name}: "):
        manager(**changes)


def test_a_reopened_manager_is_where_it_was() -> None:
    m = manager()
    m.heard(
        2, "d2caf.Status", status(2, current_task={"task_id": {"creator": 2, "sequence": 1}}), 0.0
    )
    m.heard(3, "d2caf.Sync", sync(3, 0b101, 4), 5.0)
    saved = [c.as_dict() for c in m.collaborators()]
    again = manager()
    again.restore(saved)
    assert again.collaborators() == m.collaborators()
    assert [c.cause for c in again.step(400.0)] == ["lost", "lost"]
    with pytest.raises(UsageError, match="not a collaborator"):
        Collaborator.from_dict({"id": 2})

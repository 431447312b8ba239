"""The simulator's waterspace measures (d2caf_sitl.waterspace_watch): an intrusion is an entry
into water held for another task, two vehicles on one task are counted apart, and the overlap
after a partition's heal."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from d2caf.tasks import TaskId
from d2caf.waterspace import Reservation, WaterspaceCounts, WaterspaceSettings
from d2caf.waterspace_geometry import Box, DepthBand
from d2caf_sitl.waterspace_watch import Body, WaterspaceWatch

BAND = DepthBand(6.0, 14.0)
HERE, THERE = Box(0.0, 0.0, 100.0, 100.0), Box(50.0, 0.0, 150.0, 100.0)
A, B = TaskId(9, 1), TaskId(9, 2)


@dataclass
class FakeSpace:
    holds: list[Reservation] = field(default_factory=list)
    counts: WaterspaceCounts = field(default_factory=WaterspaceCounts)

    def held(self) -> list[Reservation]:
        return list(self.holds)

    def live(self, now_s: float, *, exclude: Any = ()) -> list[Reservation]:
        return []


@dataclass
class FakeAgent:
    vehicle_id: int


@dataclass
class FakeApp:
    agents: list[FakeAgent]
    waterspace: FakeSpace = field(default_factory=FakeSpace)


def held(vehicle: int, task: TaskId, box: Box) -> Reservation:
    return Reservation(vehicle, task, box, BAND, 3, ends_s=1e9, expires_s=1e9)


def body(vehicle: int, east_m: float) -> Body:
    return Body(f"v{vehicle}", vehicle, east_m, 50.0, 10.0)


def run(second_task: TaskId, *, heals_s: tuple[float, ...] = ()) -> WaterspaceWatch:
    """Vehicle 2 holds HERE for task A; vehicle 3, holding THERE for ``second_task``, drives
    from outside HERE into it, stays, and leaves at 300 s."""
    watch = WaterspaceWatch(WaterspaceSettings(), enabled=True, heals_s=heals_s)
    first = FakeApp([FakeAgent(2)], FakeSpace([held(2, A, HERE)]))
    second = FakeApp([FakeAgent(3)], FakeSpace([held(3, second_task, THERE)]))
    apps: Any = {"v2": first, "v3": second}
    for now_s, east_m in ((0.0, 200.0), (100.0, 90.0), (200.0, 80.0), (300.0, 200.0)):
        if now_s == 300.0:
            second.waterspace.holds = []
        watch.sample(now_s, [body(2, 10.0), body(3, east_m)], apps)
    return watch


def test_an_entry_into_water_held_for_another_task_is_an_intrusion() -> None:
    summary = run(B).summary()
    assert summary["intrusions"]["count"] == 1
    assert summary["intrusions"]["seconds"] == 100.0
    assert summary["intrusions"]["same_task"] == 0
    (entry,) = summary["intrusions"]["entries"]
    assert (entry["vehicle"], entry["into"], entry["task"], entry["at_s"]) == (3, 2, str(A), 100.0)
    assert entry["band_known_to_intruder"] is None and entry["same_task"] is False


def test_two_vehicles_on_one_task_are_counted_apart_from_intrusions() -> None:
    summary = run(A).summary()
    assert summary["intrusions"]["count"] == 0 and summary["intrusions"]["seconds"] == 0.0
    assert summary["intrusions"]["same_task"] == 1
    (episode,) = summary["overlapping_reservations"]
    assert episode["same_task"] is True and episode["tasks"] == [str(A), str(A)]


def test_the_overlap_after_a_heal_counts_from_the_heal_and_only_for_different_tasks() -> None:
    # the two held overlapping water from 0 s to 300 s
    assert run(B).summary()["overlap_after_heal_s"] is None  # no partition
    assert run(B, heals_s=(120.0,)).summary()["overlap_after_heal_s"] == 180.0
    assert run(B, heals_s=(400.0,)).summary()["overlap_after_heal_s"] == 0.0
    same = run(A, heals_s=(120.0,)).summary()
    assert same["overlap_after_heal_s"] == 0.0
    assert same["same_task_overlap_after_heal_s"] == 180.0

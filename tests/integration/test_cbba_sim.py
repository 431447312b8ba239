"""The default scenario with CBBA as the allocator: the mission completes, on the real link."""

from __future__ import annotations

from d2caf.allocation.cbba import CbbaAllocator
from d2caf.tasks import TaskState
from d2caf_sitl.scenario import load_default_scenario
from d2caf_sitl.squad import SquadSimulation
from d2caf_sitl.squad_build import SquadOptions


def test_the_default_mission_completes_with_cbba() -> None:
    squad = SquadSimulation(load_default_scenario(), seed=1, options=SquadOptions(allocator="cbba"))
    report = squad.report(squad.run())
    assert report["mission_complete_s"] is not None
    tasks = report["tasks"]
    assert isinstance(tasks, dict)
    assert tasks["total"] == tasks["completed"] > 10 and tasks["open"] == 0
    # every agent ran CBBA, and its bids went over the acoustic link within the budget
    allocators = [
        allocation.allocator
        for app in squad.apps.values()
        for allocation in app.allocations.values()
    ]
    assert allocators and all(isinstance(a, CbbaAllocator) for a in allocators)
    assert any(a.times for a in allocators if isinstance(a, CbbaAllocator))  # bids were heard
    acoustic = report["acoustic"]
    assert isinstance(acoustic, dict)
    assert 0 < acoustic["bytes_per_vehicle_per_min"] < 30
    for record in squad.tasks.values():
        for app in squad.apps.values():
            assert app.tasks is not None
            known = app.tasks.get(record.task_id)
            assert known is not None and known.state is TaskState.DONE, (app.config.name, record)

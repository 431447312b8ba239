"""A small squad as real OS processes (``d2caf squad``), and faults injected into it.

The launcher lays out ``small_processes.yaml`` (two MAVLink vehicles with d2caf onboard, a
gateway and a topside: four ``d2caf run`` instances on the squad's scaled clock, two MAVLink stub
processes on UDP, the channel broker and the MCM world process) at 20 x real time. The tests are
the operator: they inject tasks at the topside over JSON-RPC and read every instance's task list.

Faults: an instance killed with SIGKILL mid-task and restarted resumes from its SQLite store and
the task completes; a squad split in two at the broker does not hear the other half, and once
healed every instance holds the same final state of every task.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path

import pytest

from d2caf_sitl.launcher import Squad, layout_squad

SCENARIO = Path(__file__).parents[2] / "sitl" / "d2caf_sitl" / "scenarios" / "small_processes.yaml"
TIME_SCALE = 20.0
VEHICLES = ("reacq-a", "reacq-b")


@pytest.fixture
def squad(tmp_path: Path) -> Iterator[Squad]:
    layout = layout_squad(SCENARIO, tmp_path, time_scale=TIME_SCALE)
    squad = Squad(layout, out=io.StringIO())  # the logs are in tmp_path/logs
    try:
        squad.start()
        yield squad
    finally:
        squad.stop()


def _inject(squad: Squad, east_m: float, north_m: float) -> str:
    task = squad.rpc(
        "topside", "tasks.inject", {"task_type": "reacquire", "east_m": east_m, "north_m": north_m}
    )
    assert task is not None, "the topside did not answer tasks.inject"
    return str(task["id"])


def _worker(squad: Squad, task_id: str) -> str | None:
    """The vehicle whose agent is running ``task_id`` now, if any."""
    for name in VEHICLES:
        status = squad.rpc(name, "instance.status")
        for agent in (status or {}).get("agents", []):
            if agent["task_id"] == task_id and agent["phase"] == "running":
                return str(name)
    return None


def _done_by_a_vehicle(squad: Squad, task_id: str) -> bool:
    states = squad.task_states(task_id)
    return any(states[v] == "done" for v in VEHICLES)


def test_a_task_injected_at_the_topside_is_done_by_a_vehicle(squad: Squad) -> None:
    assert len(squad.procs) == 8 and not squad.dead  # broker, 4 instances, 2 stubs, world
    task_id = _inject(squad, 150.0, 80.0)
    squad.wait_for(lambda: _done_by_a_vehicle(squad, task_id), 45, f"{task_id} done")
    # the outcome spreads back to the topside over the acoustic channel
    squad.wait_for(lambda: squad.task_states(task_id)["topside"] == "done", 20, "topside heard")
    assert not squad.dead, squad.dead


def test_sigkill_mid_task_then_restart_resumes_from_the_store(squad: Squad) -> None:
    task_id = _inject(squad, 180.0, 120.0)
    found: list[str] = []

    def someone_works_it() -> bool:
        worker = _worker(squad, task_id)
        if worker is not None:
            found.append(worker)
        return worker is not None

    squad.wait_for(someone_works_it, 30, f"a vehicle running {task_id}")
    victim = found[-1]
    squad.kill(victim)  # SIGKILL: no clean close, the store is as the last commit left it
    assert squad.procs[victim].returncode == -9
    squad.restart(victim)
    squad.wait_for(lambda: squad.rpc(victim, "instance.status") is not None, 20, "restarted")
    # it knows the task from its own store at once, before anyone tells it again
    assert squad.task_states(task_id)[victim] in ("claimed", "active", "done")
    squad.wait_for(lambda: _done_by_a_vehicle(squad, task_id), 50, f"{task_id} done after restart")
    assert set(squad.dead) <= {victim}  # nothing else died


def test_partition_at_the_broker_then_heal_converges(squad: Squad) -> None:
    state = squad.partition(["topside", "gateway-1"], list(VEHICLES))
    assert state["partition"] == [[3, 4], [1, 2]]
    task_id = _inject(squad, 120.0, 60.0)
    # two TDMA cycles and more: the topside's half hears it, the vehicles' half does not
    squad.wait_for(lambda: squad.task_states(task_id)["gateway-1"] is not None, 20, "gateway")
    assert all(squad.task_states(task_id)[v] is None for v in VEHICLES)
    assert squad.broker({"stats": True})["faults"]["partitioned"] > 0
    squad.heal()
    squad.wait_for(lambda: _done_by_a_vehicle(squad, task_id), 50, f"{task_id} done after heal")

    def converged() -> bool:
        states = squad.task_states(task_id)
        return set(states.values()) == {"done"}

    squad.wait_for(converged, 30, "every instance holds done")

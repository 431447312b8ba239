"""A small squad as real OS processes (``d2caf squad``), and faults injected into it.

The launcher lays out ``small_processes.yaml`` (two MAVLink vehicles with d2caf onboard, a
gateway and a topside: four ``d2caf run`` instances on the squad's scaled clock, two MAVLink stub
processes on UDP, the channel broker and the MCM world process) at 40 x real time. The tests are
the operator: they inject tasks at the topside over JSON-RPC and read every instance's task list.

Faults: an instance killed with SIGKILL mid-task and restarted resumes from its SQLite store and
the task completes; a squad split in two at the broker does not hear the other half, and once
healed every instance holds the same final state of every task; an instance killed for good
has its task taken over; frames dropped, duplicated and reordered at the broker lose nothing;
a MAVLink link cut mid-task fails the task with a reason and the squad still does it. The last
three are fault plans carried out by the launcher's :class:`FaultRunner` on mission time (as a
scenario's ``faults`` are), and ``d2caf squad --fault`` runs a plan from the command line.
In every one, every task injected ends done on every instance still alive: none is lost.

``d2caf squad`` and ``d2caf sim`` run one small mission (``small_mission.yaml`` with a fault
plan) and write one report: the same keys and types at every depth, and the same facts where
both can know them. Faults planned for the first minutes happen on mission time, which starts
once the squad is up (not all at once when it comes up); a restart from the plan is counted; an
instance killed a second into the mission does not bring the world process down.
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml

from d2caf.cli import main as d2caf_main
from d2caf.tasks import FailReason
from d2caf_sitl.fault_runner import FaultRunner
from d2caf_sitl.faults import Fault
from d2caf_sitl.launcher import layout_squad
from d2caf_sitl.report import ONLY_IN_PROCESSES, ONLY_IN_SIMULATOR
from d2caf_sitl.supervisor import START_TIMEOUT_S, Squad

SCENARIOS = Path(__file__).parents[2] / "sitl" / "d2caf_sitl" / "scenarios"
SCENARIO = SCENARIOS / "small_processes.yaml"
MISSION = SCENARIOS / "small_mission.yaml"  # a survey, two mines, a reacquisition vehicle
TIME_SCALE = 40.0
VEHICLES = ("reacq-a", "reacq-b")
NODES = {"reacq-a": 1, "reacq-b": 2}  # their node ids in small_processes.yaml
# wall seconds: a restarted instance starts as slowly as any (Python's imports on two cores
# shared with the rest of the suite can take well over 20 s), and a loaded instance may answer
# an RPC call late, which must not read as "it does not know the task"
RESTART_DEADLINE_S = START_TIMEOUT_S
SLOW_RPC_TIMEOUT_S = 30.0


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


def _listed(
    squad: Squad, instance: str, task_id: str, *, timeout_s: float = 1.0
) -> dict[str, Any] | None:
    """The task as ``instance`` holds it (state, vehicle, ...), if it knows it."""
    tasks = squad.rpc(instance, "tasks.list", timeout_s=timeout_s) or []
    return next((t for t in tasks if t["id"] == task_id), None)


def _wait_for_holder(squad: Squad, tasks: list[str]) -> tuple[str, str]:
    """A vehicle and the task it holds, once it runs it and the topside has heard it holds it
    (two vehicles may start one task at once; one yields it within a few seconds)."""
    held: list[tuple[str, str]] = []

    def the_squad_knows_a_claim() -> bool:
        for task_id in tasks:
            worker = _worker(squad, task_id)
            task = None if worker is None else _listed(squad, "topside", task_id)
            if worker and task and task["state"] == "active" and task["vehicle"] == NODES[worker]:
                held.append((worker, task_id))
                return True
        return False

    squad.wait_for(the_squad_knows_a_claim, 60, "a task held by a vehicle, known at the topside")
    return held[-1]


def _done_by_a_vehicle(squad: Squad, task_id: str) -> bool:
    states = squad.task_states(task_id)
    return any(states[v] == "done" for v in VEHICLES)


def test_sigkill_mid_task_then_restart_resumes_from_the_store(squad: Squad) -> None:
    task_id = _inject(squad, 180.0, 120.0)
    victim, _ = _wait_for_holder(squad, [task_id])
    squad.kill(victim)  # SIGKILL: no clean close, the store is as the last commit left it
    assert squad.procs[victim].returncode == -9
    squad.restart(victim)
    squad.wait_for(
        lambda: squad.rpc(victim, "instance.status") is not None, RESTART_DEADLINE_S, "restarted"
    )
    # it knows the task from its own store at once, before anyone tells it again
    known = _listed(squad, victim, task_id, timeout_s=SLOW_RPC_TIMEOUT_S)
    assert known is not None and known["state"] in ("claimed", "active", "done"), known
    squad.wait_for(lambda: _done_by_a_vehicle(squad, task_id), 180, f"{task_id} done after restart")
    assert set(squad.dead) <= {victim}  # nothing else died


def test_partition_at_the_broker_then_heal_converges(squad: Squad) -> None:
    state = squad.partition(["topside", "gateway-1"], list(VEHICLES))
    assert state["partition"] == [[3, 4], [1, 2]]
    task_id = _inject(squad, 120.0, 60.0)
    # two TDMA cycles and more: the topside's half hears it, the vehicles' half does not
    squad.wait_for(lambda: squad.task_states(task_id)["gateway-1"] is not None, 60, "gateway")
    assert all(squad.task_states(task_id)[v] is None for v in VEHICLES)
    assert squad.broker({"stats": True})["faults"]["partitioned"] > 0
    squad.heal()
    squad.wait_for(lambda: _done_by_a_vehicle(squad, task_id), 90, f"{task_id} done after heal")

    def converged() -> bool:
        states = squad.task_states(task_id)
        return set(states.values()) == {"done"}

    squad.wait_for(converged, 60, "every instance holds done")


def _every_live_instance_holds_done(squad: Squad, task_ids: list[str]) -> bool:
    alive = [n for n in squad.instances() if n not in squad.dead]
    return all(
        all(squad.task_states(task_id)[name] == "done" for name in alive) for task_id in task_ids
    )


def _plan(squad: Squad, *faults: Fault) -> FaultRunner:
    """Faults from now on (mission time), carried out by the squad's checks as it waits."""
    runner = FaultRunner(squad, faults)
    squad.fault_runner = runner
    return runner


def test_killed_for_good_mid_task_the_task_is_taken_over(squad: Squad) -> None:
    tasks = [_inject(squad, 350.0, 250.0), _inject(squad, 380.0, 20.0)]  # minutes of travel
    victim, orphan = _wait_for_holder(squad, tasks)
    runner = _plan(squad, Fault("kill", squad.mission_s(), None, victim))
    squad.check()
    assert runner.done and squad.procs[victim].returncode == -9
    survivor = next(v for v in VEHICLES if v != victim)

    def taken_over() -> bool:
        task = _listed(squad, survivor, orphan)
        return task is not None and task["state"] == "done" and task["vehicle"] == NODES[survivor]

    # the victim's claim times out at its teammates, then the survivor does its task too
    squad.wait_for(taken_over, 120, f"{survivor} does {orphan} of {victim}")
    squad.wait_for(lambda: _every_live_instance_holds_done(squad, tasks), 90, "all done")
    assert set(squad.dead) == {victim}


def test_dropped_duplicated_and_reordered_frames_lose_no_task(squad: Squad) -> None:
    now_s = squad.mission_s()
    _plan(
        squad,
        Fault("drop", now_s, now_s + 900.0, probability=0.3),
        Fault("duplicate", now_s, now_s + 900.0, probability=0.5, delay_s=10.0),
        Fault("reorder", now_s, now_s + 900.0, probability=0.5, delay_s=30.0),
    )
    squad.check()
    state = squad.broker({"stats": True})
    assert (state["drop"], state["duplicate"], state["reorder"]) == (0.3, 0.5, 0.5)
    tasks = [_inject(squad, 150.0, 80.0), _inject(squad, 40.0, 220.0), _inject(squad, 250.0, 30.0)]
    # injected at the topside, done by the vehicles, and the outcomes heard back at the topside
    squad.wait_for(lambda: _every_live_instance_holds_done(squad, tasks), 120, "all done")
    assert len(squad.procs) == 8  # broker, 4 instances, 2 stubs, world
    faults = squad.broker({"stats": True})["faults"]
    assert faults["dropped"] > 0 and faults["duplicated"] > 0 and faults["reordered"] > 0, faults
    assert not squad.dead


def test_a_cut_mavlink_link_fails_the_task_with_a_reason_and_it_is_still_done(
    squad: Squad,
) -> None:
    task_id = _inject(squad, 220.0, 150.0)
    victim, _ = _wait_for_holder(squad, [task_id])  # not one that yields it a moment later
    now_s = squad.mission_s()
    runner = _plan(squad, Fault("cut", now_s, now_s + 400.0, victim))
    failures: list[dict[str, Any]] = []

    def failed_there() -> bool:
        subject = {"subject": f"task:{task_id}"}
        history = squad.rpc(victim, "world.history", subject, timeout_s=1.0) or []
        failures[:] = [e["data"] for e in history if e["data"]["state"] == "failed"]
        return bool(failures)

    # the adapter hears no heartbeat for its link timeout: the task fails with a reason
    squad.wait_for(failed_there, 60, f"{victim} fails {task_id}")
    assert failures[0]["vehicle"] == NODES[victim]
    assert failures[0]["reason"] == FailReason.UNREACHABLE, failures
    log = (squad.log_dir / f"stub-{victim}.log").read_text(encoding="utf-8")
    assert "link cut" in log
    squad.wait_for(lambda: _every_live_instance_holds_done(squad, [task_id]), 120, "done")
    squad.wait_for(lambda: runner.done, 60, "the link mended")
    assert "link mended" in (squad.log_dir / f"stub-{victim}.log").read_text(encoding="utf-8")
    assert not squad.dead


def _d2caf_squad(*args: str, timeout_s: float = 300.0) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "-m", "d2caf", "squad", *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout_s)


@dataclass
class _Mission:
    """One small mission with a fault plan, run by ``d2caf squad`` and by ``d2caf sim``."""

    done: subprocess.CompletedProcess[str]
    squad: dict[str, Any]
    sim: dict[str, Any]
    workdir: Path


RECORDED_FAULT = "kind=reorder,probability=1,max_delay_s=20,at_s=420,for_s=120"


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> _Mission:
    # the whole chain as processes: the survey finds the mines, the reacquisition vehicle
    # classifies them, each mine-like contact becomes an identify task, all done, then the report
    tmp_path = tmp_path_factory.mktemp("mission")
    doc = yaml.safe_load(MISSION.read_text(encoding="utf-8"))
    doc["faults"] = [{"kind": "drop", "loss": 1.0, "at_s": 300, "for_s": 120}]
    scenario = tmp_path / "faulty.yaml"
    scenario.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    squad_report, sim_report = tmp_path / "squad.json", tmp_path / "sim.json"
    done = _d2caf_squad(
        *[str(scenario), "--time-scale", "40", "--report", str(squad_report)],
        *["--workdir", str(tmp_path / "work"), "--fault", RECORDED_FAULT],
    )
    command = ["sim", str(scenario), "--quiet", "--report", str(sim_report)]
    assert d2caf_main([*command, "--fault", RECORDED_FAULT]) == 0
    return _Mission(
        done,
        json.loads(squad_report.read_text(encoding="utf-8")) if squad_report.exists() else {},
        json.loads(sim_report.read_text(encoding="utf-8")),
        tmp_path / "work",
    )


def test_d2caf_squad_completes_a_mission_with_the_fault_plans_of_the_scenario_and_command_line(
    mission: _Mission,
) -> None:
    done, report = mission.done, mission.squad
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]  # 0: complete
    assert report["mission_complete_s"] is not None
    tasks = report["tasks"]
    assert tasks["completed"] == tasks["total"] and tasks["by_type"]["identify"]["total"] == 2
    assert report["mines"]["identified"] == 2
    faults = report["faults"]
    assert [f["kind"] for f in faults["plan"]] == ["drop", "reorder"]
    applied = [(a["fault"].split(" ")[0], a["planned_s"]) for a in faults["applied"]]
    assert applied == [("drop", 300.0), ("end", 420.0), ("reorder", 420.0), ("end", 540.0)]
    assert all(a["mission_s"] >= a["planned_s"] for a in faults["applied"])
    assert faults["medium"]["dropped"] > 0 and faults["medium"]["reordered"] > 0
    # the lines that matter on standard error, the table on standard output
    assert "[faults] drop" in done.stderr and "[world]" in done.stderr
    assert "recorded seq=" not in done.stderr and "tasks done" in done.stdout
    processes = report["processes"]
    assert processes["count"] == 8 and not processes["dead"] and processes["restarts"] == {}


_SIMULATOR_MAY_LEAVE_OUT = ("waterspace",)


def _schema_differences(sim: Any, squad: Any, path: str = "") -> list[str]:
    """Where the two reports differ in keys or types (recursively), each as ``path: what``;
    the fields only one path can know must be ``None`` in the other one and only there."""
    if path in ONLY_IN_SIMULATOR or path in ONLY_IN_PROCESSES:
        knows, blind = (sim, squad) if path in ONLY_IN_SIMULATOR else (squad, sim)
        # the simulator may have nothing to say either (waterspace: a scenario without its section)
        known = knows is not None or path in _SIMULATOR_MAY_LEAVE_OUT
        return [] if blind is None and known else [f"{path}: {sim!r} / {squad!r}"]
    if isinstance(sim, dict) and isinstance(squad, dict):
        out = [f"{path}.{k}: in one report only" for k in sorted(set(sim) ^ set(squad))]
        for key in sorted(set(sim) & set(squad)):
            out += _schema_differences(sim[key], squad[key], f"{path}.{key}".lstrip("."))
        return out
    if isinstance(sim, list) and isinstance(squad, list):
        if {json.dumps(_types(v)) for v in sim} != {json.dumps(_types(v)) for v in squad}:
            return [f"{path}: items of other types: {sim!r} / {squad!r}"]
        return []
    same = type(sim) is type(squad)
    return [] if same else [f"{path}: {type(sim).__name__} / {type(squad).__name__}"]


def _types(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _types(v) for k, v in sorted(value.items())}
    if isinstance(value, list):
        return sorted({json.dumps(_types(v)) for v in value})
    return type(value).__name__


def test_d2caf_sim_and_d2caf_squad_write_one_report_of_one_mission(mission: _Mission) -> None:
    sim, squad = mission.sim, mission.squad
    assert squad, mission.done.stdout[-3000:] + mission.done.stderr[-3000:]
    assert _schema_differences(sim, squad) == []
    # what both can know, they agree on
    for key in ("scenario", "seed", "allocator"):
        assert sim[key] == squad[key], key
    assert sim["mission_complete_s"] is not None and squad["mission_complete_s"] is not None
    for report in (sim, squad):
        assert report["tasks"]["completed"] == report["tasks"]["total"]
    assert sim["tasks"]["by_type"] == squad["tasks"]["by_type"]
    for key in ("true", "detected", "identified", "contacts"):
        assert sim["mines"][key] == squad["mines"][key], key

    def fleet(report: dict[str, Any]) -> list[tuple[str, int, str, str]]:
        return [(v["name"], v["id"], v["adapter"], v["d2caf"]) for v in report["vehicles"]]

    assert fleet(sim) == fleet(squad)
    assert sim["faults"]["plan"] == squad["faults"]["plan"]
    assert sim["faults"]["dead_at_end"] == squad["faults"]["dead_at_end"] == []
    planned = [(a["fault"], a["planned_s"]) for a in sim["faults"]["applied"]]
    assert planned == [(a["fault"], a["planned_s"]) for a in squad["faults"]["applied"]]
    assert sim["faults"]["not_reached"] == squad["faults"]["not_reached"] == []
    assert (
        set(sim["faults"]["medium"]) == set(squad["faults"]["medium"]) == {"dropped", "reordered"}
    )


@pytest.fixture(scope="module")
def planned_faults(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """``d2caf squad`` with faults planned early in the mission, sooner than start-up takes."""
    tmp_path = tmp_path_factory.mktemp("planned")
    report_path = tmp_path / "report.json"
    done = _d2caf_squad(
        *[str(SCENARIO), "--time-scale", "40", "--duration", "1500"],
        *["--report", str(report_path), "--workdir", str(tmp_path / "work")],
        *["--fault", "kind=partition,group=[reacq-a],at_s=60,for_s=300"],
        *["--fault", "kind=restart,instance=reacq-b,at_s=120,for_s=60"],
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    report: dict[str, Any] = json.loads(report_path.read_text(encoding="utf-8"))
    return report


def test_faults_planned_early_happen_on_mission_time_not_at_once_when_the_squad_is_up(
    planned_faults: dict[str, Any],
) -> None:
    faults = planned_faults["faults"]
    applied = {a["fault"]: a["mission_s"] for a in faults["applied"]}
    partition = next(a for a in faults["applied"] if a["fault"].startswith("partition"))
    began = partition["mission_s"]
    ended = applied["end of " + partition["fault"]]
    assert 60.0 <= began < ended and ended >= 360.0, faults["applied"]
    # the partition lasted: it split off frames (one that begins and ends at once splits none)
    assert faults["medium"]["partitioned"] > 0, faults
    assert faults["not_reached"] == []


def test_a_restart_from_the_fault_plan_is_counted_in_the_report(
    planned_faults: dict[str, Any],
) -> None:
    processes = planned_faults["processes"]
    assert processes["restarts"] == {"reacq-b": 1}
    assert processes["count"] == 8 and processes["dead"] == {}


def test_an_instance_killed_before_it_could_send_the_survey_does_not_crash_the_world(
    tmp_path: Path,
) -> None:
    report_path = tmp_path / "report.json"
    done = _d2caf_squad(
        *[str(MISSION), "--time-scale", "40", "--duration", "1500"],
        *["--report", str(report_path), "--workdir", str(tmp_path / "work")],
        *["--fault", "kind=kill,instance=gateway-1,at_s=1"],
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]  # the world lived on
    assert "Traceback" not in done.stdout + done.stderr
    report = json.loads(report_path.read_text(encoding="utf-8"))
    assert "world" not in report["processes"]["dead"]
    assert report["faults"]["dead_at_end"] == ["gateway-1"]
    tasks = report["tasks"]
    assert tasks["by_type"]["survey"]["total"] == 1  # injected, whoever holds it
    # a mission with an open task is never complete
    complete = report["mission_complete_s"] is not None
    assert complete == (tasks["completed"] == tasks["total"]), report


def test_d2caf_log_reads_the_store_of_an_instance_of_d2caf_squad(
    mission: _Mission, capsys: pytest.CaptureFixture[str]
) -> None:
    store = mission.workdir / "topside.sqlite"
    assert d2caf_main(["log", str(store), "--json"]) == 0
    document = json.loads(capsys.readouterr().out)
    tasks = document["tasks"]
    assert len(tasks) == mission.squad["tasks"]["total"]
    assert all(row["state"] == "done" for row in tasks)
    assert {row["type"] for row in tasks} >= {"identify"}
    assert document["collaborators"] and document["links"]
    assert any(t["to"] == "done" for t in document["transitions"])

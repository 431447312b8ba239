"""The whole squad on the simulator: real instances, adapters, stubs, channel and MCM world."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from d2caf.cli import main
from d2caf.tasks import TaskState
from d2caf_sitl.scenario import default_scenario_path, load_default_scenario, load_scenario
from d2caf_sitl.squad import SquadSimulation


@pytest.fixture(scope="module")
def default_run() -> tuple[SquadSimulation, dict[str, object]]:
    squad = SquadSimulation(load_default_scenario(), seed=1)
    report = squad.report(squad.run())
    return squad, report


def test_the_default_mission_completes_through_every_kind_of_adapter(
    default_run: tuple[SquadSimulation, dict[str, object]],
) -> None:
    squad, report = default_run
    assert report["mission_complete_s"] is not None
    tasks = report["tasks"]
    assert isinstance(tasks, dict)
    assert tasks["total"] == tasks["completed"] > 10 and tasks["open"] == 0
    assert set(tasks["by_type"]) == {"survey", "reacquire", "identify"}
    vehicles = {v["name"]: v for v in report["vehicles"]}  # type: ignore[attr-defined]
    # the MAVLink and CAN vehicles worked, each through its own adapter; the detached CCL
    # vehicle, far to the east, is left idle by the squad plan on this seed (a test below
    # has it do the reacquisitions)
    for name in ("survey-1", "reacq-mavlink", "reacq-can"):
        assert vehicles[name]["tasks_completed"] >= 1, name
        assert vehicles[name]["distance_m"] > 500 and vehicles[name]["energy_used_wh"] > 0
    assert vehicles["reacq-ccl"]["d2caf"] == "detached"
    # every reacquire came from a survey contact, every identify from a mine-like verdict
    kinds = [record.kind for record in squad.sim.event_log()]
    contacts = kinds.count("contact")
    assert contacts == tasks["by_type"]["reacquire"]["total"]  # type: ignore[index]
    verdicts = [r.fields for r in squad.sim.event_log() if r.kind == "classified"]
    assert sum(1 for v in verdicts if v["mine_like"]) == tasks["by_type"]["identify"]["total"]  # type: ignore[index]
    mines = report["mines"]
    assert isinstance(mines, dict)
    assert 0 < mines["identified"] <= mines["detected"] <= mines["true"]
    # every instance ends knowing the same outcome of every task
    for record in squad.tasks.values():
        for app in squad.apps.values():
            assert app.tasks is not None
            known = app.tasks.get(record.task_id)
            assert known is not None and known.state is TaskState.DONE, (app.config.name, record)


def test_the_squad_keeps_to_the_acoustic_budget_and_rarely_duplicates(
    default_run: tuple[SquadSimulation, dict[str, object]],
) -> None:
    _, report = default_run
    acoustic = report["acoustic"]
    assert isinstance(acoustic, dict)
    assert 0 < acoustic["bytes_per_vehicle_per_min"] < 30
    assert acoustic["frames_sent"] > 100 and acoustic["frames_lost"] >= 0
    busy = report["busy_s"]
    assert isinstance(busy, float) and busy > 0
    assert report["duplicate_effort_s"] < 0.05 * busy  # type: ignore[operator]


def test_the_detached_ccl_vehicle_reacquires_contacts_through_its_gateway() -> None:
    document = yaml.safe_load(default_scenario_path().read_text(encoding="utf-8"))
    document["vehicles"] = [
        v for v in document["vehicles"] if v["name"] not in ("reacq-mavlink", "reacq-can")
    ]
    document["channel"]["tdma"]["order"] = [v["node_id"] for v in document["vehicles"]]
    squad = SquadSimulation(load_scenario(document), seed=1)
    report = squad.report(squad.run(9000.0))
    vehicles = {v["name"]: v for v in report["vehicles"]}  # type: ignore[attr-defined]
    ccl = vehicles["reacq-ccl"]
    assert ccl["d2caf"] == "detached" and ccl["adapter"] == "ccl"
    assert ccl["tasks_completed"] >= 1 and ccl["distance_m"] > 500
    done = [
        record
        for record in squad.tasks.values()
        if record.task_type == "reacquire"
        and (task := squad.apps["gateway-1"].tasks.get(record.task_id)) is not None  # type: ignore[union-attr]
        and task.state is TaskState.DONE
    ]
    assert done  # and the squad knows the outcomes


def test_the_same_scenario_and_seed_give_the_same_event_log() -> None:
    first = SquadSimulation(load_default_scenario(), seed=3)
    second = SquadSimulation(load_default_scenario(), seed=3)
    other = SquadSimulation(load_default_scenario(), seed=4)
    logs = [squad.run(2000.0) for squad in (first, second, other)]  # the survey, contacts
    assert len(first.sim.event_log()) > 100
    assert [r.as_tuple() for r in first.sim.event_log()] == [
        r.as_tuple() for r in second.sim.event_log()
    ]
    assert logs[0].log_digest == logs[1].log_digest != logs[2].log_digest


def test_twenty_vehicles_share_the_survey() -> None:
    import importlib.resources

    path = importlib.resources.files("d2caf_sitl") / "scenarios" / "squad20.yaml"
    squad = SquadSimulation(load_scenario(str(path)), seed=1)
    run = squad.run(1500.0)
    assert len(squad.nodes) == 20 and len(squad.apps) == 18  # 16 onboard + 2 gateways
    assert run.sim_time_s == 1500.0
    surveys = [record for record in squad.tasks.values() if record.task_type == "survey"]
    gateway = squad.apps["gateway-1"].tasks
    assert gateway is not None and len(surveys) == 3
    holders = set()
    for record in surveys:
        task = gateway.get(record.task_id)
        assert task is not None and task.state is TaskState.ACTIVE
        holders.add(task.vehicle)
    assert holders == {1, 2, 3}  # one strip for each survey vehicle
    assert sum(1 for r in squad.sim.event_log() if r.kind == "contact") > 0


def test_d2caf_sim_writes_the_report_and_the_plot(tmp_path: Path) -> None:
    report_path, plot_path = tmp_path / "out" / "report.json", tmp_path / "plot.png"
    code = main(
        [
            "sim",
            "--duration",
            "900",
            "--seed",
            "2",
            "--report",
            str(report_path),
            "--plot",
            str(plot_path),
            "--quiet",
        ]
    )
    assert code == 1  # the mission is not complete (the README: exit 1)
    report = json.loads(report_path.read_text())
    for key in (
        "scenario",
        "seed",
        "allocator",
        "sim_time_s",
        "wall_time_s",
        "mission_complete_s",
        "tasks",
        "mines",
        "duplicate_effort_s",
        "acoustic",
        "vehicles",
    ):
        assert key in report, key
    assert report["seed"] == 2 and report["sim_time_s"] == 900.0
    assert report["mission_complete_s"] is None  # 15 minutes do not clear the area
    assert {"bytes_sent", "bytes_per_vehicle_per_min", "frames_sent", "frames_lost"} <= set(
        report["acoustic"]
    )
    assert plot_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_d2caf_sim_names_a_bad_scenario(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("area: {east_min_m: 0, north_min_m: 0, east_max_m: 10, north_max_m: 10}\n")
    assert main(["sim", str(bad), "--quiet"]) == 1
    assert "vehicles" in capsys.readouterr().err
    assert main(["sim", "--allocator", "nope", "--duration", "10", "--quiet"]) == 1
    assert "nope" in capsys.readouterr().err


def test_with_every_link_cut_for_ten_minutes_each_vehicle_goes_solo_and_nothing_is_lost() -> None:
    document = yaml.safe_load(default_scenario_path().read_text(encoding="utf-8"))
    document["channel"]["blackouts"] = [{"start_s": 3000.0, "end_s": 3600.0}]
    squad = SquadSimulation(load_scenario(document), seed=1)
    report = squad.report(squad.run())
    assert report["mission_complete_s"] is not None
    tasks = report["tasks"]
    assert isinstance(tasks, dict) and tasks["completed"] == tasks["total"] > 10
    modes = [
        (r.time_s, r.fields["vehicle"], r.fields["mode"])
        for r in squad.sim.event_log()
        if r.kind == "allocation_mode"
    ]
    went_solo = {vehicle for t, vehicle, mode in modes if mode == "solo" and 3000 < t <= 3600}
    came_back = {vehicle for t, vehicle, mode in modes if mode == "squad" and t > 3600}
    agents = {name for app in squad.apps.values() for name in app.allocations}
    assert went_solo == agents == came_back  # every agent, including the detached vehicle's
    for record in squad.tasks.values():
        for app in squad.apps.values():
            assert app.tasks is not None
            known = app.tasks.get(record.task_id)
            assert known is not None and known.state is TaskState.DONE

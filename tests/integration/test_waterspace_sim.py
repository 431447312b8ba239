"""Waterspace management in the simulated squad: the default scenario with waterspace on (the
survey vehicle in a depth band of its own, a no-go zone across its transit), clean and under
25 % frame loss with a 10-minute partition of the survey vehicle; and the clearance scenario
(waterspace on, two no-go zones) under the same faults."""

from __future__ import annotations

from typing import Any

from d2caf.errors import ConfigError
from d2caf.mcm_tasks import MCM_TASKS
from d2caf.plans import PlanParams, plan_task
from d2caf.tasks import TaskArea, TaskManager
from d2caf.waterspace_geometry import Box, segment_crosses
from d2caf.yamlfile import parse_yaml
from d2caf_sitl.plot import plot_run
from d2caf_sitl.scenario import default_scenario_path, load_scenario, scenario_file
from d2caf_sitl.squad import SquadSimulation

CABLE = {
    "name": "cable",
    "east_min_m": -20,
    "north_min_m": -100,
    "east_max_m": 20,
    "north_max_m": -15,
}
STATUS_PERIOD_S = 60.0
PARTITION_AT_S, PARTITION_FOR_S = 1800.0, 600.0
PARTITION = {
    "kind": "partition",
    "group": ["survey-1"],
    "at_s": PARTITION_AT_S,
    "for_s": PARTITION_FOR_S,
}


def scenario_document(**extra: Any) -> dict[str, Any]:
    document = parse_yaml(default_scenario_path().read_text(), "default.yaml", ConfigError)
    assert isinstance(document, dict)
    document["waterspace"] = {
        "enabled": True,
        "depth_by_role": {"survey": 20, "reacquire": 10},
        "no_go": [CABLE],
    }
    document.update(extra)
    return document


def run(document: dict[str, Any], seed: int = 1) -> tuple[SquadSimulation, dict[str, Any]]:
    squad = SquadSimulation(load_scenario(document), seed=seed)
    report = squad.report(squad.run())
    assert report["waterspace"] is not None
    return squad, report


def test_the_no_go_zone_lies_across_the_survey_vehicles_transit() -> None:
    """What the next test relies on: flown straight, survey-1 would cross the zone."""
    scenario = load_scenario(scenario_document())
    area, survey = scenario.area, scenario.vehicle("survey-1")
    task = (
        TaskManager(MCM_TASKS, 5)
        .create(
            "survey",
            (area.east_min_m + area.east_max_m) / 2,
            (area.north_min_m + area.north_max_m) / 2,
            now_s=0.0,
            area=TaskArea(area.width_m, area.height_m),
            parameter=150,
        )
        .task
    )
    first = plan_task(task, PlanParams(survey_lane_spacing_m=150))[0]
    start = (survey.start.east_m, survey.start.north_m)
    zone = Box(-20, -100, 20, -15)
    assert segment_crosses(start, (first.east_m, first.north_m), zone)


def test_the_default_mission_with_waterspace_on_has_no_intrusion_and_no_no_go_violation() -> None:
    squad, report = run(scenario_document())
    waterspace = report["waterspace"]
    assert report["mission_complete_s"] is not None
    assert waterspace["enabled"] is True
    assert waterspace["intrusions"]["count"] == 0
    assert waterspace["intrusions"]["seconds"] == 0.0
    assert waterspace["no_go_violations"] == {"count": 0, "seconds": 0.0}
    assert waterspace["reservations"]["made"] >= report["tasks"]["completed"] - 1
    assert waterspace["reservations"]["renewed"] > 0
    pairs = {p["pair"] for p in waterspace["separation"]}
    assert len(pairs) == 6  # every pair of the four vehicles (the gateway holds no water)
    assert all(p["min_horizontal_m"] is not None for p in waterspace["separation"])
    assert report["acoustic"]["bytes_per_vehicle_per_min"] <= 30.0
    # the map shows the no-go zone and every box reserved
    chart = plot_run(squad).axes[0]
    hatched = [p for p in chart.patches if p.get_hatch() == "///"]
    outlined = [p for p in chart.patches if str(p.get_label()).startswith("reserved by")]
    assert len(hatched) == 1
    assert (
        outlined
        and len(squad.waterspace_watch.reserved_boxes()) == waterspace["reservations"]["made"]
    )


def test_after_a_healed_partition_no_two_vehicles_hold_overlapping_water_for_long() -> None:
    faults = [{"kind": "drop", "loss": 0.25, "at_s": 0, "for_s": 21600}, PARTITION]
    _, report = run(scenario_document(faults=faults))
    waterspace = report["waterspace"]
    assert waterspace["intrusions"]["count"] == 0, waterspace["intrusions"]["entries"]
    assert waterspace["no_go_violations"]["count"] == 0
    healed_s = PARTITION_AT_S + PARTITION_FOR_S
    end_s = report["sim_time_s"]
    for episode in waterspace["overlapping_reservations"]:
        if episode["same_task"]:
            continue  # two vehicles that claimed one task: the task merge ends it
        until_s = end_s if episode["to_s"] is None else episode["to_s"]
        after_heal_s = until_s - max(episode["from_s"], healed_s)
        # one status period, and the instances' step and allocation period to act on it
        assert after_heal_s <= STATUS_PERIOD_S + 12.0, episode
    assert 0.0 <= waterspace["overlap_after_heal_s"] <= STATUS_PERIOD_S + 12.0


def clearance_under_faults() -> dict[str, Any]:
    """The clearance as shipped, 25 % of frames lost and survey-1 cut off for 10 minutes."""
    document = parse_yaml(scenario_file("clearance").read_text(), "clearance.yaml", ConfigError)
    assert isinstance(document, dict)
    document["faults"] = [{"kind": "drop", "loss": 0.25, "at_s": 0, "for_s": 28800}, PARTITION]
    return document


def test_a_clearance_under_loss_and_a_survey_vehicles_partition_keeps_its_water_apart() -> None:
    """The clearance as shipped (waterspace on, two no-go zones), 25 % of frames lost and
    survey-1 cut off for 10 minutes: the mission completes, nobody enters another's live
    water or a no-go zone, and no overlap of two vehicles' water for different tasks outlasts
    a status period past the heal (the yield rule); most reservations cost no byte."""
    _, report = run(clearance_under_faults())
    waterspace = report["waterspace"]
    assert report["mission_complete_s"] is not None
    assert waterspace["intrusions"]["count"] == 0, waterspace["intrusions"]["entries"]
    assert waterspace["no_go_violations"]["count"] == 0
    assert waterspace["overlap_after_heal_s"] is not None
    assert waterspace["overlap_after_heal_s"] <= STATUS_PERIOD_S + 12.0
    reservations = waterspace["reservations"]
    assert reservations["implicit"] > reservations["made"] / 2
    assert reservations["messages_sent"] < reservations["made"]


def test_a_transit_under_loss_keeps_out_of_water_reserved_after_its_plan_was_made() -> None:
    """Seed 9 of the clearance under the faults: reacq-can's transit was planned before it heard
    of reacq-ccl's next reservation, across it; it went in for 36 s until its transit was
    planned again when the reservation became known (d2caf.waterspace_transit)."""
    _, report = run(clearance_under_faults(), seed=9)
    waterspace = report["waterspace"]
    assert report["mission_complete_s"] is not None
    assert waterspace["intrusions"]["count"] == 0, waterspace["intrusions"]["entries"]
    assert waterspace["intrusions"]["seconds"] == 0.0
    assert waterspace["no_go_violations"]["count"] == 0
    assert waterspace["reservations"]["transits_rerouted"] > 0

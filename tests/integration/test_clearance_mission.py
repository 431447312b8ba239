"""A small clearance mission in the simulator: one task injected, the squad decomposes it into
survey boxes that finish together, reacquires, identifies and neutralizes every mine."""

from __future__ import annotations

import copy
from typing import Any

from d2caf_sitl.scenario import load_scenario
from d2caf_sitl.squad import SquadOptions, SquadSimulation

SMALL: dict[str, Any] = {
    "name": "small-clearance",
    "seed": 3,
    "duration_s": 7200,
    "mission": "clearance",
    "area": {"east_min_m": 0, "north_min_m": 0, "east_max_m": 900, "north_max_m": 300},
    "objects": [
        {"id": 1, "east_m": 150, "north_m": 100, "kind": "mine"},
        {"id": 2, "east_m": 700, "north_m": 220, "kind": "mine"},
        {"id": 3, "east_m": 420, "north_m": 150, "kind": "clutter"},
    ],
    "survey_sonar": {"range_m": 100, "pd": 1.0, "pfa": 1.0, "position_error_m": 2},
    "reacquisition_sensor": {"range_m": 10, "dwell_s": 60, "p_correct_class": 1.0},
    "channel": {
        "rate": 1,
        "loss": {"base_loss": 0.02, "range_50_m": 3000, "width_m": 400},
        "tdma": {"slot_s": 4, "order": [1, 2, 3, 4]},
    },
    "vehicles": [
        {
            "name": "survey-fast",
            "node_id": 1,
            "role": "survey",
            "capabilities": ["survey"],
            "adapter": "mavlink",
            "speed_mps": 2.0,
            "start": {"east_m": 0, "north_m": -20},
        },
        {
            "name": "survey-slow",
            "node_id": 2,
            "role": "survey",
            "capabilities": ["survey"],
            "adapter": "mavlink",
            "speed_mps": 1.333,
            "start": {"east_m": 900, "north_m": -20},
        },
        {
            "name": "reacq-1",
            "node_id": 3,
            "role": "reacquire",
            "capabilities": ["reacquire", "identify", "neutralize"],
            "adapter": "mavlink",
            "speed_mps": 2.0,
            "start": {"east_m": 450, "north_m": -40},
        },
        {
            "name": "gateway-1",
            "node_id": 4,
            "role": "gateway",
            "adapter": "onboard-d2caf",
            "speed_mps": 0,
            "start": {"east_m": 450, "north_m": -50},
        },
    ],
}


def test_one_clearance_clears_the_area() -> None:
    squad = SquadSimulation(load_scenario(copy.deepcopy(SMALL)), options=SquadOptions(settle_s=120))
    run = squad.run()
    report = squad.report(run)
    assert run.mission_complete_s is not None
    (tree,) = report["task_tree"]
    assert (tree["type"], tree["state"], tree["progress_pct"]) == ("clearance", "done", 100.0)
    kinds = sorted(child["type"] for child in tree["children"])
    # two boxes; each mine reacquired, identified and neutralized; the clutter reacquired only
    assert kinds == ["identify"] * 2 + ["neutralize"] * 2 + ["reacquire"] * 3 + ["survey"] * 2
    assert {child["state"] for child in tree["children"]} == {"done"}
    # 900 m at most 180 m apart: 5 lanes, 3 for the 2.0 m/s vehicle and 2 for the 1.333 m/s one
    finish = tree["box_finish_s"]
    assert set(finish) == {"survey-fast", "survey-slow"}
    assert tree["box_finish_spread_pct"] <= 15.0
    assert report["mines"]["neutralized"] == 2 and squad.world.live_mines == ()
    assert report["tasks"]["total"] == report["tasks"]["completed"] == 10

"""A clearance mission on real processes (``d2caf squad`` of a ``mission: clearance``).

On the broker's acoustic model, then with every instance on an emulated Micro-Modem
(``--modem micromodem``): the world process injects the one clearance through the gateway's
operator interface; the instances decompose it with the squad's worker table from their
configurations; the survey finds the mine, the reacquisition vehicle reacquires, identifies and
neutralizes it. The report carries the task tree and the mine neutralized as ``d2caf sim``
writes them for the same scenario, the boxes are the simulator's, and the gateway's SQLite
store holds the tree: its parent links and the clearance's derived state, which ``d2caf log``
shows as a tree. Deadlines are generous: the squad runs at 40 x on two loaded cores.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from d2caf.mcm_tasks import MCM_TASKS
from d2caf.runtime.sqlite_store import SQLiteStore
from d2caf.tasks import Task, TaskManager
from d2caf.world import WorldModel
from d2caf_sitl.clearance import squad_workers
from d2caf_sitl.scenario import load_scenario
from d2caf_sitl.squad import SquadOptions, SquadSimulation

SCENARIO: dict[str, Any] = {
    "name": "small-clearance-processes",
    "seed": 3,
    "duration_s": 7200,
    "mission": "clearance",
    "area": {"east_min_m": 0, "north_min_m": 0, "east_max_m": 900, "north_max_m": 300},
    "objects": [{"id": 1, "east_m": 150, "north_m": 100, "kind": "mine"}],
    "survey_sonar": {"range_m": 100, "pd": 1.0, "pfa": 0.0, "position_error_m": 2},
    "reacquisition_sensor": {"range_m": 10, "dwell_s": 60, "p_correct_class": 1.0},
    "channel": {
        "rate": 1,
        "loss": {"base_loss": 0.02, "range_50_m": 3000, "width_m": 400},
        "tdma": {"slot_s": 4, "order": [1, 2, 3, 4]},
    },
    "vehicles": [
        {"name": "survey-fast", "node_id": 1, "role": "survey", "capabilities": ["survey"],
         "adapter": "mavlink", "speed_mps": 2.0, "start": {"east_m": 0, "north_m": -20}},
        {"name": "survey-slow", "node_id": 2, "role": "survey", "capabilities": ["survey"],
         "adapter": "mavlink", "speed_mps": 1.333, "start": {"east_m": 900, "north_m": -20}},
        {"name": "reacq-1", "node_id": 3, "role": "reacquire",
         "capabilities": ["reacquire", "identify", "neutralize"], "adapter": "mavlink",
         "speed_mps": 2.0, "start": {"east_m": 450, "north_m": -40}},
        {"name": "gateway-1", "node_id": 4, "role": "gateway", "adapter": "onboard-d2caf",
         "speed_mps": 0, "start": {"east_m": 450, "north_m": -50}},
    ],
}  # fmt: skip
KINDS = ["identify", "neutralize", "reacquire", "survey", "survey"]


def _shape(tree: dict[str, Any]) -> tuple[str, str, float, list[str]]:
    kinds = sorted(child["type"] for child in tree["children"])
    return tree["type"], tree["state"], tree["progress_pct"], kinds


# the Micro-Modem path of d2caf squad runs in make test with the small mission
# (test_micromodem_squad_processes.py); the clearance through modems in make soak
@pytest.fixture(
    scope="module",
    params=[None, pytest.param("micromodem", marks=pytest.mark.soak)],
    ids=["broker", "micromodem"],
)
def run(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> tuple[subprocess.CompletedProcess[str], Path]:
    # on the broker's acoustic model, then with every instance on an emulated Micro-Modem
    tmp_path = tmp_path_factory.mktemp("clearance")
    scenario = tmp_path / "clearance.yaml"
    scenario.write_text(yaml.safe_dump(SCENARIO, sort_keys=False), encoding="utf-8")
    command = [sys.executable, "-m", "d2caf", "squad", str(scenario), "--time-scale", "40"]
    command += ["--report", str(tmp_path / "report.json"), "--workdir", str(tmp_path / "work")]
    command += [] if request.param is None else ["--modem", request.param]
    done = subprocess.run(command, capture_output=True, text=True, timeout=900)
    return done, tmp_path


@pytest.fixture(scope="module")
def simulated() -> dict[str, Any]:
    squad = SquadSimulation(load_scenario(SCENARIO), options=SquadOptions(settle_s=60))
    return squad.report(squad.run())


def test_d2caf_squad_clears_the_area_from_one_clearance_as_the_simulator_does(
    run: tuple[subprocess.CompletedProcess[str], Path], simulated: dict[str, Any]
) -> None:
    done, tmp_path = run
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]  # 0: complete
    report = json.loads((tmp_path / "report.json").read_text(encoding="utf-8"))
    sim = simulated
    for each in (report, sim):
        assert each["mission_complete_s"] is not None
        assert each["tasks"]["completed"] == each["tasks"]["total"] == 1 + len(KINDS)
        assert each["mines"]["neutralized"] == each["mines"]["true"] == 1
        (tree,) = each["task_tree"]
        assert _shape(tree) == ("clearance", "done", 100.0, KINDS)
        assert {child["state"] for child in tree["children"]} == {"done"}
        assert set(tree["box_finish_s"]) == {"survey-fast", "survey-slow"}
        assert tree["box_finish_spread_pct"] is not None
    assert report["task_tree"][0]["task"] == sim["task_tree"][0]["task"]  # the gateway's
    # 3 lanes for the 2.0 m/s vehicle and 2 for the 1.333 m/s one: about the same time
    assert report["task_tree"][0]["box_finish_spread_pct"] <= 25.0


def test_the_boxes_at_sea_are_the_simulators_and_the_gateways_store_holds_the_tree(
    run: tuple[subprocess.CompletedProcess[str], Path],
) -> None:
    done, tmp_path = run
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    with WorldModel(SQLiteStore(tmp_path / "work" / "gateway-1.sqlite")) as world:
        stored = [Task.from_dict(data) for data in world.tasks().values()]
    (clearance,) = [t for t in stored if t.task_type == "clearance"]
    assert clearance.composite and clearance.state.value == "done"
    assert clearance.progress_pct == 100.0  # recorded: the tree's state is never sent
    boxes = sorted((t for t in stored if t.task_type == "survey"), key=lambda t: t.id)
    assert all(box.parent == clearance.id for box in boxes)
    # the boxes the simulator's table makes of the same clearance
    mine = TaskManager(MCM_TASKS, local_id=clearance.id.creator)
    mine.restore([clearance.as_dict()])
    expected = mine.decompose(clearance.id, squad_workers(load_scenario(SCENARIO)), now_s=0.0)
    assert [(b.east_m, b.area) for b in boxes] == [(t.task.east_m, t.task.area) for t in expected]
    assert {t.parent for t in stored if t.task_type != "clearance"} == {clearance.id}
    shown = subprocess.run(
        [sys.executable, "-m", "d2caf", "log", str(tmp_path / "work" / "gateway-1.sqlite")],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    assert f"└ {boxes[0].id}" in shown and f"└ {boxes[1].id}" in shown

"""Behaviour pinned across refactors: the default scenario on seeds 1 and 2 gives the recorded
event log, report and final task table of every instance.

The data in ``tests/data/golden/`` was recorded before the structure refactor (issue 15). A change
that is meant to alter the mission (an allocator's tuning, a new message) regenerates it on
purpose and says so in its commit:

    .venv/bin/python tests/integration/test_golden_runs.py
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import pytest

from d2caf_sitl.scenario import load_default_scenario
from d2caf_sitl.squad import SquadSimulation

GOLDEN_DIR = Path(__file__).resolve().parent.parent / "data" / "golden"
SEEDS = (1, 2)
# measurements of the machine, not of the mission
WALL_CLOCK_FIELDS = ("wall_time_s", "speedup")
# report fields that came after the data was recorded (the one report of d2caf sim and d2caf
# squad, d2caf_sitl.report), with what the default run has in them: checked here, not in the data
ADDED_TO_THE_REPORT: dict[tuple[str, ...], Any] = {
    ("processes",): None,  # only a squad of processes has processes
    ("faults", "applied"): [],  # no fault in the default scenario
    ("faults", "not_reached"): [],
    ("mines", "neutralized"): 0,  # no vehicle of the default scenario can neutralize
    ("task_tree",): [],  # the default mission has no task tree (issue 19: survey strips)
    ("waterspace",): None,  # the default scenario has no waterspace section
}


def _plain(value: Any) -> Any:
    """The value as JSON would give it back (tuples become lists, keys strings)."""
    return json.loads(json.dumps(value, default=repr))


def record(seed: int) -> dict[str, Any]:
    """The default scenario's run on ``seed``: report, event log and every instance's tasks."""
    squad = SquadSimulation(load_default_scenario(), seed=seed)
    run = squad.run()
    report = squad.report(run)
    for field in WALL_CLOCK_FIELDS:
        report.pop(field, None)
    instances = {}
    for name, app in sorted(squad.apps.items()):
        assert app.tasks is not None
        instances[name] = {
            f"{task.id.creator}:{task.id.sequence}": [
                task.state.value,
                task.vehicle,
                round(task.progress_pct, 3),
            ]
            for task in sorted(app.tasks.tasks, key=lambda t: (t.id.creator, t.id.sequence))
        }
    return _plain(
        {
            "report": report,
            "event_log": [[r.time_s, r.kind, dict(r.fields)] for r in squad.sim.event_log()],
            "instances": instances,
        }
    )


def _pop(report: dict[str, Any], path: tuple[str, ...], *default: Any) -> Any:
    """Remove and return the field at ``path`` (``default`` if it is not there)."""
    *parents, last = path
    for key in parents:
        report = report[key]
    return report.pop(last, *default)


def _golden_path(seed: int) -> Path:
    return GOLDEN_DIR / f"default-seed{seed}.json"


@pytest.mark.parametrize("seed", SEEDS)
def test_the_default_scenario_gives_the_recorded_run(seed: int) -> None:
    expected = json.loads(_golden_path(seed).read_text(encoding="utf-8"))
    got = record(seed)
    for path, value in ADDED_TO_THE_REPORT.items():
        assert _pop(got["report"], path) == value, path
        _pop(expected["report"], path, value)  # data recorded later has it already
    assert got["report"] == expected["report"]
    assert len(got["event_log"]) == len(expected["event_log"])
    for index, (mine, theirs) in enumerate(
        zip(got["event_log"], expected["event_log"], strict=True)
    ):
        assert mine == theirs, f"event {index} differs"
    assert got["instances"] == expected["instances"]


if __name__ == "__main__":
    GOLDEN_DIR.mkdir(parents=True, exist_ok=True)
    for seed in SEEDS:
        text = json.dumps(record(seed), indent=None, sort_keys=True)
        _golden_path(seed).write_text(text.replace("], [", "],\n[") + "\n", encoding="utf-8")
        print(f"wrote {_golden_path(seed)}", file=sys.stderr)

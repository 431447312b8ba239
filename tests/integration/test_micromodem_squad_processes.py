"""``d2caf squad --modem micromodem``: the small mission as processes, every instance's acoustic
stream through an emulated Micro-Modem of its own on a pseudo-terminal, the modems nodes of the
channel broker.

The whole mission over emulated serial lines, from the command line, with a restart, a cut and
a partition from the fault plan: every task done, and the report names the modems. Then, driven
through the supervisor: a modem's serial line pulled out mid-mission and a new one plugged in at
the same path; the instance loses the line, reopens it, goes on sending, and the mission
completes. Deadlines are generous: the squad runs on the wall clock at 40 x on two loaded cores.
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

from d2caf_sitl.launcher import layout_squad
from d2caf_sitl.supervisor import Squad

MISSION = Path(__file__).parents[2] / "sitl" / "d2caf_sitl" / "scenarios" / "small_mission.yaml"
INSTANCES = ("gateway-1", "survey-1", "reacq-1", "topside")
TIME_SCALE = 40.0
MISSION_DEADLINE_S = 900.0  # wall seconds; the mission takes about 35 s of them at 40 x
# Mission time runs on the wall clock, 40 x: a restarted instance that takes a minute of wall
# time to start on a loaded machine costs the mission 2,400 s, and the scenario's 3,600 s then
# end it before the last identify is done. Four hours of mission leave room; the squad still
# stops once the mission is complete and settled.
MISSION_S = 4 * 3600.0


def test_d2caf_squad_runs_the_small_mission_through_emulated_micromodems(tmp_path: Path) -> None:
    report_path = tmp_path / "report.json"
    command = [
        *[sys.executable, "-m", "d2caf", "squad", str(MISSION), "--modem", "micromodem"],
        *["--time-scale", str(TIME_SCALE), "--report", str(report_path)],
        *["--duration", str(MISSION_S)],
        *["--workdir", str(tmp_path / "work")],
        *["--fault", "kind=restart,instance=reacq-1,at_s=300,for_s=30"],
        *["--fault", "kind=cut,vehicle=survey-1,at_s=150,for_s=60"],  # its MAVLink link
        *["--fault", "kind=partition,group=[survey-1],at_s=400,for_s=120"],  # between the modems
    ]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=MISSION_DEADLINE_S)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-3000:]
    report = json.loads(report_path.read_text(encoding="utf-8"))
    tasks = report["tasks"]
    assert tasks["completed"] == tasks["total"] and tasks["by_type"]["identify"]["total"] == 2
    assert report["mission_complete_s"] is not None and report["mines"]["identified"] == 2
    applied = [event["fault"] for event in report["faults"]["applied"]]
    assert len(applied) == 6 and report["faults"]["not_reached"] == [], applied  # 3 x (start, end)
    assert report["faults"]["medium"].get("partitioned", 0) > 0  # the broker split the modems
    processes = report["processes"]
    modems = processes["modems"]
    assert sorted(modems) == sorted(INSTANCES)
    for name, modem in modems.items():
        assert modem["process"] == f"modem-{name}" and modem["kind"] == "micromodem"
        assert modem["rate"] == 1 and modem["running"] and modem["restarts"] == 0
        assert Path(modem["port"]).name == f"{name}.tty"
        # every instance talked to the squad through its modem
        assert processes["link_stats"][name]["acoustic"]["frames_sent"] > 0, name
    assert processes["count"] == 12  # broker, 4 modems, 4 instances, 2 stubs, world
    assert processes["restarts"] == {"reacq-1": 1} and processes["dead"] == {}
    assert any("emulated micromodem" in note for note in processes["notes"])
    # the instances drove their modems: each emulator started cycles and put frames in the water
    for name in INSTANCES:
        log = (tmp_path / "work" / "logs" / f"modem-{name}.log").read_text(encoding="utf-8")
        counts = json.loads(log.rsplit("counts ", 1)[1].splitlines()[0])
        assert counts["cycles"] > 0 and counts["data_frames"] > 0, (name, counts)


def _frames_sent(squad: Squad, instance: str) -> int:
    stats = squad.rpc(instance, "link.stats", timeout_s=2.0) or {}
    return int(stats.get("acoustic", {}).get("frames_sent", 0))


def test_a_modem_line_pulled_out_mid_mission_is_reopened_and_the_mission_completes(
    tmp_path: Path,
) -> None:
    layout = layout_squad(MISSION, tmp_path, time_scale=TIME_SCALE, modem="micromodem")
    squad = Squad(layout, out=io.StringIO())  # the logs are in tmp_path/logs
    try:
        squad.start()
        squad.wait_for(lambda: squad.mission_s() > 200.0, 120, "200 s of mission")
        before = _frames_sent(squad, "survey-1")
        squad.replug_modem("survey-1")  # the survey vehicle's line, in the middle of its survey
        log = tmp_path / "logs" / "survey-1.log"
        squad.wait_for(
            lambda: "modem_line_lost" in log.read_text(encoding="utf-8"), 60, "the line lost"
        )
        squad.wait_for(
            lambda: _frames_sent(squad, "survey-1") > before + 2, 120, "frames on the new line"
        )
        squad.wait_for(
            lambda: squad.world_state().get("mission_complete_s") is not None,
            MISSION_DEADLINE_S,
            "the mission complete",
        )
        assert squad.dead == {}
        tasks = squad.world_state()["tasks"]
        assert tasks and all(task["state"] == "done" for task in tasks.values()), tasks
    finally:
        squad.stop()

"""The running commands compose (issue 20): scenarios by name, results on standard output and
logs on standard error, ``--log-level`` on every command that logs, mission time on each line."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import pytest

from d2caf.cli import build_parser, main
from d2caf.log_levels import LOG_LEVELS, event_level, shown
from d2caf.runtime.runner import JsonLog
from d2caf_sitl.scenario import load_scenario, scenario_file, shipped_scenarios
from d2caf_sitl.squad_console import SquadConsole, squad_line

SHIPPED = {"clearance", "default", "small_mission", "small_processes", "soak", "squad20"}


def d2caf(*argv: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    script = Path(sys.executable).parent / "d2caf"
    return subprocess.run(
        [str(script), *argv], capture_output=True, text=True, timeout=600, cwd=cwd
    )


# -- scenarios by name ------------------------------------------------------------------------
def test_the_shipped_scenarios_are_found_by_name(tmp_path: Path) -> None:
    assert set(shipped_scenarios()) == SHIPPED
    assert scenario_file("small_mission") == shipped_scenarios()["small_mission"]
    assert scenario_file("small_mission.yaml") == shipped_scenarios()["small_mission"]
    assert scenario_file(None).name == "default.yaml"
    own = tmp_path / "small_mission"  # a file that exists wins over a shipped name
    own.write_text("name: mine\n", encoding="utf-8")
    assert scenario_file(own) == own


def test_an_unknown_scenario_names_the_shipped_ones(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "nowhere", "--quiet"]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith("d2caf: error: scenario 'nowhere': no such file")
    assert "shipped: clearance, default, small_mission" in captured.err


def test_scenario_list(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenario", "list"]) == 0
    out = capsys.readouterr().out
    names = {line.split()[0] for line in out.splitlines() if line.split()}
    assert names >= SHIPPED
    row = next(line for line in out.splitlines() if line.split()[:1] == ["default"])
    assert "1 can, 1 ccl, 2 mavlink" in row and "2000 x 1500" in row
    assert main(["scenario", "list", "--json"]) == 0
    rows = {row["name"]: row for row in json.loads(capsys.readouterr().out)}
    assert set(rows) == SHIPPED
    assert rows["squad20"]["vehicles"] == 20 and rows["squad20"]["gateways"] == 2
    assert rows["default"]["adapters"] == {"can": 1, "ccl": 1, "mavlink": 2}
    assert rows["small_mission"]["description"].startswith("A whole MCM mission")


def test_scenario_show_prints_the_file_to_start_ones_own(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert main(["scenario", "show", "small_mission"]) == 0
    text = capsys.readouterr().out
    assert text == shipped_scenarios()["small_mission"].read_text(encoding="utf-8")
    mine = tmp_path / "mine.yaml"
    mine.write_text(text, encoding="utf-8")
    assert load_scenario(mine).name == load_scenario(scenario_file("small_mission")).name


# -- results on stdout, logs on stderr ---------------------------------------------------------
def test_sim_by_name_puts_the_table_on_stdout_and_the_log_on_stderr(tmp_path: Path) -> None:
    done = d2caf("sim", "small_mission", "--log-level", "info", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "small-mission seed" in done.stdout and "tasks done" in done.stdout
    assert "vehicle_task" not in done.stdout  # the log is not in the results
    lines = done.stderr.splitlines()
    events = [line.split() for line in lines if " s  " in line]
    assert events, done.stderr
    for fields in events:  # mission time, unit, level, event
        assert float(fields[0]) >= 0.0 and fields[1] == "s" and fields[2] in LOG_LEVELS
    kinds = {fields[3] for fields in events}
    assert {"task_created", "vehicle_task", "mission_complete"} <= kinds
    assert "position" not in kinds  # debug
    quiet = d2caf("sim", "small_mission", cwd=tmp_path)  # default: warning and above
    assert quiet.returncode == 0 and "vehicle_task" not in quiet.stderr
    assert quiet.stdout.count("tasks done") == 1


def test_every_command_that_logs_takes_a_log_level() -> None:
    parser = build_parser()
    for argv in (
        ["run", "x.yaml"],
        ["topside", "x.yaml"],
        ["sim"],
        ["squad"],
        ["sweep", "x.yaml"],
        ["log", "x.sqlite"],
    ):
        for level in LOG_LEVELS:
            assert parser.parse_args([*argv, "--log-level", level]).log_level == level
    with pytest.raises(SystemExit):
        parser.parse_args(["sim", "--log-level", "loud"])


def test_the_instance_log_leaves_out_what_is_below_its_level() -> None:
    assert event_level("recorded") == event_level("frame_sent") == "debug"
    assert event_level("frame_refused") == "warning" and event_level("started") == "info"
    assert shown("error", "warning") and not shown("debug", "info")
    for level, expected in (
        ("debug", ["started", "recorded", "frame_refused"]),
        ("info", ["started", "frame_refused"]),
        ("error", []),
    ):
        stream = io.StringIO()
        log = JsonLog(stream, clock=lambda: 12.5, level=level)
        log("started", instance=1)
        log("recorded", seq=3)
        log("frame_refused", stream="acoustic", reason="replay")
        records = [json.loads(line) for line in stream.getvalue().splitlines()]
        assert [r["event"] for r in records] == expected
        assert all(r["t"] == 12.5 and r["level"] == event_level(r["event"]) for r in records)


# -- d2caf squad's console -------------------------------------------------------------------
def test_a_squad_line_is_read_with_its_level() -> None:
    recorded = '[reacq-1] {"t": 1.0, "event": "recorded", "level": "debug", "seq": 4}'
    assert squad_line(recorded) == ("reacq-1", "debug", "recorded seq=4")
    assert squad_line('[world] {"event": "classified", "contact": 2}') == (
        "world",
        "info",
        "classified contact=2",
    )
    assert squad_line("[launcher] error: the broker died") == (
        "launcher",
        "error",
        "error: the broker died",
    )
    assert squad_line("[stub-reacq-1] mavlink vehicle up") == (
        "stub-reacq-1",
        "info",
        "mavlink vehicle up",
    )


def test_the_squad_console_shows_what_matters_and_counts_the_rest() -> None:
    from rich.console import Console

    screen = io.StringIO()
    console = SquadConsole(Console(file=screen, width=200), log_level="info")
    lines = [
        '[reacq-1] {"t": 1.0, "event": "started", "level": "info", "instance": 2}',
        *[
            f'[reacq-1] {{"t": 1.0, "event": "recorded", "level": "debug", "seq": {n}}}'
            for n in range(7)
        ],
        '[reacq-1] {"t": 2.0, "event": "frame_sent", "level": "debug", "bytes": 32}',
        "[launcher] error: the world process died",
    ]
    console.write("".join(f"{line}\n" for line in lines[:3]))  # whole lines, or parts of one
    for line in lines[3:]:
        half = len(line) // 2
        console.write(line[:half])
        console.write(line[half:] + "\n")
    shown_lines = screen.getvalue().splitlines()
    assert len(shown_lines) == 2
    assert (
        shown_lines[0].split()[0] == "start-up" and "[reacq-1] started instance=2" in shown_lines[0]
    )
    assert "[launcher] error: the world process died" in shown_lines[1]
    assert console.hidden == {"recorded": 7, "frame_sent": 1}
    assert console.left_out() == "left out below the log level: recorded 7, frame_sent 1"


def test_d2caf_topside_takes_the_squad_s_datum(capsys: pytest.CaptureFixture[str]) -> None:
    parser = build_parser()
    assert parser.parse_args(["topside", "t.yaml", "--datum", "43.5,-6.25"]).datum == (43.5, -6.25)
    assert parser.parse_args(["topside", "t.yaml"]).datum is None
    for wrong in ("43", "91,6", "43,x", "43,6,1", "nan,6"):
        with pytest.raises(SystemExit) as exit_:
            parser.parse_args(["topside", "t.yaml", "--datum", wrong])
        assert exit_.value.code == 2
        assert "--datum" in capsys.readouterr().err


def test_d2caf_topside_takes_a_background_image_with_its_bounds(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    parser = build_parser()
    args = parser.parse_args(["topside", "t.yaml", "--background", "c.png",
                              "--background-bounds=-10,0,500,400.5"])  # fmt: skip
    assert args.background_bounds == (-10.0, 0.0, 500.0, 400.5)
    for wrong in ("0,0,10", "10,0,0,10", "0,0,x,1"):
        with pytest.raises(SystemExit):
            parser.parse_args(["topside", "t.yaml", "--background-bounds", wrong])
        assert "--background-bounds" in capsys.readouterr().err
    config = tmp_path / "t.yaml"
    config.write_text("instance: {id: 1}\n", encoding="utf-8")
    assert main(["topside", str(config), "--background", "c.png"]) == 1
    assert "--background and --background-bounds go together" in capsys.readouterr().err
    assert main(["topside", str(config), "--background", str(tmp_path / "none.png"),
                 "--background-bounds", "0,0,1,1"]) == 1  # fmt: skip
    assert "no such image file" in capsys.readouterr().err

"""Simulator speed: simulated time over wall time, for the default scenario and for 20 vehicles.

The peer is real time itself: the figure is how many times faster than real time the whole squad
runs (real d2caf instances, real adapters speaking MAVLink bytes, CAN frames and CCL frames to
their stubs, the acoustic channel, the MCM world), on this machine, in one process. The default
scenario runs to the end of its mission; the 20-vehicle one for a fixed span of simulated time
(``--quick`` shortens both).
"""

from __future__ import annotations

import time
from importlib.resources import files
from typing import Any

from rich.table import Table

from benchmarks._harness import Options
from d2caf_sitl.scenario import load_default_scenario, load_scenario
from d2caf_sitl.squad import SquadSimulation

__all__ = ["run"]


def _one(name: str, until_s: float | None, seed: int) -> dict[str, Any]:
    if name == "default":
        scenario = load_default_scenario()
    else:
        scenario = load_scenario(str(files("d2caf_sitl") / "scenarios" / f"{name}.yaml"))
    squad = SquadSimulation(scenario, seed=seed)
    start = time.perf_counter()
    cpu0 = time.process_time()
    result = squad.run(until_s)
    cpu_s = time.process_time() - cpu0
    wall_s = time.perf_counter() - start
    return {
        "scenario": name,
        "vehicles": len(squad.nodes),
        "instances": len(squad.apps),
        "sim_time_s": result.sim_time_s,
        "wall_time_s": wall_s,
        "speedup": result.sim_time_s / wall_s,
        "cpu_time_s": cpu_s,
        "cpu_speedup": result.sim_time_s / cpu_s,
        "mission_complete_s": result.mission_complete_s,
        "events": squad.sim.events_run,
    }


def run(options: Options) -> dict[str, Any]:
    cases = [
        ("default", 3600.0 if options.quick else None),
        ("squad20", 1800.0 if options.quick else 7200.0),
    ]
    rows = [_one(name, until_s, seed=1) for name, until_s in cases]
    table = Table(title="simulated time / wall time (one process, one core)")
    columns = (
        "scenario",
        "vehicles",
        "instances",
        "simulated",
        "wall",
        "x real time",
        "CPU",
        "x (CPU)",
    )
    for column in columns:
        table.add_column(column, justify="left" if column == "scenario" else "right")
    for row in rows:
        table.add_row(
            row["scenario"],
            str(row["vehicles"]),
            str(row["instances"]),
            f"{row['sim_time_s'] / 3600:.2f} h",
            f"{row['wall_time_s']:.1f} s",
            f"{row['speedup']:.0f}x",
            f"{row['cpu_time_s']:.1f} s",
            f"{row['cpu_speedup']:.0f}x",
        )
    options.console.print(table)
    options.console.print(
        "goal: the default scenario at >= 1000x real time; x (CPU) is simulated time over the "
        "process's CPU time (time.process_time), less sensitive to other work on the machine "
        "(benchmarks.scale has the squad sizes)"
    )
    return {"runs": rows}

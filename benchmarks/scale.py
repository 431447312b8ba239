"""Simulator speed against squad size: simulated time over CPU time, the growth exponent, memory.

One run measures, each case in a fresh process (so that its peak memory is its own): the
default scenario (to the end of its mission), the shipped ``squad20``, and generated squads of
5, 10, 20, 50 and 100 vehicles at fixed work per vehicle (:func:`d2caf_sitl.scenario_generated.generated_scenario`: the area,
the mines and the survey vehicles grow with the squad). Speed is simulated seconds per second
of CPU (``time.process_time`` of the case's process), so that other work on a shared machine
slows the figures less than wall time would. The exponent is the least-squares slope of
log(CPU per simulated hour) against log(vehicles) over the generated squads that ran.

The peers, measured in the same run: real time (1x) and the figure of a fixed pure-Python
workload on this machine (:func:`_reference`), to scale the figures to another machine; the
machine's load average is printed before and after.

Squads of more than 61 vehicles and their gateway run on 7-bit ids (the generated scenario
says ``id_bits: 7``: the ``d2caf-wide`` message set, node ids 1 to 126), and their instances'
durations are stretched to their TDMA cycle (:mod:`d2caf_sitl.squad_timing`: 404 s for 101
nodes in 4 s slots). A squad a scenario cannot carry is shown as refused, with the reason.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import resource
import time
from collections.abc import Mapping, Sequence
from importlib.resources import files
from typing import Any

from rich.table import Table

from benchmarks._harness import Options, measure
from d2caf.errors import D2cafError
from d2caf_sitl.scenario import Scenario, load_default_scenario, load_scenario
from d2caf_sitl.scenario_generated import generated_scenario
from d2caf_sitl.squad import SquadSimulation

__all__ = ["GENERATED_SIZES", "fitted_exponent", "run"]

GENERATED_SIZES = (5, 10, 20, 50, 100)
"""Vehicles of the generated squads (a gateway buoy comes on top)."""

TARGETS = {"squad20": 1000.0, "generated-50": 300.0}


def fitted_exponent(points: Sequence[tuple[float, float]]) -> float | None:
    """Least-squares slope of log(y) on log(x); None with fewer than two distinct x."""
    usable = [(math.log(x), math.log(y)) for x, y in points if x > 0 and y > 0]
    if len({x for x, _ in usable}) < 2:
        return None
    mean_x = sum(x for x, _ in usable) / len(usable)
    mean_y = sum(y for _, y in usable) / len(usable)
    num = sum((x - mean_x) * (y - mean_y) for x, y in usable)
    den = sum((x - mean_x) ** 2 for x, _ in usable)
    return num / den


def _scenario(name: str) -> Scenario:
    if name == "default":
        return load_default_scenario()
    if name.startswith("generated-"):
        return load_scenario(generated_scenario(int(name.removeprefix("generated-"))))
    return load_scenario(str(files("d2caf_sitl") / "scenarios" / f"{name}.yaml"))


def _case(name: str, until_s: float | None) -> dict[str, Any]:
    """One case, in its own process: CPU time, and the process's peak resident memory."""
    row: dict[str, Any] = {"scenario": name}
    try:
        scenario = _scenario(name)
    except D2cafError as exc:
        problems = [line.strip() for line in str(exc).splitlines() if line.strip()]
        first = next((line for line in problems if "node_id" in line), problems[0])
        row["refused"] = f"{first} (and {len(problems) - 1} more)"
        return row
    squad = SquadSimulation(scenario, seed=1)
    cpu0 = time.process_time()
    result = squad.run(until_s)
    cpu_s = time.process_time() - cpu0
    vehicles = sum(1 for v in scenario.vehicles if v.role != "gateway")
    row.update(
        vehicles=vehicles,
        instances=len(squad.apps),
        sim_time_s=result.sim_time_s,
        cpu_s=cpu_s,
        speed=result.sim_time_s / cpu_s,
        cpu_per_sim_hour_s=cpu_s / (result.sim_time_s / 3600.0),
        mission_complete_s=result.mission_complete_s,
        tasks=len(result.tasks),
        peak_rss_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    )
    return row


def _isolated(name: str, until_s: float | None) -> dict[str, Any]:
    context = multiprocessing.get_context("spawn")
    with context.Pool(1) as pool:
        return pool.apply(_case, (name, until_s))


def _reference() -> float:
    """A fixed pure-Python workload (dicts, floats, sorting: what the simulator does most)."""
    table = {k: math.hypot(k, k + 1.0) for k in range(2000)}
    return sum(sorted(table.values())[::7])


def cases(options: Options) -> list[tuple[str, float | None]]:
    span_s = 900.0 if options.quick else 3600.0
    return [
        ("default", 3600.0 if options.quick else None),
        ("squad20", 1800.0 if options.quick else 7200.0),
        *((f"generated-{size}", span_s) for size in GENERATED_SIZES),
    ]


def _print(options: Options, rows: Sequence[Mapping[str, Any]], exponent: float | None) -> None:
    table = Table(title="simulated time / CPU time, one process per case")
    for column in (
        "scenario",
        "vehicles",
        "simulated",
        "CPU",
        "x real time",
        "target",
        "CPU s per sim h",
        "peak RSS",
        "mission",
    ):
        table.add_column(column, justify="left" if column == "scenario" else "right")
    for row in rows:
        if "refused" in row:
            table.add_row(row["scenario"], "", "", "", "refused", "", "", "", "see below")
            continue
        target = TARGETS.get(row["scenario"])
        complete = row["mission_complete_s"]
        table.add_row(
            row["scenario"],
            str(row["vehicles"]),
            f"{row['sim_time_s'] / 3600:.2f} h",
            f"{row['cpu_s']:.1f} s",
            f"{row['speed']:.0f}x",
            "" if target is None else f">= {target:.0f}x",
            f"{row['cpu_per_sim_hour_s']:.1f}",
            f"{row['peak_rss_mib']:.0f} MiB",
            "running" if complete is None else f"done at {complete / 3600:.2f} h",
        )
    options.console.print(table)
    for row in rows:
        if "refused" in row:
            options.console.print(f"{row['scenario']} refused at load: {row['refused']}")
    shown = "n/a" if exponent is None else f"V^{exponent:.2f}"
    options.console.print(
        f"CPU per simulated hour grows as {shown} over the generated squads that ran "
        "(target: at most V^1.1); peer: real time is 1x"
    )


def run(options: Options) -> dict[str, Any]:
    load_before = os.getloadavg()
    reference = measure({"reference": _reference}, options)["reference"]
    rows = [_isolated(name, until_s) for name, until_s in cases(options)]
    generated = [
        (float(row["vehicles"]), float(row["cpu_per_sim_hour_s"]))
        for row in rows
        if row["scenario"].startswith("generated-") and "refused" not in row
    ]
    exponent = fitted_exponent(generated)
    _print(options, rows, exponent)
    load_after = os.getloadavg()
    options.console.print(
        f"machine: reference workload {reference.us_per_call:.0f} µs per call "
        f"(pure Python, min of {reference.samples}); load average "
        f"{load_before[0]:.2f} before, {load_after[0]:.2f} after (1 min)"
    )
    return {
        "runs": rows,
        "exponent": exponent,
        "reference_us": reference.us_per_call,
        "load_average": [load_before[0], load_after[0]],
    }

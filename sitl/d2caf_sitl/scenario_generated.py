"""Squads generated in code at fixed work per vehicle, for the scale benchmark and its tests.

:func:`generated_scenario` gives a scenario document (the YAML schema of
:mod:`d2caf_sitl.scenario`, as a mapping for :func:`~d2caf_sitl.scenario.load_scenario`) for any
number of vehicles: the sea area and the mines grow with the squad, so that each vehicle has as
much to do as in the shipped ``squad20`` (12 km² and 30 mines for 20 vehicles, 3 of them
surveying). A gateway buoy comes on top of the vehicles. The id width bounds the size: a squad
of up to 61 vehicles and its gateway runs on 6-bit ids (node ids 1..62, the ``d2caf`` message
set), a larger one on 7-bit ids (``id_bits: 7``, the ``d2caf-wide`` set: up to 125 vehicles;
:func:`d2caf_sitl.scenario_bounds.node_ids`).
"""

from __future__ import annotations

import math
from typing import Any

from d2caf.errors import UsageError
from d2caf_sitl.scenario_bounds import MESSAGE_SETS, NODE_IDS, node_ids

__all__ = [
    "AREA_PER_VEHICLE_M2",
    "LARGEST_NARROW_SQUAD",
    "LARGEST_SQUAD",
    "MINES_PER_VEHICLE",
    "SURVEY_SHARE",
    "generated_scenario",
]

LARGEST_NARROW_SQUAD = NODE_IDS[1] - 1
"""The most vehicles a generated squad on 6-bit ids has (one node id goes to the gateway)."""

LARGEST_SQUAD = node_ids(max(MESSAGE_SETS))[1] - 1
"""The most vehicles a generated squad can have: on the widest shipped ids, with a gateway."""

AREA_PER_VEHICLE_M2 = 600_000.0
MINES_PER_VEHICLE = 1.5
SURVEY_SHARE = 0.15
"""As squad20: 12 km² and 30 mines for 20 vehicles, 3 of them surveying."""

_HEIGHT_M = 3000.0


def generated_scenario(
    vehicles: int,
    *,
    area_per_vehicle_m2: float = AREA_PER_VEHICLE_M2,
    mines_per_vehicle: float = MINES_PER_VEHICLE,
    duration_s: float = 28800.0,
    seed: int = 1,
    id_bits: int | None = None,
) -> dict[str, Any]:
    """A scenario document for ``vehicles`` vehicles (and one gateway buoy) at fixed work per
    vehicle: ``area_per_vehicle_m2`` of sea (3 km north-south, wider as the squad grows, or a
    square when that is smaller) and ``mines_per_vehicle`` mines; 15 % of the vehicles survey,
    the others reacquire and identify (MAVLink and CAN in turn). Every node has a TDMA slot.

    ``id_bits`` (default: the narrowest shipped width that carries the squad, 6 up to
    :data:`LARGEST_NARROW_SQUAD` vehicles, else 7) is the scenario's; a squad wider than its ids
    is refused when the scenario loads, naming the node id and the limit."""
    if vehicles < 2:
        raise UsageError(f"vehicles: at least 2 (one survey, one reacquisition), got {vehicles}")
    area_m2 = area_per_vehicle_m2 * vehicles
    height_m = min(_HEIGHT_M, math.sqrt(area_m2))
    width_m = area_m2 / height_m
    surveyors = max(1, round(vehicles * SURVEY_SHARE))
    entries: list[dict[str, Any]] = []
    for k in range(vehicles):
        east_m = round(width_m * (k + 0.5) / vehicles, 1)
        start = {"east_m": east_m, "north_m": -60.0}
        if k < surveyors:
            entries.append(
                {
                    "name": f"survey-{k + 1}",
                    "role": "survey",
                    "capabilities": ["survey"],
                    "adapter": "mavlink",
                    "speed_mps": 2.0,
                    "max_speed_mps": 2.5,
                    "battery_wh": 6000,
                    "hotel_w": 60,
                    "propulsion_w": 120,
                    "start": start,
                }
            )
        else:
            adapter = "mavlink" if k % 2 == 0 else "can"
            entries.append(
                {
                    "name": f"reacq-{adapter}-{k + 1}",
                    "role": "reacquire",
                    "capabilities": ["reacquire", "identify"],
                    "adapter": adapter,
                    "speed_mps": 1.5 + 0.1 * (k % 4),
                    "battery_wh": 1500,
                    "start": start,
                }
            )
    entries.append(
        {
            "name": "gateway-1",
            "role": "gateway",
            "capabilities": [],
            "adapter": "onboard-d2caf",
            "speed_mps": 0,
            "start": {"east_m": round(width_m / 2.0, 1), "north_m": -100.0},
        }
    )
    for node_id, entry in enumerate(entries, start=1):
        entry["node_id"] = node_id
    if id_bits is None:
        id_bits = min(MESSAGE_SETS) if vehicles <= LARGEST_NARROW_SQUAD else max(MESSAGE_SETS)
    return {
        "name": f"generated-{vehicles}",
        "id_bits": id_bits,
        "seed": seed,
        "duration_s": duration_s,
        "area": {
            "east_min_m": 0,
            "north_min_m": 0,
            "east_max_m": round(width_m, 1),
            "north_max_m": round(height_m, 1),
        },
        "mines": {"count": max(1, round(mines_per_vehicle * vehicles))},
        "clutter": {"density_per_km2": 6},
        "survey_sonar": {
            "range_m": 100,
            "pd": 0.9,
            "pfa": 0.15,
            "position_error_m": 3,
            "false_alarm_per_km2": 0.5,
        },
        "reacquisition_sensor": {"range_m": 10, "dwell_s": 120, "p_correct_class": 0.9},
        "channel": {
            "rate": 1,
            "loss": {"base_loss": 0.02, "range_50_m": 5000, "width_m": 600},
            "tdma": {"slot_s": 4, "order": [entry["node_id"] for entry in entries]},
        },
        "vehicles": entries,
    }

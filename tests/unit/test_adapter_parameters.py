"""The shipped adapters declare their parameters: a configuration is checked with them when it is
loaded, every problem of every agent at once with its key path, before anything is built."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import pytest

from d2caf.config import parse_config
from d2caf.errors import ConfigError
from d2caf.plans import PerformanceModel, PlanParams
from d2caf.plugins import PluginRegistry, registry
from d2caf_adapters.can import CAN_PARAMETERS
from d2caf_adapters.detached_ccl import CCL_PARAMETERS
from d2caf_adapters.mavlink import MAVLINK_PARAMETERS
from d2caf_adapters.model_parameters import PERFORMANCE_PARAMETERS, PLAN_PARAMETERS

DECLARED = {"mavlink": MAVLINK_PARAMETERS, "can": CAN_PARAMETERS, "ccl": CCL_PARAMETERS}


def test_the_model_declarations_have_the_classes_defaults() -> None:
    for cls, declared in (
        (PlanParams, PLAN_PARAMETERS),
        (PerformanceModel, PERFORMANCE_PARAMETERS),
    ):
        # a field the instance wires at run time (the waterspace router) is no parameter
        configured = [f for f in fields(cls) if f.metadata.get("configured", True)]
        assert declared.names == tuple(f.name for f in configured)
        assert declared.defaults() == {f.name: f.default for f in configured}


@pytest.mark.parametrize("key", sorted(DECLARED))
def test_each_shipped_adapter_declares_documented_parameters(key: str) -> None:
    declared = PluginRegistry().parameters("adapters", key)
    assert declared is DECLARED[key]
    assert all(parameter.doc for parameter in declared), "every parameter says what it means"
    assert f"| `{declared.names[0]}` |" in declared.table()


def _document(agents: list[dict[str, Any]]) -> dict[str, Any]:
    return {"instance": {"id": 3}, "task_dictionary": "mcm", "agents": agents}


def test_every_wrong_adapter_parameter_of_every_agent_is_named_at_load() -> None:
    datum = {"datum_lat_deg": 43.1, "datum_lon_deg": 5.9}
    agents = [
        {
            "name": "mav",
            "vehicle_id": 1,
            "adapter": {"kind": "mavlink", "url": "udpin:127.0.0.1:9", **datum, "hotel_w": -5},
        },
        {
            "name": "can",
            "vehicle_id": 2,
            "adapter": {
                "kind": "can",
                "interface": "virtual",
                "mapping": {"status": {"east_m": "NAV.east", "north_m": "NAV.north_m"}},
            },
        },
        {
            "name": "remus",
            "vehicle_id": 4,
            "adapter": {
                "kind": "ccl",
                "transport": {"kind": "broker", "endpoint": "tcp://127.0.0.1:9", "frame_bytes": 0},
                "gateway_node": 1,
                "vehicle_node": 4,
                **datum,
                "plan": {"depth": 8.0},
            },
        },
    ]
    with pytest.raises(ConfigError) as caught:
        parse_config(_document(agents), "squad.yaml", plugins=registry)
    lines = str(caught.value).splitlines()
    assert (
        lines[0] == "squad.yaml: agents[0].adapter.hotel_w: expected a finite number >= 0, got -5"
    )
    assert lines[1].startswith(
        "squad.yaml: agents[1].adapter.mapping.status.east_m: no signal 'east' in message NAV"
    )
    assert sorted(lines[2:]) == [
        "squad.yaml: agents[2].adapter.plan.depth: unknown parameter; known: depth_m,"
        " identify_hold_s, inspect_box_m, neutralize_hold_s, reacquire_dwell_s,"
        " survey_lane_spacing_m",
        "squad.yaml: agents[2].adapter.transport.frame_bytes: expected a whole number >= 1, got 0",
    ]


def test_a_good_configuration_of_the_three_adapters_loads_without_opening_anything() -> None:
    datum = {"datum_lat_deg": 43.1, "datum_lon_deg": 5.9}
    agents = [
        {"name": "mav", "adapter": {"kind": "mavlink", "url": "udpin:127.0.0.1:9", **datum}},
        {"name": "can", "vehicle_id": 2, "adapter": {"kind": "can", "interface": "nowhere"}},
        {
            "name": "remus",
            "vehicle_id": 4,
            "adapter": {
                "kind": "ccl",
                "transport": {"kind": "broker", "endpoint": "tcp://127.0.0.1:9"},
                "gateway_node": 1,
                "vehicle_node": 4,
                **datum,
            },
        },
    ]
    config = parse_config(_document(agents), "squad.yaml", plugins=registry)
    # checked, not built: no interface "nowhere" was opened, no broker was reached
    assert [agent.adapter.kind for agent in config.agents] == ["mavlink", "can", "ccl"]

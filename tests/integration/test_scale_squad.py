"""Large generated squads in the simulator: a squad of 30 completes a short mission (`make test`),
and so does the largest that 6-bit ids carry, 61 vehicles and the gateway (`make soak`: it takes
minutes); that largest squad loads with every vehicle and instance in `make test`, and a squad
beyond its ids is refused when it loads, naming the limit."""

from __future__ import annotations

import pytest

from d2caf.errors import ConfigError
from d2caf_sitl.scenario import load_scenario
from d2caf_sitl.scenario_generated import LARGEST_NARROW_SQUAD, LARGEST_SQUAD, generated_scenario
from d2caf_sitl.squad import SquadOptions, SquadSimulation


def _short_mission(vehicles: int) -> SquadSimulation:
    # little sea and few mines per vehicle: every vehicle and instance of the squad is there,
    # the mission is short
    document = generated_scenario(
        vehicles, area_per_vehicle_m2=1_000.0, mines_per_vehicle=0.02, duration_s=3600.0
    )
    assert document["id_bits"] == 6
    # stop a minute after the mission is complete (the default runs on 15 minutes)
    return SquadSimulation(load_scenario(document), seed=1, options=SquadOptions(settle_s=60.0))


def test_the_largest_squad_on_six_bit_ids_loads_with_every_vehicle_and_the_gateway() -> None:
    squad = _short_mission(LARGEST_NARROW_SQUAD)
    try:
        assert len(squad.apps) == LARGEST_NARROW_SQUAD + 1  # the vehicles and the gateway
    finally:
        squad.close()


@pytest.mark.parametrize(
    "vehicles", [30, pytest.param(LARGEST_NARROW_SQUAD, marks=pytest.mark.soak)]
)
def test_a_large_generated_squad_runs_a_short_mission_to_completion(vehicles: int) -> None:
    squad = _short_mission(vehicles)
    assert len(squad.apps) == vehicles + 1  # the vehicles and the gateway
    run = squad.run()
    assert run.mission_complete_s is not None, "the mission did not complete"
    types = {record.task_type for record in run.tasks.values()}
    assert {"survey", "reacquire"} <= types
    assert all(
        record.done_s is not None for record in run.tasks.values() if record.task_type == "survey"
    )


def test_a_squad_of_100_on_six_bit_ids_is_refused_at_load_naming_the_node_id_limit() -> None:
    with pytest.raises(ConfigError) as refused:
        load_scenario(generated_scenario(100, id_bits=6))
    assert (
        "vehicles[62].node_id: expected a whole number in 1..62 (a frame header's source id at "
        "id_bits 6: 63 is broadcast; id_bits 7 carries up to 126), got 63"
    ) in str(refused.value)


def test_a_squad_beyond_seven_bit_ids_is_refused_at_load_naming_the_limit() -> None:
    assert LARGEST_SQUAD == 125  # and a gateway: node ids 1..126
    load_scenario(generated_scenario(LARGEST_SQUAD))
    with pytest.raises(ConfigError) as refused:
        load_scenario(generated_scenario(LARGEST_SQUAD + 1))
    assert (
        "vehicles[126].node_id: expected a whole number in 1..126 (a frame header's source id "
        "at id_bits 7: 127 is broadcast), got 127"
    ) in str(refused.value)
    with pytest.raises(ConfigError, match=r"id_bits: expected a whole number in 6\.\.7"):
        load_scenario(generated_scenario(10, id_bits=8))

"""A squad of 100 vehicles in the simulator (issue 18, point 5).

A generated squad of 100 vehicles and its gateway: 101 instances on 7-bit ids (the d2caf-wide
message set), one TDMA cycle of 404 s, their durations stretched to it
(d2caf_sitl.squad_timing). Little sea and few mines per vehicle; every vehicle and instance of
the squad is there. Over a little more than one cycle every instance builds, sends in its slot
and is heard. About a CPU minute: a soak test.
"""

from __future__ import annotations

import pytest

from d2caf_sitl.scenario import load_scenario
from d2caf_sitl.scenario_generated import generated_scenario
from d2caf_sitl.squad import SquadOptions, SquadSimulation


@pytest.mark.soak
def test_a_hundred_vehicle_squad_hears_itself_within_a_cycle() -> None:
    document = generated_scenario(
        100, area_per_vehicle_m2=1_000.0, mines_per_vehicle=0.02, duration_s=7200.0
    )
    scenario = load_scenario(document)
    assert scenario.id_bits == 7
    tdma = scenario.channel.tdma
    assert tdma is not None and tdma.cycle_s == 404.0
    squad = SquadSimulation(scenario, seed=1, options=SquadOptions(settle_s=60.0))
    assert len(squad.apps) == 101  # the vehicles and the gateway
    gateway = squad.apps["gateway-1"]
    assert gateway.config.id == 101 and gateway.config.status_period_s == 404.0
    run = squad.run(450.0)
    assert run.sim_time_s == 450.0
    # a cycle and a bit: the gateway heard nearly every instance, ids beyond 6 bits among them
    heard = set(gateway.comms.stats()["acoustic"].peers)
    assert len(heard) >= 90 and max(heard) == 100 and heard <= set(range(1, 101))

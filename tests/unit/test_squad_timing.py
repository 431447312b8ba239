"""The TDMA schedule of a large squad and the instance timings it stretches.

Issue 18, point 5: 101 nodes in 4 s slots get a frame each every 404 s; their instances count
their durations in that gap (d2caf_sitl.squad_timing), and run on 7-bit ids.
"""

from __future__ import annotations

import pytest

from d2caf.config import CoalitionConfig, CollaboratorConfig, parse_config
from d2caf.errors import TransportError
from d2caf_sitl.channel_config import TdmaSchedule
from d2caf_sitl.scenario import load_default_scenario, load_scenario
from d2caf_sitl.scenario_generated import generated_scenario
from d2caf_sitl.squad_build import SquadOptions, instance_agents, instance_document, slot_gap_s
from d2caf_sitl.squad_timing import SCALE_BEYOND_PERIODS, scale_of, scaled_queues, scaled_timing


@pytest.mark.parametrize(
    ("order", "node", "gap_s"),
    [
        ((1, 2, 3), 2, 30.0),
        ((1, 2, 1, 3), 1, 20.0),
        ((1, 1, 2, 3, 4), 1, 40.0),
        ((5,), 5, 10.0),
    ],
)
def test_the_longest_gap_between_a_nodes_slots(
    order: tuple[int, ...], node: int, gap_s: float
) -> None:
    assert TdmaSchedule(10.0, order).longest_gap_s(node) == gap_s


def test_a_node_without_a_slot_has_no_gap() -> None:
    with pytest.raises(TransportError, match="node 9 has no slot"):
        TdmaSchedule(10.0, (1, 2)).longest_gap_s(9)


def test_timings_are_kept_up_to_two_status_periods_between_slots() -> None:
    assert scaled_timing(60.0, None) == {}
    assert scaled_timing(60.0, 25.0) == {}
    assert scaled_timing(60.0, SCALE_BEYOND_PERIODS * 60.0) == {}


def test_timings_are_stretched_to_a_long_cycle() -> None:
    timing = scaled_timing(60.0, 404.0)
    scale = 404.0 / 60.0
    assert timing["status_period_s"] == 404.0
    collaborators, coalition = CollaboratorConfig(), CoalitionConfig()
    assert timing["collaborators"] == {
        "stale_after_s": pytest.approx(collaborators.stale_after_s * scale),
        "lost_after_s": pytest.approx(collaborators.lost_after_s * scale),
    }
    assert timing["coalition"]["member_timeout_s"] == pytest.approx(15 * 404.0)
    assert timing["coalition"]["consensus_window_s"] == pytest.approx(2 * 404.0)
    assert timing["coalition"]["max_sync_s"] == pytest.approx(coalition.max_sync_s * scale)


def test_the_default_scenarios_instances_are_as_they_were() -> None:
    scenario = load_default_scenario()
    for name, agents in instance_agents(scenario).items():
        owner = scenario.vehicle(name)
        gap_s = slot_gap_s(scenario, owner.node_id)
        assert gap_s == 25.0
        document = instance_document(
            owner, agents, SquadOptions(), frame_bytes=32, slot_gap_s=gap_s
        )
        assert document["status_period_s"] == 60.0
        assert "collaborators" not in document and "coalition" not in document
        assert document["message_sets"] == ["d2caf"]
        assert document["streams"]["acoustic"]["frame"] == {"frame_bytes": 32}
        assert document["streams"]["acoustic"]["queues"]["d2caf.Status"]["ttl_s"] == 120


def test_a_hundred_vehicles_run_on_seven_bit_ids_and_a_404_s_status_period() -> None:
    scenario = load_scenario(generated_scenario(100))
    assert scenario.id_bits == 7
    tdma = scenario.channel.tdma
    assert tdma is not None and tdma.cycle_s == 404.0
    instances = instance_agents(scenario)
    assert len(instances) == 101
    owner = scenario.vehicle("gateway-1")
    assert owner.node_id == 101
    document = instance_document(
        owner,
        instances["gateway-1"],
        SquadOptions(),
        frame_bytes=64,
        id_bits=scenario.id_bits,
        slot_gap_s=slot_gap_s(scenario, owner.node_id),
    )
    config = parse_config(document, "gateway-1")
    assert config.id == 101 and config.message_sets == ("d2caf-wide",)
    assert config.streams[0].frame == {"frame_bytes": 64, "id_bits": 7}
    assert config.status_period_s == 404.0
    assert config.coalition.member_timeout_s == pytest.approx(6060.0)
    # a Status made every 404 s lives long enough to wait for any slot of the cycle
    queues = config.streams[0].queues
    assert queues["d2caf.Status"]["ttl_s"] == pytest.approx(120.0 * 404.0 / 60.0)
    assert queues["d2caf.Status"]["ttl_s"] > 404.0
    assert queues["d2caf.Sync"]["ttl_s"] == pytest.approx(60.0 * 404.0 / 60.0)
    assert queues["d2caf.Task"]["ack"] is True


def test_queues_are_stretched_only_with_the_rest() -> None:
    queues = {"d2caf.Task": {"priority": 4, "ttl_s": 3600, "ack": True, "resend_after_s": 120}}
    assert scaled_queues(queues, 2.0) == {
        "d2caf.Task": {"priority": 4, "ttl_s": 7200, "ack": True, "resend_after_s": 240}
    }
    assert scale_of(60.0, 120.0) == 1.0 and scale_of(60.0, None) == 1.0
    assert scale_of(60.0, 404.0) == pytest.approx(404.0 / 60.0)

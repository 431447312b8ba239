"""The MAVLink adapter asks for GLOBAL_POSITION_INT at the rate it needs
(MAV_CMD_SET_MESSAGE_INTERVAL, MAVLink common message set): against the MAVLink stub, which
streams each message at the interval it is told, on an in-memory link and a virtual clock."""

from __future__ import annotations

import os
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import common as M

from d2caf.adapter import TaskPhase
from d2caf.config import parse_config
from d2caf.errors import ConfigError, UsageError
from d2caf_adapters.links import MemoryByteLink
from d2caf_adapters.mavlink import MavlinkAdapter
from d2caf_adapters.mavlink.adapter import POSITION_INTERVAL
from d2caf_sitl.harnesses.mavlink import DATUM, MavlinkHarness

POLL_S = 0.5
POSITION = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT


def commands_heard(harness: MavlinkHarness) -> list[Any]:
    """Every COMMAND_LONG the stub receives from now on."""
    heard: list[Any] = []
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    receive = harness.vehicle.receive

    def spy(data: bytes, now_s: float) -> list[bytes]:
        heard.extend(m for m in parser.parse_buffer(data) or [] if m.get_type() == "COMMAND_LONG")
        return receive(data, now_s)

    harness.vehicle.receive = spy  # type: ignore[method-assign]
    return heard


def interval_requests(heard: list[Any]) -> list[tuple[float, float]]:
    return [(c.param1, c.param2) for c in heard if c.command == M.MAV_CMD_SET_MESSAGE_INTERVAL]


def poll(harness: MavlinkHarness, adapter: MavlinkAdapter, seconds: float) -> None:
    for _ in range(round(seconds / POLL_S)):
        adapter.update(harness.advance(POLL_S))


def test_a_vehicle_that_streams_no_position_is_asked_for_one_every_second() -> None:
    harness = MavlinkHarness()
    harness.vehicle.intervals_s[POSITION] = 0.0  # a link its autopilot was not set up for
    heard = commands_heard(harness)
    harness.start()
    adapter = harness.make_adapter()
    poll(harness, adapter, 3.0)
    assert interval_requests(heard) == [(float(POSITION), 1e6)]  # once: it was acknowledged
    assert harness.vehicle.intervals_s[POSITION] == 1.0
    assert adapter.last_command_result[POSITION_INTERVAL] == M.MAV_RESULT_ACCEPTED
    assert adapter.status is not None  # where it is: it can be costed and followed
    task = harness.tasks()["reacquire"][1]
    assert adapter.predict(task, harness.now).feasible
    adapter.execute(task, harness.now)
    for _ in range(round(900 / POLL_S)):
        progress = adapter.update(harness.advance(POLL_S))
        if progress.phase in (TaskPhase.DONE, TaskPhase.FAILED):
            break
    assert progress.phase is TaskPhase.DONE, progress


def test_the_interval_is_asked_again_when_the_vehicle_comes_back() -> None:
    harness = MavlinkHarness()
    heard = commands_heard(harness)
    harness.start()
    adapter = harness.make_adapter()
    poll(harness, adapter, 3.0)
    assert len(interval_requests(heard)) == 1
    harness.cut_link()  # past the link timeout: the vehicle may have rebooted with its defaults
    poll(harness, adapter, harness.link_timeout_s + 2.0)
    harness.vehicle.intervals_s[POSITION] = 0.0
    harness.restore_link()
    poll(harness, adapter, 3.0)
    assert interval_requests(heard) == [(float(POSITION), 1e6)] * 2
    assert harness.vehicle.intervals_s[POSITION] == 1.0
    assert adapter.status is not None and adapter.telemetry.has_position(harness.now)


def test_a_vehicle_that_refuses_the_interval_keeps_its_own_rate() -> None:
    harness = MavlinkHarness()
    harness.vehicle._commands = {  # a firmware without it (this instance's table only)
        k: v for k, v in harness.vehicle._commands.items() if k != M.MAV_CMD_SET_MESSAGE_INTERVAL
    }
    heard = commands_heard(harness)
    harness.start()
    adapter = harness.make_adapter()
    poll(harness, adapter, 3.0)
    assert len(interval_requests(heard)) == 1  # refused is an answer: not resent
    assert adapter.last_command_result[POSITION_INTERVAL] == M.MAV_RESULT_UNSUPPORTED
    assert adapter.telemetry.has_position(harness.now)  # its default stream (0.2 s) goes on


def test_the_interval_must_be_shorter_than_the_position_timeout() -> None:
    with pytest.raises(UsageError, match="position_interval_s: expected above 0 and below"):
        MavlinkAdapter(MemoryByteLink(lambda data: []), vehicle_id=1, datum_lat_deg=DATUM[0],
                       datum_lon_deg=DATUM[1], position_interval_s=10.0)  # fmt: skip
    document = {
        "instance": {"id": 3, "name": "auv"},
        "task_dictionary": "mcm",
        "agents": [
            {
                "name": "auv",
                "vehicle_id": 3,
                "adapter": {
                    "kind": "mavlink",
                    "url": "udpin:127.0.0.1:1",
                    "datum_lat_deg": 43,
                    "datum_lon_deg": 6,
                    "position_interval_s": 12,
                },
            }
        ],
    }
    from d2caf.app import Application

    with pytest.raises(ConfigError, match=r"position_interval_s: expected below position_timeout"):
        Application.build(parse_config(document, "auv.yaml"))


def test_an_interval_whose_ack_is_lost_is_taken_from_the_positions_rate() -> None:
    harness = MavlinkHarness()
    harness.vehicle.intervals_s[POSITION] = 0.0
    heard = commands_heard(harness)
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    receive = harness.vehicle.receive

    def without_the_ack(data: bytes, now_s: float) -> list[bytes]:
        kept = []
        for frame in receive(data, now_s):
            msgs = parser.parse_buffer(frame) or []
            if not any(
                m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL
                for m in msgs
            ):
                kept.append(frame)
        return kept

    harness.vehicle.receive = without_the_ack  # type: ignore[method-assign]
    harness.start()
    adapter = harness.make_adapter()
    poll(harness, adapter, 20.0)
    # resent once its ACK was overdue (1.5 s), then the positions at 1 s showed it took
    assert interval_requests(heard) == [(float(POSITION), 1e6)] * 2
    assert adapter.telemetry.has_position(harness.now)
    assert POSITION_INTERVAL not in adapter.last_command_result  # no answer came

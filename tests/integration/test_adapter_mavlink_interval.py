"""The MAVLink adapter's MAV_CMD_SET_MESSAGE_INTERVAL for GLOBAL_POSITION_INT, on real UDP with
pymavlink on both ends: the vehicle here is a plain pymavlink connection (as MAVProxy or an
autopilot's own MAVLink library would decode the command), built by the ``mavlink`` plugin from a
configuration's parameters. The adapter's clock is the wall clock."""

from __future__ import annotations

import os
import time
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from d2caf_adapters.mavlink import mavlink_adapter
from d2caf_adapters.mavlink.adapter import POSITION_INTERVAL

DEADLINE_S = 60.0  # a guard against a hung test, not an assertion on speed


def heartbeat(vehicle: Any) -> None:
    vehicle.mav.heartbeat_send(
        M.MAV_TYPE_SUBMARINE, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 19, M.MAV_STATE_STANDBY
    )


def test_the_adapter_asks_a_pymavlink_vehicle_for_positions_every_half_second(
    udp_port: int,
) -> None:
    params = {"url": f"udpin:127.0.0.1:{udp_port}", "datum_lat_deg": 43.0, "datum_lon_deg": 6.0,
              "target_system": 7, "position_interval_s": 0.5}  # fmt: skip
    adapter = mavlink_adapter(params, vehicle_id=7, name="auv")
    vehicle: Any = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{udp_port}", source_system=7, source_component=1
    )
    try:
        asked: list[Any] = []
        gcs_beats = 0
        deadline = time.monotonic() + DEADLINE_S
        while not asked and time.monotonic() < deadline:
            heartbeat(vehicle)
            adapter.update(time.monotonic())
            while (msg := vehicle.recv_match(blocking=True, timeout=0.05)) is not None:
                if msg.get_type() == "COMMAND_LONG":
                    asked.append(msg)
        assert asked, "no command from the adapter"
        (command,) = asked
        assert command.command == M.MAV_CMD_SET_MESSAGE_INTERVAL
        assert (command.target_system, command.target_component) == (7, 1)
        assert (command.param1, command.param2) == (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 500_000)
        vehicle.mav.command_ack_send(command.command, M.MAV_RESULT_ACCEPTED)
        # acknowledged: taken, and not sent again while the adapter's heartbeats keep coming
        while gcs_beats < 4 and time.monotonic() < deadline:
            heartbeat(vehicle)
            adapter.update(time.monotonic())
            while (msg := vehicle.recv_match(blocking=True, timeout=0.05)) is not None:
                gcs_beats += msg.get_type() == "HEARTBEAT"
                if msg.get_type() == "COMMAND_LONG":
                    asked.append(msg)
        assert gcs_beats >= 4, "the adapter fell silent"
        assert adapter.last_command_result[POSITION_INTERVAL] == M.MAV_RESULT_ACCEPTED
        assert len(asked) == 1, [m.command for m in asked]
    finally:
        vehicle.close()
        adapter.release()

"""The MAVLink 2 VehicleAdapter: d2caf tasks as missions flown by ArduPilot or PX4 autopilots.

A task becomes a mission through :func:`d2caf.plans.plan_task`: one ``DO_CHANGE_SPEED`` (the
cruise speed of the :class:`~d2caf.plans.PerformanceModel`) then one ``NAV_WAYPOINT`` per
waypoint in ``MAV_FRAME_GLOBAL_INT`` (latitude/longitude * 1e7 from the squad's datum, altitude
``-depth_m``, hold time in param1).

Home at item 0 (``first_item_is_home``): ArduPilot keeps its home position in mission item 0 and
never executes it; its missions start at item 1, and MISSION_CURRENT / MISSION_ITEM_REACHED count
with home included (MISSION_CURRENT's ``total`` leaves it out). PX4 has no such slot. With
``first_item_is_home`` true the mission is a home placeholder (a NAV_WAYPOINT at the vehicle's
last known position, or the first waypoint) followed by the plan's items from item 1, and every
sequence number the adapter reads is shifted by one. ``None`` (the default) decides from the
vehicle's HEARTBEAT: ``MAV_AUTOPILOT_ARDUPILOTMEGA`` means true, anything else false; a mission
is built only once a heartbeat has been heard.

Everything runs from :meth:`MavlinkAdapter.poll`; nothing blocks and the time is always ``now_s``:

- positions: ``MAV_CMD_SET_MESSAGE_INTERVAL`` asks for GLOBAL_POSITION_INT every
  ``position_interval_s`` when the vehicle is first heard and when it comes back after the link
  timeout (resent until acknowledged or the positions come at that rate);

- upload (once the home rule is known): MISSION_COUNT, one MISSION_ITEM_INT per
  MISSION_REQUEST(_INT) (duplicates answered again), MISSION_COUNT resent when the vehicle says
  nothing for ``upload_timeout_s``, at most ``upload_retries`` times in a row; then arm, set the
  autopilot's auto mode, MISSION_START, each resent until its COMMAND_ACK or until the vehicle
  shows it done (the heartbeat's arming and mode; for MISSION_START a waypoint reached,
  MISSION_CURRENT active or past the first waypoint, or, once the retries run out, the vehicle
  in auto, armed, with the mission current and not "not started");
- progress: the fraction of the plan's time (path at cruise speed plus holds) done, from
  MISSION_CURRENT, MISSION_ITEM_REACHED and the position (GLOBAL_POSITION_INT); done on
  MISSION_CURRENT ``MISSION_STATE_COMPLETE`` (or, from vehicles that do not report the state, when
  the last item is reached and its hold is over);
- failures: the vehicle leaves auto mode or is disarmed; another ground station replaces the
  mission (``preempted``: MISSION_CURRENT's total changes, its item goes backwards, or the vehicle
  acknowledges someone else's upload); battery below ``low_battery_pct`` (``LOW_ENERGY``); a
  command unanswered, nor shown done (``VEHICLE_FAULT`` while heartbeats come); no HEARTBEAT for
  ``heartbeat_timeout_s`` (the link timeout: "link lost", ``UNREACHABLE``); no
  GLOBAL_POSITION_INT for ``position_timeout_s`` (no position: the task can be neither costed
  nor followed, ``SENSOR_FAULT``; ``predict`` says so too). A task that fails while the vehicle
  is in auto on our mission leaves it in the hold mode, and the reason says so;
- stop: the autopilot's hold mode (ArduSub POSHOLD, Rover HOLD, PX4 AUTO_LOITER);
- reattach after a restart: the mission is downloaded and compared with the task's (but for a
  home item 0: the vehicle reports its own home there).

Signing (MAVLink 2, optional 32-byte key): outgoing frames are signed, unsigned or badly signed
frames are refused, and the signature is checked *before* the stream timestamp moves
(:class:`VerifyFirstMAVLink`; pymavlink's own check lets one forged future-timestamp frame lock
out the genuine stream).

On UDP (a :class:`~d2caf_adapters.links.DatagramLink`) the vehicle's address is pinned at its
first valid HEARTBEAT: the adapter writes to it alone and ignores (and counts, in
``foreign_datagrams``) every datagram from elsewhere; the address is forgotten after
``heartbeat_timeout_s`` without a heartbeat, or by :meth:`MavlinkAdapter.reacquire_vehicle`.

The package's rooms: :mod:`~d2caf_adapters.mavlink.adapter` (the adapter class: hooks, the
vehicle's frames, status and progress), :mod:`~d2caf_adapters.mavlink.mission` (mission
building), :mod:`~d2caf_adapters.mavlink.transfer` (the mission upload and download protocol),
:mod:`~d2caf_adapters.mavlink.commands` (commands and their acknowledgements),
:mod:`~d2caf_adapters.mavlink.connection` (frames to and from the vehicle, its address),
:mod:`~d2caf_adapters.mavlink.telemetry` (what the vehicle says of itself, and how recent),
:mod:`~d2caf_adapters.mavlink.run` (one task as a mission in flight),
:mod:`~d2caf_adapters.mavlink.modes` (the autopilots' flight modes),
:mod:`~d2caf_adapters.mavlink.signing` (MAVLink 2 signing) and
:mod:`~d2caf_adapters.mavlink.params` (the plugin factory and its declared parameters,
:data:`MAVLINK_PARAMETERS`).
"""

from d2caf_adapters.mavlink.adapter import MavlinkAdapter
from d2caf_adapters.mavlink.mission import PlannedMissionItem, mission_items
from d2caf_adapters.mavlink.modes import ARDUROVER, ARDUSUB, PX4, FlightModes, flight_modes
from d2caf_adapters.mavlink.params import MAVLINK_PARAMETERS, mavlink_adapter
from d2caf_adapters.mavlink.signing import VerifyFirstMAVLink, setup_signing

__all__ = [
    "ARDUROVER",
    "ARDUSUB",
    "MAVLINK_PARAMETERS",
    "PX4",
    "FlightModes",
    "MavlinkAdapter",
    "PlannedMissionItem",
    "VerifyFirstMAVLink",
    "flight_modes",
    "mavlink_adapter",
    "mission_items",
    "setup_signing",
]

"""How far a scenario's values may go: what the messages and models of a run carry.

A scenario that loads must run: every value the simulator puts in a message has to fit that
message, or the run fails when it is first sent (a start a million kilometres north made
pymavlink's ``struct.error``). The limits, narrowest first, and where they come from:

* **Positions** (vehicle starts, the area's corners, objects): east/north metres in
  [-32768, 32766], what ``d2caf.Status`` and ``d2caf.Task`` carry
  (``protocol_specs/d2caf_specs/d2caf.yaml``; the agent would clip a status beyond them and a
  task there could not be sent). Every other protocol carries more about the squad's datum
  (43 N, 6 E): MAVLink's int32 latitude and longitude in 1e-7 degrees and CCL's 24-bit ones
  (``x * (2**23 - 1) / 180``, 2.4 m a step) are good to the poles, the CAN frames' to
  ±104 km. The flat earth of :mod:`d2caf.geo` stays within ``d**2 tan(lat0) / (2 R)`` of a great
  circle, 78 m at 32 km from the datum, and every stub and adapter uses the same one.
* **Depth**: 0 to 1000 m (``d2caf.Status.depth_m``); a CAN vehicle 0 to 409.5 m (its
  ``GOTO.depth_m`` in ``d2caf_can_vehicle.dbc``).
* **Heading**: [0, 360) degrees, one turn, as every message carries it.
* **Node ids**: 1 to 62 with the default 6-bit ids: a frame header's source id is 6 bits and
  63 is broadcast (:data:`d2caf.link.frames.BROADCAST`), an instance id is 0 to 62, and
  MAVLink's system id 0 addresses every system. A scenario of ``id_bits: 7`` runs on 7-bit ids
  (the frames' :attr:`~d2caf.link.frames.FrameConfig.id_bits` and the ``d2caf-wide`` message
  set): node ids 1 to 126 (:func:`node_ids`); MAVLink's system id (0 to 255) and CCL's modem
  addresses carry those too.
* **The survey task** (the area cut into one strip per survey vehicle): ``d2caf.Task``'s area
  carries at most 4092 m a side, and its parameter, the lane spacing in whole metres
  (:data:`LANE_SPACING_PER_SONAR_RANGE` times the sonar's range), at most 1023.
* **Contacts**: each contact's id rides in its reacquire task's parameter (0 to 1023), so the
  objects of the world (their ids from the sonar's ``first_contact_id`` on) stop at 1023.
* **Speeds a command link carries**: a CAN vehicle's ``GOTO.speed_mps`` goes to 3.15 m/s; a
  detached CCL vehicle is redirected at a speed code, an int8 of m/s x 30 from 1 to 127
  (``MDAT_REDIRECT``), so at under 4.25 m/s.
"""

from __future__ import annotations

from typing import Final

from d2caf.errors import ConfigError
from d2caf.link.frame_config import ID_BITS, broadcast_id

__all__ = [
    "CAN_MAX_DEPTH_M",
    "CAN_MAX_SPEED_MPS",
    "CCL_SPEED_CODES",
    "CCL_SPEED_CODE_PER_MPS",
    "LANE_SPACING_PER_SONAR_RANGE",
    "MAX_CONTACT_ID",
    "MAX_DEPTH_M",
    "MAX_LANE_SPACING_M",
    "MAX_SURVEY_SIDE_M",
    "MESSAGE_SETS",
    "NODE_IDS",
    "POSITION_M",
    "contact_parameter",
    "node_ids",
]

POSITION_M: Final = (-32768.0, 32766.0)
"""Lowest and highest east or north metres (``d2caf.Status``, ``d2caf.Task``)."""

MAX_DEPTH_M: Final = 1000.0
"""Deepest start (``d2caf.Status.depth_m``)."""

CAN_MAX_DEPTH_M: Final = 409.5
"""Deepest start of a CAN vehicle (``GOTO.depth_m``)."""

CAN_MAX_SPEED_MPS: Final = 3.15
"""Fastest cruise of a CAN vehicle (``GOTO.speed_mps``)."""

CCL_SPEED_CODE_PER_MPS: Final = 30.0
CCL_SPEED_CODES: Final = (1, 127)
"""The speed codes of ``MDAT_REDIRECT`` (an int8 of m/s x 30): a detached vehicle's cruise
rounds to one of them."""

MESSAGE_SETS: Final = {ID_BITS: "d2caf", 7: "d2caf-wide"}
"""The shipped message set of each id width a scenario may run on (its ``id_bits``)."""


def node_ids(id_bits: int = ID_BITS) -> tuple[int, int]:
    """Lowest and highest node id of a squad on ``id_bits``-bit ids (a frame header's source,
    an instance id, a MAVLink system): 1 to the broadcast id less one."""
    return 1, broadcast_id(id_bits) - 1


NODE_IDS: Final = node_ids(ID_BITS)
"""Lowest and highest node id at the default 6-bit ids: 1 and 62."""

MAX_SURVEY_SIDE_M: Final = 4092.0
"""Widest and longest survey strip (``d2caf.Task.area``)."""

MAX_LANE_SPACING_M: Final = 1023
"""Widest survey lane spacing, whole metres (``d2caf.Task.parameter``)."""

LANE_SPACING_PER_SONAR_RANGE: Final = 1.8
"""The survey's lane spacing, per metre of the sonar's range (the simulator's default)."""

MAX_CONTACT_ID: Final = 1023
"""Highest contact id (a reacquire task's ``d2caf.Task.parameter``)."""


def contact_parameter(contact_id: int) -> int:
    """The parameter of a contact's tasks: its id, refused (``ConfigError``) beyond
    :data:`MAX_CONTACT_ID`.

    Never wrapped: the parameter is all the squad knows of which contact a task is for, so two
    contacts sharing one (id 1 and id 1025 modulo 1024, say) would have their reacquire,
    identify and neutralize taken for the same contact. The sonar counts an id per detection
    (false alarms too), so a long run of a dense scenario may find more contacts than ids."""
    if isinstance(contact_id, bool) or not isinstance(contact_id, int):
        raise ConfigError(f"contact id {contact_id!r} is not an integer")
    if not 0 <= contact_id <= MAX_CONTACT_ID:
        raise ConfigError(
            f"contact {contact_id}: a contact's id rides in its tasks' parameter "
            f"(0..{MAX_CONTACT_ID}), and this run found more contacts than that; give the "
            "scenario fewer objects, a lower false_alarm_per_km2 or a lower first_contact_id"
        )
    return contact_id

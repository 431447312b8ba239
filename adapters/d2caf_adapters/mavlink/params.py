"""The ``mavlink`` adapters plugin: its declared parameters (:data:`MAVLINK_PARAMETERS`, checked
when a configuration is loaded), the link opened, the adapter built.

A configuration's entry (``agents[0].adapter``) names the vehicle's connection and the squad's
datum; everything else has a default::

    adapter: {kind: mavlink, url: "udpin:0.0.0.0:14550", datum_lat_deg: 43.1,
              datum_lon_deg: 5.9, target_system: 2, cruise_speed_mps: 1.2}

The parameters, with their defaults and meaning, are ``MAVLINK_PARAMETERS.table()``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from d2caf.errors import ConfigError
from d2caf.parameters import Parameter, Parameters, declares
from d2caf.validation import Boolean, Duration, HexBytes, Integer, ListOf, Real, Text
from d2caf_adapters.links import MavutilLink
from d2caf_adapters.mavlink.adapter import MavlinkAdapter
from d2caf_adapters.model_parameters import PERFORMANCE, PLAN, performance_model, plan_params

__all__ = ["MAVLINK_PARAMETERS", "mavlink_adapter"]

_BYTE = Integer(at_least=0, at_most=255)
_SYSTEM = Integer(at_least=1, at_most=255)

MAVLINK_PARAMETERS = Parameters(
    Parameter(
        "url",
        Text(),
        doc="the vehicle's pymavlink connection: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT,"
        " /dev/ttyUSB0,57600",
    ),
    Parameter("datum_lat_deg", Real(at_least=-90, at_most=90), doc="the squad's datum, degrees"),
    Parameter("datum_lon_deg", Real(at_least=-180, at_most=180), doc="the squad's datum, degrees"),
    Parameter("target_system", _SYSTEM, 1, "the vehicle's MAVLink system id"),
    Parameter("target_component", _BYTE, 1, "the vehicle's component id (1: its autopilot)"),
    Parameter("gcs_system", _SYSTEM, 255, "this ground station's system id"),
    Parameter("gcs_component", _BYTE, 190, "this ground station's component id"),
    *PERFORMANCE,
    *PLAN,
    Parameter("battery_wh", Real(above=0), None, "a full battery, Wh (none: energy not costed)"),
    Parameter("capabilities", ListOf(Text()), ("reacquire", "identify"), "the task types it does"),
    Parameter("heartbeat_timeout_s", Duration(), 5.0, "no HEARTBEAT for this long: link lost"),
    Parameter(
        "position_timeout_s",
        Duration(),
        None,
        "no position for this long fails a running task (none: twice heartbeat_timeout_s)",
    ),
    Parameter(
        "position_interval_s",
        Duration(),
        1.0,
        "GLOBAL_POSITION_INT asked every this long (MAV_CMD_SET_MESSAGE_INTERVAL)",
    ),
    Parameter("upload_timeout_s", Duration(), 1.5, "a transfer step or command unanswered: resent"),
    Parameter("upload_retries", Integer(at_least=0, at_most=100), 5, "resends before giving up"),
    Parameter(
        "low_battery_pct",
        Real(at_least=0, at_most=100),
        20.0,
        "below this charge the task fails and no task is taken, %",
    ),
    Parameter("signing_key", HexBytes(length=32), None, "MAVLink 2 signing key (none: unsigned)"),
    Parameter("signing_link_id", _BYTE, 0, "the link id of the frames this station signs"),
    Parameter("stall_timeout_s", Duration(), 600.0, "no progress for this long: the task fails"),
    Parameter(
        "first_item_is_home",
        Boolean(),
        None,
        "mission item 0 is home (none: from the heartbeat, yes for ArduPilot)",
    ),
)
"""The parameters of the ``mavlink`` adapters plugin."""


@declares(MAVLINK_PARAMETERS)
def mavlink_adapter(params: Mapping[str, Any], *, vehicle_id: int, name: str) -> MavlinkAdapter:
    """The ``mavlink`` adapters plugin: check ``params`` (:data:`MAVLINK_PARAMETERS`; a
    ``ConfigError`` names every wrong key), open the connection ``url``, build the adapter."""
    values = MAVLINK_PARAMETERS.validate(params, "adapter", error=ConfigError)
    timeout_s = values["position_timeout_s"] or 2.0 * values["heartbeat_timeout_s"]
    if values["position_interval_s"] >= timeout_s:  # checked before the connection opens
        raise ConfigError(
            f"adapter.position_interval_s: expected below position_timeout_s ({timeout_s:g} s),"
            f" got {values['position_interval_s']!r}"
        )
    gcs = (values["gcs_system"], values["gcs_component"])
    link = MavutilLink(values["url"], source_system=gcs[0], source_component=gcs[1])
    return MavlinkAdapter(
        link,
        vehicle_id=vehicle_id,
        name=name,
        datum_lat_deg=values["datum_lat_deg"],
        datum_lon_deg=values["datum_lon_deg"],
        target_system=values["target_system"],
        target_component=values["target_component"],
        gcs_system=gcs[0],
        gcs_component=gcs[1],
        performance=performance_model(values),
        plan=plan_params(values),
        capabilities=tuple(values["capabilities"]),
        battery_wh=values["battery_wh"],
        heartbeat_timeout_s=values["heartbeat_timeout_s"],
        position_timeout_s=values["position_timeout_s"],
        position_interval_s=values["position_interval_s"],
        upload_timeout_s=values["upload_timeout_s"],
        upload_retries=values["upload_retries"],
        low_battery_pct=values["low_battery_pct"],
        signing_key=values["signing_key"],
        signing_link_id=values["signing_link_id"],
        stall_timeout_s=values["stall_timeout_s"],
        first_item_is_home=values["first_item_is_home"],
    )

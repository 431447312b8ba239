"""Scenario bounds: a scenario that loads can be run, and a bad one is refused whole at load.

Every value is bounded by what the protocols and models of a run carry (a start a million
kilometres north crashed ``d2caf sim`` with pymavlink's ``struct.error``; a TDMA order naming a
node that is no vehicle failed mid-run with no key path), and every problem of a document is
reported at once, each with its key path.
"""

from __future__ import annotations

import copy
import math
import re
from pathlib import Path
from typing import Any

import cantools
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from d2caf.cli import main as d2caf_main
from d2caf.errors import ConfigError
from d2caf.geo import latlon_to_local
from d2caf_codecs.ccl_messages import ccl_message_set
from d2caf_codecs.compact.spec import read_spec_file
from d2caf_sitl.can_vehicle import CanVehicle
from d2caf_sitl.ccl_vehicle import CclVehicle
from d2caf_sitl.mavlink_vehicle import MavlinkVehicle
from d2caf_sitl.scenario import default_scenario_path, load_scenario
from d2caf_sitl.squad import DATUM
from d2caf_sitl.vehicle import Vehicle, VehicleSpec, VehicleState
from d2caf_specs import spec_path

DEFAULT: dict[str, Any] = yaml.safe_load(default_scenario_path().read_text(encoding="utf-8"))
# the default's vehicles: 0 survey-1 (MAVLink), 1 reacq-mavlink, 2 reacq-can, 3 reacq-ccl
# (detached, via the gateway), 4 gateway-1; node ids 1..5, all in the TDMA order


def _doc(**edits: Any) -> dict[str, Any]:
    """The default scenario's document with ``path=value`` edits (``vehicles.1.start.north_m``
    written ``vehicles__1__start__north_m``)."""
    doc = copy.deepcopy(DEFAULT)
    for dotted, value in edits.items():
        *parents, last = [int(p) if p.isdigit() else p for p in dotted.split("__")]
        target: Any = doc
        for key in parents:
            target = target[key]
        target[last] = value
    return doc


def _problems(doc: dict[str, Any]) -> list[str]:
    """The lines of the ConfigError the loader raises for ``doc``."""
    with pytest.raises(ConfigError) as refused:
        load_scenario(doc)
    return str(refused.value).splitlines()


def _paths(doc: dict[str, Any]) -> list[str]:
    return [line.split(": ", 1)[0] for line in _problems(doc)]


# --------------------------------------------------------------------------- positions


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("north_m", 10**12),  # the struct.error of issue 16: latitude far beyond int32
        ("north_m", -40_000),
        ("east_m", 10**12),
        ("east_m", 32_767),
        ("depth_m", 1_500),  # d2caf.Status carries 0..1000 m
        ("depth_m", -1),
        ("heading_deg", 360),
        ("heading_deg", -90),
    ],
)
def test_a_start_beyond_what_the_messages_carry_is_refused_at_load(key: str, value: float) -> None:
    assert _paths(_doc(**{f"vehicles__1__start__{key}": value})) == [f"vehicles[1].start.{key}"]


def test_the_edges_of_what_the_messages_carry_load() -> None:
    doc = _doc(vehicles__1__start={"east_m": -32768, "north_m": 32766, "depth_m": 1000})
    doc["vehicles"][0]["start"] = {"east_m": 32766, "north_m": -32768, "heading_deg": 359.9}
    scenario = load_scenario(doc)
    assert scenario.vehicle("reacq-mavlink").start.north_m == 32766.0


def test_a_can_vehicle_starts_no_deeper_than_its_goto_frame_carries() -> None:
    assert _paths(_doc(vehicles__2__start__depth_m=410)) == ["vehicles[2].start.depth_m"]
    load_scenario(_doc(vehicles__2__start__depth_m=409.5))


def test_the_area_and_the_objects_are_where_tasks_can_be_placed() -> None:
    assert _paths(_doc(area__east_max_m=40_000)) == ["area.east_max_m"]
    explicit = _doc(objects=[{"id": 1, "east_m": 100, "north_m": 50_000, "kind": "mine"}])
    del explicit["mines"], explicit["clutter"]
    assert _paths(explicit) == ["objects[0].north_m"]


def test_d2caf_sim_refuses_a_far_start_before_it_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "far.yaml"
    path.write_text(yaml.safe_dump(_doc(vehicles__1__start__north_m=10**12)), encoding="utf-8")
    assert d2caf_main(["sim", str(path), "--duration", "60"]) != 0
    err = capsys.readouterr().err
    assert f"{path}: vehicles[1].start.north_m: " in err
    assert "Traceback" not in err and "struct.error" not in err


# --------------------------------------------------------------------------- nodes and TDMA


def test_node_ids_fit_a_frame_header() -> None:
    assert _paths(_doc(vehicles__4__node_id=63)) == ["vehicles[4].node_id"]
    assert _paths(_doc(vehicles__4__node_id=0)) == ["vehicles[4].node_id"]
    doc = _doc(vehicles__4__node_id=62)
    doc["channel"]["tdma"]["order"] = [1, 2, 3, 4, 62]
    assert load_scenario(doc).vehicle("gateway-1").node_id == 62


def test_the_tdma_order_names_only_vehicles() -> None:
    lines = _problems(_doc(channel__tdma__order=[1, 2, 3, 4, 5, 9]))
    assert [line.split(": ", 1)[0] for line in lines] == ["channel.tdma.order[5]"]
    assert "9" in lines[0]


def test_every_vehicle_has_a_tdma_slot() -> None:
    lines = _problems(_doc(channel__tdma__order=[1, 2, 3, 4]))
    assert len(lines) == 1 and lines[0].startswith("channel.tdma.order: ")
    assert "gateway-1" in lines[0]


def test_blackouts_name_only_vehicles() -> None:
    doc = _doc(channel__blackouts=[{"start_s": 10, "end_s": 20, "nodes": [2, 7]}])
    assert _paths(doc) == ["channel.blackouts[0].nodes[1]"]
    load_scenario(_doc(channel__blackouts=[{"start_s": 10, "end_s": 20, "nodes": [2, 5]}]))


# --------------------------------------------------------------------------- the survey and contacts


def test_the_survey_task_fits_d2caf_task() -> None:
    # one surveyor takes the whole area: d2caf.Task's area carries up to 4092 m a side
    assert _paths(_doc(area__east_max_m=4100)) == ["area"]
    assert _paths(_doc(area__north_max_m=4100)) == ["area"]
    two = _doc(area__east_max_m=8000)  # two surveyors: two strips of 4000 m
    two["vehicles"][1]["capabilities"] = ["survey", "reacquire"]
    load_scenario(two)


def test_the_survey_lane_spacing_fits_the_task_parameter() -> None:
    # the lane spacing, 1.8 x the sonar's range in whole metres, rides in a 10-bit parameter
    assert _paths(_doc(survey_sonar__range_m=700)) == ["survey_sonar.range_m"]
    load_scenario(_doc(survey_sonar__range_m=568))


def test_every_contact_id_fits_the_task_parameter() -> None:
    assert _paths(_doc(mines={"count": 1100}, clutter={"count": 0})) == ["mines.count"]
    # 3 km² at 300 per km² is 900 clutter objects, and 10 mines: 910 contact ids
    load_scenario(_doc(clutter={"density_per_km2": 300}))
    assert _paths(_doc(clutter={"density_per_km2": 400})) == ["clutter.density_per_km2"]


# --------------------------------------------------------------------------- command links


def test_speeds_fit_the_command_links() -> None:
    # MDAT_REDIRECT's speed code is an int8 of m/s * 30; GOTO.speed_mps carries 0..3.15
    assert _paths(_doc(vehicles__3__speed_mps=4.3)) == ["vehicles[3].speed_mps"]
    assert _paths(_doc(vehicles__2__speed_mps=3.2)) == ["vehicles[2].speed_mps"]
    load_scenario(
        _doc(
            vehicles__3__speed_mps=4.2, vehicles__2__speed_mps=3.15, vehicles__2__max_speed_mps=3.15
        )
    )


def test_a_fault_ends_at_a_finite_time() -> None:
    # 1e308 + 1e308 is inf: the run's drop burst would have refused it mid-run
    doc = _doc(faults=[{"kind": "drop", "at_s": 1e308, "for_s": 1e308}])
    assert _paths(doc) == ["faults[0].for_s"]


# --------------------------------------------------------------------------- all at once


def test_every_problem_is_reported_at_once_with_its_key_path(tmp_path: Path) -> None:
    doc = _doc(
        vehicles__1__start__north_m=10**12,
        vehicles__0__role="boat",
        vehicles__2__adapter="zmq",
        survey_sonar__pd=2,
        channel__tdma__order=[1, 2, 3, 4, 5, 9],
        channel__loss__width_m=0,
        duration_s=-1,
    )
    expected = [
        "duration_s",
        "survey_sonar.pd",
        "channel.loss.width_m",
        "channel.tdma.order[5]",
        "vehicles[0].role",
        "vehicles[1].start.north_m",
        "vehicles[2].adapter",
    ]
    assert sorted(_paths(doc)) == sorted(expected)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    with pytest.raises(ConfigError) as refused:
        load_scenario(path)
    lines = str(refused.value).splitlines()
    assert len(lines) == len(expected)
    assert all(line.startswith(f"{path}: ") for line in lines)


def test_a_wrong_node_id_is_reported_once_not_again_by_the_channel() -> None:
    # the TDMA order is checked against the vehicles once their node ids are right
    assert _paths(_doc(vehicles__0__node_id=70)) == ["vehicles[0].node_id"]
    lines = _problems(_doc(vehicles__0__node_id=2))  # reacq-mavlink's: said at the second
    assert [line.split(": ", 1)[0] for line in lines] == ["vehicles[1].node_id"]
    assert "vehicles[0]" in lines[0]


def test_problems_below_a_wrong_value_are_not_reported_twice() -> None:
    assert _paths(_doc(vehicles__1__start="north")) == ["vehicles[1].start"]
    assert _paths(_doc(channel__tdma=[1, 2])) == ["channel.tdma"]


# --------------------------------------------------------------------------- the bounds are the specs'


def _fields(message: str) -> dict[str, Any]:
    spec = read_spec_file(spec_path("d2caf.yaml"))
    return {f.name: f for f in next(m for m in spec.messages if m.name == message).fields}


def test_the_position_bounds_are_those_of_status_and_task() -> None:
    status, task = _fields("Status"), _fields("Task")
    for fields in (status, task):
        for name in ("east_m", "north_m"):
            assert (fields[name].low, fields[name].high) == (-32768.0, 32766.0)
    assert status["depth_m"].high == 1000.0
    area = {f.name: f for f in task["area"].fields}
    assert area["width_m"].high == area["length_m"].high == 4092.0
    assert task["parameter"].high == 1023
    # and the scenario refuses just beyond them, accepts them
    assert _paths(_doc(vehicles__1__start__east_m=32766.5)) == ["vehicles[1].start.east_m"]


def test_the_can_bounds_are_those_of_the_dbc() -> None:
    goto = cantools.database.load_file(str(spec_path("d2caf_can_vehicle.dbc"))).get_message_by_name(
        "GOTO"
    )
    signals = {s.name: s for s in goto.signals}
    assert signals["depth_m"].maximum == 409.5
    assert signals["speed_mps"].maximum == 3.15


def _at(east_m: float, north_m: float, depth_m: float, heading_deg: float) -> Vehicle:
    state = VehicleState(east_m=east_m, north_m=north_m, depth_m=depth_m, heading_deg=heading_deg)
    return Vehicle(VehicleSpec(), state)


@given(
    east_m=st.floats(min_value=-32768, max_value=32766),
    north_m=st.floats(min_value=-32768, max_value=32766),
    depth_m=st.floats(min_value=0, max_value=409.5),
    heading_deg=st.floats(min_value=0, max_value=360, exclude_max=True),
)
def test_every_accepted_pose_is_carried_by_every_stub(
    east_m: float, north_m: float, depth_m: float, heading_deg: float
) -> None:
    pose = {"east_m": east_m, "north_m": north_m, "depth_m": depth_m, "heading_deg": heading_deg}
    scenario = load_scenario(_doc(vehicles__1__start=pose, vehicles__2__start=pose))
    start = scenario.vehicle("reacq-can").start
    here = (start.east_m, start.north_m, start.depth_m, start.heading_deg)
    # MAVLink: the stub's GLOBAL_POSITION_INT packs, and reads back within a centimetre
    stub = MavlinkVehicle(1, datum_lat_deg=DATUM[0], datum_lon_deg=DATUM[1], vehicle=_at(*here))
    parser = mavlink2.MAVLink(None)
    sent = [m for f in stub.tick(0.0) for m in parser.parse_buffer(f) or []]
    position = next(m for m in sent if m.get_type() == "GLOBAL_POSITION_INT")
    east, north = latlon_to_local(*DATUM, position.lat / 1e7, position.lon / 1e7)
    assert math.dist((east, north), (east_m, north_m)) < 0.01
    assert position.relative_alt == round(-depth_m * 1000)
    # CCL: MDAT_STATE encodes the position, and decodes within its 24-bit resolution (2.4 m)
    ccl = CclVehicle(4, vehicle=_at(*here), datum_lat_deg=DATUM[0], datum_lon_deg=DATUM[1])
    codec = ccl_message_set()["MDAT_STATE"]
    decoded = codec.decode(codec.encode(ccl.state_fields(0.0)))
    east, north = latlon_to_local(*DATUM, decoded["latitude_deg"], decoded["longitude_deg"])
    assert math.dist((east, north), (east_m, north_m)) < 3.0
    # CAN: NAV carries it unclamped, within its 0.2 m and 0.5 m resolutions
    can_stub = CanVehicle(None, vehicle=_at(*here))
    nav = can_stub.db.get_message_by_name("NAV")
    (values,) = [
        nav.decode(bytes(f.data)) for f in can_stub.tick(0.0) if f.arbitration_id == nav.frame_id
    ]
    assert isinstance(values, dict)
    assert abs(values["east_m"] - east_m) <= 0.11 and abs(values["north_m"] - north_m) <= 0.11
    assert abs(values["depth_m"] - depth_m) <= 0.26


def test_the_error_names_the_bound_and_the_value() -> None:
    (line,) = _problems(_doc(vehicles__1__start__north_m=10**12))
    assert re.search(r"32766", line) and "1000000000000" in line


def test_a_contact_id_beyond_what_a_task_parameter_carries_is_refused_never_wrapped() -> None:
    from d2caf_sitl.scenario_bounds import MAX_CONTACT_ID, contact_parameter

    assert contact_parameter(MAX_CONTACT_ID) == MAX_CONTACT_ID
    # the old `id % 65536` gave contact 65537 the parameter of contact 1, and contact 1024 a
    # parameter the task refused mid-run; neither is a contact's id any more
    for beyond in (MAX_CONTACT_ID + 1, 65537, -1):
        with pytest.raises(ConfigError, match=rf"contact {beyond}: .*parameter \(0\.\.1023\)"):
            contact_parameter(beyond)


def test_the_simulator_refuses_a_contact_it_cannot_name_in_a_task() -> None:
    import itertools

    from d2caf_sitl.scenario import load_default_scenario
    from d2caf_sitl.squad import SquadSimulation

    squad = SquadSimulation(load_default_scenario(), seed=1)
    squad.sonar._ids = itertools.count(65537)  # the run has found more contacts than ids
    try:
        with pytest.raises(ConfigError, match="contact 65537: a contact's id rides in its tasks"):
            squad.run(until_s=3600.0)
    finally:
        squad.close()
    assert not any(record.task_type == "reacquire" for record in squad.tasks.values())

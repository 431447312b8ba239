"""Reading a scenario document into a :class:`~d2caf_sitl.scenario_model.Scenario`.

Every value is checked against what it must be and against what the messages of a run carry
(:mod:`d2caf_sitl.scenario_bounds`), and every problem of the document is reported at once,
each with its key path (:mod:`d2caf.validation`). A check that relates two sections (the TDMA
order and the vehicles, the area and the survey vehicles, a fault and its instance) is made
once both read right, so that one mistake is reported once.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, cast

from d2caf.errors import ConfigError
from d2caf.mcm_tasks import MCM_TASKS
from d2caf.validation import Boolean, Choice, Duration, Integer, ListOf, Node, Real, Text, show
from d2caf_sitl.channel_document import read_channel
from d2caf_sitl.checks import build_from
from d2caf_sitl.mcm_world import ReacquisitionSensor, SurveySonar, WorldArea, WorldObject
from d2caf_sitl.scenario_bounds import (
    CAN_MAX_DEPTH_M,
    CAN_MAX_SPEED_MPS,
    CCL_SPEED_CODE_PER_MPS,
    CCL_SPEED_CODES,
    LANE_SPACING_PER_SONAR_RANGE,
    MAX_CONTACT_ID,
    MAX_DEPTH_M,
    MAX_LANE_SPACING_M,
    MAX_SURVEY_SIDE_M,
    MESSAGE_SETS,
    POSITION_M,
    node_ids,
)
from d2caf_sitl.scenario_faults import read_faults
from d2caf_sitl.scenario_model import (
    ADAPTERS,
    MODES,
    ROLES,
    AdapterKind,
    Mode,
    Role,
    Scenario,
    StartPose,
    VehicleConfig,
)
from d2caf_sitl.scenario_waterspace import read_scenario_waterspace
from d2caf_sitl.vehicle import VehicleSpec

__all__ = ["read_scenario"]


@dataclass(frozen=True)
class _Carried(Real):
    """A real number within what a message carries; ``by`` says which."""

    by: str = ""

    def describe(self) -> str:
        return f"{super().describe()} ({self.by})"


@dataclass(frozen=True)
class _CarriedInteger(Integer):
    """A whole number within what a message carries; ``by`` says which."""

    by: str = ""

    def describe(self) -> str:
        return f"{super().describe()} ({self.by})"


_POSITION = _Carried(
    at_least=POSITION_M[0], at_most=POSITION_M[1], by="what d2caf.Status and d2caf.Task carry"
)
_DEPTH = _Carried(at_least=0.0, at_most=MAX_DEPTH_M, by="what d2caf.Status carries")
_CAN_DEPTH = _Carried(at_least=0.0, at_most=CAN_MAX_DEPTH_M, by="what a CAN GOTO carries")
_HEADING = Real(at_least=0.0, below=360.0)
_ID_BITS = _CarriedInteger(
    at_least=min(MESSAGE_SETS), at_most=max(MESSAGE_SETS), by="the shipped d2caf message sets"
)


def _node_id(id_bits: int) -> _CarriedInteger:
    lowest, highest = node_ids(id_bits)
    wider = max(MESSAGE_SETS)
    more = f"; id_bits {wider} carries up to {node_ids(wider)[1]}" if id_bits < wider else ""
    by = f"a frame header's source id at id_bits {id_bits}: {highest + 1} is broadcast{more}"
    return _CarriedInteger(at_least=lowest, at_most=highest, by=by)


_TOP_KEYS = (
    "name",
    "seed",
    "duration_s",
    "area",
    "objects",
    "mines",
    "clutter",
    "survey_sonar",
    "reacquisition_sensor",
    "channel",
    "vehicles",
    "faults",
    "mission",
    "waterspace",
    "allocation",
    "id_bits",
)
_SPEC_KEYS = (
    "max_speed_mps",
    "max_turn_rate_dps",
    "max_depth_rate_mps",
    "acceleration_mps2",
    "hotel_w",
    "propulsion_w",
    "battery_wh",
    "arrival_radius_m",
    "current_east_mps",
    "current_north_mps",
    "nav_drift_pct",
)
_VEHICLE_KEYS = (
    "name",
    "node_id",
    "role",
    "capabilities",
    "adapter",
    "d2caf",
    "via",
    "speed_mps",
    "start",
    *_SPEC_KEYS,
)
_AREA_KEYS = ("east_min_m", "north_min_m", "east_max_m", "north_max_m")


def _fine(node: Node, before: int) -> bool:
    """Whether no problem was reported since there were ``before``."""
    return len(node.problems) == before


def read_scenario(root: Node) -> Scenario | None:
    """The scenario at ``root``, every problem reported on it; ``None`` if there is any."""
    root.mapping(known=_TOP_KEYS, required=True)
    if not isinstance(root.value, Mapping):
        return None
    name = root["name"].read(Text(), "scenario")
    seed = root["seed"].read(Integer(), 0)
    duration_s = root["duration_s"].read(Duration(), 3600.0)
    id_bits = root["id_bits"].read(_ID_BITS, min(MESSAGE_SETS))
    vehicles, nodes, profiles_ok = _vehicles(root["vehicles"], id_bits)
    checked = vehicles if profiles_ok else None
    area = _area(root["area"], checked)
    sonar = _sensor(root["survey_sonar"], SurveySonar)
    reacquisition = _sensor(root["reacquisition_sensor"], ReacquisitionSensor)
    world = _world(root, area, sonar)
    channel = read_channel(root["channel"], nodes)
    faults = read_faults(root["faults"], checked) if checked is not None else ()
    mission = root["mission"].read(Choice("survey", "clearance"), "survey")
    waterspace = read_scenario_waterspace(root["waterspace"])
    allocation = root["allocation"].mapping(known=("parallel",))  # parallel execution or not
    parallel = allocation["parallel"].read(Boolean(), False)
    if root.problems or area is None or channel is None or world is None:
        return None
    assert sonar is not None and reacquisition is not None
    objects, mine_count, mine_density, clutter_count, clutter_density = world
    return Scenario(
        name=name,
        seed=seed,
        duration_s=duration_s,
        area=area,
        vehicles=tuple(vehicles),
        channel=channel,
        objects=objects,
        mine_count=mine_count,
        mine_density_per_km2=mine_density,
        clutter_count=clutter_count,
        clutter_density_per_km2=clutter_density,
        survey_sonar=sonar,
        reacquisition_sensor=reacquisition,
        faults=faults,
        mission=mission,
        waterspace=waterspace,
        parallel=parallel,
        id_bits=id_bits,
    )


# --------------------------------------------------------------------------- the area and the world


def _area(node: Node, vehicles: Sequence[VehicleConfig] | None) -> WorldArea | None:
    """The area, each corner where a task can be placed, each survey strip one task's area
    (checked when the ``vehicles`` are known)."""
    before = len(node.problems)
    node.mapping(known=_AREA_KEYS, required=True)
    corners = {key: node[key].read(_POSITION) for key in _AREA_KEYS}
    if not _fine(node, before):
        return None
    area = build_from(node.with_value(corners), WorldArea)
    if area is None or vehicles is None:
        return area
    # the survey task: the area cut into one strip per survey vehicle, east to west
    strips = max(1, sum(1 for v in vehicles if "survey" in v.capabilities))
    width_m, height_m = area.width_m / strips, area.height_m
    if max(width_m, height_m) > MAX_SURVEY_SIDE_M:
        node.fail(
            f"expected survey strips of at most {MAX_SURVEY_SIDE_M:g} m a side (d2caf.Task's"
            f" area; {strips} survey vehicle(s), a strip each), got {width_m:g} m x {height_m:g} m"
        )
        return None
    return area


def _sensor(node: Node, kind: type[Any]) -> dict[str, Any] | None:
    """A sensor's section, checked by building it (built again for each run: the sonar counts
    its contacts); the survey's lane spacing must fit its task."""
    sensor = build_from(node, kind)
    if sensor is None:
        return None
    if isinstance(sensor, SurveySonar):
        spacing_m = round(LANE_SPACING_PER_SONAR_RANGE * sensor.range_m)
        if spacing_m > MAX_LANE_SPACING_M:
            node["range_m"].fail(
                f"expected at most {MAX_LANE_SPACING_M / LANE_SPACING_PER_SONAR_RANGE:.1f} m (the"
                f" survey's lane spacing, {LANE_SPACING_PER_SONAR_RANGE:g} x range_m, is d2caf.Task's"
                f" parameter: at most {MAX_LANE_SPACING_M} m), got {show(node['range_m'].value)}"
            )
            return None
        if sensor.first_contact_id > MAX_CONTACT_ID:
            node["first_contact_id"].fail(
                f"expected at most {MAX_CONTACT_ID} (a contact's id is its reacquire task's"
                f" parameter), got {sensor.first_contact_id}"
            )
            return None
    return dict(node.value) if isinstance(node.value, Mapping) else {}


_World = tuple[tuple[WorldObject, ...] | None, int | None, float | None, int | None, float]


def _world(root: Node, area: WorldArea | None, sonar: Mapping[str, Any] | None) -> _World | None:
    """The objects, or the mines' and clutter's counts or densities; as many as contact ids."""
    first_id = int((sonar or {}).get("first_contact_id", 1))
    room = MAX_CONTACT_ID - first_id + 1  # objects whose contacts get an id
    if root["objects"].given:
        if root["mines"].given or root["clutter"].given:
            root["objects"].fail("give either objects or mines/clutter densities, not both")
            return None
        objects = _objects(root["objects"], room)
        return None if objects is None else (objects, None, None, None, 0.0)
    if not root["mines"].given:
        root["mines"].fail("missing (or give objects)")
        return None
    mines = _population(root["mines"], area, room, "mines")
    if mines is None:
        return None
    clutter: tuple[int | None, float | None, int] = (None, 0.0, 0)
    if root["clutter"].given:
        found = _population(root["clutter"], area, room - mines[2], "clutter")
        if found is None:
            return None
        clutter = found
    return None, mines[0], mines[1], clutter[0], clutter[1] or 0.0


def _objects(node: Node, room: int) -> tuple[WorldObject, ...] | None:
    before = len(node.problems)
    items = node.elements()
    if len(items) > room:
        node.fail(
            f"expected at most {room} objects (a contact id each, 1..{MAX_CONTACT_ID}),"
            f" got {len(items)}"
        )
    objects: list[WorldObject] = []
    seen: dict[int, str] = {}
    for index, item in enumerate(items):
        item.mapping(known=("id", "east_m", "north_m", "kind"), required=True)
        object_id = item["id"].read(Integer(at_least=1), index + 1)
        if object_id in seen:
            item["id"].fail(
                f"expected an id no other object has, got {object_id} ({seen[object_id]} has it)"
            )
        seen.setdefault(object_id, item.path)
        east_m, north_m = item["east_m"].read(_POSITION), item["north_m"].read(_POSITION)
        kind = item["kind"].read(Choice("mine", "clutter"))
        if _fine(node, before):
            objects.append(WorldObject(object_id, east_m, north_m, kind))  # type: ignore[arg-type]
    return tuple(objects) if _fine(node, before) else None


def _population(
    node: Node, area: WorldArea | None, room: int, what: str
) -> tuple[int | None, float | None, int] | None:
    """``(count, density, objects)`` of a ``mines`` or ``clutter`` section."""
    node.mapping(known=("count", "density_per_km2"))
    if not isinstance(node.value, Mapping):
        return None
    if node["count"].given == node["density_per_km2"].given:
        node.fail("expected exactly one of count and density_per_km2")
        return None
    if node["count"].given:
        before = len(node.problems)
        count = node["count"].read(Integer(at_least=0))
        if _fine(node, before) and count > room:
            node["count"].fail(
                f"expected at most {room} {what} (a contact id each, 1..{MAX_CONTACT_ID}),"
                f" got {count}"
            )
        return (count, None, count) if _fine(node, before) else None
    before = len(node.problems)
    density = node["density_per_km2"].read(Real(at_least=0.0))
    if not _fine(node, before) or area is None:
        return None
    objects = round(density * area.area_km2)
    if objects > room:
        node["density_per_km2"].fail(
            f"expected at most {room / area.area_km2:g} per km² ({room} {what} over"
            f" {area.area_km2:g} km², a contact id each), got {density:g} ({objects} {what})"
        )
        return None
    return None, density, objects


# --------------------------------------------------------------------------- vehicles


@dataclass(frozen=True)
class _VehicleRead:
    item: Node
    config: VehicleConfig
    """The vehicle, with placeholders where a value is wrong."""
    identity_ok: bool
    """Its name and node id read right."""
    profile_ok: bool
    """Its name, node id, role, adapter, mode, gateway and capabilities read right."""


def _vehicles(node: Node, id_bits: int) -> tuple[list[VehicleConfig], dict[int, str] | None, bool]:
    """Every vehicle; their node ids and names when every vehicle's are right and its own
    (``None``: the channel cannot be checked against them); and whether every vehicle's whole
    profile is right too (the area and the faults are checked against them only then)."""
    node_id = _node_id(id_bits)
    reads = [_vehicle(item, node_id) for item in node.elements(min_items=1)]
    configs = [r.config for r in reads]
    if not reads or not all(r.identity_ok for r in reads):
        return configs, None, False
    before = len(node.problems)
    names: dict[str, str] = {}
    nodes: dict[int, str] = {}
    for read in reads:
        config = read.config
        if config.name in names:
            read.item["name"].fail(
                f"expected a name no other vehicle has, got {config.name!r}"
                f" ({names[config.name]} has it)"
            )
        if config.node_id in nodes:
            read.item["node_id"].fail(
                f"expected a node id no other vehicle has, got {config.node_id}"
                f" ({nodes[config.node_id]} has it)"
            )
        names.setdefault(config.name, read.item.path)
        nodes.setdefault(config.node_id, read.item.path)
    if not _fine(node, before):
        return configs, None, False
    profiles_ok = all(r.profile_ok for r in reads)
    gateways = sorted(c.name for c in configs if c.role == "gateway")
    for read in reads if profiles_ok else ():
        if read.config.via is not None and read.config.via not in gateways:
            read.item["via"].fail(
                f"expected a gateway vehicle ({', '.join(gateways) or 'none'}),"
                f" got {read.config.via!r}"
            )
    return configs, {c.node_id: c.name for c in configs}, profiles_ok and _fine(node, before)


def _plugin_adapters() -> list[str]:
    from d2caf.plugins import registry

    return [key for key in registry.keys("sim_vehicles") if key not in ADAPTERS]


def _vehicle(item: Node, node_id_kind: _CarriedInteger) -> _VehicleRead:
    before = len(item.problems)
    item.mapping(known=_VEHICLE_KEYS, required=True)
    name = item["name"].read(Text())
    node_id = item["node_id"].read(node_id_kind)
    identity_ok = _fine(item, before)
    role = cast(Role, item["role"].read(Choice(*ROLES)))
    # the shipped adapters, or an adapter plugin with a simulated vehicle (sim_vehicles)
    adapter = cast(AdapterKind, item["adapter"].read(Choice(*ADAPTERS, *_plugin_adapters())))
    mode = cast(Mode, item["d2caf"].read(Choice(*MODES), "onboard"))
    tasks = ListOf(Choice(*(t.name for t in MCM_TASKS)))
    capabilities = tuple(item["capabilities"].read(tasks, []))
    via = item["via"].read(Text(), None)
    if mode == "detached" and via is None:
        item["via"].fail("a detached vehicle needs the gateway that tasks it")
    if mode == "onboard" and via is not None:
        item["via"].fail("only a detached vehicle is tasked via a gateway")
    if adapter == "onboard-d2caf" and mode == "detached":
        item["adapter"].fail("onboard-d2caf cannot be detached")
    profile_ok = _fine(item, before)
    speed_before = len(item.problems)
    speed = _speed(item, role, adapter)
    speed_ok = _fine(item, speed_before)  # the spec is checked with it
    start = _start(item["start"], adapter)
    spec = None
    if speed > 0.0 and speed_ok:
        spec = _spec(item, speed)
    else:  # a moored gateway (or a wrong speed): no kinematics, but the keys are numbers
        for key in _SPEC_KEYS:
            item[key].read(Real(), None)
    config = VehicleConfig(
        name=name,
        node_id=node_id,
        role=role,
        capabilities=capabilities,
        adapter=adapter,
        d2caf=mode,
        via=via,
        speed_mps=speed,
        start=start,
        spec=spec,
    )
    return _VehicleRead(item, config, identity_ok, profile_ok)


def _speed(item: Node, role: str, adapter: str) -> float:
    """The cruise speed: 0 only for a moored gateway, within what its command link carries."""
    node = item["speed_mps"]
    before = len(item.problems)
    speed = node.read(Real(at_least=0.0))
    if not _fine(item, before):
        return speed
    low, high = CCL_SPEED_CODES
    if speed == 0.0 and role != "gateway":
        node.fail(f"expected a speed > 0 for a {role} vehicle (only a gateway is moored), got 0")
    elif adapter == "can" and speed > CAN_MAX_SPEED_MPS:
        node.fail(
            f"expected at most {CAN_MAX_SPEED_MPS} m/s (what a CAN GOTO carries),"
            f" got {show(node.value)}"
        )
    elif adapter == "ccl" and not low <= round(speed * CCL_SPEED_CODE_PER_MPS) <= high:
        node.fail(
            f"expected a speed whose CCL speed code, round(m/s x {CCL_SPEED_CODE_PER_MPS:g}), is"
            f" in {low}..{high} (MDAT_REDIRECT), under {(high + 0.5) / CCL_SPEED_CODE_PER_MPS:g}"
            f" m/s, got {show(node.value)}"
        )
    return speed


def _start(node: Node, adapter: str) -> StartPose:
    node.mapping(known=("east_m", "north_m", "depth_m", "heading_deg"))
    return StartPose(
        east_m=node["east_m"].read(_POSITION, 0.0),
        north_m=node["north_m"].read(_POSITION, 0.0),
        depth_m=node["depth_m"].read(_CAN_DEPTH if adapter == "can" else _DEPTH, 0.0),
        heading_deg=node["heading_deg"].read(_HEADING, 0.0),
    )


def _spec(item: Node, speed_mps: float) -> VehicleSpec | None:
    """Kinematics and energy: the vehicle's own keys, the document's values (the spec checks
    them); the top speed is at least the cruise speed."""
    extra: dict[str, Any] = {key: item[key].value for key in _SPEC_KEYS if item[key].given}
    top = extra.get("max_speed_mps")
    if isinstance(top, int | float) and not isinstance(top, bool) and top < speed_mps:
        item["max_speed_mps"].fail(f"expected at least speed_mps ({speed_mps:g}), got {show(top)}")
        return None
    extra.setdefault("max_speed_mps", max(speed_mps, VehicleSpec().max_speed_mps))
    with item.collect(ConfigError):
        return VehicleSpec(cruise_speed_mps=speed_mps, **extra)
    return None

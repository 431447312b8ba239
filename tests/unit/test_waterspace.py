"""Waterspace management: the geometry, the reservation message, the conflict rules, the merge
and the routes (d2caf.waterspace, d2caf.waterspace_geometry, d2caf.waterspace_config)."""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from d2caf.adapter import Prediction, TaskPhase, TaskProgress, VehicleStatus
from d2caf.allocation.base import DecisionKind
from d2caf.errors import ConfigError, DecodeError, UsageError
from d2caf.mcm_tasks import MCM_TASKS
from d2caf.plans import PlanParams, Waypoint, plan_task
from d2caf.tasks import Task, TaskArea, TaskId, TaskManager
from d2caf.waterspace import (
    RESERVATION_KEY,
    NoGoZone,
    Reservation,
    ReservationTable,
    Waterspace,
    WaterspaceSettings,
    footprint_of,
    reservation_from_message,
    winner,
)
from d2caf.waterspace_config import check_waterspace, waterspace_document
from d2caf.waterspace_geometry import Box, DepthBand, route, segment_crosses
from d2caf.waterspace_routes import WaterspaceRouter, use_avoidance
from d2caf_codecs.sets import d2caf_message_set

CODECS = d2caf_message_set()
SETTINGS = WaterspaceSettings()
PERIOD_S = 60.0


def wire(message: dict[str, Any]) -> tuple[bytes, dict[str, Any]]:
    codec = CODECS[RESERVATION_KEY.split(".", 1)[1]]
    data = codec.encode(message)
    return data, dict(codec.decode(data))


# -- geometry ----------------------------------------------------------------------------------
BOX = Box(0.0, 0.0, 100.0, 50.0)


@pytest.mark.parametrize(
    ("start", "end", "crosses"),
    [
        ((-10.0, 25.0), (110.0, 25.0), True),  # straight through
        ((50.0, 25.0), (50.0, 26.0), True),  # wholly inside
        ((-10.0, 0.0), (110.0, 0.0), False),  # along the boundary
        ((-10.0, 60.0), (110.0, 60.0), False),  # beside it
        ((-10.0, -10.0), (0.0, 0.0), False),  # ends on a corner
        ((-20.0, 30.0), (30.0, -20.0), True),  # cuts a corner
        ((-20.0, 20.0), (20.0, -20.0), False),  # passes the corner outside
    ],
)
def test_a_segment_crosses_a_box_only_through_its_inside(
    start: tuple[float, float], end: tuple[float, float], crosses: bool
) -> None:
    assert segment_crosses(start, end, BOX) is crosses


def test_a_clear_line_is_its_own_route() -> None:
    assert route((-10.0, 80.0), (110.0, 80.0), [BOX]) == [(110.0, 80.0)]


def test_a_route_goes_around_a_box_by_its_corners_and_is_the_shorter_way() -> None:
    start, goal = (-50.0, 20.0), (150.0, 20.0)
    path = route(start, goal, [BOX])
    assert path is not None and path[-1] == goal
    points = [start, *path]
    for a, b in itertools.pairwise(points):
        assert not segment_crosses(a, b, BOX)
    # around the south side (20 m from it) is shorter than the north (30 m)
    assert all(north < 0.0 for _, north in path[:-1])
    length = sum(math.dist(a, b) for a, b in itertools.pairwise(points))
    assert 200.0 < length < 200.0 + 2 * 25.0


def test_a_goal_walled_in_has_no_route() -> None:
    walls = [
        Box(-100.0, -100.0, 100.0, -90.0),
        Box(-100.0, 90.0, 100.0, 100.0),
        Box(-100.0, -100.0, -90.0, 100.0),
        Box(90.0, -100.0, 100.0, 100.0),
    ]
    assert route((-300.0, 0.0), (0.0, 0.0), walls) is None


def test_bands_and_boxes_that_only_touch_do_not_overlap() -> None:
    assert not DepthBand(0.0, 10.0).overlaps(DepthBand(10.0, 20.0))
    assert DepthBand(0.0, 10.1).overlaps(DepthBand(10.0, 20.0))
    assert not BOX.overlaps(Box(100.0, 0.0, 200.0, 50.0))
    assert BOX.overlaps(Box(99.0, 49.0, 200.0, 50.0))
    with pytest.raises(UsageError, match="above its maximum"):
        Box(1.0, 0.0, 0.0, 1.0)


# -- footprints and the message --------------------------------------------------------------------
def make_task(
    task_type: str = "reacquire",
    east_m: float = 500.0,
    north_m: float = 300.0,
    *,
    priority: int = 3,
    creator: int = 9,
    area: TaskArea | None = None,
) -> Task:
    tasks = TaskManager(MCM_TASKS, creator)
    return tasks.create(task_type, east_m, north_m, now_s=0.0, priority=priority, area=area).task


@pytest.mark.parametrize(
    "task",
    [
        make_task(),
        make_task("identify", -1234.5, 77.7),
        make_task("survey", 1000.0, 750.0, area=TaskArea(1000.0, 1500.0, 30.0)),
    ],
    ids=["reacquire", "identify", "survey"],
)
def test_a_footprint_holds_the_plan_and_its_margin_and_survives_the_message(task: Task) -> None:
    params = PlanParams(depth_m=12.0)
    footprint = footprint_of(task, params, SETTINGS)
    for point in plan_task(task, params):
        grown = Box.around([(point.east_m, point.north_m)], SETTINGS.margin_m)
        assert footprint.box.contains((grown.east_min_m, grown.north_min_m))
        assert footprint.box.contains((grown.east_max_m, grown.north_max_m))
        assert footprint.band.contains(point.depth_m - SETTINGS.band_half_m)
        assert footprint.band.contains(point.depth_m + SETTINGS.band_half_m)
    reservation = Reservation(
        7, task.id, footprint.box, footprint.band, 3, ends_s=1000.0, expires_s=1500.0
    )
    data, decoded = wire(reservation.message(now_s=100.0))
    assert len(data) <= 12
    heard = reservation_from_message(decoded, now_s=100.0, lifetime_s=500.0)
    # on the grid already: the box and band come back exactly
    assert (heard.box, heard.band, heard.vehicle, heard.task_id) == (
        footprint.box,
        footprint.band,
        7,
        task.id,
    )
    assert heard.ends_s == pytest.approx(1000.0, abs=30.0)


def test_a_malformed_reservation_is_a_decode_error() -> None:
    with pytest.raises(DecodeError, match="Reservation"):
        reservation_from_message({"vehicle": 1}, now_s=0.0, lifetime_s=60.0)
    with pytest.raises(DecodeError, match="Reservation"):
        reservation_from_message(
            {
                "vehicle": 1,
                "task_id": {"creator": 1, "sequence": 2},
                "east_m": 0.0,
                "north_m": 0.0,
                "half_east_m": 8.0,
                "half_north_m": 8.0,
                "top_m": 40.0,
                "thickness_m": math.nan,
                "ends_in_s": 0.0,
                "priority": 1,
                "released": False,
            },
            now_s=0.0,
            lifetime_s=60.0,
        )


# -- the merge -------------------------------------------------------------------------------------
_TASKS = [TaskId(1, 1), TaskId(1, 2)]
_BOXES = [Box(0.0, 0.0, 16.0, 16.0), Box(8.0, 8.0, 40.0, 24.0)]
reservations = st.builds(
    Reservation,
    vehicle=st.sampled_from([2, 3]),
    task_id=st.sampled_from(_TASKS),
    box=st.sampled_from(_BOXES),
    band=st.sampled_from([DepthBand(8.0, 14.0), DepthBand(18.0, 24.0)]),
    priority=st.integers(0, 7),
    ends_s=st.integers(0, 5).map(lambda k: 60.0 * k),
    expires_s=st.integers(0, 5).map(lambda k: 60.0 * k),
    released=st.booleans(),
)


@given(st.lists(reservations, max_size=12), st.randoms(use_true_random=False))
def test_reservations_merge_to_the_same_table_in_any_order_and_with_duplicates(
    updates: list[Reservation], rng: Any
) -> None:
    def table_of(sequence: list[Reservation]) -> list[Reservation]:
        table = ReservationTable()
        for update in sequence:
            table.merge(update)
        return table.entries()

    shuffled = updates + [rng.choice(updates) for _ in range(len(updates) // 2)] if updates else []
    rng.shuffle(shuffled)
    assert table_of(shuffled) == table_of(updates)
    for entry in table_of(updates):
        mine = [u for u in updates if u.key == entry.key]
        assert entry.released == any(u.released for u in mine)
        assert entry.expires_s == max(u.expires_s for u in mine)


def test_the_yield_rule_is_priority_then_the_lower_vehicle() -> None:
    def at(vehicle: int, priority: int) -> Reservation:
        return Reservation(vehicle, TaskId(1, vehicle), BOX, DepthBand(0, 10), priority, 0, 1)

    assert winner(at(5, 4), at(2, 3)).vehicle == 5
    assert winner(at(2, 3), at(5, 4)).vehicle == 5
    assert winner(at(5, 3), at(2, 3)).vehicle == 2
    assert winner(at(2, 3), at(5, 3)).vehicle == 2


# -- the manager -----------------------------------------------------------------------------------
@dataclass
class FakeAdapter:
    """What the manager reads of an adapter: the task it runs, where it is, how it plans."""

    east_m: float = 0.0
    north_m: float = 0.0
    plan_params: PlanParams = field(default_factory=PlanParams)
    progress: TaskProgress = field(default_factory=TaskProgress)

    @property
    def status(self) -> VehicleStatus:
        return VehicleStatus(0.0, self.east_m, self.north_m, 0.0, 0.0, 0.0, 100.0)


@dataclass
class FakeAgent:
    name: str
    vehicle_id: int
    adapter: FakeAdapter = field(default_factory=FakeAdapter)


class Squad:
    """Instances that each hold one vehicle, their tasks shared, and a link that can be cut."""

    def __init__(self, *vehicles: int, settings: WaterspaceSettings = SETTINGS) -> None:
        self.tasks = TaskManager(MCM_TASKS, 9)
        self.agents = {v: FakeAgent(f"v{v}", v) for v in vehicles}
        self.spaces = {v: Waterspace(settings, PERIOD_S) for v in vehicles}
        self.cut: set[int] = set()

    def create(self, east_m: float, north_m: float, *, priority: int = 3) -> Task:
        return self.tasks.create("reacquire", east_m, north_m, now_s=0.0, priority=priority).task

    def run(self, vehicle: int, task: Task, now_s: float) -> None:
        self.tasks.claim(task.id, now_s=now_s, vehicle=vehicle)
        self.tasks.start(task.id, now_s=now_s, vehicle=vehicle)
        self.agents[vehicle].adapter.progress = TaskProgress(
            task.id, TaskPhase.RUNNING, remaining_s=600.0
        )

    def step(self, now_s: float) -> list[tuple[int, dict[str, Any]]]:
        sent = []
        for vehicle, space in self.spaces.items():
            for key, message in space.step(now_s, [self.agents[vehicle]], self.tasks):
                assert key == RESERVATION_KEY
                sent.append((vehicle, wire(message)[1]))
        for source, message in sent:
            for vehicle, space in self.spaces.items():
                if vehicle != source and not {vehicle, source} & self.cut:
                    space.heard(message, now_s, source=source)
        for source in self.spaces:  # their Status: each instance is heard every period
            for vehicle, space in self.spaces.items():
                if vehicle != source and not {vehicle, source} & self.cut:
                    space.heard_from(source, now_s)
        return sent


def screened(squad: Squad, vehicle: int, task: Task, now_s: float) -> Prediction:
    prediction = {task.id: Prediction(True, 300.0, 10.0)}
    return squad.spaces[vehicle].screen(
        vehicle, prediction, squad.tasks.tasks, PlanParams(), now_s
    )[task.id]


def test_no_start_into_another_vehicles_live_water_until_its_task_ends() -> None:
    squad = Squad(2, 3)
    first, near, far = squad.create(500, 500), squad.create(530, 500), squad.create(900, 500)
    squad.run(2, first, 0.0)
    assert len(squad.step(0.0)) == 1  # reserved, and said
    blocked = screened(squad, 3, near, 10.0)
    assert not blocked.feasible and "vehicle 2" in blocked.reason
    assert screened(squad, 3, far, 10.0).feasible
    assert screened(squad, 3, first, 10.0).feasible  # the task itself is the allocator's call
    squad.tasks.complete(first.id, now_s=100.0, vehicle=2)
    squad.agents[2].adapter.progress = TaskProgress()
    assert squad.step(100.0) == []  # the outcome releases it: no message of its own
    assert screened(squad, 3, near, 110.0).feasible
    assert squad.spaces[2].counts.made == squad.spaces[2].counts.released == 1


def test_another_depth_band_resolves_a_conflict() -> None:
    squad = Squad(2, 3)
    first, near = squad.create(500, 500), squad.create(530, 500)
    squad.run(2, first, 0.0)
    squad.step(0.0)
    deep = PlanParams(depth_m=40.0)
    prediction = {near.id: Prediction(True, 300.0, 10.0)}
    assert squad.spaces[3].screen(3, prediction, squad.tasks.tasks, deep, 5.0)[near.id].feasible


def test_a_silent_vehicles_reservation_expires_and_a_heard_one_does_not() -> None:
    squad = Squad(2, 3)
    first, near = squad.create(500, 500), squad.create(530, 500)
    squad.run(2, first, 0.0)
    squad.step(0.0)
    lifetime_s = SETTINGS.lifetime_periods * PERIOD_S
    now = 0.0
    while now < 3 * lifetime_s:  # held and its vehicle heard: never expires, no renewal sent
        now += PERIOD_S
        squad.step(now)
        assert not screened(squad, 3, near, now).feasible
    # said at the start (its band was never said) and once more a period later, then nothing:
    # past the said window's end the held task keeps it
    assert (squad.spaces[2].counts.sent, squad.spaces[2].counts.renewed) == (2, 1)
    squad.cut = {2}  # vehicle 2 falls silent
    silent_from = now
    while now < silent_from + lifetime_s + 2 * PERIOD_S:
        now += PERIOD_S
        squad.step(now)
    assert screened(squad, 3, near, now).feasible
    assert squad.spaces[3].counts.expired == 1


def test_a_healed_partition_leaves_one_holder_by_the_rule_on_both_sides() -> None:
    squad = Squad(2, 3)
    a, b = squad.create(500, 500, priority=3), squad.create(520, 510, priority=3)
    squad.cut = {2}  # partitioned: both start, each unaware of the other
    squad.run(2, a, 0.0)
    squad.run(3, b, 0.0)
    squad.step(0.0)
    assert squad.spaces[2].yields(2, a.id, 1.0) == []
    assert squad.spaces[3].yields(3, b.id, 1.0) == []
    squad.cut = set()  # heals: a peer heard again is told at once
    for space in squad.spaces.values():
        space.catch_up(600.0)
    assert len(squad.step(600.0)) == 2
    assert squad.spaces[2].yields(2, a.id, 601.0) == []  # the lower id keeps it
    decisions = squad.spaces[3].yields(3, b.id, 601.0)
    assert [d.kind for d in decisions] == [DecisionKind.YIELD] and decisions[0].task_id == b.id
    assert squad.spaces[3].counts.resolved == 1


def test_a_higher_priority_keeps_the_water_whatever_the_ids() -> None:
    squad = Squad(2, 3)
    a, b = squad.create(500, 500, priority=2), squad.create(520, 510, priority=5)
    squad.run(2, a, 0.0)
    squad.run(3, b, 0.0)
    squad.step(0.0)
    assert [d.kind for d in squad.spaces[2].yields(2, a.id, 1.0)] == [DecisionKind.YIELD]
    assert squad.spaces[3].yields(3, b.id, 1.0) == []


def test_disabled_reserves_nothing_and_screens_nothing() -> None:
    squad = Squad(2, 3, settings=WaterspaceSettings(enabled=False))
    first, near = squad.create(500, 500), squad.create(530, 500)
    squad.run(2, first, 0.0)
    assert squad.step(0.0) == []
    assert screened(squad, 3, near, 1.0).feasible


# -- routes ----------------------------------------------------------------------------------------
def routed_plan(squad: Squad, vehicle: int, task: Task) -> list[Waypoint]:
    agent = squad.agents[vehicle]
    space = squad.spaces[vehicle]
    use_avoidance(agent.adapter, WaterspaceRouter(space, vehicle, agent.adapter, space))
    return plan_task(task, agent.adapter.plan_params)


def test_a_transit_goes_around_a_reserved_box_in_its_band() -> None:
    squad = Squad(2, 3)
    held, beyond = squad.create(500, 500), squad.create(800, 500)
    squad.run(2, held, 0.0)
    squad.step(0.0)
    box = squad.spaces[3].live(1.0)[0].box
    plan = routed_plan(squad, 3, beyond)
    assert plan[-len(plan_task(beyond)) :] == plan_task(beyond)
    points = [(0.0, 0.0)] + [(p.east_m, p.north_m) for p in plan]
    squad.agents[3].adapter.north_m = 500.0  # due west of the box: the straight line crosses it
    plan = routed_plan(squad, 3, beyond)
    points = [(0.0, 500.0)] + [(p.east_m, p.north_m) for p in plan]
    assert segment_crosses(points[0], (800.0, 500.0), box)
    assert len(plan) > len(plan_task(beyond))
    for a, b in itertools.pairwise(points):
        assert not segment_crosses(a, b, box)


def test_plans_keep_out_of_no_go_zones_and_depth_limits() -> None:
    zone = NoGoZone("cable", Box(200.0, -100.0, 220.0, 700.0))
    settings = WaterspaceSettings(no_go=(zone,), max_depth_m=30.0)
    squad = Squad(3, settings=settings)
    task = squad.create(500, 300)
    plan = routed_plan(squad, 3, task)
    points = [(0.0, 300.0)] + [(p.east_m, p.north_m) for p in plan]
    squad.agents[3].adapter.north_m = 300.0
    plan = routed_plan(squad, 3, task)
    points = [(0.0, 300.0)] + [(p.east_m, p.north_m) for p in plan]
    for a, b in itertools.pairwise(points):
        assert not segment_crosses(a, b, zone.box)
    inside = squad.create(210, 300)
    with pytest.raises(UsageError, match="no-go zone 'cable'"):
        routed_plan(squad, 3, inside)
    squad.agents[3].adapter.plan_params = PlanParams(depth_m=50.0)
    with pytest.raises(UsageError, match="depth limits"):
        routed_plan(squad, 3, task)


# -- configuration ---------------------------------------------------------------------------------
def test_the_section_reads_back_from_what_it_writes() -> None:
    zone = NoGoZone("wreck", Box(1.0, 2.0, 3.0, 4.0), DepthBand(5.0, 6.0))
    settings = WaterspaceSettings(
        enabled=False,
        margin_m=9.0,
        no_go=(zone,),
        max_depth_m=80.0,
        depth_by_task_type=(("reacquire", 10.0), ("survey", 20.0)),
    )
    assert check_waterspace(waterspace_document(settings), "x") == settings


def test_every_problem_of_the_section_is_named_by_its_key_path() -> None:
    document = {
        "enabled": "yes",
        "margin_m": -1,
        "speed": 3,
        "depth_limits": {"min_depth_m": 50, "max_depth_m": 10},
        "no_go": [
            {"name": "a", "east_min_m": 0, "north_min_m": 0, "east_max_m": 10},
            {"name": "b", "east_min_m": 5, "north_min_m": 0, "east_max_m": 1, "north_max_m": 1},
            {"name": "c", "east_min_m": 0, "north_min_m": 0, "east_max_m": 1, "north_max_m": 1},
            {"name": "c", "east_min_m": 2, "north_min_m": 0, "east_max_m": 3, "north_max_m": 1},
        ],
    }
    with pytest.raises(ConfigError) as caught:
        check_waterspace(document, "demo.yaml")
    text = str(caught.value)
    for expected in (
        "demo.yaml: enabled:",
        "margin_m:",
        "speed: unknown key",
        "depth_limits.max_depth_m:",
        "no_go[0].north_max_m: missing",
        "no_go[1]: ",
        "no_go: zone name 'c' is used twice",
    ):
        assert expected in text, text


def test_settings_are_plain_values() -> None:
    assert dataclasses.replace(SETTINGS, margin_m=1.0).margin_m == 1.0


def test_the_squad_of_processes_gives_every_instance_the_section_and_each_role_its_depth(
    tmp_path: Path,
) -> None:
    from d2caf.config import load_config
    from d2caf_sitl.layout import plan_squad
    from d2caf_sitl.scenario import load_scenario

    path = Path(__file__).parents[2] / "sitl" / "d2caf_sitl" / "scenarios" / "soak.yaml"
    document = yaml.safe_load(path.read_text(encoding="utf-8"))
    zone = {"name": "cable", "east_min_m": 0, "north_min_m": 0, "east_max_m": 9, "north_max_m": 9}
    document["waterspace"] = {"depth_by_role": {"survey": 24}, "no_go": [zone]}
    scenario = load_scenario(document)
    ports = itertools.count(21000)
    layout = plan_squad(
        scenario,
        scenario_path=path,
        channel_document=document["channel"],
        workdir=tmp_path,
        time_scale=20.0,
        epoch=0.0,
        ports=lambda: next(ports),
        python="python3",
    )
    for name in ("survey-1", "reacq-can", "gateway-1"):
        (tmp_path / f"{name}.yaml").write_text(layout.files[tmp_path / f"{name}.yaml"])
        config = load_config(tmp_path / f"{name}.yaml")
        assert config.waterspace is not None and config.waterspace.no_go[0].name == "cable"
    survey = yaml.safe_load(layout.files[tmp_path / "survey-1.yaml"])["agents"][0]["adapter"]
    reacq = yaml.safe_load(layout.files[tmp_path / "reacq-can.yaml"])["agents"][0]["adapter"]
    assert survey["depth_m"] == 24.0 and reacq["plan"]["depth_m"] == 10.0


def test_a_scenario_names_a_wrong_waterspace_key_by_its_path() -> None:
    from d2caf_sitl.scenario import default_scenario_path, load_scenario

    document = yaml.safe_load(default_scenario_path().read_text(encoding="utf-8"))
    document["waterspace"] = {"depth_by_role": {"gateway": 3}, "margin_m": "wide"}
    with pytest.raises(ConfigError) as caught:
        load_scenario(document)
    assert "waterspace.depth_by_role.gateway: unknown role" in str(caught.value)
    assert "waterspace.margin_m:" in str(caught.value)

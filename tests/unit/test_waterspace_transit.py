"""Transits planned again around water reserved after their plan was made
(d2caf.waterspace_transit, through d2caf.waterspace.Waterspace.step)."""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

from d2caf.adapter import TaskPhase, TaskProgress, VehicleStatus
from d2caf.errors import AdapterError
from d2caf.mcm_tasks import MCM_TASKS
from d2caf.plans import PlanParams, Waypoint, plan_task
from d2caf.tasks import Task, TaskManager
from d2caf.waterspace import RESERVATION_KEY, Waterspace, WaterspaceSettings
from d2caf.waterspace_geometry import Box, DepthBand, segment_crosses
from d2caf.waterspace_model import Reservation
from d2caf.waterspace_routes import WaterspaceRouter, use_avoidance
from d2caf.waterspace_transit import newly_crossed
from d2caf_codecs.sets import d2caf_message_set

PERIOD_S = 60.0
CODEC = d2caf_message_set()[RESERVATION_KEY.split(".", 1)[1]]


@dataclass
class PlanningAdapter:
    """An adapter as the manager sees it, that plans each start through its avoidance."""

    east_m: float = 0.0
    north_m: float = 0.0
    plan_params: PlanParams = field(default_factory=PlanParams)
    progress: TaskProgress = field(default_factory=TaskProgress)
    plans: list[list[Waypoint]] = field(default_factory=list)
    refuse: bool = False

    @property
    def status(self) -> VehicleStatus:
        return VehicleStatus(0.0, self.east_m, self.north_m, 10.0, 0.0, 0.0, 100.0)

    def start_task(self, task: Task, now_s: float) -> None:
        if self.refuse:
            raise AdapterError("the vehicle refuses")
        self.plans.append(plan_task(task, self.plan_params))


@dataclass
class Agent:
    name: str
    vehicle_id: int
    adapter: PlanningAdapter


class Squad:
    """Two instances of one vehicle each, sharing the tasks."""

    def __init__(self) -> None:
        self.tasks = TaskManager(MCM_TASKS, 9)
        self.spaces = {v: Waterspace(WaterspaceSettings(), PERIOD_S) for v in (2, 3)}
        self.agents = {v: Agent(f"v{v}", v, PlanningAdapter()) for v in (2, 3)}
        for vehicle, agent in self.agents.items():
            space = self.spaces[vehicle]
            use_avoidance(agent.adapter, WaterspaceRouter(space, vehicle, agent.adapter, space))

    def start(self, vehicle: int, east_m: float, north_m: float, now_s: float) -> Task:
        task = self.tasks.create("reacquire", east_m, north_m, now_s=now_s).task
        self.tasks.claim(task.id, now_s=now_s, vehicle=vehicle)
        self.tasks.start(task.id, now_s=now_s, vehicle=vehicle)
        adapter = self.agents[vehicle].adapter
        adapter.progress = TaskProgress(task.id, TaskPhase.RUNNING, remaining_s=900.0)
        adapter.start_task(task, now_s)
        return task

    def step(self, now_s: float) -> None:
        sent = []
        for vehicle, space in self.spaces.items():
            for _key, message in space.step(now_s, [self.agents[vehicle]], self.tasks):
                sent.append((vehicle, dict(CODEC.decode(CODEC.encode(message)))))
        for vehicle, space in self.spaces.items():
            for source in self.spaces:
                if source != vehicle:
                    space.heard_from(source, now_s)
            for source, message in sent:
                if source != vehicle:
                    space.heard(message, now_s, source=source)


def points_of(start: tuple[float, float], plan: list[Waypoint]) -> list[tuple[float, float]]:
    return [start] + [(p.east_m, p.north_m) for p in plan]


def test_a_reservation_heard_mid_transit_re_plans_the_transit_around_it_once() -> None:
    squad = Squad()
    transit = squad.agents[3].adapter
    transit.north_m = 500.0  # due west of where vehicle 2 will work
    beyond = squad.start(3, 800.0, 500.0, 0.0)  # nothing reserved yet: straight there
    assert len(transit.plans) == 1 and transit.plans[0] == plan_task(beyond)
    squad.step(0.0)
    transit.east_m = 100.0  # on the way
    squad.start(2, 500.0, 500.0, 30.0)  # vehicle 2 starts across the transit
    squad.step(30.0)
    box = squad.spaces[3].live(31.0, exclude=(3,))[0].box
    assert segment_crosses((100.0, 500.0), (800.0, 500.0), box)
    assert len(transit.plans) == 2, "the transit was not planned again"
    replanned = transit.plans[1]
    assert replanned[-len(plan_task(beyond)) :] == plan_task(beyond)  # the same task's plan
    for a, b in itertools.pairwise(points_of((100.0, 500.0), replanned)):
        assert not segment_crosses(a, b, box)
    assert squad.spaces[3].counts.rerouted == 1
    for now_s in (40.0, 100.0, 160.0):  # routed around it now: not planned again each step
        transit.east_m += 20.0
        squad.step(now_s)
    assert len(transit.plans) == 2


def test_a_reservation_known_at_the_start_does_not_re_plan() -> None:
    squad = Squad()
    squad.start(2, 500.0, 500.0, 0.0)
    squad.step(0.0)
    transit = squad.agents[3].adapter
    transit.north_m = 500.0
    squad.start(3, 800.0, 500.0, 10.0)  # routed around vehicle 2's box from the start
    for now_s in (10.0, 20.0, 80.0):
        squad.step(now_s)
    assert len(transit.plans) == 1 and squad.spaces[3].counts.rerouted == 0


def test_a_vehicle_at_work_in_its_own_water_is_not_re_planned() -> None:
    squad = Squad()
    transit = squad.agents[3].adapter
    task = squad.start(3, 560.0, 500.0, 0.0)
    squad.step(0.0)
    transit.east_m, transit.north_m = task.east_m, task.north_m  # arrived: working its box
    squad.start(2, 500.0, 500.0, 30.0)  # overlapping water: the yield rule's business
    squad.step(30.0)
    assert len(transit.plans) == 1


def test_a_plan_the_vehicle_refuses_is_not_tried_again_each_step() -> None:
    squad = Squad()
    transit = squad.agents[3].adapter
    transit.north_m = 500.0
    squad.start(3, 800.0, 500.0, 0.0)
    squad.step(0.0)
    transit.refuse = True
    squad.start(2, 500.0, 500.0, 30.0)
    for now_s in (30.0, 40.0, 50.0):
        squad.step(now_s)  # no exception escapes the manager
    assert len(transit.plans) == 1 and squad.spaces[3].counts.rerouted == 0


def reservation(box: Box, band: DepthBand, vehicle: int = 2) -> Reservation:
    task_id = TaskManager(MCM_TASKS, 9).create("reacquire", 0.0, 0.0, now_s=0.0).task.id
    return Reservation(vehicle, task_id, box, band, 3, 900.0, 900.0)


def test_only_new_water_in_the_transits_band_across_its_leg_counts() -> None:
    own = Box(780.0, 480.0, 820.0, 520.0)
    across = reservation(Box(450.0, 450.0, 550.0, 550.0), DepthBand(6.0, 14.0))
    deeper = reservation(Box(450.0, 450.0, 550.0, 550.0), DepthBand(18.0, 22.0))
    aside = reservation(Box(450.0, 600.0, 550.0, 700.0), DepthBand(6.0, 14.0))
    start, goal = (0.0, 500.0), (800.0, 500.0)
    assert newly_crossed(start, goal, 10.0, own, [aside, deeper, across], set()) == across
    assert newly_crossed(start, goal, 10.0, own, [across], {across.key}) is None
    assert newly_crossed(start, goal, 10.0, own, [aside, deeper], set()) is None
    inside = (500.0, 500.0)  # already in it: a route cannot keep out
    assert newly_crossed(inside, goal, 10.0, own, [across], set()) is None
    assert newly_crossed((800.0, 500.0), goal, 10.0, own, [across], set()) is None

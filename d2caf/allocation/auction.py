"""A sequential single-item auction by common knowledge: the second allocator, to compare with.

What it is, honestly: no bids are sent. Every member runs the same auction locally on what it
knows (its own predictions, the plans-based predictions of every live teammate, who holds what):
round after round, the (vehicle, task) pair that would be finished earliest is awarded (min-min:
a vehicle's bid is when it would be done, its commitments included), until every open task is
awarded. A member starts the first task it won; its claim (``TaskUpdate`` claimed with
``remaining_s`` = its bid) is the only message. When members know different things, two may
both think they won a task: the TaskManager's merge order settles it (within an epoch active >
claimed, then the lower vehicle id) and the loser yields.

Limits: it is only as consistent as the members' knowledge (positions from Status, lost claims);
it does not re-auction tasks that are held by live teammates; without an ``estimate`` in the view
a vehicle can only be awarded one task per auction (its later legs are unknown); it gives up a
task that runs ``give_up_factor`` times its bid. With no live teammate it is a greedy solo
scheduler.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from d2caf.allocation.base import (
    HELD_STATES,
    TRACE_RECORDS,
    AllocationView,
    Allocator,
    Decision,
    DecisionKind,
    Teammate,
    needs_doing,
)
from d2caf.allocation.planning import PlanVehicle, plan_routes
from d2caf.allocation.solo import keep_or_leave
from d2caf.errors import ConfigError
from d2caf.parameters import Parameter, Parameters, declares
from d2caf.tasks import Task, TaskId
from d2caf.validation import Real

__all__ = ["AUCTION_PARAMETERS", "AuctionAllocator", "auction_allocator"]


class AuctionAllocator(Allocator):
    """Sequential single-item (min-min) auction computed by every member (see module doc)."""

    key = "auction"

    def __init__(
        self,
        *,
        alive_periods: float = 6.0,
        give_up_factor: float = 3.0,
        warmup_periods: float = 1.0,
        trace_records: int = 64,
    ) -> None:
        super().__init__(trace_records=trace_records)
        self.alive_periods = alive_periods
        self.warmup_periods = warmup_periods
        self._first_s: float | None = None
        self.give_up_factor = give_up_factor
        self._bid: dict[TaskId, float] = {}

    def decide(self, view: AllocationView) -> list[Decision]:
        now, me = view.now_s, view.vehicle_id
        period = view.announcement_period_s
        running = view.running_task
        if running is not None:
            return [self._keep_or_leave(view, running)]
        self._bid.clear()
        if self._first_s is None:
            self._first_s = now
        if now - self._first_s < self.warmup_periods * period:
            return []  # listen first: hear every teammate once before bidding
        live = {
            t.vehicle_id: t
            for t in view.teammates
            if t.alive and now - t.last_heard_s <= self.alive_periods * period
        }
        free_s, starts, auctioned = _commitments(view, live)
        own_position = view.own_position or (math.nan, math.nan)
        bidders = [PlanVehicle(me, own_position[0], own_position[1])]
        for k, mate in live.items():
            east, north = starts.get(k, (mate.east_m, mate.north_m))
            bidders.append(PlanVehicle(k, east, north, max(0.0, free_s.get(k, 0.0))))
        leg = _bid_leg(view, auctioned, bidders, starts)
        result = plan_routes(
            bidders, [(t.east_m, t.north_m) for t in auctioned], leg, improve=False
        )
        won = result.routes.get(me, [])
        if not won:
            return []
        first = won[0]
        task = auctioned[first]
        own = view.own_predictions.get(task.id)
        bid = own.duration_s if own is not None else result.end_s[first]
        self._bid[task.id] = bid
        reason = (
            f"won the auction: done in {result.end_s[first]:.0f} s, "
            f"{len(won)} of {len(auctioned)} tasks awarded to it, {len(bidders)} bidders"
        )
        return [self._log(now, Decision(DecisionKind.START, task.id, reason, bid))]

    def _keep_or_leave(self, view: AllocationView, running: TaskId) -> Decision:
        """The running task: yield it if the claim is lost, give it up if it runs far past the
        bid, else keep it."""
        decision = keep_or_leave(
            view,
            running,
            self._bid,
            give_up_factor=self.give_up_factor,
            noun="bid ",
            kept="won at bid {expected:.0f} s",
        )
        return decision if decision.kind is DecisionKind.KEEP else self._log(view.now_s, decision)


def _commitments(
    view: AllocationView, live: Mapping[int, Teammate]
) -> tuple[dict[int, float], dict[int, tuple[float, float]], list[Task]]:
    """What live teammates hold: when each will be free of it and where; and the tasks left to
    auction (those that need doing and no live teammate holds)."""
    now = view.now_s
    free_s: dict[int, float] = {}
    starts: dict[int, tuple[float, float]] = {}
    auctioned: list[Task] = []
    for task in view.tasks:
        if not needs_doing(task):
            continue
        holder = task.vehicle
        if task.state in HELD_STATES and holder in live and holder is not None:
            left = (task.remaining_s or 0.0) - max(0.0, now - task.updated_s)
            free_s[holder] = max(free_s.get(holder, 0.0), left)
            starts[holder] = (task.east_m, task.north_m)
            continue
        auctioned.append(task)
    return free_s, starts, auctioned


def _bid_leg(
    view: AllocationView,
    auctioned: Sequence[Task],
    bidders: Sequence[PlanVehicle],
    starts: Mapping[int, tuple[float, float]],
) -> Callable[[int, float, float, int], float | None]:
    """The cost of a bidder's leg to an auctioned task: the predictions at its origin, the view's
    estimate for later legs (None: it cannot, or its later legs are unknown)."""
    me = view.vehicle_id
    origin = {b.vehicle_id: (b.east_m, b.north_m) for b in bidders}

    def leg(vehicle_id: int, east: float, north: float, index: int) -> float | None:
        task = auctioned[index]
        at_origin = (east, north) == origin[vehicle_id] or math.isnan(east)
        if vehicle_id == me:
            if task.task_type not in view.capabilities:
                return None
            if at_origin:
                own = view.own_predictions.get(task.id)
                return own.duration_s if own is not None and own.feasible else None
        elif at_origin and vehicle_id not in starts:
            mate = view.teammate_predictions.get((vehicle_id, task.id))
            return mate.duration_s if mate is not None and mate.feasible else None
        if view.estimate is None or math.isnan(east):
            return None  # later legs unknown: one task per auction
        prediction = view.estimate(vehicle_id, east, north, task)
        return prediction.duration_s if prediction.feasible else None

    return leg


AUCTION_PARAMETERS = Parameters(
    Parameter("alive_periods", Real(above=0), 6.0, "a bidder heard within this many periods bids"),
    Parameter(
        "give_up_factor",
        Real(above=0),
        3.0,
        "give a task up when it takes this many times its expected duration",
    ),
    Parameter(
        "warmup_periods",
        Real(at_least=0),
        1.0,
        "a vehicle that just started listens this long before it bids",
    ),
    TRACE_RECORDS,
)
"""The parameters of the ``auction`` plugin (windows are multiples of the announcement period)."""


@declares(AUCTION_PARAMETERS)
def auction_allocator(params: Mapping[str, Any]) -> AuctionAllocator:
    """Plugin ``auction`` (:data:`AUCTION_PARAMETERS`)."""
    values = AUCTION_PARAMETERS.validate(params, "allocator", error=ConfigError)
    return AuctionAllocator(**values)

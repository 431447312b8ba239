"""The geometry of waterspace management: boxes, depth bands, and routes around boxes.

Everything is in the squad's east/north metres (depths in metres below the surface). A
reservation or a no-go zone is an axis-aligned :class:`Box` times a :class:`DepthBand`: a box
is what a few bytes can carry, and a task's footprint (the bounding box of its plan) is
conservative. :func:`route` finds the shortest path between two points that keeps out of a set
of boxes: a visibility graph over the boxes' corners (inflated a little, so that the path runs
just outside each box) searched with Dijkstra's algorithm. A handful of boxes is the usual case;
the graph has four nodes per box.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from d2caf.errors import UsageError
from d2caf.numbers import is_finite

__all__ = ["Box", "DepthBand", "Point", "route", "segment_crosses"]

Point = tuple[float, float]
"""(east_m, north_m)."""

_CORNER_CLEARANCE_M = 1.0
"""How far outside a box's corner a route turns (the route never touches a box)."""


@dataclass(frozen=True, order=True)
class Box:
    """An axis-aligned rectangle of the horizontal plane, bounds inclusive."""

    east_min_m: float
    north_min_m: float
    east_max_m: float
    north_max_m: float

    def __post_init__(self) -> None:
        for value in (self.east_min_m, self.north_min_m, self.east_max_m, self.north_max_m):
            if isinstance(value, bool) or not is_finite(value):
                raise UsageError(f"box bound {value!r} is not a finite number")
        if self.east_min_m > self.east_max_m or self.north_min_m > self.north_max_m:
            raise UsageError(f"{self}: a minimum is above its maximum")

    @classmethod
    def around(cls, points: Iterable[Point], margin_m: float = 0.0) -> Box:
        """The smallest box holding every point, grown by ``margin_m`` on each side."""
        listed = list(points)
        if not listed:
            raise UsageError("a box around no point")
        east = [p[0] for p in listed]
        north = [p[1] for p in listed]
        return cls(
            min(east) - margin_m, min(north) - margin_m, max(east) + margin_m, max(north) + margin_m
        )

    def grown(self, margin_m: float) -> Box:
        return Box(
            self.east_min_m - margin_m,
            self.north_min_m - margin_m,
            self.east_max_m + margin_m,
            self.north_max_m + margin_m,
        )

    def overlaps(self, other: Box) -> bool:
        """The two boxes share more than a boundary."""
        return (
            self.east_min_m < other.east_max_m
            and other.east_min_m < self.east_max_m
            and self.north_min_m < other.north_max_m
            and other.north_min_m < self.north_max_m
        )

    def contains(self, point: Point) -> bool:
        """The point is inside the box or on its boundary."""
        east, north = point
        return (
            self.east_min_m <= east <= self.east_max_m
            and self.north_min_m <= north <= self.north_max_m
        )

    def corners(self) -> list[Point]:
        return [
            (self.east_min_m, self.north_min_m),
            (self.east_max_m, self.north_min_m),
            (self.east_max_m, self.north_max_m),
            (self.east_min_m, self.north_max_m),
        ]


@dataclass(frozen=True, order=True)
class DepthBand:
    """Depths from ``top_m`` down to ``bottom_m`` (metres below the surface), inclusive."""

    top_m: float
    bottom_m: float

    def __post_init__(self) -> None:
        for value in (self.top_m, self.bottom_m):
            if isinstance(value, bool) or not is_finite(value):
                raise UsageError(f"depth {value!r} is not a finite number")
        if self.top_m > self.bottom_m:
            raise UsageError(f"depth band {self.top_m}..{self.bottom_m} m: top below bottom")

    def overlaps(self, other: DepthBand) -> bool:
        """The bands share more than a boundary depth."""
        return self.top_m < other.bottom_m and other.top_m < self.bottom_m

    def contains(self, depth_m: float) -> bool:
        return self.top_m <= depth_m <= self.bottom_m


def segment_crosses(start: Point, end: Point, box: Box) -> bool:
    """The segment from ``start`` to ``end`` passes through the inside of ``box`` (touching its
    boundary does not count). Liang-Barsky clipping against the box."""
    (e0, n0), (e1, n1) = start, end
    de, dn = e1 - e0, n1 - n0
    low, high = 0.0, 1.0
    for p, q in (
        (-de, e0 - box.east_min_m),
        (de, box.east_max_m - e0),
        (-dn, n0 - box.north_min_m),
        (dn, box.north_max_m - n0),
    ):
        if p == 0.0:
            if q <= 0.0:  # parallel to this side and outside it (or on it)
                return False
            continue
        t = q / p
        if p < 0.0:
            low = max(low, t)
        else:
            high = min(high, t)
        if low >= high:
            return False
    inside_m = (high - low) * math.hypot(de, dn)
    if inside_m > 1e-9:
        return True
    # a point segment: inside when strictly within the box
    return de == dn == 0.0 and _strictly_inside((e0, n0), box)


def _strictly_inside(point: Point, box: Box) -> bool:
    east, north = point
    return box.east_min_m < east < box.east_max_m and box.north_min_m < north < box.north_max_m


def _clear(start: Point, end: Point, boxes: Sequence[Box]) -> bool:
    return not any(segment_crosses(start, end, box) for box in boxes)


def route(start: Point, goal: Point, boxes: Sequence[Box]) -> list[Point] | None:
    """The shortest path from ``start`` to ``goal`` that passes through no box's inside, as the
    points to turn at (``goal`` last, ``start`` left out); ``[goal]`` when the straight line is
    clear. ``None`` when no such path exists (the goal is walled in). A box that holds the
    start or the goal is left out: the vehicle is there already, or the plan goes there."""
    obstacles = [b for b in boxes if not _strictly_inside(start, b) and not b.contains(goal)]
    if _clear(start, goal, obstacles):
        return [goal]
    nodes: list[Point] = [start, goal]
    for box in obstacles:
        for corner in box.grown(_CORNER_CLEARANCE_M).corners():
            if not any(_strictly_inside(corner, other) for other in obstacles):
                nodes.append(corner)
    best = {0: 0.0}
    previous: dict[int, int] = {}
    queue = [(0.0, 0)]
    done: set[int] = set()
    while queue:
        distance, here = heapq.heappop(queue)
        if here in done:
            continue
        done.add(here)
        if here == 1:
            break
        for there in range(1, len(nodes)):
            if there in done or not _clear(nodes[here], nodes[there], obstacles):
                continue
            step = distance + math.dist(nodes[here], nodes[there])
            if step < best.get(there, math.inf):
                best[there] = step
                previous[there] = here
                heapq.heappush(queue, (step, there))
    if 1 not in done:
        return None
    path: list[Point] = []
    node = 1
    while node != 0:
        path.append(nodes[node])
        node = previous[node]
    path.reverse()
    return path

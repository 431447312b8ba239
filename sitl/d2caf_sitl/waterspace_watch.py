"""The waterspace measures of a simulated run, from the world's ground truth.

:class:`WaterspaceWatch` samples, at every step of the instances, where each vehicle really is
(its true track, not what it reports) and what each instance's vehicles hold
(:meth:`d2caf.waterspace.Waterspace.held`), and measures:

- per vehicle pair, the minimum horizontal and the minimum vertical separation over the
  mission, and the vertical separation at their closest horizontal approach;
- intrusions: a vehicle entering another vehicle's live reservation (its box and depth band),
  counted once per entry, with the seconds spent inside; a vehicle that was inside already when
  the reservation was made is counted apart (``present_at_reservation``): it did not go in; so
  is one that works the same task (``same_task``: both vehicles claimed it, a race of their
  allocators that the task merge ends, outside the yield rule); ``entries`` lists them all;
- no-go violations: entries into an operator's no-go zone, and seconds inside;
- the episodes in which two vehicles held overlapping reservations (after a partition heals,
  the yield rule ends them), and the longest time any of them lasted past a partition's heal
  (``overlap_after_heal_s``; an overlap that began later counts from its start). Two vehicles
  that both claimed one task (a race of their allocators, which the task merge ends: the
  yield rule is not for it) are counted apart (``same_task_overlap_after_heal_s``);
- the instances' reservation counts: made (and of them implicit: derived by the peers, no
  message), messages sent, said again, released, expired, conflicts resolved, starts refused by
  the screen (a task counted at each decision it was refused at).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from d2caf.app import Application
from d2caf.waterspace import Reservation, WaterspaceSettings
from d2caf.waterspace_geometry import Box, DepthBand
from d2caf_sitl.scenario import Scenario
from d2caf_sitl.squad_build import SimNode

__all__ = ["Body", "WaterspaceWatch", "bodies", "watch_for"]


@dataclass(frozen=True)
class Body:
    """A vehicle's true place at one sample."""

    name: str
    node_id: int
    east_m: float
    north_m: float
    depth_m: float


@dataclass
class _Pair:
    min_horizontal_m: float = math.inf
    min_vertical_m: float = math.inf
    vertical_at_closest_m: float = math.nan


@dataclass
class _Inside:
    """Time spent inside something, and how often it was entered."""

    entries: int = 0
    seconds: float = 0.0


@dataclass
class WaterspaceWatch:
    """Samples a run and keeps its waterspace measures (see the module documentation)."""

    settings: WaterspaceSettings
    enabled: bool
    heals_s: tuple[float, ...] = ()
    """When the scenario's partitions heal."""
    pairs: dict[tuple[str, str], _Pair] = field(default_factory=dict)
    intrusions: _Inside = field(default_factory=_Inside)
    present_at_reservation: int = 0
    no_go: _Inside = field(default_factory=_Inside)
    overlaps: list[dict[str, Any]] = field(default_factory=list)
    intrusion_log: list[dict[str, Any]] = field(default_factory=list)
    same_task_entries: int = 0
    """Entries of a vehicle that works the same task (two claimed it): not counted as
    intrusions, which are into water held for another task."""
    """Each entry: who went into whose water, when, and what the intruder's instance knew."""
    _inside: dict[tuple[str, str], bool] = field(default_factory=dict)
    _where: dict[tuple[str, object], str] = field(default_factory=dict)
    _open_overlaps: dict[tuple[int, int], dict[str, Any]] = field(default_factory=dict)
    _last_s: float | None = None
    _counts: dict[str, dict[str, int]] = field(default_factory=dict)
    _boxes: dict[tuple[int, Any], tuple[int, Box]] = field(default_factory=dict)

    def reserved_boxes(self) -> list[tuple[int, Box]]:
        """Every box a vehicle held during the run: (vehicle id, box), in the order made."""
        return list(self._boxes.values())

    def sample(self, now_s: float, bodies: Iterable[Body], apps: Mapping[str, Application]) -> None:
        dt_s = 0.0 if self._last_s is None else now_s - self._last_s
        self._last_s = now_s
        listed = sorted(bodies, key=lambda b: b.name)
        held = [r for app in apps.values() if app.waterspace for r in app.waterspace.held()]
        for reservation in held:
            self._boxes.setdefault(reservation.key, (reservation.vehicle, reservation.box))
        for name, app in apps.items():
            if app.waterspace is not None:
                self._counts[name] = vars(app.waterspace.counts).copy()
        self._separation(listed)
        self._intrusions(listed, held, dt_s, now_s, apps)
        self._no_go(listed, dt_s)
        self._overlapping(held, now_s)

    def _separation(self, bodies: list[Body]) -> None:
        for a, b in itertools.combinations(bodies, 2):
            pair = self.pairs.setdefault((a.name, b.name), _Pair())
            horizontal = math.hypot(a.east_m - b.east_m, a.north_m - b.north_m)
            vertical = abs(a.depth_m - b.depth_m)
            if horizontal < pair.min_horizontal_m:
                pair.min_horizontal_m = horizontal
                pair.vertical_at_closest_m = vertical
            pair.min_vertical_m = min(pair.min_vertical_m, vertical)

    def _intrusions(
        self,
        bodies: list[Body],
        held: list[Reservation],
        dt_s: float,
        now_s: float,
        apps: Mapping[str, Application],
    ) -> None:
        doing = {(r.vehicle, r.task_id) for r in held}
        for body in bodies:
            for reservation in held:
                if reservation.vehicle == body.node_id:
                    continue
                key = (body.name, reservation.key)
                inside = _within(body, reservation.box, reservation.band)
                before = self._where.get(key)
                if before is None:  # the reservation is new: was the body there already?
                    now = "present" if inside else "out"
                    self.present_at_reservation += inside
                elif before == "out" and inside:
                    entry = _entry(body, reservation, now_s, apps)
                    entry["same_task"] = (body.node_id, reservation.task_id) in doing
                    self.intrusion_log.append(entry)
                    now = "same" if entry["same_task"] else "in"  # "same": its seconds apart
                    if entry["same_task"]:
                        self.same_task_entries += 1
                    else:
                        self.intrusions.entries += 1
                elif before == "in" and inside:
                    now = "in"
                    self.intrusions.seconds += dt_s
                else:
                    now = before if inside else "out"
                self._where[key] = now

    def _no_go(self, bodies: list[Body], dt_s: float) -> None:
        for body in bodies:
            for zone in self.settings.no_go:
                key = (body.name, zone.name)
                inside = _within(body, zone.box, zone.band)
                if inside and not self._inside.get(key, False):
                    self.no_go.entries += 1
                if inside:
                    self.no_go.seconds += dt_s
                self._inside[key] = inside

    def _overlapping(self, held: list[Reservation], now_s: float) -> None:
        now_pairs: dict[tuple[int, int], list[str]] = {}
        for a, b in itertools.combinations(sorted(held), 2):
            if a.vehicle != b.vehicle and a.box.overlaps(b.box) and a.band.overlaps(b.band):
                first, second = sorted((a, b), key=lambda r: r.vehicle)
                pair = (first.vehicle, second.vehicle)
                now_pairs[pair] = [str(first.task_id), str(second.task_id)]
        for pair in set(now_pairs) - set(self._open_overlaps):
            episode = {
                "vehicles": list(pair),
                "tasks": now_pairs[pair],
                "same_task": len(set(now_pairs[pair])) == 1,
                "from_s": round(now_s, 1),
                "to_s": None,
            }
            self._open_overlaps[pair] = episode
            self.overlaps.append(episode)
        for pair in set(self._open_overlaps) - set(now_pairs):
            self._open_overlaps.pop(pair)["to_s"] = round(now_s, 1)

    def summary(self) -> dict[str, Any]:
        """The ``waterspace`` section of the report."""
        totals: dict[str, int] = {}
        for counts in self._counts.values():
            for key, value in counts.items():
                totals[key] = totals.get(key, 0) + value
        return {
            "enabled": self.enabled,
            "reservations": {
                "made": totals.get("made", 0),
                "implicit": totals.get("implicit", 0),
                "messages_sent": totals.get("sent", 0),
                "renewed": totals.get("renewed", 0),
                "released": totals.get("released", 0),
                "expired": totals.get("expired", 0),
                "conflicts_resolved": totals.get("resolved", 0),
                "starts_refused": totals.get("blocked", 0),
                "transits_rerouted": totals.get("rerouted", 0),
            },
            "intrusions": {
                "count": self.intrusions.entries,
                "seconds": round(self.intrusions.seconds, 1),
                "present_at_reservation": self.present_at_reservation,
                "same_task": self.same_task_entries,
                "entries": [dict(e) for e in self.intrusion_log],
            },
            "no_go_violations": {
                "count": self.no_go.entries,
                "seconds": round(self.no_go.seconds, 1),
            },
            "overlapping_reservations": [dict(e) for e in self.overlaps],
            "overlap_after_heal_s": self.overlap_after_heal_s(),
            "same_task_overlap_after_heal_s": self.overlap_after_heal_s(same_task=True),
            "separation": [
                {
                    "pair": f"{a}/{b}",
                    "min_horizontal_m": _finite(pair.min_horizontal_m),
                    "min_vertical_m": _finite(pair.min_vertical_m),
                    "vertical_at_closest_m": _finite(pair.vertical_at_closest_m),
                }
                for (a, b), pair in sorted(self.pairs.items())
            ],
        }

    def overlap_after_heal_s(
        self, end_s: float | None = None, *, same_task: bool = False
    ) -> float | None:
        """The longest an overlap of two vehicles' water for different tasks (``same_task``:
        for one task both claimed) lasted past the heal of a partition before it (None: no
        partition); one still open counts to ``end_s`` (default: the last sample)."""
        if not self.heals_s:
            return None
        last_s = self._last_s if end_s is None else end_s
        longest = 0.0
        for episode in self.overlaps:
            if episode["same_task"] != same_task:
                continue
            until_s = episode["to_s"] if episode["to_s"] is not None else last_s
            heals = [h for h in self.heals_s if h <= (until_s if until_s is not None else h)]
            if heals and until_s is not None:
                longest = max(longest, until_s - max(episode["from_s"], max(heals)))
        return round(longest, 1)


def _entry(
    body: Body, reservation: Reservation, now_s: float, apps: Mapping[str, Application]
) -> dict[str, Any]:
    """An intrusion, with the reservation as the intruder's instance knew it (None: unknown)."""
    known: list[float] | None = None
    for app in apps.values():
        if app.waterspace is None or all(a.vehicle_id != body.node_id for a in app.agents):
            continue
        for seen in app.waterspace.live(now_s, exclude=(body.node_id,)):
            if seen.key == reservation.key:
                known = [seen.band.top_m, seen.band.bottom_m]
    return {
        "vehicle": body.node_id,
        "into": reservation.vehicle,
        "task": str(reservation.task_id),
        "at_s": round(now_s, 1),
        "band": [reservation.band.top_m, reservation.band.bottom_m],
        "band_known_to_intruder": known,
    }


def _within(body: Body, box: Box, band: DepthBand) -> bool:
    return box.contains((body.east_m, body.north_m)) and band.contains(body.depth_m)


def _finite(value: float) -> float | None:
    return round(value, 1) if math.isfinite(value) else None


def watch_for(scenario: Scenario) -> WaterspaceWatch | None:
    """The watch of a scenario with a ``waterspace`` section (None without one)."""
    if scenario.waterspace is None:
        return None
    settings = scenario.waterspace.settings
    heals = tuple(
        sorted(f.end_s for f in scenario.faults if f.kind == "partition" and f.end_s is not None)
    )
    return WaterspaceWatch(settings, enabled=settings.enabled, heals_s=heals)


def bodies(nodes: Iterable[SimNode]) -> list[Body]:
    """The true places of the scenario's vehicles (gateways left out: they hold no water)."""
    out = []
    for node in nodes:
        if node.vehicle is None or node.config.role == "gateway":
            continue
        state = node.vehicle.state
        out.append(
            Body(node.config.name, node.config.node_id, state.east_m, state.north_m, state.depth_m)
        )
    return out

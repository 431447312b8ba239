"""The ``waterspace`` section of an instance configuration (and of a scenario), read with
:mod:`d2caf.validation`: every problem with its key path.

Shape (every key optional)::

    waterspace:
      enabled: true            # reserve, screen starts and route around the others' water
      margin_m: 15             # added around a plan's bounding box
      band_half_m: 3           # added above and below the plan's depths
      renew_periods: 30        # read, no longer used (nothing is renewed by message)
      lifetime_periods: 12     # expired: its vehicle unheard for 12 status periods
      depth_by_task_type: {survey: 20, reacquire: 10}   # the squad's usual depths: no message
      window_guard_s: 300
      depth_limits: {min_depth_m: 0, max_depth_m: 100}
      no_go:
        - {name: pipeline, east_min_m: -20, north_min_m: -100, east_max_m: 20, north_max_m: -15}
        - {name: wreck, east_min_m: 900, north_min_m: 40, east_max_m: 960, north_max_m: 90,
           top_m: 20, bottom_m: 40}
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from d2caf.errors import ConfigError, UsageError
from d2caf.validation import Boolean, MappingOf, Real, Text
from d2caf.validation.node import Node
from d2caf.waterspace import NoGoZone, Waterspace, WaterspaceSettings
from d2caf.waterspace_geometry import Box, DepthBand

__all__ = [
    "WATERSPACE_KEYS",
    "add_no_go",
    "check_waterspace",
    "read_waterspace",
    "waterspace_document",
    "zone_document",
]

WATERSPACE_KEYS = frozenset(
    {
        "enabled",
        "margin_m",
        "band_half_m",
        "renew_periods",
        "lifetime_periods",
        "window_guard_s",
        "depth_limits",
        "no_go",
        "depth_by_task_type",
    }
)
_ZONE_KEYS = frozenset(
    {"name", "east_min_m", "north_min_m", "east_max_m", "north_max_m", "top_m", "bottom_m"}
)
_AT_LEAST_0 = Real(at_least=0)
_POSITIVE = Real(above=0)
_ANY = Real()


def read_waterspace(node: Node) -> WaterspaceSettings:
    """The settings of a ``waterspace`` node (absent: the defaults, enabled); problems are
    reported on the node's document."""
    doc = node.mapping(known=WATERSPACE_KEYS)
    default = WaterspaceSettings()
    limits = doc["depth_limits"].mapping(known={"min_depth_m", "max_depth_m"})
    min_depth = limits["min_depth_m"].read(_AT_LEAST_0, default=default.min_depth_m)
    max_depth = limits["max_depth_m"].read(_AT_LEAST_0, default=default.max_depth_m)
    if max_depth < min_depth:
        limits["max_depth_m"].fail(f"{max_depth} is shallower than min_depth_m {min_depth}")
    zones = tuple(_zone(item, index) for index, item in enumerate(doc["no_go"].elements()))
    names = [zone.name for zone in zones if zone is not None]
    for name in sorted({n for n in names if names.count(n) > 1}):
        doc["no_go"].fail(f"zone name {name!r} is used twice")
    depths = doc["depth_by_task_type"].read(MappingOf(_AT_LEAST_0), default={})
    return WaterspaceSettings(
        enabled=doc["enabled"].read(Boolean(), default=default.enabled),
        margin_m=doc["margin_m"].read(_AT_LEAST_0, default=default.margin_m),
        band_half_m=doc["band_half_m"].read(_AT_LEAST_0, default=default.band_half_m),
        renew_periods=doc["renew_periods"].read(_POSITIVE, default=default.renew_periods),
        lifetime_periods=doc["lifetime_periods"].read(_POSITIVE, default=default.lifetime_periods),
        window_guard_s=doc["window_guard_s"].read(_AT_LEAST_0, default=default.window_guard_s),
        no_go=tuple(zone for zone in zones if zone is not None),
        min_depth_m=min_depth,
        max_depth_m=max(max_depth, min_depth),
        depth_by_task_type=tuple(sorted(depths.items())),
    )


def _zone(node: Node, index: int) -> NoGoZone | None:
    doc = node.mapping(known=_ZONE_KEYS, required=True)
    name = doc["name"].read(Text(), default=f"no_go[{index}]")
    bounds = [
        doc[key].read(_ANY) for key in ("east_min_m", "north_min_m", "east_max_m", "north_max_m")
    ]
    top = doc["top_m"].read(_AT_LEAST_0, default=0.0)
    bottom = doc["bottom_m"].read(_AT_LEAST_0, default=11000.0)
    try:
        return NoGoZone(name, Box(*bounds), DepthBand(top, bottom))
    except UsageError as exc:
        node.fail(str(exc))
        return None


def waterspace_document(settings: WaterspaceSettings) -> dict[str, Any]:
    """The configuration section that reads back as ``settings`` (the simulator writes it into
    each instance's configuration)."""
    return {
        "enabled": settings.enabled,
        "margin_m": settings.margin_m,
        "band_half_m": settings.band_half_m,
        "renew_periods": settings.renew_periods,
        "lifetime_periods": settings.lifetime_periods,
        "window_guard_s": settings.window_guard_s,
        "depth_limits": {"min_depth_m": settings.min_depth_m, "max_depth_m": settings.max_depth_m},
        "no_go": [zone_document(zone) for zone in settings.no_go],
        "depth_by_task_type": dict(settings.depth_by_task_type),
    }


def zone_document(zone: NoGoZone) -> dict[str, Any]:
    """One ``no_go`` entry."""
    return {
        "name": zone.name,
        "east_min_m": zone.box.east_min_m,
        "north_min_m": zone.box.north_min_m,
        "east_max_m": zone.box.east_max_m,
        "north_max_m": zone.box.north_max_m,
        "top_m": zone.band.top_m,
        "bottom_m": zone.band.bottom_m,
    }


def add_no_go(waterspace: Waterspace, document: object) -> NoGoZone:
    """An operator's new no-go zone (a ``no_go`` entry) for this instance's plans from now on;
    ``UsageError`` naming what is wrong, or a name already used. Not sent to the squad, and
    not kept over a restart: zones for good belong in the configuration."""
    node = Node.root(document)
    zone = _zone(node, len(waterspace.settings.no_go))
    node.problems.raise_if_any(UsageError)
    assert zone is not None  # no problem reported: a zone was made
    if any(known.name == zone.name for known in waterspace.settings.no_go):
        raise UsageError(f"name: a no-go zone {zone.name!r} is known already")
    waterspace.settings = replace(waterspace.settings, no_go=(*waterspace.settings.no_go, zone))
    return zone


def check_waterspace(document: object, source: str) -> WaterspaceSettings:
    """Read a bare ``waterspace`` document; one ``ConfigError`` listing every problem."""
    node = Node.root(document, source)
    settings = read_waterspace(node)
    node.problems.raise_if_any(ConfigError)
    return settings

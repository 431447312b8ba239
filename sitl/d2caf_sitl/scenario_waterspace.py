"""The ``waterspace`` section of a scenario: the instances' waterspace settings (the keys of
:mod:`d2caf.waterspace_config`, written into each instance's configuration) and the depth each
role flies at (``depth_by_role``), so that survey and reacquisition vehicles can work in
different depth bands::

    waterspace:
      enabled: true
      depth_by_role: {survey: 20, reacquire: 10}
      no_go: [{name: cable, east_min_m: -20, north_min_m: -100, east_max_m: 20, north_max_m: -15}]

A scenario without the section runs without waterspace management and without its measures in
the report; ``enabled: false`` keeps the measures (separation, no-go violations) and turns the
management off, for comparison.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from d2caf.validation import MappingOf, Real
from d2caf.validation.node import Node
from d2caf.waterspace import WaterspaceSettings
from d2caf.waterspace_config import WATERSPACE_KEYS, read_waterspace, waterspace_document

__all__ = ["ScenarioWaterspace", "read_scenario_waterspace"]

_ROLES = ("survey", "reacquire")


@dataclass(frozen=True)
class ScenarioWaterspace:
    """A scenario's waterspace: the instances' settings and the depth of each role's plans."""

    settings: WaterspaceSettings
    depth_by_role: Mapping[str, float] = field(default_factory=dict)

    def depth_for(self, role: str, default_m: float) -> float:
        return float(self.depth_by_role.get(role, default_m))

    def instance_section(self) -> dict[str, Any]:
        """The ``waterspace`` section of each instance's configuration."""
        return waterspace_document(self.settings)


def read_scenario_waterspace(node: Node) -> ScenarioWaterspace | None:
    """The section at ``node`` (None when absent); problems are reported on its document."""
    if not node.given:
        return None
    node.mapping(known={*WATERSPACE_KEYS, "depth_by_role"})
    value = node.value
    inner = (
        {k: v for k, v in value.items() if k != "depth_by_role"}
        if isinstance(value, Mapping)
        else value
    )
    settings = read_waterspace(node.with_value(inner))
    roles = node["depth_by_role"]
    depths = roles.read(MappingOf(Real(at_least=0)), default={})
    for role in depths:
        if role not in _ROLES:
            roles.at(role, None).fail(f"unknown role; known: {', '.join(_ROLES)}")
    return ScenarioWaterspace(settings, dict(depths))

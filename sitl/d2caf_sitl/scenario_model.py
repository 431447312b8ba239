"""What a validated scenario is: its vehicles, their start poses, the world and the channel.

:func:`d2caf_sitl.scenario.load_scenario` reads a scenario document into these
(:mod:`d2caf_sitl.scenario_reader`); the simulator (:class:`d2caf_sitl.squad.SquadSimulation`)
and the squad launcher build a run from them.
"""

from __future__ import annotations

import dataclasses
import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from d2caf.errors import ConfigError
from d2caf.validation import Node, Problems
from d2caf_sitl.channel_config import ChannelConfig
from d2caf_sitl.faults import Fault
from d2caf_sitl.mcm_world import McmWorld, ReacquisitionSensor, SurveySonar, WorldArea, WorldObject
from d2caf_sitl.scenario_faults import plan_faults, read_fault
from d2caf_sitl.scenario_waterspace import ScenarioWaterspace
from d2caf_sitl.vehicle import Vehicle, VehicleSpec, VehicleState

__all__ = [
    "ADAPTERS",
    "MODES",
    "ROLES",
    "AdapterKind",
    "Mode",
    "Role",
    "Scenario",
    "StartPose",
    "VehicleConfig",
]

Role = Literal["survey", "reacquire", "gateway"]
AdapterKind = Literal["mavlink", "can", "ccl", "onboard-d2caf"]
Mode = Literal["onboard", "detached"]
ROLES: tuple[Role, ...] = ("survey", "reacquire", "gateway")
ADAPTERS: tuple[AdapterKind, ...] = ("mavlink", "can", "ccl", "onboard-d2caf")
MODES: tuple[Mode, ...] = ("onboard", "detached")


@dataclass(frozen=True)
class StartPose:
    east_m: float = 0.0
    north_m: float = 0.0
    depth_m: float = 0.0
    heading_deg: float = 0.0


@dataclass(frozen=True)
class VehicleConfig:
    """One vehicle of a scenario (validated by :func:`load_scenario`)."""

    name: str
    node_id: int
    role: Role
    capabilities: tuple[str, ...]
    adapter: AdapterKind
    d2caf: Mode
    via: str | None
    speed_mps: float
    start: StartPose
    spec: VehicleSpec | None
    """Kinematics and energy; ``None`` for a moored gateway (speed 0)."""

    @property
    def detached(self) -> bool:
        return self.d2caf == "detached"

    def make_vehicle(self, rng: random.Random | None = None) -> Vehicle | None:
        """A :class:`Vehicle` at the start pose, full battery; ``None`` for a moored gateway.

        ``rng`` draws its navigation error (``None``: perfect navigation, whatever
        ``nav_drift_pct``).
        """
        if self.spec is None:
            return None
        s = self.start
        state = VehicleState(
            east_m=s.east_m,
            north_m=s.north_m,
            depth_m=s.depth_m,
            heading_deg=s.heading_deg,
            energy_wh=self.spec.battery_wh,
        )
        return Vehicle(self.spec, state, rng=rng)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (see the module documentation for the document)."""

    name: str
    seed: int
    duration_s: float
    area: WorldArea
    vehicles: tuple[VehicleConfig, ...]
    channel: ChannelConfig
    objects: tuple[WorldObject, ...] | None = None
    mine_count: int | None = None
    mine_density_per_km2: float | None = None
    clutter_count: int | None = None
    clutter_density_per_km2: float = 0.0
    survey_sonar: Mapping[str, Any] = field(default_factory=dict)
    reacquisition_sensor: Mapping[str, Any] = field(default_factory=dict)
    faults: tuple[Fault, ...] = ()
    """The fault plan (the ``faults`` section), in mission time order."""
    mission: str = "survey"
    """What the operator gives the squad at the start: ``survey`` (one survey task per survey
    vehicle, a strip each) or ``clearance`` (one clearance task of the whole area, which the
    squad decomposes: :mod:`d2caf_sitl.clearance`)."""
    waterspace: ScenarioWaterspace | None = None
    """Waterspace management and its measures (the ``waterspace`` section); None: neither."""
    parallel: bool = False
    """Parallel execution (``allocation: {parallel: true}``): agents hold tasks of concurrent
    types at once (``allocator.parallel`` of every instance)."""
    id_bits: int = 6
    """Width of the instance ids on the squad's links (6: the ``d2caf`` message set, node ids
    1..62; 7: ``d2caf-wide``, 1..126; :mod:`d2caf_sitl.scenario_bounds`)."""

    def vehicle(self, name: str) -> VehicleConfig:
        for v in self.vehicles:
            if v.name == name:
                return v
        raise KeyError(name)

    def build_world(self, rng: random.Random) -> McmWorld:
        """The ground truth: the explicit objects, or objects drawn from ``rng``."""
        if self.objects is not None:
            return McmWorld(self.area, self.objects)
        return McmWorld.populate(
            self.area,
            rng=rng,
            mine_count=self.mine_count,
            mine_density_per_km2=self.mine_density_per_km2 if self.mine_count is None else None,
            clutter_count=self.clutter_count,
            clutter_density_per_km2=self.clutter_density_per_km2,
        )

    def with_faults(
        self, documents: Sequence[Mapping[str, Any]], where: str = "--fault"
    ) -> Scenario:
        """This scenario with more faults (entries of a ``faults`` section), checked together
        with the ones it has; errors name ``where[i]``."""
        problems = Problems()
        added: list[tuple[Fault, str]] = []
        for i, document in enumerate(documents):
            fault = read_fault(Node(document, f"{where}[{i}]", problems), self.vehicles)
            if fault is not None:
                added.append((fault, f"{where}[{i}]"))
        problems.raise_if_any(ConfigError)
        own = [(f, f"faults[{i}]") for i, f in enumerate(self.faults)]
        plan = plan_faults([*own, *added], problems)
        problems.raise_if_any(ConfigError)
        return dataclasses.replace(self, faults=plan)

    def make_sonar(self) -> SurveySonar:
        return SurveySonar(**self.survey_sonar)

    def make_reacquisition_sensor(self) -> ReacquisitionSensor:
        return ReacquisitionSensor(**self.reacquisition_sensor)

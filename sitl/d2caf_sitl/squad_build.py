"""Building a scenario's squad for the simulator: stubs, adapters, instances, stores.

:class:`SquadBuilder` makes, for :class:`~d2caf_sitl.squad.SquadSimulation`:

- per vehicle a :class:`SimNode`: its stub, speaking its real protocol to a real adapter: MAVLink
  bytes (:class:`~d2caf_sitl.mavlink_vehicle.MavlinkVehicle`) through an in-memory byte link, CAN
  frames (:class:`~d2caf_sitl.can_vehicle.CanVehicle`) on a python-can ``virtual`` bus, CCL
  frames over the acoustic channel (:class:`~d2caf_sitl.ccl_vehicle.CclVehicle`) from the
  gateway's agent, which shares the gateway's modem with its d2caf frames;
- one real :class:`~d2caf.app.Application` per vehicle that runs d2caf onboard and per gateway,
  composed from its configuration (:func:`instance_document`) like at sea, with the in-memory
  transport of its node on the channel's :class:`~d2caf.transport.MediumHub`, and the squad's
  worker table (``workers``: every vehicle's task types and cruise speed, which decompositions
  size their children to) as every instance of a squad at sea loads it;
- each instance's world store, which outlives its Application: a :class:`~d2caf.world.MemoryStore`
  kept by the builder (a disk), or a :class:`~d2caf.runtime.sqlite_store.SQLiteStore` in
  ``SquadOptions.store_dir``.

It builds an instance again, on the same store and the same vehicles' command links, when a
killed instance is restarted (:mod:`d2caf_sitl.squad_faults`).
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import can
from pymavlink.dialects.v20 import common as mavlink2

from d2caf.adapter import VehicleAdapter
from d2caf.app import Application
from d2caf.config import parse_config
from d2caf.errors import ConfigError
from d2caf.link.frame_config import ID_BITS
from d2caf.plans import PerformanceModel, PlanParams
from d2caf.runtime.sqlite_store import SQLiteStore
from d2caf.transport import InMemoryTransport, MediumHub, Received, SharedTransport, Transport
from d2caf.worker_table import workers_document
from d2caf.world import MemoryStore, Store
from d2caf_adapters.can import CanAdapter
from d2caf_adapters.detached_ccl import CclAdapter
from d2caf_adapters.links import MemoryByteLink
from d2caf_adapters.mavlink import MavlinkAdapter
from d2caf_sitl.can_vehicle import CanVehicle
from d2caf_sitl.ccl_vehicle import CclVehicle, CclVehicleNode, attach_ccl_vehicle
from d2caf_sitl.channel import AcousticChannel
from d2caf_sitl.clearance import squad_workers
from d2caf_sitl.kernel import Simulation
from d2caf_sitl.mavlink_vehicle import MavlinkVehicle
from d2caf_sitl.scenario import Scenario, VehicleConfig
from d2caf_sitl.scenario_bounds import MESSAGE_SETS
from d2caf_sitl.sim_can_bus import SimCanChannel
from d2caf_sitl.squad_timing import scale_of, scaled_queues, scaled_timing
from d2caf_sitl.vehicle import Vehicle

__all__ = [
    "DATUM",
    "PluginVehicle",
    "SimNode",
    "SquadBuilder",
    "SquadOptions",
    "instance_agents",
    "instance_document",
]

DATUM = (43.0, 6.0)
"""Latitude and longitude of the scenarios' east/north origin (any point at sea would do)."""

_bus_ids = itertools.count(1)

_MAVLINK_INTERVALS_S: dict[int, float] = {
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 1.0,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS: 10.0,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS: 10.0,
    mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 10.0,
    mavlink2.MAVLINK_MSG_ID_MISSION_CURRENT: 2.0,
}
"""Telemetry rates the simulated autopilots are set to (as a GCS would with
MAV_CMD_SET_MESSAGE_INTERVAL): what the adapter needs, not the 5 Hz a pilot's display wants."""


@dataclass(frozen=True)
class SquadOptions:
    """How the squad is run (the scenario says what it is)."""

    allocator: str = "lalliance"
    app_period_s: float = 2.0
    """How often each instance steps (links, managers, agents, allocation)."""
    physics_period_s: float = 1.0
    """How often the stubs advance (kinematics, telemetry) and their links are pumped."""
    sensor_period_s: float = 10.0
    """How often the survey sonar looks at the survey vehicles' tracks."""
    status_period_s: float = 60.0
    """How often each agent announces its vehicle's d2caf.Status."""
    survey_lane_spacing_m: float | None = None
    """Lane spacing of the survey task (default: 1.8 x the sonar's range)."""
    position_log_period_s: float = 60.0
    settle_s: float = 900.0
    """After the last task is done, how long the squad runs on (news of it spreads) before
    the run stops (inf: until the caller stops it or the run's end)."""
    store_dir: Path | None = None
    """Where each instance's SQLite world store goes (``NAME.sqlite``); None: a MemoryStore
    per instance, kept by the simulation so that it outlives a killed instance."""

    def lane_spacing_m(self, scenario: Scenario) -> float:
        """The survey task's lane spacing: the option, else 1.8 x the scenario sonar's range."""
        if self.survey_lane_spacing_m is not None:
            return self.survey_lane_spacing_m
        return 1.8 * scenario.make_sonar().range_m


class PluginVehicle(Protocol):
    """What a ``sim_vehicles`` plugin makes of a scenario's vehicle (see docs/writing-an-adapter.md):
    the vehicle on its command link, moving the simulator's body."""

    adapter_params: Mapping[str, Any]
    """The adapter's entry in the instance configuration (``kind`` aside): what its declared
    parameters need (nothing it names is opened: the simulator supplies the adapter)."""

    def step(self, now_s: float) -> None:
        """Let the vehicle live until ``now_s`` (obey commands, move the body, report)."""

    def make_adapter(self, *, vehicle_id: int, name: str) -> VehicleAdapter:
        """A new adapter on the vehicle's link (at the build and at each restart)."""


@dataclass
class SimNode:
    """One vehicle of the scenario, its stub and how to move it on."""

    config: VehicleConfig
    vehicle: Vehicle | None
    step: Callable[[float], None]
    adapter: VehicleAdapter | None = None
    app: Application | None = None
    """The instance its agent runs in (its own, or the gateway's); None while it is dead."""
    agent_name: str = ""
    instance: str = ""
    """The name of that instance."""
    link: MemoryByteLink | None = None
    """MAVLink: the adapter's end of the byte link (a new one after a restart)."""
    bus: can.BusABC | None = None
    """CAN: the adapter's bus (a new one after a restart)."""
    make_adapter: Callable[[], VehicleAdapter | None] = lambda: None
    """A new adapter on the vehicle's command link (at the build and at each restart)."""
    cut: bool = False
    """The command link is cut: nothing passes between adapter and vehicle."""


class SquadBuilder:
    """Makes the nodes and instances of a scenario's squad on one simulation (see the module)."""

    def __init__(
        self,
        scenario: Scenario,
        options: SquadOptions,
        sim: Simulation,
        channel: AcousticChannel,
        hub: MediumHub,
        *,
        frame_bytes: int,
        dwell_s: float,
    ) -> None:
        self.scenario = scenario
        self.options = options
        self.sim = sim
        self.channel = channel
        self.hub = hub
        self.frame_bytes = frame_bytes
        self.dwell_s = dwell_s
        self.lane_spacing_m = options.lane_spacing_m(scenario)
        self.stores: dict[str, Store] = {}
        self.plugin_params: dict[str, dict[str, Any]] = {}
        """A plugin vehicle's adapter entry, by vehicle name (for its instance's document)."""
        """Each instance's world store, by instance name (it outlives a killed instance)."""
        self.transports: dict[str, InMemoryTransport] = {}
        """Each instance's transport on the hub: its modem, which a kill does not remove."""
        self.configs: dict[str, VehicleConfig] = {}
        """Each instance's vehicle (a gateway, or the vehicle with d2caf onboard)."""
        self._bus_channel = f"d2caf-sim-{next(_bus_ids)}"
        self._buses: list[can.BusABC] = []

    def build(self) -> tuple[dict[str, SimNode], dict[str, Application]]:
        """Every vehicle's node and every instance (gateways first), each on its transport."""
        scenario = self.scenario
        gateways = {v.name: v for v in scenario.vehicles if v.role == "gateway"}
        nodes = {c.name: self.vehicle_node(c) for c in scenario.vehicles if c.role != "gateway"}
        shared: dict[str, SharedTransport] = {}
        for name, gateway in gateways.items():
            transport = self.hub.transport(gateway.node_id, name=f"acoustic-{gateway.node_id}")
            self.transports[name] = transport
            self.configs[name] = gateway
            self.channel.set_position(
                gateway.node_id, gateway.start.east_m, gateway.start.north_m, gateway.start.depth_m
            )
            shared[name] = SharedTransport(transport)
        for node in nodes.values():
            config = node.config
            if config.detached:
                assert config.via is not None
                node.adapter = self.ccl_adapter(config, shared[config.via], gateways[config.via])
        apps: dict[str, Application] = {}
        for name in gateways:
            apps[name] = self.gateway_app(name, shared[name], nodes)
        for node in nodes.values():
            config = node.config
            if config.detached:
                continue
            transport = self.hub.transport(config.node_id, name=f"acoustic-{config.node_id}")
            self.transports[config.name] = transport
            self.configs[config.name] = config
            apps[config.name] = self.onboard_app(node, transport)
        return nodes, apps

    # -- instances ------------------------------------------------------------------------------
    def gateway_app(
        self, name: str, shared: SharedTransport, nodes: dict[str, SimNode]
    ) -> Application:
        """The gateway's instance, with the agents of the detached vehicles it tasks."""
        detached = [n for n in nodes.values() if n.config.via == name]
        view = shared.view("d2caf", lambda received: True)
        app = self.app(self.configs[name], view, [(n.config, n.adapter) for n in detached])
        for n in detached:
            n.app, n.agent_name, n.instance = app, n.config.name, name
        return app

    def onboard_app(self, node: SimNode, transport: Transport) -> Application:
        """The instance of a vehicle with d2caf onboard, its agent on the node's adapter."""
        app = self.app(node.config, transport, [(node.config, node.adapter)])
        node.app, node.agent_name, node.instance = app, node.config.name, node.config.name
        return app

    def app(
        self,
        config: VehicleConfig,
        transport: Transport,
        agents: list[tuple[VehicleConfig, VehicleAdapter | None]],
    ) -> Application:
        document = instance_document(
            config,
            [agent for agent, _ in agents],
            self.options,
            frame_bytes=self.frame_bytes,
            adapter_params=self.plugin_params,
            id_bits=self.scenario.id_bits,
            slot_gap_s=slot_gap_s(self.scenario, config.node_id),
        )
        if self.scenario.waterspace is not None:
            document["waterspace"] = self.scenario.waterspace.instance_section()
        document["workers"] = workers_document(squad_workers(self.scenario))
        if self.scenario.parallel:
            document["allocator"]["parallel"] = True
        instance = parse_config(document, f"scenario {self.scenario.name}: {config.name}")
        adapters = {agent.name: adapter for agent, adapter in agents if adapter is not None}
        return Application.build(
            instance,
            transports={"acoustic": transport},
            store=self.store(config.name),
            adapters=adapters,
        )

    def store(self, name: str) -> Store:
        """The instance's world store: the one it had before a restart, else a new one."""
        store = self.stores.get(name)
        if store is None:
            directory = self.options.store_dir
            if directory is None:
                store = MemoryStore()
            else:
                directory.mkdir(parents=True, exist_ok=True)
                store = SQLiteStore(directory / f"{name}.sqlite")
            self.stores[name] = store
        return store

    def close(self) -> None:
        """Shut the stubs' CAN buses (the instances close their adapters themselves)."""
        for bus in self._buses:
            bus.shutdown()
        self._buses.clear()

    # -- vehicles -------------------------------------------------------------------------------
    def _models(self, config: VehicleConfig) -> tuple[PerformanceModel, PlanParams]:
        spec = config.spec
        assert spec is not None
        model = PerformanceModel(spec.cruise_speed_mps, spec.hotel_w, spec.propulsion_w)
        plan = PlanParams(survey_lane_spacing_m=self.lane_spacing_m, reacquire_dwell_s=self.dwell_s)
        if self.scenario.waterspace is not None:  # roles may work in depth bands of their own
            depth_m = self.scenario.waterspace.depth_for(config.role, plan.depth_m)
            plan = dataclasses.replace(plan, depth_m=depth_m)
        return model, plan

    def vehicle_node(self, config: VehicleConfig) -> SimNode:
        """A vehicle's stub and, for MAVLink and CAN, its adapter (CCL's is the gateway's)."""
        vehicle = config.make_vehicle(rng=self.sim.rng(f"nav:{config.name}"))
        assert vehicle is not None
        if config.adapter == "mavlink":
            return self._mavlink_node(config, vehicle)
        if config.adapter == "can":
            return self._can_node(config, vehicle)
        if config.adapter == "ccl":
            gateway = self.scenario.vehicle(config.via) if config.via else None
            ccl = CclVehicle(
                config.node_id, vehicle=vehicle, datum_lat_deg=DATUM[0], datum_lon_deg=DATUM[1]
            )
            sources = frozenset({gateway.node_id}) if gateway is not None else None
            ccl_node: CclVehicleNode = attach_ccl_vehicle(self.hub, ccl, accept_sources=sources)
            return SimNode(config, vehicle, ccl_node.step)
        return self._plugin_node(config, vehicle)

    def _plugin_node(self, config: VehicleConfig, vehicle: Vehicle) -> SimNode:
        """A vehicle on an adapter plugin: its ``sim_vehicles`` plugin simulates the vehicle
        (moving the simulator's body) and makes the adapters on its link."""
        from d2caf.plugins import registry

        if config.adapter not in registry.keys("sim_vehicles"):
            raise ConfigError(f"vehicle {config.name}: adapter {config.adapter!r} has no stub")
        stub: PluginVehicle = registry.load("sim_vehicles", config.adapter)(config, vehicle)
        self.plugin_params[config.name] = dict(stub.adapter_params)
        node = SimNode(config, vehicle, stub.step)

        def plugin_adapter() -> VehicleAdapter:
            return stub.make_adapter(vehicle_id=config.node_id, name=config.name)

        node.make_adapter = plugin_adapter
        node.adapter = plugin_adapter()
        return node

    def _mavlink_node(self, config: VehicleConfig, vehicle: Vehicle) -> SimNode:
        model, plan = self._models(config)
        stub = MavlinkVehicle(
            config.node_id,
            datum_lat_deg=DATUM[0],
            datum_lon_deg=DATUM[1],
            vehicle=vehicle,
            intervals_s=_MAVLINK_INTERVALS_S,
        )
        node = SimNode(config, vehicle, lambda now_s: None)

        def step_mavlink(now_s: float) -> None:
            frames = stub.tick(now_s)
            if node.link is not None:  # none while its instance is dead: heard by no one
                node.link.deliver(frames)

        def mavlink_adapter() -> VehicleAdapter:
            link = MemoryByteLink(lambda data: stub.receive(data, self.sim.now_s))
            link.cut = node.cut
            node.link = link
            return MavlinkAdapter(
                link,
                vehicle_id=config.node_id,
                name=config.name,
                target_system=config.node_id,
                datum_lat_deg=DATUM[0],
                datum_lon_deg=DATUM[1],
                capabilities=frozenset(config.capabilities),
                performance=model,
                plan=plan,
                battery_wh=vehicle.spec.battery_wh,
            )

        node.step, node.make_adapter = step_mavlink, mavlink_adapter
        node.adapter = mavlink_adapter()
        return node

    def _can_node(self, config: VehicleConfig, vehicle: Vehicle) -> SimNode:
        model, plan = self._models(config)
        channel = SimCanChannel(f"{self._bus_channel}-{config.node_id}")
        vehicle_bus = channel.bus()
        stub = CanVehicle(vehicle_bus, vehicle=vehicle, nav_hz=1.0, power_hz=0.2, guidance_hz=1.0)
        self._buses.append(vehicle_bus)
        node = SimNode(config, vehicle, lambda now_s: None)

        def can_adapter() -> VehicleAdapter:
            adapter_bus = channel.bus()
            node.bus = adapter_bus
            return CanAdapter(
                adapter_bus,
                owns_bus=True,
                vehicle_id=config.node_id,
                name=config.name,
                capabilities=frozenset(config.capabilities),
                performance=model,
                plan=plan,
                battery_wh=vehicle.spec.battery_wh,
            )

        def step_can(now_s: float) -> None:
            if not node.cut:
                stub.service(now_s)
                return
            # the link is cut: the vehicle goes on, no frame passes either way
            while vehicle_bus.recv(timeout=0.0) is not None:
                pass
            stub.tick(now_s)

        node.step, node.make_adapter = step_can, can_adapter
        node.adapter = can_adapter()
        return node

    def ccl_adapter(
        self, config: VehicleConfig, shared: SharedTransport, gateway: VehicleConfig
    ) -> VehicleAdapter:
        """The agent's adapter of a detached vehicle: CCL on the gateway's modem."""
        model, plan = self._models(config)
        node_id = config.node_id

        def from_vehicle(received: Received) -> bool:
            return received.source == node_id

        return CclAdapter(
            shared.view(f"ccl-{node_id}", from_vehicle),
            vehicle_id=node_id,
            name=config.name,
            vehicle_node=node_id,
            datum_lat_deg=DATUM[0],
            datum_lon_deg=DATUM[1],
            capabilities=frozenset(config.capabilities),
            performance=model,
            plan=plan,
            battery_wh=config.spec.battery_wh if config.spec is not None else None,
        )


def instance_document(
    config: VehicleConfig,
    agents: Sequence[VehicleConfig],
    options: SquadOptions,
    *,
    frame_bytes: int,
    adapter_params: Mapping[str, Mapping[str, Any]] | None = None,
    id_bits: int = ID_BITS,
    slot_gap_s: float | None = None,
) -> dict[str, Any]:
    """The instance configuration document of ``config`` (a vehicle with d2caf onboard, or a
    gateway) acting for ``agents``: in-memory store, a ``broker`` acoustic stream whose transport
    the caller supplies or completes (the simulator's hub, or the channel broker's endpoint),
    its frames and message set of ``id_bits``-bit ids (the scenario's), and its durations
    stretched to ``slot_gap_s``, the longest wait for its TDMA slot (:mod:`d2caf_sitl.squad_timing`)."""
    message_set = MESSAGE_SETS[id_bits]
    frame: dict[str, Any] = {"frame_bytes": frame_bytes}
    if id_bits != ID_BITS:
        frame["id_bits"] = id_bits
    document: dict[str, Any] = {
        "instance": {"id": config.node_id, "name": config.name},
        "message_sets": [message_set],
        "task_dictionary": "mcm",
        "world": {"store": "memory"},
        "status_period_s": options.status_period_s,
        "streams": {
            "acoustic": {
                "transport": {"kind": "broker", "endpoint": "inproc://replaced-by-the-caller"},
                "message_set": message_set,
                "frame": frame,
                "queues": {
                    "d2caf.Task": {"priority": 4, "ttl_s": 3600, "ack": True},
                    "d2caf.TaskUpdate": {"priority": 3, "ttl_s": 900},
                    "d2caf.Status": {"priority": 1, "ttl_s": 120, "max_queued": 1},
                    "d2caf.Sync": {"priority": 5, "ttl_s": 60, "max_queued": 1},
                },
            }
        },
        "agents": [
            {
                "name": agent.name,
                "vehicle_id": agent.node_id,
                "adapter": _supplied_adapter(agent, config, adapter_params or {}),
            }
            for agent in agents
        ],
        "allocator": {"kind": options.allocator},
    }
    document.update(scaled_timing(options.status_period_s, slot_gap_s))
    scale = scale_of(options.status_period_s, slot_gap_s)
    if scale != 1.0:
        stream = document["streams"]["acoustic"]
        stream["queues"] = scaled_queues(stream["queues"], scale)
    return document


def slot_gap_s(scenario: Scenario, node_id: int) -> float | None:
    """The longest wait of a node for its TDMA slot (None: no schedule, or no slot)."""
    tdma = scenario.channel.tdma
    return tdma.longest_gap_s(node_id) if tdma is not None and node_id in tdma.order else None


def _supplied_adapter(
    agent: VehicleConfig, owner: VehicleConfig, plugins: Mapping[str, Mapping[str, Any]]
) -> dict[str, Any]:
    """The agent's adapter entry: the caller supplies the adapter, so its parameters only have
    to satisfy the plugin's declared ones (nothing they name is opened)."""
    datum = {"datum_lat_deg": DATUM[0], "datum_lon_deg": DATUM[1]}
    supplied: dict[str, dict[str, Any]] = {
        "mavlink": {"url": "udpin:replaced-by-the-caller:0", **datum},
        "can": {"interface": "replaced-by-the-caller"},
        "ccl": {
            "transport": {"kind": "broker", "endpoint": "inproc://replaced-by-the-caller"},
            "gateway_node": owner.node_id,
            "vehicle_node": agent.node_id,
            **datum,
        },
    }
    if agent.name in plugins:  # an adapter plugin: what its sim_vehicles stub says
        return {**plugins[agent.name], "kind": agent.adapter}
    return {"kind": agent.adapter, **supplied.get(agent.adapter, {})}


def instance_agents(scenario: Scenario) -> dict[str, list[VehicleConfig]]:
    """Every d2caf instance of a scenario by name, with the vehicles its agents act for: a
    gateway for its detached vehicles, then each vehicle with d2caf onboard for itself."""
    instances: dict[str, list[VehicleConfig]] = {}
    for gateway in scenario.vehicles:
        if gateway.role == "gateway":
            instances[gateway.name] = [
                v for v in scenario.vehicles if v.role != "gateway" and v.via == gateway.name
            ]
    for vehicle in scenario.vehicles:
        if vehicle.role != "gateway" and not vehicle.detached:
            instances[vehicle.name] = [vehicle]
    return instances

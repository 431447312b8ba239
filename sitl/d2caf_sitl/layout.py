"""The layout of a squad of processes (``d2caf squad``): a scenario -> the processes to start and
the files they read. Pure: no file is written, no port probed, no clock read (the caller gives
the ports, the clock's epoch and the work directory; :func:`d2caf_sitl.launcher.layout_squad`
does the I/O).

One process each for: the channel broker (:mod:`d2caf_sitl.broker`, the acoustic model between
processes), every d2caf instance (each vehicle with d2caf onboard, each gateway, and a topside
with no agent), every MAVLink vehicle stub (UDP), every CAN vehicle stub (python-can
``udp_multicast``), the CCL vehicle (a broker node, ``ccl-vehicle``) and the MCM world
(:mod:`d2caf_sitl.world_process`). The instance configurations are the simulator's
(:func:`d2caf_sitl.squad_build.instance_document`) completed for processes: a SQLite store in
the work directory, the squad's worker table (``workers``, which decompositions size their
children to), the broker's endpoint and the start position, the adapters' connections, and
an operator interface (JSON-RPC on loopback, ``allow_unauthenticated_writes``: the world process
injects the contacts' tasks).

Time: every process runs on one mission clock, ``epoch + (wall - epoch) * time_scale``. At scale
1 an instance is ``d2caf run CONFIG``; faster, it is ``python -m d2caf_sitl.launcher instance
CONFIG --time-scale N --epoch E``, the same runner on the scaled clock (``d2caf run`` has no clock
option). The stubs take ``--time-scale``; MAVLink's heartbeats stay 1 Hz of wall time, so the
adapters' link timeouts are scaled to match. The broker's channel time is the mission clock less
the epoch (``--epoch``), so that its TDMA slots are the instances' (``origin_s``: the epoch):
each instance's stream, a broker transport or a modem link, builds its frames when its slot
opens, as in the simulator.

Simplifications, also in the report's ``processes.notes``: the gateway's CCL modem and the
topside are broker nodes of their own (a ZeroMQ identity per node), each with a TDMA slot
appended to the scenario's order; the stubs' batteries and power draws are the stubs' defaults
(their CLIs take only the speed), which the energy figures use.

With ``modem="micromodem"`` (``d2caf squad --modem micromodem``) every instance's acoustic
stream goes through an emulated Micro-Modem of its own, as at sea: one more process per
instance (``modem-NAME``, :mod:`d2caf_sitl.micromodem_process`, started after the broker and
before the instances) serves the modem on a pseudo-terminal (``WORKDIR/NAME.tty``) and is the
broker node in the instance's place, and the instance's stream is a ``micromodem`` transport on
that pseudo-terminal, its cycles in the channel's TDMA slots (:mod:`d2caf_sitl.micromodem_squad`).
A gateway's CCL adapter shares the gateway's modem (``share:``): no CCL node of its own, no
extra slot. The CCL vehicle stays a plain broker node (its modem is not emulated).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from d2caf.errors import ConfigError
from d2caf.geo import local_to_latlon
from d2caf.worker_table import workers_document
from d2caf_sitl.channel import AcousticChannel
from d2caf_sitl.clearance import squad_workers
from d2caf_sitl.micromodem_squad import emulator_argv, use_micromodem
from d2caf_sitl.scenario import Scenario, VehicleConfig
from d2caf_sitl.squad_build import (
    DATUM,
    SquadOptions,
    instance_agents,
    instance_document,
    slot_gap_s,
)
from d2caf_sitl.vehicle import VehicleSpec

__all__ = ["MODEMS", "ProcessSpec", "SquadLayout", "plan_squad"]

MODEMS = ("micromodem",)
"""The modems a squad's acoustic streams can go through (``d2caf squad --modem``)."""

_START_ORDER = ("broker", "modem", "instance", "stub", "world")

WORLD_POLL_S = 0.25
"""How often (wall seconds) the world process polls the instances."""


@dataclass
class ProcessSpec:
    """One child process: its command, and what it is."""

    name: str
    argv: list[str]
    kind: str  # broker | modem | instance | stub | world
    node: int | None = None
    rpc: str | None = None
    config: Path | None = None


@dataclass
class SquadLayout:
    """The processes of a squad and the files they read (:func:`plan_squad`)."""

    scenario: Scenario
    scenario_path: Path
    workdir: Path
    time_scale: float
    epoch: float
    broker: str
    options: SquadOptions = field(default_factory=SquadOptions)
    processes: dict[str, ProcessSpec] = field(default_factory=dict)
    """In the order they start: broker, modems, instances, stubs, world."""
    files: dict[Path, str] = field(default_factory=dict)
    """What to write before anything starts: path -> text."""
    topside: str = "topside"
    state_path: Path = Path()
    """Where the world process writes what it knows (JSON)."""
    vehicles: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Each vehicle that has a stub: its node, instance, role, adapter, connection."""
    notes: list[str] = field(default_factory=list)
    anchors: dict[int, int] = field(default_factory=dict)
    """Broker nodes that are not scenario vehicles (the topside, the gateways' CCL modems) ->
    the vehicle node whose side of a partition they are on."""
    modem: str | None = None
    """The modem every instance's acoustic stream goes through (None: the broker transport)."""
    modems: dict[str, dict[str, Any]] = field(default_factory=dict)
    """With a modem, each instance's: ``process``, ``address``, ``port`` (its pty), ``rate``."""

    def instances(self) -> list[str]:
        """Every d2caf instance, gateways first, the topside last."""
        return [n for n, p in self.processes.items() if p.kind == "instance"]


def plan_squad(
    scenario: Scenario,
    *,
    scenario_path: Path,
    channel_document: Mapping[str, Any],
    workdir: Path,
    time_scale: float,
    epoch: float,
    ports: Callable[[], int],
    options: SquadOptions | None = None,
    salt: int = 0,
    python: str = sys.executable,
    modem: str | None = None,
) -> SquadLayout:
    """The squad of ``scenario`` as processes. ``channel_document``: the scenario's ``channel``
    section as written (the broker reads it); ``ports``: a free TCP/UDP port on 127.0.0.1 at each
    call; ``salt``: varies the CAN multicast groups between squads on one host; ``modem``: a
    modem of :data:`MODEMS` under every instance's acoustic stream (see the module)."""
    if not time_scale > 0:
        raise ConfigError(f"time_scale: {time_scale!r} is not positive")
    if modem is not None and modem not in MODEMS:
        raise ConfigError(f"--modem: unknown modem {modem!r}; known: {', '.join(MODEMS)}")
    options = options or SquadOptions()
    layout = SquadLayout(
        scenario,
        scenario_path,
        workdir,
        time_scale,
        epoch,
        f"tcp://127.0.0.1:{ports()}",
        options,
        modem=modem,
    )
    _Planner(layout, ports, salt, python).plan(channel_document)
    return layout


class _Planner:
    """Fills a :class:`SquadLayout` (one use)."""

    def __init__(self, layout: SquadLayout, ports: Callable[[], int], salt: int, python: str):
        self.layout = layout
        self.ports = ports
        self.salt = salt
        self.python = python
        scenario = layout.scenario
        rate = AcousticChannel(scenario.channel).modem
        self.frame_bytes = rate.frame_bytes
        self.rate = rate.rate
        self.tdma: dict[str, Any] | None = None
        self.lane_spacing_m = layout.options.lane_spacing_m(scenario)
        self.dwell_s = scenario.make_reacquisition_sensor().dwell_s
        used = {v.node_id for v in scenario.vehicles}
        self.topside_node = max(used) + 1
        self.gateways = {v.name: v for v in scenario.vehicles if v.role == "gateway"}
        relaying = [n for n in self.gateways if any(v.via == n for v in scenario.vehicles)]
        if layout.modem is not None:
            relaying = []  # a gateway's CCL adapter shares its modem
        self.ccl_nodes = {name: self.topside_node + 1 + i for i, name in enumerate(relaying)}
        self.instances: dict[str, dict[str, Any]] = {}

    def plan(self, channel_document: Mapping[str, Any]) -> None:
        layout, scenario = self.layout, self.layout.scenario
        channel_path = self._channel(channel_document)
        anchor = next(iter(self.gateways.values()), scenario.vehicles[0])
        layout.anchors[self.topside_node] = anchor.node_id
        layout.anchors.update({n: self.gateways[g].node_id for g, n in self.ccl_nodes.items()})
        layout.notes.append(
            f"topside is broker node {self.topside_node}; gateway CCL modems are nodes "
            f"{sorted(self.ccl_nodes.values())}; each has a TDMA slot appended"
        )
        if layout.modem is not None:
            layout.notes.append(
                f"every instance's acoustic stream goes through an emulated {layout.modem} on a"
                " pseudo-terminal (process modem-NAME, the broker node in the instance's place);"
                " a gateway's CCL shares its modem; the CCL vehicles are plain broker nodes"
            )
        layout.processes["broker"] = ProcessSpec(
            "broker",
            [
                *[self.python, "-m", "d2caf_sitl.broker", "--bind", layout.broker],
                *["--config", str(channel_path), "--seed", str(scenario.seed)],
                *["--time-scale", str(layout.time_scale), "--epoch", repr(layout.epoch)],
            ],
            "broker",
        )
        for name, agents in instance_agents(scenario).items():
            self._agents_instance(name, agents)
        # the topside: no agent, near the first gateway (or the first vehicle)
        topside = instance_document(
            anchor, [], layout.options, frame_bytes=self.frame_bytes, id_bits=scenario.id_bits
        )
        topside["instance"] = {"id": self.topside_node, "name": layout.topside}
        topside.pop("allocator", None)
        topside.pop("agents", None)
        self._instance(layout.topside, topside, self.topside_node, _position(anchor))
        for vehicle in scenario.vehicles:
            spec = layout.vehicles.get(vehicle.name)
            if spec is not None and vehicle.spec is not None:
                name = f"stub-{vehicle.name}"
                argv = self._stub_argv(vehicle, spec)
                layout.processes[name] = ProcessSpec(name, argv, "stub")
        self._world()
        starts = sorted(layout.processes.values(), key=lambda p: _START_ORDER.index(p.kind))
        layout.processes = {p.name: p for p in starts}

    def _channel(self, document: Mapping[str, Any]) -> Path:
        """The scenario's channel, with a TDMA slot for each broker node that is not a vehicle."""
        scenario = self.layout.scenario
        extra_nodes = [self.topside_node, *self.ccl_nodes.values()]
        channel = dict(document)
        if isinstance(channel.get("tdma"), Mapping):
            tdma = dict(channel["tdma"])
            order = list(tdma.get("order") or sorted(v.node_id for v in scenario.vehicles))
            tdma["order"] = order + [n for n in extra_nodes if n not in order]
            channel["tdma"] = tdma
            self.tdma = tdma
        path = self.layout.workdir / "channel.yaml"
        self.layout.files[path] = yaml.safe_dump(channel, sort_keys=False)
        return path

    def _agents_instance(self, name: str, agents: list[VehicleConfig]) -> None:
        layout = self.layout
        owner = layout.scenario.vehicle(name)
        document = instance_document(
            owner,
            agents,
            layout.options,
            frame_bytes=self.frame_bytes,
            id_bits=layout.scenario.id_bits,
            slot_gap_s=slot_gap_s(layout.scenario, owner.node_id),
        )
        if layout.scenario.waterspace is not None:
            document["waterspace"] = layout.scenario.waterspace.instance_section()
        if layout.scenario.parallel:
            document["allocator"]["parallel"] = True
        for entry, vehicle in zip(document["agents"], agents, strict=True):
            entry["adapter"] = self._adapter(vehicle, owner)
            layout.vehicles.setdefault(vehicle.name, {}).update(
                {
                    "node": vehicle.node_id,
                    "instance": name,
                    "role": vehicle.role,
                    "adapter": vehicle.adapter,
                    "d2caf": vehicle.d2caf,
                    "battery_wh": _stub_battery_wh(vehicle),
                    "place_on_broker": not vehicle.detached,
                }
            )
        self._instance(name, document, owner.node_id, _position(owner))

    def _instance(self, name: str, document: dict[str, Any], node: int, where: list[float]) -> None:
        layout = self.layout
        rpc = f"tcp://127.0.0.1:{self.ports()}"
        document["world"] = {"store": "sqlite", "path": str(layout.workdir / f"{name}.sqlite")}
        document["workers"] = workers_document(squad_workers(layout.scenario))  # the mission's
        if layout.modem is not None:
            self._modem(name, document, node, where)
        else:
            document["streams"]["acoustic"]["transport"] = {
                "kind": "broker",
                "endpoint": layout.broker,
                "position": where,
                "frame_bytes": self.frame_bytes,  # the modem's, as the frame layer's
                **self._slots(),
            }
        document["rpc"] = {"bind": rpc, "allow_unauthenticated_writes": True}
        config = layout.workdir / f"{name}.yaml"
        layout.files[config] = yaml.safe_dump(document, sort_keys=False)
        if layout.time_scale == 1.0:
            argv = [self.python, "-m", "d2caf", "run", str(config)]
        else:
            argv = [self.python, "-m", "d2caf_sitl.launcher", "instance", str(config)]
            argv += ["--time-scale", str(layout.time_scale), "--epoch", repr(layout.epoch)]
        layout.processes[name] = ProcessSpec(name, argv, "instance", node, rpc, config)
        self.instances[name] = {"rpc": rpc, "node": node, "agents": bool(document.get("agents"))}

    def _modem(self, name: str, document: dict[str, Any], node: int, where: list[float]) -> None:
        """Instance ``name``'s emulated modem (a process before it) and its stream on it."""
        layout = self.layout
        port = self._modem_port(name)
        scale = max(1.0, layout.time_scale)
        use_micromodem(
            document,
            node,
            port,
            self.rate,
            tdma=self.tdma,
            tdma_origin_s=layout.epoch,  # the broker's channel time 0 on the mission clock
            # the processes run on the wall clock: a stalled instance is not a silent modem
            heartbeat_timeout_s=max(60.0, 10.0 * scale),
        )
        argv = emulator_argv(
            self.python, node, port, layout.broker, where, drq_timeout_s=max(5.0, scale)
        )
        process = f"modem-{name}"
        layout.processes[process] = ProcessSpec(process, argv, "modem", node)
        layout.modems[name] = {
            "process": process,
            "address": node,
            "port": str(port),
            "rate": self.rate,
        }

    def _slots(self) -> dict[str, Any]:
        """The channel's TDMA on an instance's clock (the broker counts from the epoch): the
        broker transport builds a frame when the node's slot opens, as the simulator does."""
        if self.tdma is None:
            return {}
        tdma = {k: v for k, v in self.tdma.items() if k in ("slot_s", "order", "guard_s")}
        return {"tdma": {**tdma, "origin_s": self.layout.epoch}}

    def _modem_port(self, name: str) -> Path:
        return self.layout.workdir / f"{name}.tty"

    def _adapter(self, vehicle: VehicleConfig, owner: VehicleConfig) -> dict[str, Any]:
        spec = vehicle.spec
        assert spec is not None
        performance = {
            "cruise_speed_mps": spec.cruise_speed_mps,
            "hotel_w": spec.hotel_w,
            "propulsion_w": spec.propulsion_w,
        }
        plan = {"survey_lane_spacing_m": self.lane_spacing_m, "reacquire_dwell_s": self.dwell_s}
        if self.layout.scenario.waterspace is not None:  # roles in depth bands of their own
            plan["depth_m"] = self.layout.scenario.waterspace.depth_for(vehicle.role, 10.0)
        caps = list(vehicle.capabilities)
        # wall-clock-paced links: their timeouts in mission seconds grow with the scale
        scale = max(1.0, self.layout.time_scale)
        known = self.layout.vehicles.setdefault(vehicle.name, {})
        if vehicle.adapter == "mavlink":
            port = self.ports()
            known["udp_port"] = port
            return {
                "kind": "mavlink",
                "url": f"udpin:127.0.0.1:{port}",
                "target_system": vehicle.node_id,
                "datum_lat_deg": DATUM[0],
                "datum_lon_deg": DATUM[1],
                "capabilities": caps,
                **performance,
                **plan,
                "battery_wh": _stub_battery_wh(vehicle),
                "heartbeat_timeout_s": 5.0 * scale,
                "upload_timeout_s": 1.5 * scale,
            }
        if vehicle.adapter == "can":
            group = f"239.74.{vehicle.node_id % 250}.{(self.salt % 250) + 1}"
            port = self.ports()
            known["can"] = [group, port]
            return {
                "kind": "can",
                "interface": "udp_multicast",
                "channel": group,
                "bus": {"port": port},
                "capabilities": caps,
                "performance": performance,
                "plan": plan,
                "battery_wh": _stub_battery_wh(vehicle),
                "link_timeout_s": 5.0 * scale,
            }
        if vehicle.adapter == "ccl":
            return {
                "kind": "ccl",
                "transport": self._ccl_transport(vehicle, owner),
                "gateway_node": self.ccl_nodes.get(owner.name, owner.node_id),
                "vehicle_node": vehicle.node_id,
                "datum_lat_deg": DATUM[0],
                "datum_lon_deg": DATUM[1],
                "capabilities": caps,
                "performance": performance,
                "plan": plan,
            }
        raise ConfigError(
            f"vehicle {vehicle.name}: adapter {vehicle.adapter!r} has no process stub"
        )

    def _ccl_transport(self, vehicle: VehicleConfig, owner: VehicleConfig) -> dict[str, Any]:
        """The gateway's link to a detached vehicle: a broker node of its own, or with a modem,
        a share of the gateway's modem (the frames heard from the vehicle are the adapter's)."""
        if self.layout.modem is not None:
            port = str(self._modem_port(owner.name))
            return {"kind": self.layout.modem, "port": port, "share": [vehicle.node_id]}
        return {"kind": "broker", "endpoint": self.layout.broker, "position": _position(owner)}

    def _stub_argv(self, vehicle: VehicleConfig, spec: Mapping[str, Any]) -> list[str]:
        assert vehicle.spec is not None
        layout, python = self.layout, self.python
        scale = str(layout.time_scale)
        s = vehicle.start
        if vehicle.adapter == "mavlink":
            lat, lon = local_to_latlon(DATUM[0], DATUM[1], s.east_m, s.north_m)
            return [
                *[python, "-m", "d2caf_sitl.mavlink_vehicle", "--url"],
                f"udpout:127.0.0.1:{spec['udp_port']}",
                *["--sysid", str(vehicle.node_id), "--lat", repr(lat), "--lon", repr(lon)],
                *["--speed", str(vehicle.spec.cruise_speed_mps), "--time-scale", scale],
            ]
        if vehicle.adapter == "can":
            group, port = spec["can"]
            return [
                *[python, "-m", "d2caf_sitl.can_vehicle", "--interface", "udp_multicast"],
                *["--channel", group, "--port", str(port), "--east", str(s.east_m)],
                *["--north", str(s.north_m), "--depth", str(s.depth_m)],
                *["--cruise-speed", str(vehicle.spec.cruise_speed_mps)],
                *["--max-speed", str(vehicle.spec.max_speed_mps), "--time-scale", scale],
            ]
        assert vehicle.via is not None
        gateway_node = self.ccl_nodes.get(vehicle.via, layout.scenario.vehicle(vehicle.via).node_id)
        return [
            *[python, "-m", "d2caf_sitl.launcher", "ccl-vehicle", "--broker", layout.broker],
            *["--node", str(vehicle.node_id), "--gateway-node", str(gateway_node)],
            *["--scenario", str(layout.scenario_path), "--vehicle", vehicle.name],
            *["--time-scale", scale, "--epoch", repr(layout.epoch)],
        ]

    def _world(self) -> None:
        layout = self.layout
        layout.state_path = layout.workdir / "world-state.json"
        plan = {
            "scenario": str(layout.scenario_path),
            "seed": layout.scenario.seed,
            "time_scale": layout.time_scale,
            "epoch": layout.epoch,
            "broker": layout.broker,
            "instances": self.instances,
            "vehicles": layout.vehicles,
            "mission_instance": next(iter(self.gateways), layout.topside),
            "lane_spacing_m": self.lane_spacing_m,
            "sensor_period_s": layout.options.sensor_period_s,
            "state_path": str(layout.state_path),
            "poll_s": WORLD_POLL_S,
        }
        plan_path = layout.workdir / "world-plan.json"
        layout.files[plan_path] = json.dumps(plan, indent=1)
        layout.processes["world"] = ProcessSpec(
            "world", [self.python, "-m", "d2caf_sitl.world_process", str(plan_path)], "world"
        )


def _position(vehicle: VehicleConfig) -> list[float]:
    return [vehicle.start.east_m, vehicle.start.north_m, vehicle.start.depth_m]


def _stub_battery_wh(vehicle: VehicleConfig) -> float | None:
    if vehicle.spec is None:
        return None
    if vehicle.adapter == "ccl":
        return vehicle.spec.battery_wh  # the ccl-vehicle process takes the scenario's spec
    return VehicleSpec().battery_wh  # the MAVLink and CAN stub CLIs keep their default battery

"""``d2caf squad SCENARIO``: a scenario's squad as real OS processes on 127.0.0.1.

One process each for: the channel broker (:mod:`d2caf_sitl.broker`, the acoustic model between
processes), every d2caf instance (each vehicle with d2caf onboard, each gateway, and a topside
with no agent), every MAVLink vehicle stub (UDP), every CAN vehicle stub (python-can
``udp_multicast``), the CCL vehicle (a broker node, ``ccl-vehicle`` below) and the MCM world
(:mod:`d2caf_sitl.world_process`). The instance configurations are the simulator's
(:func:`d2caf_sitl.squad.instance_document`) completed for processes: a SQLite store in the
work directory, the broker's endpoint and the start position, the adapters' connections, and an
operator interface (JSON-RPC on loopback, ``allow_unauthenticated_writes``: the world process
injects the contacts' tasks).

Time: every process runs on one mission clock, ``epoch + (wall - epoch) * time_scale``. At scale
1 an instance is ``d2caf run CONFIG``; faster, it is ``python -m d2caf_sitl.launcher instance
CONFIG --time-scale N --epoch E``, the same runner on the scaled clock (``d2caf run`` has no clock
option). The stubs take ``--time-scale``; MAVLink's heartbeats stay 1 Hz of wall time, so the
adapters' link timeouts are scaled to match.

Simplifications, also in the report's ``notes``: the gateway's CCL modem and the topside are broker
nodes of their own (a ZeroMQ identity per node), each with a TDMA slot appended to the scenario's
order; the stubs' batteries and power draws are the stubs' defaults (their CLIs take only the
speed), which the energy figures use.

CAN: python-can ``udp_multicast`` works across processes on this host's loopback; ``--netns`` runs
the whole squad in a new loopback-only network namespace (``unshare -rn``) so nothing leaves it.

Supervision: each child's output is printed with a ``[name]`` prefix; a child that dies is
reported (``--restart`` restarts it); SIGINT/SIGTERM or the end stops every child (SIGTERM, then
SIGKILL after a grace period), world first, broker last.

Faults: the scenario's fault plan (``faults``, and ``--fault`` entries) is carried out on
mission time by :class:`FaultRunner`: ``restart``/``kill`` SIGKILL an instance (and start it
again on its SQLite store), ``cut`` sends SIGUSR1 (SIGUSR2 to mend) to a MAVLink or CAN stub,
which then drops every byte or frame both ways and flies on, and the medium's faults set the
broker's control state. The report's ``faults`` says what was applied when.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import yaml

from d2caf.errors import ConfigError, D2cafError, TransportError, UsageError
from d2caf.geo import local_to_latlon
from d2caf.rpc import RpcClient
from d2caf.yamlfile import read_yaml
from d2caf_sitl.broker import broker_control
from d2caf_sitl.channel import AcousticChannel
from d2caf_sitl.faults import Fault
from d2caf_sitl.scenario import (
    Scenario,
    VehicleConfig,
    default_scenario_path,
    fault_from_text,
    load_scenario,
)
from d2caf_sitl.squad import DATUM, SquadOptions, instance_agents, instance_document
from d2caf_sitl.vehicle import VehicleSpec
from d2caf_sitl.world_process import best_state

__all__ = [
    "FaultRunner",
    "ProcessSpec",
    "Squad",
    "SquadLayout",
    "layout_squad",
    "main",
    "run_squad",
]

_PY = sys.executable


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@dataclass
class ProcessSpec:
    """One child process: its command, and what it is."""

    name: str
    argv: list[str]
    kind: str  # broker | instance | stub | world
    node: int | None = None
    rpc: str | None = None
    config: Path | None = None


@dataclass
class SquadLayout:
    """What :func:`layout_squad` wrote and will start."""

    scenario: Scenario
    scenario_path: Path
    workdir: Path
    time_scale: float
    epoch: float
    broker: str
    processes: dict[str, ProcessSpec] = field(default_factory=dict)
    topside: str = "topside"
    state_path: Path = Path()
    vehicles: dict[str, dict[str, Any]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    anchors: dict[int, int] = field(default_factory=dict)
    """Broker nodes that are not scenario vehicles (the topside, the gateways' CCL modems) ->
    the vehicle node whose side of a partition they are on."""


def layout_squad(
    scenario_path: str | Path,
    workdir: str | Path,
    *,
    time_scale: float = 1.0,
    epoch: float | None = None,
    options: SquadOptions | None = None,
    faults: Sequence[str] = (),
) -> SquadLayout:
    """Write the instance configurations, the channel configuration and the world's plan into
    ``workdir``; return the processes to start (nothing is started). ``faults``: more faults
    for the scenario's plan, in the ``--fault`` form."""
    if not time_scale > 0:
        raise ConfigError(f"time_scale: {time_scale!r} is not positive")
    options = options or SquadOptions()
    path = Path(scenario_path)
    scenario = load_scenario(path)
    if faults:
        scenario = scenario.with_faults(
            [fault_from_text(text, f"--fault[{i}]") for i, text in enumerate(faults)]
        )
    raw = read_yaml(path, ConfigError)
    work = Path(workdir).resolve()
    work.mkdir(parents=True, exist_ok=True)
    layout = SquadLayout(
        scenario,
        path,
        work,
        time_scale,
        time.time() if epoch is None else epoch,
        f"tcp://127.0.0.1:{free_port()}",
    )
    frame_bytes = AcousticChannel(scenario.channel).modem.frame_bytes
    used = {v.node_id for v in scenario.vehicles}
    topside_node = max(used) + 1
    extra_nodes = [topside_node]
    gateways = {v.name: v for v in scenario.vehicles if v.role == "gateway"}
    relaying = [name for name in gateways if any(v.via == name for v in scenario.vehicles)]
    ccl_nodes = {name: topside_node + 1 + i for i, name in enumerate(relaying)}
    extra_nodes += list(ccl_nodes.values())
    # the channel: the scenario's, with a TDMA slot for each extra broker node
    channel = dict(raw.get("channel") or {})
    if isinstance(channel.get("tdma"), Mapping):
        tdma = dict(channel["tdma"])
        order = list(tdma.get("order") or sorted(used))
        tdma["order"] = order + [n for n in extra_nodes if n not in order]
        channel["tdma"] = tdma
    channel_path = work / "channel.yaml"
    channel_path.write_text(yaml.safe_dump(channel, sort_keys=False), encoding="utf-8")
    anchor_vehicle = next(iter(gateways.values()), scenario.vehicles[0])
    layout.anchors[topside_node] = anchor_vehicle.node_id
    layout.anchors.update({node: gateways[name].node_id for name, node in ccl_nodes.items()})
    layout.notes.append(
        f"topside is broker node {topside_node}; gateway CCL modems are nodes "
        f"{sorted(ccl_nodes.values())}; each has a TDMA slot appended"
    )
    scale = time_scale
    layout.processes["broker"] = ProcessSpec(
        "broker",
        [
            _PY,
            "-m",
            "d2caf_sitl.broker",
            "--bind",
            layout.broker,
            "--config",
            str(channel_path),
            "--seed",
            str(scenario.seed),
            "--time-scale",
            str(scale),
        ],
        "broker",
    )
    lane_spacing_m = (
        options.survey_lane_spacing_m
        if options.survey_lane_spacing_m is not None
        else 1.8 * scenario.make_sonar().range_m
    )
    dwell_s = scenario.make_reacquisition_sensor().dwell_s
    instances: dict[str, dict[str, Any]] = {}
    gateway_agents = instance_agents(scenario)

    def position(v: VehicleConfig) -> list[float]:
        return [v.start.east_m, v.start.north_m, v.start.depth_m]

    def instance(name: str, document: dict[str, Any], node: int, where: list[float]) -> None:
        rpc = f"tcp://127.0.0.1:{free_port()}"
        document["world"] = {"store": "sqlite", "path": str(work / f"{name}.sqlite")}
        document["streams"]["acoustic"]["transport"] = {
            "kind": "broker",
            "endpoint": layout.broker,
            "position": where,
            "frame_bytes": frame_bytes,  # the modem's, as the frame layer's (the broker's too)
        }
        document["rpc"] = {"bind": rpc, "allow_unauthenticated_writes": True}
        config = work / f"{name}.yaml"
        config.write_text(yaml.safe_dump(document, sort_keys=False), encoding="utf-8")
        if scale == 1.0:
            argv = [_PY, "-m", "d2caf", "run", str(config)]
        else:
            argv = [_PY, "-m", "d2caf_sitl.launcher", "instance", str(config)]
            argv += ["--time-scale", str(scale), "--epoch", repr(layout.epoch)]
        layout.processes[name] = ProcessSpec(name, argv, "instance", node, rpc, config)
        instances[name] = {"rpc": rpc, "node": node, "agents": bool(document.get("agents"))}

    for name, agents in gateway_agents.items():
        owner = scenario.vehicle(name)
        document = instance_document(owner, agents, options, frame_bytes=frame_bytes)
        for entry, vehicle in zip(document["agents"], agents, strict=True):
            entry["adapter"] = _adapter(
                vehicle, layout, scale, lane_spacing_m, dwell_s, ccl_nodes, owner
            )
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
        instance(name, document, owner.node_id, position(owner))
    # the topside: no agent, near the first gateway (or the first vehicle)
    anchor = next(iter(gateways.values()), scenario.vehicles[0])
    topside = instance_document(anchor, [], options, frame_bytes=frame_bytes)
    topside["instance"] = {"id": topside_node, "name": "topside"}
    topside.pop("allocator", None)
    topside.pop("agents", None)
    instance("topside", topside, topside_node, position(anchor))
    # the stubs
    for vehicle in scenario.vehicles:
        spec = layout.vehicles.get(vehicle.name)
        if spec is None or vehicle.spec is None:
            continue
        layout.processes[f"stub-{vehicle.name}"] = ProcessSpec(
            f"stub-{vehicle.name}", _stub_argv(vehicle, spec, layout, ccl_nodes), "stub"
        )
    layout.state_path = work / "world-state.json"
    mission_instance = next(iter(gateways), "topside")
    plan = {
        "scenario": str(path.resolve()),
        "seed": scenario.seed,
        "time_scale": scale,
        "epoch": layout.epoch,
        "broker": layout.broker,
        "instances": instances,
        "vehicles": layout.vehicles,
        "mission_instance": mission_instance,
        "lane_spacing_m": lane_spacing_m,
        "sensor_period_s": options.sensor_period_s,
        "state_path": str(layout.state_path),
        "poll_s": 0.25,
    }
    plan_path = work / "world-plan.json"
    plan_path.write_text(json.dumps(plan, indent=1), encoding="utf-8")
    layout.processes["world"] = ProcessSpec(
        "world", [_PY, "-m", "d2caf_sitl.world_process", str(plan_path)], "world"
    )
    return layout


def _stub_battery_wh(vehicle: VehicleConfig) -> float | None:
    if vehicle.spec is None:
        return None
    if vehicle.adapter == "ccl":
        return vehicle.spec.battery_wh  # the ccl-vehicle process takes the scenario's spec
    return VehicleSpec().battery_wh  # the MAVLink and CAN stub CLIs keep their default battery


def _adapter(
    vehicle: VehicleConfig,
    layout: SquadLayout,
    scale: float,
    lane_spacing_m: float,
    dwell_s: float,
    ccl_nodes: Mapping[str, int],
    owner: VehicleConfig,
) -> dict[str, Any]:
    spec = vehicle.spec
    assert spec is not None
    performance = {
        "cruise_speed_mps": spec.cruise_speed_mps,
        "hotel_w": spec.hotel_w,
        "propulsion_w": spec.propulsion_w,
    }
    plan = {"survey_lane_spacing_m": lane_spacing_m, "reacquire_dwell_s": dwell_s}
    caps = list(vehicle.capabilities)
    # wall-clock-paced links: their timeouts in mission seconds grow with the scale
    link_timeout_s = 5.0 * max(1.0, scale)
    if vehicle.adapter == "mavlink":
        port = free_port()
        layout.vehicles.setdefault(vehicle.name, {})["udp_port"] = port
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
            "heartbeat_timeout_s": link_timeout_s,
            "upload_timeout_s": 1.5 * max(1.0, scale),
        }
    if vehicle.adapter == "can":
        group = f"239.74.{vehicle.node_id % 250}.{(os.getpid() % 250) + 1}"
        port = free_port()
        layout.vehicles.setdefault(vehicle.name, {})["can"] = [group, port]
        return {
            "kind": "can",
            "interface": "udp_multicast",
            "channel": group,
            "bus": {"port": port},
            "capabilities": caps,
            "performance": performance,
            "plan": plan,
            "battery_wh": _stub_battery_wh(vehicle),
            "link_timeout_s": link_timeout_s,
        }
    if vehicle.adapter == "ccl":
        gateway_node = ccl_nodes[owner.name]
        return {
            "kind": "ccl",
            "transport": {
                "kind": "broker",
                "endpoint": layout.broker,
                "position": [owner.start.east_m, owner.start.north_m, owner.start.depth_m],
            },
            "gateway_node": gateway_node,
            "vehicle_node": vehicle.node_id,
            "datum_lat_deg": DATUM[0],
            "datum_lon_deg": DATUM[1],
            "capabilities": caps,
            "performance": performance,
            "plan": plan,
        }
    raise ConfigError(f"vehicle {vehicle.name}: adapter {vehicle.adapter!r} has no process stub")


def _stub_argv(
    vehicle: VehicleConfig,
    spec: Mapping[str, Any],
    layout: SquadLayout,
    ccl_nodes: Mapping[str, int],
) -> list[str]:
    assert vehicle.spec is not None
    scale = str(layout.time_scale)
    s = vehicle.start
    if vehicle.adapter == "mavlink":
        lat, lon = local_to_latlon(DATUM[0], DATUM[1], s.east_m, s.north_m)
        return [
            *[_PY, "-m", "d2caf_sitl.mavlink_vehicle", "--url"],
            f"udpout:127.0.0.1:{spec['udp_port']}",
            *["--sysid", str(vehicle.node_id), "--lat", repr(lat), "--lon", repr(lon)],
            *["--speed", str(vehicle.spec.cruise_speed_mps), "--time-scale", scale],
        ]
    if vehicle.adapter == "can":
        group, port = spec["can"]
        return [
            *[_PY, "-m", "d2caf_sitl.can_vehicle", "--interface", "udp_multicast"],
            *["--channel", group, "--port", str(port), "--east", str(s.east_m)],
            *["--north", str(s.north_m), "--depth", str(s.depth_m)],
            *["--cruise-speed", str(vehicle.spec.cruise_speed_mps)],
            *["--max-speed", str(vehicle.spec.max_speed_mps), "--time-scale", scale],
        ]
    assert vehicle.via is not None
    return [
        *[_PY, "-m", "d2caf_sitl.launcher", "ccl-vehicle", "--broker", layout.broker],
        *["--node", str(vehicle.node_id), "--gateway-node", str(ccl_nodes[vehicle.via])],
        *["--scenario", str(layout.scenario_path.resolve()), "--vehicle", vehicle.name],
        *["--time-scale", scale, "--epoch", repr(layout.epoch)],
    ]


# --------------------------------------------------------------------------- supervision


class Squad:
    """Starts, watches and stops the processes of a :class:`SquadLayout`; fault controls."""

    def __init__(
        self,
        layout: SquadLayout,
        *,
        restart: bool = False,
        out: IO[str] | None = None,
        log_dir: Path | None = None,
        faults: bool = True,
    ) -> None:
        """``faults``: carry out the scenario's fault plan (:class:`FaultRunner`) on mission
        time, from :meth:`check` (which :meth:`wait_for` calls)."""
        self.layout = layout
        self.restart_policy = restart
        self.out = out or sys.stdout
        self.log_dir = log_dir or layout.workdir / "logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self.dead: dict[str, int] = {}
        self.restarts: dict[str, int] = {}
        self._expected_down: set[str] = set()
        self._started = False
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self.fault_runner: FaultRunner | None = (
            FaultRunner(self, layout.scenario.faults) if faults else None
        )

    def _say(self, name: str, line: str) -> None:
        with self._lock:
            self.out.write(f"[{name}] {line.rstrip()}\n")
            self.out.flush()

    def start(self, wait_s: float = 30.0) -> None:
        """Broker, then instances, stubs, world; waits until the instances answer RPC."""
        order = ["broker"]
        order += [n for n, p in self.layout.processes.items() if p.kind == "instance"]
        order += [n for n, p in self.layout.processes.items() if p.kind == "stub"]
        for name in order:
            self.start_one(name)
            if name == "broker":
                self.wait_for(lambda: self._broker_up(), wait_s, "the broker answers")
        self.wait_for(self._instances_up, wait_s, "every instance answers RPC")
        self.start_one("world")
        self._started = True

    def _broker_up(self) -> bool:
        try:
            broker_control(self.layout.broker, {"stats": True}, timeout_s=0.5)
        except TransportError:
            return False
        return True

    def _instances_up(self) -> bool:
        return all(
            self.rpc(name, "instance.status", timeout_s=0.5) is not None
            for name, p in self.layout.processes.items()
            if p.kind == "instance"
        )

    def start_one(self, name: str) -> None:
        spec = self.layout.processes[name]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        process = subprocess.Popen(
            spec.argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            cwd=self.layout.workdir,
            env=env,
            process_group=0,  # our own group: a terminal's Ctrl-C goes to the launcher only
        )
        self.procs[name] = process
        self.dead.pop(name, None)
        self._expected_down.discard(name)
        log = (self.log_dir / f"{name}.log").open("a", encoding="utf-8")
        thread = threading.Thread(target=self._pump, args=(name, process, log), daemon=True)
        thread.start()
        self._threads.append(thread)

    def _pump(self, name: str, process: subprocess.Popen[str], log: IO[str]) -> None:
        assert process.stdout is not None
        with log:
            for line in process.stdout:
                log.write(line)
                log.flush()
                self._say(name, line)

    def check(self) -> list[str]:
        """Carry out the faults now due; report (and with the restart policy, restart)
        children that died; the newly dead."""
        if self.fault_runner is not None and self._started:
            self.fault_runner.step(self.mission_s())
        newly = []
        for name, process in list(self.procs.items()):
            code = process.poll()
            if code is None or name in self.dead:
                continue
            self.dead[name] = code
            if name in self._expected_down:
                continue
            newly.append(name)
            self._say("launcher", f"{name} exited with code {code}")
            if self.restart_policy:
                self.restarts[name] = self.restarts.get(name, 0) + 1
                self._say("launcher", f"restarting {name} (restart {self.restarts[name]})")
                self.start_one(name)
        return newly

    # -- faults -------------------------------------------------------------------------------
    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        """Signal one child (SIGKILL by default); it is expected down (not reported)."""
        process = self.procs[name]
        self._expected_down.add(name)
        process.send_signal(sig)
        if sig in (signal.SIGKILL, signal.SIGTERM):
            process.wait(timeout=10)

    def restart(self, name: str) -> None:
        """Start a child again (a killed instance reopens its SQLite store)."""
        if self.procs[name].poll() is None:
            raise D2cafError(f"{name} is still running")
        self.start_one(name)

    def cut_link(self, vehicle: str) -> None:
        """Cut a vehicle's MAVLink/CAN link: its stub (SIGUSR1) drops every byte or frame both
        ways and flies on."""
        self.procs[f"stub-{vehicle}"].send_signal(signal.SIGUSR1)

    def heal_link(self, vehicle: str) -> None:
        """Mend a cut link (SIGUSR2)."""
        self.procs[f"stub-{vehicle}"].send_signal(signal.SIGUSR2)

    def broker(self, command: Mapping[str, Any]) -> dict[str, Any]:
        """A control command to the broker (partition, drop, duplicate, reorder, stats)."""
        return broker_control(self.layout.broker, command)

    def partition(self, *groups: Sequence[str]) -> dict[str, Any]:
        """Split the squad at the broker into groups of instance or vehicle names."""
        nodes = [sorted({self._node(name) for name in group}) for group in groups]
        return self.broker({"partition": nodes})

    def broker_nodes(self) -> list[int]:
        """Every node on the broker: the scenario's vehicles, the topside, the CCL modems."""
        vehicles = {v.node_id for v in self.layout.scenario.vehicles}
        return sorted(vehicles | set(self.layout.anchors))

    def heal(self) -> dict[str, Any]:
        return self.broker({"partition": None})

    def _node(self, name: str) -> int:
        spec = self.layout.processes.get(name)
        if spec is not None and spec.node is not None:
            return spec.node
        return int(self.layout.vehicles[name]["node"])

    # -- reading ------------------------------------------------------------------------------
    def rpc(
        self, name: str, method: str, params: Any = None, *, timeout_s: float = 2.0
    ) -> Any | None:
        """Call one instance's operator interface; ``None`` if it does not answer."""
        endpoint = self.layout.processes[name].rpc
        assert endpoint is not None
        try:
            with RpcClient(endpoint, timeout_s=timeout_s) as client:
                return client.call(method, params)
        except TransportError:
            return None

    def instances(self) -> list[str]:
        return [n for n, p in self.layout.processes.items() if p.kind == "instance"]

    def task_states(self, task_id: str) -> dict[str, str | None]:
        """The state every instance holds for a task (``None``: unknown there or no answer)."""
        out: dict[str, str | None] = {}
        for name in self.instances():
            tasks = self.rpc(name, "tasks.list") or []
            found = [t["state"] for t in tasks if t["id"] == task_id]
            out[name] = found[0] if found else None
        return out

    def world_state(self) -> dict[str, Any]:
        try:
            state: dict[str, Any] = json.loads(self.layout.state_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {}
        return state

    def mission_s(self) -> float:
        return (time.time() - self.layout.epoch) * self.layout.time_scale

    def wait_for(
        self, predicate: Callable[[], bool], timeout_s: float, what: str, *, every_s: float = 0.2
    ) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return
            self.check()
            time.sleep(every_s)
        raise TimeoutError(f"squad: not within {timeout_s:g} s: {what}")

    # -- stopping -----------------------------------------------------------------------------
    def stop(self, grace_s: float = 10.0) -> None:
        """SIGTERM every child (world, instances, stubs, broker), SIGKILL what is left."""
        kinds = ("world", "instance", "stub", "broker")
        for kind in kinds:
            group = [
                (n, p)
                for n, p in self.procs.items()
                if self.layout.processes[n].kind == kind and p.poll() is None
            ]
            for name, process in group:
                self._expected_down.add(name)
                with contextlib.suppress(ProcessLookupError):
                    process.send_signal(signal.SIGCONT)  # a stopped stub cannot exit otherwise
                    process.terminate()
            deadline = time.monotonic() + grace_s
            for _name, process in group:
                try:
                    process.wait(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait(timeout=5)
        for thread in self._threads:
            thread.join(timeout=2)


# --------------------------------------------------------------------------- scripted faults


@dataclass
class _FaultEvent:
    at_s: float
    fault: Fault
    begins: bool


class FaultRunner:
    """Carries out a fault plan (:class:`~d2caf_sitl.faults.Fault`, e.g. a scenario's
    ``faults``) on a running :class:`Squad`, as :class:`~d2caf_sitl.squad.SquadSimulation`
    does in one process: ``restart`` and ``kill`` are SIGKILL (and a start again from the
    SQLite store), ``cut`` is SIGUSR1/SIGUSR2 to the vehicle's stub, and the faults of the
    medium become the broker's control state, recomputed from the faults under way at each
    change (partition groups: nodes split alike by every partition under way; drop: every
    loss applied; duplicate, reorder: the strongest).

    :meth:`step` is called with the mission time; every event due is applied once, in order,
    and recorded in :attr:`applied` (planned and actual mission time)."""

    def __init__(self, squad: Squad, faults: Sequence[Fault]) -> None:
        self.squad = squad
        self.faults = list(faults)
        events = [_FaultEvent(f.start_s, f, True) for f in faults]
        events += [_FaultEvent(f.end_s, f, False) for f in faults if f.end_s is not None]
        self._pending = sorted(events, key=lambda e: (e.at_s, e.begins))  # ends first
        self._active: list[Fault] = []
        self.applied: list[dict[str, Any]] = []

    @property
    def done(self) -> bool:
        """Whether every fault has begun and ended (a kill for good ends at once)."""
        return not self._pending

    def not_begun(self) -> list[str]:
        """The faults whose time has not come yet."""
        return [str(e.fault) for e in self._pending if e.begins]

    def step(self, mission_s: float) -> None:
        medium_changed = False
        while self._pending and self._pending[0].at_s <= mission_s:
            event = self._pending.pop(0)
            fault = event.fault
            if fault.medium_fault() is not None:
                if event.begins:
                    self._active.append(fault)
                else:
                    self._active.remove(fault)
                medium_changed = True
            else:
                self._apply(fault, event.begins)
            what = ("" if event.begins else "end of ") + str(fault)
            self.applied.append(
                {"fault": what, "planned_s": event.at_s, "mission_s": round(mission_s, 1)}
            )
            self.squad._say("faults", f"{what} (mission time {mission_s:.0f} s)")
        if medium_changed:
            self.squad.broker(self.broker_state())

    def _apply(self, fault: Fault, begins: bool) -> None:
        squad = self.squad
        if fault.kind in ("restart", "kill"):
            if begins:
                squad.kill(fault.target)
            else:
                squad.restart(fault.target)
        elif fault.kind == "cut":
            if begins:
                squad.cut_link(fault.target)
            else:
                squad.heal_link(fault.target)
        else:
            raise UsageError(f"faults: unknown kind {fault.kind!r}")

    def broker_state(self) -> dict[str, Any]:
        """The broker's control command for the medium faults under way."""
        partitions = [f for f in self._active if f.kind == "partition"]
        command: dict[str, Any] = {"partition": None}
        if partitions:
            anchors = self.squad.layout.anchors
            groups: dict[tuple[bool, ...], list[int]] = {}
            for node in self.squad.broker_nodes():
                side = anchors.get(node, node)
                groups.setdefault(tuple(side in p.group for p in partitions), []).append(node)
            command["partition"] = list(groups.values())
        keep = 1.0
        for fault in self._active:
            if fault.kind == "drop":
                keep *= 1.0 - fault.probability
        command["drop"] = round(1.0 - keep, 6)
        for kind, delay_key in (("duplicate", "duplicate_delay_s"), ("reorder", "reorder_s")):
            strongest = max(
                (f for f in self._active if f.kind == kind),
                key=lambda f: f.probability,
                default=None,
            )
            command[kind] = 0.0 if strongest is None else strongest.probability
            command[delay_key] = 0.0 if strongest is None else strongest.delay_s
        return command


# --------------------------------------------------------------------------- the report


def squad_report(squad: Squad, wall_time_s: float) -> dict[str, Any]:
    """The ``d2caf sim`` report keys, from the instances' RPC and the world's state."""
    layout = squad.layout
    world = squad.world_state()
    known: dict[str, list[str]] = {}
    link: dict[str, Any] = {}
    for name in squad.instances():
        for task in squad.rpc(name, "tasks.list") or []:
            known.setdefault(task["id"], []).append(task["state"])
        link[name] = squad.rpc(name, "link.stats")
    tasks = world.get("tasks", {})
    totals = {"total": len(tasks), "completed": 0, "failed": 0, "open": 0}
    by_type: dict[str, dict[str, int]] = {}
    for task_id, task in tasks.items():
        state = best_state([task.get("state", "open"), *known.get(task_id, [])])
        bucket = {"done": "completed", "failed": "failed"}.get(state, "open")
        totals[bucket] += 1
        counts = by_type.setdefault(
            task["type"], {"total": 0, "completed": 0, "failed": 0, "open": 0}
        )
        counts["total"] += 1
        counts[bucket] += 1
    try:
        broker = squad.broker({"stats": True})
    except TransportError:
        broker = {}
    sim_time_s = squad.mission_s()
    d2caf_bytes = sum(
        stream.get("bytes_sent", 0)
        for stats in link.values()
        if stats
        for stream in stats.values()
        if isinstance(stream, Mapping)
    )
    minutes = max(sim_time_s, 1.0) / 60.0
    channel = broker.get("channel", {})
    vehicles = []
    for name, spec in layout.vehicles.items():
        measured = world.get("vehicles", {}).get(name, {})
        vehicles.append(
            {
                "name": name,
                "id": spec["node"],
                "adapter": spec["adapter"],
                "d2caf": spec["d2caf"],
                "tasks_completed": measured.get("tasks_completed", 0),
                "distance_m": measured.get("distance_m"),
                "energy_used_wh": measured.get("energy_used_wh"),
            }
        )
    topside = layout.topside
    return {
        "scenario": layout.scenario.name,
        "seed": layout.scenario.seed,
        "allocator": "lalliance",
        "sim_time_s": round(sim_time_s, 3),
        "wall_time_s": round(wall_time_s, 3),
        "speedup": round(sim_time_s / wall_time_s, 1) if wall_time_s else None,
        "mission_complete_s": world.get("mission_complete_s"),
        "tasks": {**totals, "by_type": by_type},
        "mines": world.get("mines", {"true": None, "detected": None, "identified": None}),
        "duplicate_effort_s": world.get("duplicate_effort_s"),
        "busy_s": world.get("busy_s"),
        "acoustic": {
            "bytes_sent": d2caf_bytes,
            "bytes_per_vehicle_per_min": round(
                d2caf_bytes / max(1, len(squad.instances())) / minutes, 2
            ),
            "frames_sent": channel.get("transmissions"),
            "frames_lost": channel.get("lost"),
            "receptions": channel.get("receptions"),
        },
        "vehicles": vehicles,
        "log_digest": None,  # processes on a wall clock: no deterministic event log
        "processes": {
            "count": len(squad.procs),
            "dead": dict(squad.dead),
            "restarts": dict(squad.restarts),
        },
        "faults": _fault_report(squad, broker),
        "collaborators": squad.rpc(topside, "collaborators.list"),
        "link_stats": link,
        "broker": {k: v for k, v in broker.items() if k != "ok"},
        "notes": [
            *layout.notes,
            "distance and energy come from the vehicles' reports polled by the world process;"
            " energy uses the stubs' default batteries for MAVLink and CAN",
            "busy_s and duplicate_effort_s are sampled at the world's poll period",
        ],
    }


def _fault_report(squad: Squad, broker: Mapping[str, Any]) -> dict[str, Any]:
    """The ``faults`` key of the report, as ``d2caf sim`` writes it, plus what was applied when
    (mission time) and what the run ended before."""
    layout = squad.layout
    names = {v.node_id: v.name for v in layout.scenario.vehicles}
    runner = squad.fault_runner
    applied = [] if runner is None else list(runner.applied)
    pending = [] if runner is None else runner.not_begun()
    return {
        "plan": [fault.to_document(names) for fault in layout.scenario.faults],
        "medium": {k: v for k, v in sorted(broker.get("faults", {}).items()) if v},
        "tasks_lost_with_instance": None,  # the processes do not know who heard what
        "dead_at_end": sorted(n for n in squad.dead if layout.processes[n].kind == "instance"),
        "applied": applied,
        "not_reached": pending,
    }


def run_squad(
    scenario_path: str | None,
    *,
    time_scale: float = 1.0,
    duration_s: float | None = None,
    report_path: str | None = None,
    workdir: str | None = None,
    restart: bool = False,
    settle_s: float | None = None,
    netns: bool = False,
    faults: Sequence[str] = (),
) -> int:
    """Run a scenario's squad as processes to its end (mission complete and settled, or
    ``duration_s`` of mission time, or SIGINT); write the report. Exit code 0 when the mission
    completed (or a duration was given and reached)."""
    path = str(default_scenario_path()) if scenario_path is None else scenario_path
    if netns:  # the same launcher again, inside a loopback-only network namespace
        argv = ["squad", path, "--time-scale", repr(time_scale)]
        argv += [] if duration_s is None else ["--duration", repr(duration_s)]
        argv += [] if report_path is None else ["--report", str(Path(report_path).resolve())]
        argv += [] if workdir is None else ["--workdir", str(Path(workdir).resolve())]
        argv += ["--restart"] if restart else []
        for text in faults:
            argv += ["--fault", text]
        return _in_netns(argv)
    work = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="d2caf-squad-"))
    layout = layout_squad(path, work, time_scale=time_scale, faults=faults)
    end_s = layout.scenario.duration_s if duration_s is None else duration_s
    settle = 2 * SquadOptions().status_period_s if settle_s is None else settle_s
    squad = Squad(layout, restart=restart)
    stop = threading.Event()
    previous = {
        sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)
    }
    wall0 = time.monotonic()
    report: dict[str, Any] = {}
    try:
        squad._say("launcher", f"workdir {work}; {len(layout.processes)} processes")
        squad.start()
        complete_at: float | None = None
        world_died = False
        while not stop.is_set() and squad.mission_s() < end_s:
            if "world" in squad.check() and not restart:
                # nothing senses or classifies any more: the mission cannot end
                squad._say("launcher", f"the world process died: see {squad.log_dir}/world.log")
                world_died = True
                break
            done = squad.world_state().get("mission_complete_s")
            if done is not None and complete_at is None:
                complete_at = float(done)
                squad._say("launcher", f"mission complete at {done} s; settling {settle:g} s")
            if complete_at is not None and squad.mission_s() >= complete_at + settle:
                break
            stop.wait(0.5)
        report = squad_report(squad, time.monotonic() - wall0)
    finally:
        squad.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if report_path:
        Path(report_path).write_text(json.dumps(report, indent=2), encoding="utf-8")
    squad._say(
        "launcher",
        f"tasks {report.get('tasks', {}).get('completed')}/{report.get('tasks', {}).get('total')}"
        f" completed; mission_complete_s {report.get('mission_complete_s')};"
        f" wall {report.get('wall_time_s')} s",
    )
    complete = report.get("mission_complete_s") is not None
    return 0 if (complete or duration_s is not None) and not world_died else 1


# --------------------------------------------------------------------------- child entry points


def _mission_clock(time_scale: float, epoch: float) -> Callable[[], float]:
    """The squad's shared clock: wall time, ``time_scale`` times faster since ``epoch``."""
    return lambda: epoch + (time.time() - epoch) * time_scale


def run_scaled_instance(config: str, time_scale: float, epoch: float) -> int:
    """``d2caf run CONFIG`` on the squad's mission clock."""
    import asyncio

    from d2caf.app import Application
    from d2caf.config import load_config
    from d2caf.runtime.runner import JsonLog, run_instance

    clock = _mission_clock(time_scale, epoch)
    app = Application.build(load_config(config))

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, stop.set)
        await run_instance(app, stop=stop, log=JsonLog(clock=clock), clock=clock)

    asyncio.run(main())
    return 0


def run_ccl_vehicle(args: argparse.Namespace) -> int:
    """A CCL vehicle as its own broker node: frames through the acoustic model."""
    from d2caf.runtime.zmq_link import ZmqBrokerTransport
    from d2caf_sitl.ccl_vehicle import CclVehicle, CclVehicleNode

    scenario = load_scenario(args.scenario)
    config = scenario.vehicle(args.vehicle)
    vehicle = config.make_vehicle()
    assert vehicle is not None
    s = vehicle.state
    transport = ZmqBrokerTransport(
        args.broker, args.node, position=(s.east_m, s.north_m, s.depth_m), name=f"ccl-{args.node}"
    )
    transport.wait_welcome()
    ccl = CclVehicle(args.node, vehicle=vehicle, datum_lat_deg=DATUM[0], datum_lon_deg=DATUM[1])
    node = CclVehicleNode(ccl, transport, accept_sources=frozenset({args.gateway_node}))
    clock = _mission_clock(args.time_scale, args.epoch)
    stopping = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stopping.set())
    signal.signal(signal.SIGINT, lambda *_: stopping.set())
    print(f"ccl-vehicle: node {args.node} on {args.broker}", flush=True)
    last_place = 0.0
    try:
        while not stopping.is_set():
            now = clock()
            node.step(now)
            if time.monotonic() - last_place > 0.25:
                last_place = time.monotonic()
                st = vehicle.state
                transport.set_position(st.east_m, st.north_m, st.depth_m)
            stopping.wait(0.05)
    finally:
        transport.close()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m d2caf_sitl.launcher",
        description="The children of a d2caf squad (d2caf squad runs the squad itself).",
    )
    commands = parser.add_subparsers(dest="command", required=True)
    instance = commands.add_parser("instance", help="d2caf run on the squad's scaled clock")
    instance.add_argument("config")
    instance.add_argument("--time-scale", type=float, required=True)
    instance.add_argument("--epoch", type=float, required=True)
    ccl = commands.add_parser("ccl-vehicle", help="a CCL vehicle as a broker node")
    for name in ("--broker", "--scenario", "--vehicle"):
        ccl.add_argument(name, required=True)
    for name in ("--node", "--gateway-node"):
        ccl.add_argument(name, type=int, required=True)
    ccl.add_argument("--time-scale", type=float, default=1.0)
    ccl.add_argument("--epoch", type=float, required=True)
    args = parser.parse_args(argv)
    try:
        if args.command == "instance":
            return run_scaled_instance(args.config, args.time_scale, args.epoch)
        return run_ccl_vehicle(args)
    except D2cafError as exc:
        print(f"squad: error: {exc}", file=sys.stderr)
        return 1


def _in_netns(argv: list[str]) -> int:
    """Run ``d2caf squad`` again inside ``unshare -rn`` with loopback up and multicast on it."""
    if shutil.which("unshare") is None:
        raise ConfigError("--netns: unshare (util-linux) is not installed")
    script = "ip link set lo up && ip route add 224.0.0.0/4 dev lo && exec " + " ".join(
        f"'{a}'" for a in [_PY, "-m", "d2caf", *argv]
    )
    return subprocess.call(["unshare", "-rn", "sh", "-c", script])


if __name__ == "__main__":
    sys.exit(main())

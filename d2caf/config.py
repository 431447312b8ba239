"""Instance configuration: one YAML file describes one d2caf instance (paper III.A).

The whole file is validated before anything is built, and every problem is reported with its key
path and what was expected (``streams.acoustic.frame.tag_bits: 12 is not a multiple of 8``).
Plugin keys (message sets, transports, task dictionaries, allocators, adapters) are checked
against the plugin registry, which lists the known keys, and the parameters of each adapter,
transport and allocator against what the plugin declares (:mod:`d2caf.config_plugins`), so that
``agents[1].adapter.hotel_w: expected a finite number >= 0, got -5`` is found before any vehicle
link or socket is opened. A file with several problems reports all of them, one per line.

The sections have rooms of their own: :mod:`d2caf.config_streams` (data streams),
:mod:`d2caf.config_rpc` (the operator interface), :mod:`d2caf.config_plugins` (plugin entries);
the values are read with :mod:`d2caf.validation`.

Shape (every section but ``instance`` is optional)::

    instance: {id: 3, name: reacq-1}
    message_sets: [d2caf]                  # codecs plugin keys
    task_dictionary: mcm                   # tasks plugin key
    world: {store: sqlite, path: state/reacq-1.sqlite}
    streams:
      acoustic:
        transport: {kind: broker, endpoint: "tcp://127.0.0.1:5570", position: [0, 0, 10]}
        message_set: d2caf
        frame: {frame_bytes: 32, tag_bits: 32, auth_key_hex: "...", crc: crc-16}
        queues: {d2caf.Status: {priority: 1, ttl_s: 120}, d2caf.Task: {priority: 4, ack: true}}
        min_frame_interval_s: 3.2
    collaborators: {stale_after_s: 300, lost_after_s: 1200}
    coalition: {sync_period_s: 30, consensus_window_s: 120, member_timeout_s: 900, max_sync_s: 1800}
    allocator: {kind: lalliance, period_s: 10, parallel: false, ...}  # period_s: how often each
    #   agent decides; parallel: agents hold tasks of concurrent types at once (d2caf.agent_tasks)
    agents: [{name: auv, vehicle_id: 3, adapter: {kind: mavlink, url: "udpin:0.0.0.0:14550"}}]
    rpc: {bind: "tcp://127.0.0.1:5580", pub: "tcp://127.0.0.1:5581", max_message_bytes: 65536}
    # any address but loopback needs CURVE keys (``d2caf keys NAME``):
    #   rpc: {bind: "tcp://*:5580", curve: {server_secret_key_file: keys/server.key_secret,
    #                                       allowed_clients: [keys/operator.key, "<Z85 key>"]}}
    status_period_s: 60
    workers: [{vehicle_id: 1, capabilities: [survey], cruise_speed_mps: 2.0}]  # d2caf.worker_table

No agent means topside mode: the instance listens, relays and serves the operator interface.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from d2caf.config_plugins import PluginRef, read_plugin_key, read_plugin_ref
from d2caf.config_rpc import CurveConfig, RpcConfig, read_key_file, read_rpc, z85_key
from d2caf.config_streams import StreamConfig, read_streams
from d2caf.endpoints import endpoint_host, endpoint_is_local
from d2caf.errors import ConfigError
from d2caf.link.frame_config import ID_BITS, MAX_ID_BITS, broadcast_id
from d2caf.plugins import PluginRegistry
from d2caf.plugins import registry as default_plugins
from d2caf.tasks.decomposition import Worker
from d2caf.validation import Boolean, Choice, Duration, Integer, Node, Text, show
from d2caf.waterspace import WaterspaceSettings
from d2caf.waterspace_config import read_waterspace
from d2caf.worker_table import dictionary_types, read_workers
from d2caf.yamlfile import read_yaml

__all__ = [
    "AgentConfig",
    "CoalitionConfig",
    "CollaboratorConfig",
    "CurveConfig",
    "InstanceConfig",
    "PluginRef",
    "RpcConfig",
    "StreamConfig",
    "WorldConfig",
    "endpoint_host",
    "endpoint_is_local",
    "load_config",
    "parse_config",
    "read_key_file",
    "z85_key",
]

_TOP_KEYS = {
    "instance",
    "message_sets",
    "task_dictionary",
    "world",
    "streams",
    "collaborators",
    "coalition",
    "allocator",
    "agents",
    "rpc",
    "status_period_s",
    "waterspace",
    "workers",
}
_NODE_ID = Integer(at_least=0, at_most=broadcast_id(MAX_ID_BITS) - 1)
"""An instance or vehicle id at the widest frame ids; :func:`_check_ids` holds it to its streams'."""


@dataclass(frozen=True)
class WorldConfig:
    store: str = "memory"
    path: Path | None = None


@dataclass(frozen=True)
class CollaboratorConfig:
    stale_after_s: float = 300.0
    lost_after_s: float = 1200.0


@dataclass(frozen=True)
class CoalitionConfig:
    sync_period_s: float = 30.0
    consensus_window_s: float = 120.0
    member_timeout_s: float = 900.0
    max_sync_s: float = 1800.0


@dataclass(frozen=True)
class AgentConfig:
    name: str
    vehicle_id: int
    adapter: PluginRef


@dataclass(frozen=True)
class InstanceConfig:
    id: int
    name: str
    source: str
    message_sets: tuple[str, ...] = ("d2caf",)
    task_dictionary: str | None = None
    world: WorldConfig = WorldConfig()
    streams: tuple[StreamConfig, ...] = ()
    collaborators: CollaboratorConfig = CollaboratorConfig()
    coalition: CoalitionConfig = CoalitionConfig()
    allocator: PluginRef | None = None
    """The allocator plugin and its parameters (``allocator.period_s`` is not one of them)."""
    agents: tuple[AgentConfig, ...] = ()
    rpc: RpcConfig | None = None
    status_period_s: float = 60.0
    allocation_period_s: float = 10.0
    """How often each agent's allocator decides (``allocator.period_s``)."""
    parallel: bool = False
    """Parallel execution (``allocator.parallel``): agents may hold tasks of concurrent types
    beside the one their vehicle runs (:mod:`d2caf.agent_tasks`)."""
    waterspace: WaterspaceSettings | None = None
    """Waterspace management and no-go zones (``d2caf.waterspace_config``); None: none."""
    workers: tuple[Worker, ...] | None = None
    """The squad's worker table for decompositions (``d2caf.worker_table``); None: none."""

    @property
    def topside(self) -> bool:
        """No agent: the instance listens, relays and serves the operator interface."""
        return not self.agents


def parse_config(
    document: Any,
    source: str = "<config>",
    *,
    plugins: PluginRegistry = default_plugins,
    base: Path | None = None,
    environ: Mapping[str, str] | None = None,
) -> InstanceConfig:
    """Validate a configuration document; raises one ``ConfigError`` listing every problem.

    Relative paths in it (the world's store, key files) are relative to ``base`` (default: the
    working directory); ``environ`` (default: the process's) holds the variables that
    ``auth_key_env`` and ``server_secret_key_env`` name."""
    if not isinstance(document, Mapping):
        raise ConfigError(f"{source}: the configuration must be a mapping, got {show(document)}")
    root = Node.root(document, source).mapping(known=_TOP_KEYS)
    base = base or Path.cwd()
    environ = os.environ if environ is None else environ
    instance_id, name = _instance(root["instance"])
    message_sets = _message_sets(root["message_sets"], plugins)
    dictionary_node = root["task_dictionary"]
    task_dictionary = (
        read_plugin_key(dictionary_node, "tasks", plugins) if dictionary_node.given else None
    )
    world = _world(root["world"], base)
    streams = read_streams(root["streams"], plugins, message_sets, environ)
    collaborators = _collaborators(root["collaborators"])
    coalition = _coalition(root["coalition"])
    allocator = read_plugin_ref(
        root["allocator"], "allocators", plugins, reserved={"period_s", "parallel"}
    )
    allocator_node = root["allocator"]
    period_s, parallel = 10.0, False
    if isinstance(allocator_node.value, Mapping):  # (a bare key is a plugin entry too)
        period_s = allocator_node["period_s"].read(Duration(), default=period_s)
        parallel = allocator_node["parallel"].read(Boolean(), default=False)
    agents = _agents(root["agents"], plugins, instance_id)
    _check_ids(root, instance_id, agents, streams)
    if agents and not dictionary_node.given:
        dictionary_node.fail("missing: an instance with agents needs one")
    rpc = read_rpc(root["rpc"], base, environ) if root["rpc"].present else None
    status_period_s = root["status_period_s"].read(Duration(), default=60.0)
    waterspace = read_waterspace(root["waterspace"]) if root["waterspace"].given else None
    workers_node = root["workers"]
    workers = (
        read_workers(workers_node, dictionary_types(task_dictionary, plugins))
        if workers_node.given
        else None
    )
    root.problems.raise_if_any(ConfigError)
    return InstanceConfig(
        id=instance_id,
        name=name,
        source=source,
        message_sets=tuple(message_sets),
        task_dictionary=task_dictionary,
        world=world,
        streams=streams,
        collaborators=collaborators,
        coalition=coalition,
        allocator=allocator,
        agents=tuple(agents),
        rpc=rpc,
        status_period_s=status_period_s,
        allocation_period_s=period_s,
        parallel=parallel,
        waterspace=waterspace,
        workers=workers,
    )


def _instance(node: Node) -> tuple[int, str]:
    if not node.present:
        node.fail("missing (instance: {id: N, name: ...})")
    instance = node.mapping(known={"id", "name"})
    instance_id = instance["id"].read(_NODE_ID)
    return instance_id, instance["name"].read(Text(), default=f"instance-{instance_id}")


def _check_ids(
    root: Node, instance_id: int, agents: Sequence[AgentConfig], streams: Sequence[StreamConfig]
) -> None:
    """Every id fits the frames of every stream: below the broadcast id of its ``id_bits``
    (without a stream, of the default 6 bits: the messages carry no more)."""
    widths = {stream.name: stream.frame.get("id_bits", ID_BITS) for stream in streams}
    if not all(isinstance(bits, int) for bits in widths.values()):
        return  # a wrong id_bits (reported)
    name = min(widths, key=lambda n: widths[n]) if widths else None
    bits = ID_BITS if name is None else widths[name]
    highest = broadcast_id(bits) - 1
    setting = "the default id_bits" if name is None else f"streams.{name}.frame.id_bits"
    why = f"{setting} is {bits}: {highest + 1} is broadcast"
    if instance_id > highest:
        root["instance"]["id"].fail(
            f"expected an instance id in 0..{highest}, got {instance_id} ({why})"
        )
    for index, agent in enumerate(agents):
        if agent.vehicle_id > highest:
            root["agents"].at(f"[{index}].vehicle_id", agent.vehicle_id).fail(
                f"expected a vehicle id in 0..{highest}, got {agent.vehicle_id} ({why})"
            )


def _message_sets(node: Node, plugins: PluginRegistry) -> list[str]:
    if not node.present:
        return ["d2caf"]
    if not isinstance(node.value, list) or not node.value:
        node.fail(f"expected a non-empty list of message set keys, got {show(node.value)}")
        return []
    keys = [read_plugin_key(item, "codecs", plugins) for item in node.elements()]
    return [key for key in keys if key is not None]


def _world(node: Node, base: Path) -> WorldConfig:
    doc = node.mapping(known={"store", "path"})
    store = doc["store"].read(Choice("memory", "sqlite"), default="memory")
    if store != "sqlite":
        return WorldConfig(store)
    raw_path = doc["path"].read(Text())
    path = Path(raw_path) if raw_path else None
    if path is not None and not path.is_absolute():
        path = base / path
    return WorldConfig(store, path)


def _collaborators(node: Node) -> CollaboratorConfig:
    doc = node.mapping(known={"stale_after_s", "lost_after_s"})
    default = CollaboratorConfig()
    stale_s = doc["stale_after_s"].read(Duration(), default=default.stale_after_s)
    lost_s = doc["lost_after_s"].read(Duration(), default=default.lost_after_s)
    if lost_s <= stale_s:
        doc["lost_after_s"].fail("must be longer than stale_after_s")
    return CollaboratorConfig(stale_s, lost_s)


def _coalition(node: Node) -> CoalitionConfig:
    doc = node.mapping(
        known={"sync_period_s", "consensus_window_s", "member_timeout_s", "max_sync_s"}
    )
    default = CoalitionConfig()
    return CoalitionConfig(
        doc["sync_period_s"].read(Duration(), default=default.sync_period_s),
        doc["consensus_window_s"].read(Duration(), default=default.consensus_window_s),
        doc["member_timeout_s"].read(Duration(), default=default.member_timeout_s),
        doc["max_sync_s"].read(Duration(), default=default.max_sync_s),
    )


def _agents(node: Node, plugins: PluginRegistry, instance_id: int) -> list[AgentConfig]:
    agents: list[AgentConfig] = []
    seen: set[str] = set()
    for index, agent_node in enumerate(node.elements()):
        doc = agent_node.mapping(known={"name", "vehicle_id", "adapter"})
        name = doc["name"].read(Text(), default=f"agent-{index}")
        if name in seen:
            doc["name"].fail(f"{name!r} is used by another agent")
        seen.add(name)
        vehicle_id = doc["vehicle_id"].read(_NODE_ID, default=instance_id)
        if not doc["adapter"].present:
            doc["adapter"].fail("missing")
        adapter = read_plugin_ref(doc["adapter"], "adapters", plugins)
        if adapter is not None:
            agents.append(AgentConfig(name, vehicle_id, adapter))
    return agents


def load_config(
    path: str | Path,
    *,
    plugins: PluginRegistry = default_plugins,
    environ: Mapping[str, str] | None = None,
) -> InstanceConfig:
    """Read and validate a configuration file; relative paths inside are relative to it."""
    file = Path(path)
    document = read_yaml(file, ConfigError)
    return parse_config(document, str(path), plugins=plugins, base=file.parent, environ=environ)

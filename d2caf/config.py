"""Instance configuration: one YAML file describes one d2caf instance (paper III.A).

The whole file is validated before anything is built, and every problem is reported with its key
path and what was expected (``streams.acoustic.frame.tag_bits: 12 is not a multiple of 8``).
Plugin keys (message sets, transports, task dictionaries, allocators, adapters) are checked
against the plugin registry, which lists the known keys. A file with several problems reports all
of them, one per line.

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
    allocator: {kind: lalliance, ...}
    agents: [{name: auv, vehicle_id: 3, adapter: {kind: mavlink, url: "udpin:0.0.0.0:14550"}}]
    rpc: {bind: "tcp://127.0.0.1:5580", pub: "tcp://127.0.0.1:5581", max_message_bytes: 65536}
    # any address but loopback needs CURVE keys (``d2caf keys NAME``):
    #   rpc: {bind: "tcp://*:5580", curve: {server_secret_key_file: keys/server.key_secret,
    #                                       allowed_clients: [keys/operator.key, "<Z85 key>"]}}
    status_period_s: 60

No agent means topside mode: the instance listens, relays and serves the operator interface.
"""

from __future__ import annotations

import os
import reprlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from d2caf.errors import ConfigError, PluginError
from d2caf.numbers import is_finite
from d2caf.plugins import PluginRegistry
from d2caf.plugins import registry as default_plugins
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
    "endpoint_is_local",
    "load_config",
    "parse_config",
    "read_key_file",
    "z85_key",
]

_FRAME_KEYS = {
    "frame_bytes",
    "fingerprint_bits",
    "counter_bits",
    "crc",
    "auth_key_hex",
    "auth_key_env",
    "tag_bits",
    "replay_window",
    "max_acks",
}
_QUEUE_KEYS = {"priority", "ttl_s", "max_queued", "ack", "resend_after_s", "keep"}


@dataclass(frozen=True)
class PluginRef:
    """A plugin chosen by key, with its parameters."""

    kind: str
    params: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class StreamConfig:
    name: str
    transport: PluginRef
    message_set: str
    frame: Mapping[str, Any]
    """FrameConfig fields; ``auth_key`` resolved from ``auth_key_hex`` or ``auth_key_env``."""
    queues: Mapping[str, Mapping[str, Any]]
    min_frame_interval_s: float = 0.0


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
class CurveConfig:
    """ZeroMQ CURVE for the operator interface: the server's secret key and the allow-list.

    Keys are Z85 text (40 characters), as ``d2caf keys`` writes them."""

    server_secret_key: bytes = field(repr=False)
    allowed_clients: tuple[bytes, ...] = ()


@dataclass(frozen=True)
class RpcConfig:
    """The operator interface (JSON-RPC 2.0 over ZeroMQ, :mod:`d2caf.rpc`).

    ``bind``: the ROUTER endpoint of requests; ``pub``: the PUB endpoint of task and
    collaborator events (``None``: no PUB socket). Binding anything but a loopback address
    (:func:`endpoint_is_local`) requires ``curve``. ``allow_unauthenticated_writes`` lets
    clients without a CURVE key inject and cancel tasks; loopback only."""

    bind: str = "tcp://127.0.0.1:5580"
    pub: str | None = None
    curve: CurveConfig | None = None
    max_message_bytes: int = 65536
    allow_unauthenticated_writes: bool = False


_LOCAL_HOSTS = frozenset({"127.0.0.1", "localhost", "::1", "[::1]"})
_Z85 = frozenset(
    "0123456789abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ.-:+=^!/*?&<>()[]{}@%$#"
)
_MAX_MESSAGE_BYTES = 16 * 1024 * 1024


def endpoint_host(endpoint: str) -> str | None:
    """The host of a ``tcp://HOST:PORT`` endpoint; ``None`` for other transports."""
    scheme, sep, rest = endpoint.partition("://")
    if not sep or scheme != "tcp":
        return None
    host, _, _port = rest.rpartition(":")
    return host


def endpoint_is_local(endpoint: str) -> bool:
    """Whether only this machine can reach ``endpoint``: ``tcp://`` on 127.0.0.1, localhost or
    ::1 exactly, or ``ipc://`` / ``inproc://``. Other loopback addresses (127.0.0.2) count as
    remote: the rule is about what the configuration says, not about routing tables."""
    scheme = endpoint.partition("://")[0]
    if scheme in ("ipc", "inproc"):
        return True
    return endpoint_host(endpoint) in _LOCAL_HOSTS


def z85_key(text: str) -> bytes | None:
    """A CURVE key as Z85 text (40 characters), or ``None`` if ``text`` is not one."""
    text = text.strip()
    if len(text) == 40 and set(text) <= _Z85:
        return text.encode("ascii")
    return None


def read_key_file(path: Path, which: str) -> bytes:
    """The ``public-key`` or ``secret-key`` of a ZeroMQ certificate file (``d2caf keys``).

    Raises ``ValueError`` saying what is wrong."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot read {path}: {getattr(exc, 'strerror', None) or exc}") from None
    for line in text.splitlines():
        name, sep, value = line.strip().partition("=")
        if sep and name.strip() == which:
            key = z85_key(value.strip().strip('"'))
            if key is None:
                raise ValueError(f"{path}: {which} is not a 40-character Z85 key")
            return key
    raise ValueError(f"{path}: no {which} (not a ZeroMQ certificate file?)")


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
    agents: tuple[AgentConfig, ...] = ()
    rpc: RpcConfig | None = None
    status_period_s: float = 60.0

    @property
    def topside(self) -> bool:
        """No agent: the instance listens, relays and serves the operator interface."""
        return not self.agents


class _Checker:
    """Collects every problem of a document, each with its key path."""

    def __init__(self, plugins: PluginRegistry, base: Path) -> None:
        self.plugins = plugins
        self.base = base
        self.errors: list[str] = []

    def fail(self, path: str, reason: str) -> None:
        self.errors.append(f"{path}: {reason}")

    def mapping(self, value: Any, path: str, *, known: set[str] | None = None) -> Mapping[str, Any]:
        if value is None:
            return {}
        if not isinstance(value, Mapping):
            self.fail(path, f"expected a mapping, got {_show(value)}")
            return {}
        if known is not None:
            for key in value:
                if key not in known:
                    self.fail(f"{path}.{key}", f"unknown key; known: {', '.join(sorted(known))}")
        return value

    def integer(
        self,
        doc: Mapping[str, Any],
        key: str,
        path: str,
        *,
        low: int | None = None,
        high: int | None = None,
        default: int | None = None,
    ) -> int:
        where = f"{path}.{key}" if path else key
        if key not in doc:
            if default is None:
                self.fail(where, "missing")
                return low or 0
            return default
        value = doc[key]
        if not isinstance(value, int) or isinstance(value, bool):
            self.fail(where, f"expected a whole number, got {_show(value)}")
            return low or 0
        if low is not None and high is not None and not low <= value <= high:
            self.fail(where, f"{value} is not one of {low}..{high}")
        elif low is not None and value < low:
            self.fail(where, f"{value} is below {low}")
        return value

    def number(
        self, doc: Mapping[str, Any], key: str, path: str, *, default: float, positive: bool = True
    ) -> float:
        where = f"{path}.{key}" if path else key
        if key not in doc:
            return default
        value = doc[key]
        if not isinstance(value, int | float) or isinstance(value, bool) or not is_finite(value):
            self.fail(where, f"expected a number, got {_show(value)}")
            return default
        if positive and value <= 0:
            self.fail(where, f"{value} is not positive")
        return float(value)

    def text(
        self, doc: Mapping[str, Any], key: str, path: str, *, default: str | None = None
    ) -> str:
        where = f"{path}.{key}" if path else key
        if key not in doc:
            if default is None:
                self.fail(where, "missing")
                return ""
            return default
        value = doc[key]
        if not isinstance(value, str) or not value:
            self.fail(where, f"expected text, got {_show(value)}")
            return default or ""
        return value

    def plugin_key(self, group: str, key: str, path: str) -> None:
        try:
            self.plugins.load(group, key)
        except PluginError as exc:
            self.fail(path, str(exc))

    def plugin_ref(self, value: Any, group: str, path: str) -> PluginRef | None:
        if isinstance(value, str):
            value = {"kind": value}
        doc = self.mapping(value, path)
        if not doc:
            if value is None or not isinstance(value, Mapping):
                return None
            self.fail(f"{path}.kind", "missing")
            return None
        kind = doc.get("kind")
        if not isinstance(kind, str):
            self.fail(
                f"{path}.kind", "missing" if kind is None else f"expected a key, got {_show(kind)}"
            )
            return None
        self.plugin_key(group, kind, f"{path}.kind")
        return PluginRef(kind, {k: v for k, v in doc.items() if k != "kind"})


# Bounded: YAML aliases make a few lines a structure of billions of items (its repr never ends).
_REPR = reprlib.Repr()
_REPR.maxlevel = 3
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 16
_REPR.maxstring = _REPR.maxother = _REPR.maxlong = 80


def _show(value: Any) -> str:
    text = _REPR.repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def parse_config(
    document: Any,
    source: str = "<config>",
    *,
    plugins: PluginRegistry = default_plugins,
    base: Path | None = None,
    environ: Mapping[str, str] | None = None,
) -> InstanceConfig:
    """Validate a configuration document; raises one ``ConfigError`` listing every problem."""
    check = _Checker(plugins, base or Path.cwd())
    environ = os.environ if environ is None else environ
    known = {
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
    }
    if not isinstance(document, Mapping):
        raise ConfigError(f"{source}: the configuration must be a mapping, got {_show(document)}")
    doc = check.mapping(document, "", known=known)
    for problem in list(check.errors):  # top-level unknown keys have an empty prefix
        check.errors[check.errors.index(problem)] = problem.lstrip(".")

    instance = check.mapping(doc.get("instance"), "instance", known={"id", "name"})
    if "instance" not in doc:
        check.fail("instance", "missing (instance: {id: N, name: ...})")
    instance_id = check.integer(instance, "id", "instance", low=0, high=62)
    name = check.text(instance, "name", "instance", default=f"instance-{instance_id}")

    sets_value = doc.get("message_sets", ["d2caf"])
    message_sets: list[str] = []
    if not isinstance(sets_value, list) or not sets_value:
        check.fail(
            "message_sets",
            f"expected a non-empty list of message set keys, got {_show(sets_value)}",
        )
    else:
        for index, key in enumerate(sets_value):
            if not isinstance(key, str):
                check.fail(f"message_sets[{index}]", f"expected a key, got {_show(key)}")
                continue
            check.plugin_key("codecs", key, f"message_sets[{index}]")
            message_sets.append(key)

    task_dictionary = doc.get("task_dictionary")
    if task_dictionary is not None:
        if isinstance(task_dictionary, str):
            check.plugin_key("tasks", task_dictionary, "task_dictionary")
        else:
            check.fail("task_dictionary", f"expected a key, got {_show(task_dictionary)}")
            task_dictionary = None

    world_doc = check.mapping(doc.get("world"), "world", known={"store", "path"})
    store = check.text(world_doc, "store", "world", default="memory")
    if store not in ("memory", "sqlite"):
        check.fail("world.store", f"{store!r} is not one of memory, sqlite")
    world_path: Path | None = None
    if store == "sqlite":
        raw_path = check.text(world_doc, "path", "world")
        if raw_path:
            world_path = (
                (check.base / raw_path) if not Path(raw_path).is_absolute() else Path(raw_path)
            )

    streams: list[StreamConfig] = []
    streams_doc = check.mapping(doc.get("streams"), "streams")
    for stream_name, stream_value in streams_doc.items():
        path = f"streams.{stream_name}"
        stream = _stream(check, str(stream_name), stream_value, path, message_sets, environ)
        if stream is not None:
            streams.append(stream)

    collab_doc = check.mapping(
        doc.get("collaborators"), "collaborators", known={"stale_after_s", "lost_after_s"}
    )
    collaborators = CollaboratorConfig(
        check.number(collab_doc, "stale_after_s", "collaborators", default=300.0),
        check.number(collab_doc, "lost_after_s", "collaborators", default=1200.0),
    )
    if collaborators.lost_after_s <= collaborators.stale_after_s:
        check.fail("collaborators.lost_after_s", "must be longer than stale_after_s")

    coalition_doc = check.mapping(
        doc.get("coalition"),
        "coalition",
        known={"sync_period_s", "consensus_window_s", "member_timeout_s", "max_sync_s"},
    )
    coalition = CoalitionConfig(
        check.number(coalition_doc, "sync_period_s", "coalition", default=30.0),
        check.number(coalition_doc, "consensus_window_s", "coalition", default=120.0),
        check.number(coalition_doc, "member_timeout_s", "coalition", default=900.0),
        check.number(coalition_doc, "max_sync_s", "coalition", default=1800.0),
    )

    allocator = check.plugin_ref(doc.get("allocator"), "allocators", "allocator")

    agents: list[AgentConfig] = []
    agents_value = doc.get("agents", [])
    if not isinstance(agents_value, list):
        check.fail("agents", f"expected a list, got {_show(agents_value)}")
        agents_value = []
    seen_names: set[str] = set()
    for index, agent_value in enumerate(agents_value):
        path = f"agents[{index}]"
        agent_doc = check.mapping(agent_value, path, known={"name", "vehicle_id", "adapter"})
        agent_name = check.text(agent_doc, "name", path, default=f"agent-{index}")
        if agent_name in seen_names:
            check.fail(f"{path}.name", f"{agent_name!r} is used by another agent")
        seen_names.add(agent_name)
        vehicle_id = check.integer(
            agent_doc, "vehicle_id", path, low=0, high=62, default=instance_id
        )
        if "adapter" not in agent_doc:
            check.fail(f"{path}.adapter", "missing")
            continue
        adapter = check.plugin_ref(agent_doc["adapter"], "adapters", f"{path}.adapter")
        if adapter is not None:
            agents.append(AgentConfig(agent_name, vehicle_id, adapter))

    rpc: RpcConfig | None = None
    if "rpc" in doc:
        rpc = _rpc(check, doc["rpc"], environ)
    status_period_s = check.number(doc, "status_period_s", "", default=60.0)

    if check.errors:
        raise ConfigError("\n".join(f"{source}: {problem}" for problem in check.errors))
    return InstanceConfig(
        id=instance_id,
        name=name,
        source=source,
        message_sets=tuple(message_sets),
        task_dictionary=task_dictionary,
        world=WorldConfig(store, world_path),
        streams=tuple(streams),
        collaborators=collaborators,
        coalition=coalition,
        allocator=allocator,
        agents=tuple(agents),
        rpc=rpc,
        status_period_s=status_period_s,
    )


def _stream(
    check: _Checker,
    name: str,
    value: Any,
    path: str,
    message_sets: Sequence[str],
    environ: Mapping[str, str],
) -> StreamConfig | None:
    doc = check.mapping(
        value, path, known={"transport", "message_set", "frame", "queues", "min_frame_interval_s"}
    )
    if not doc and not isinstance(value, Mapping):
        return None
    if "transport" not in doc:
        check.fail(f"{path}.transport", "missing")
    transport = check.plugin_ref(doc.get("transport"), "transports", f"{path}.transport")
    message_set = check.text(
        doc, "message_set", path, default=message_sets[0] if message_sets else "d2caf"
    )
    if message_sets and message_set not in message_sets:
        check.fail(
            f"{path}.message_set",
            f"{message_set!r} is not one of message_sets ({', '.join(message_sets)})",
        )
    frame_doc = dict(check.mapping(doc.get("frame"), f"{path}.frame", known=_FRAME_KEYS))
    key_hex = frame_doc.pop("auth_key_hex", None)
    key_env = frame_doc.pop("auth_key_env", None)
    if key_hex is not None and key_env is not None:
        check.fail(f"{path}.frame.auth_key_hex", "give auth_key_hex or auth_key_env, not both")
    if key_env is not None:
        if not isinstance(key_env, str) or key_env not in environ:
            check.fail(f"{path}.frame.auth_key_env", f"environment variable {key_env!r} is not set")
        else:
            key_hex = environ[key_env]
    if key_hex is not None:
        try:
            frame_doc["auth_key"] = bytes.fromhex(str(key_hex))
        except ValueError:
            check.fail(f"{path}.frame.auth_key_hex", "not hex text")
    _check_frame(check, frame_doc, f"{path}.frame")
    queues_doc = check.mapping(doc.get("queues"), f"{path}.queues")
    queues: dict[str, Mapping[str, Any]] = {}
    for key, policy in queues_doc.items():
        policy_doc = check.mapping(policy, f"{path}.queues.{key}", known=_QUEUE_KEYS)
        _check_policy(check, policy_doc, f"{path}.queues.{key}")
        queues[str(key)] = policy_doc
    interval = check.number(doc, "min_frame_interval_s", path, default=0.0, positive=False)
    if interval < 0:
        check.fail(f"{path}.min_frame_interval_s", f"{interval} is negative")
    if transport is None:
        return None
    return StreamConfig(name, transport, message_set, frame_doc, queues, interval)


_RPC_KEYS = {"bind", "pub", "curve", "max_message_bytes", "allow_unauthenticated_writes"}
_CURVE_KEYS = {"server_secret_key_file", "server_secret_key_env", "allowed_clients"}


def _endpoint(check: _Checker, value: Any, path: str) -> str:
    if not isinstance(value, str):
        check.fail(path, f"expected an endpoint like tcp://127.0.0.1:5580, got {_show(value)}")
        return ""
    scheme, sep, rest = value.partition("://")
    if not sep or scheme not in ("tcp", "ipc", "inproc") or not rest:
        check.fail(path, f"{value!r} is not a tcp://, ipc:// or inproc:// endpoint")
        return ""
    if scheme == "tcp":
        host, colon, port = rest.rpartition(":")
        if not colon or not host or not (port == "*" or (port.isdigit() and 0 < int(port) < 65536)):
            check.fail(path, f"{value!r}: expected tcp://HOST:PORT (PORT 1..65535 or *)")
            return ""
    return value


def _rpc(check: _Checker, value: Any, environ: Mapping[str, str]) -> RpcConfig | None:
    doc = check.mapping(value, "rpc", known=_RPC_KEYS)
    bind = _endpoint(check, doc.get("bind", RpcConfig.bind), "rpc.bind")
    pub = None if doc.get("pub") is None else _endpoint(check, doc["pub"], "rpc.pub")
    if pub and pub == bind and not pub.endswith(":*"):
        check.fail("rpc.pub", f"{pub!r} is also rpc.bind")
    size = check.integer(
        doc, "max_message_bytes", "rpc", low=256, high=_MAX_MESSAGE_BYTES, default=65536
    )
    writes = doc.get("allow_unauthenticated_writes", False)
    if not isinstance(writes, bool):
        check.fail(
            "rpc.allow_unauthenticated_writes", f"expected true or false, got {_show(writes)}"
        )
        writes = False
    curve = None if doc.get("curve") is None else _curve(check, doc["curve"], environ)
    if doc.get("curve") is None:  # (a curve section with errors has reported them)
        for key, endpoint in (("bind", bind), ("pub", pub)):
            if endpoint and not endpoint_is_local(endpoint):
                check.fail(
                    f"rpc.{key}",
                    f"{endpoint!r} is not a loopback address (127.0.0.1, localhost, ::1): "
                    "listening there requires rpc.curve with allowed_clients",
                )
    if writes:
        for key, endpoint in (("bind", bind), ("pub", pub)):
            if endpoint and not endpoint_is_local(endpoint):
                check.fail(
                    "rpc.allow_unauthenticated_writes",
                    f"only for a loopback rpc.{key} ({endpoint!r} is not one)",
                )
    return RpcConfig(bind, pub, curve, size, writes)


def _curve(check: _Checker, value: Any, environ: Mapping[str, str]) -> CurveConfig | None:
    path = "rpc.curve"
    doc = check.mapping(value, path, known=_CURVE_KEYS)
    if not doc:
        if isinstance(value, Mapping):
            check.fail(f"{path}.server_secret_key_file", "missing")
        return None
    secret: bytes | None = None
    key_file, key_env = doc.get("server_secret_key_file"), doc.get("server_secret_key_env")
    if key_file is not None and key_env is not None:
        check.fail(
            f"{path}.server_secret_key_file",
            "give server_secret_key_file or server_secret_key_env, not both",
        )
    elif key_file is not None:
        where = f"{path}.server_secret_key_file"
        if not isinstance(key_file, str) or not key_file:
            check.fail(where, f"expected a file name, got {_show(key_file)}")
        else:
            try:
                secret = read_key_file(_resolve(check.base, key_file), "secret-key")
            except ValueError as exc:
                check.fail(where, str(exc))
    elif key_env is not None:
        where = f"{path}.server_secret_key_env"
        if not isinstance(key_env, str) or key_env not in environ:
            check.fail(where, f"environment variable {key_env!r} is not set")
        else:
            secret = z85_key(environ[key_env])
            if secret is None:
                check.fail(where, f"${key_env} is not a 40-character Z85 secret key")
    else:
        check.fail(f"{path}.server_secret_key_file", "missing (or server_secret_key_env)")
    allowed: list[bytes] = []
    clients = doc.get("allowed_clients")
    where = f"{path}.allowed_clients"
    if isinstance(clients, str):
        clients = [clients]
    if not isinstance(clients, list) or not clients:
        check.fail(
            where,
            "expected a non-empty list of client public keys (Z85) or key files, "
            f"got {_show(clients)}",
        )
        clients = []
    for index, entry in enumerate(clients):
        item = f"{where}[{index}]"
        if not isinstance(entry, str) or not entry:
            check.fail(item, f"expected a public key or a key file, got {_show(entry)}")
            continue
        key = z85_key(entry)
        if key is not None:
            allowed.append(key)
            continue
        file = _resolve(check.base, entry)
        files = sorted(file.glob("*.key")) if file.is_dir() else [file]
        if not files:
            check.fail(item, f"{file}: a directory without *.key files")
        for one in files:
            try:
                allowed.append(read_key_file(one, "public-key"))
            except ValueError as exc:
                check.fail(item, f"not a 40-character Z85 key, and {exc}")
    if secret is None:
        return None
    return CurveConfig(secret, tuple(dict.fromkeys(allowed)))


def _resolve(base: Path, name: str) -> Path:
    path = Path(name).expanduser()
    return path if path.is_absolute() else base / path


def _check_frame(check: _Checker, frame_doc: Mapping[str, Any], path: str) -> None:
    from d2caf.link.frames import FrameConfig

    try:
        FrameConfig(**frame_doc)
    except ConfigError as exc:
        check.fail(path + "." + str(exc).split(":", 1)[0], str(exc).split(":", 1)[-1].strip())
    except TypeError as exc:
        check.fail(path, str(exc))


def _check_policy(check: _Checker, policy_doc: Mapping[str, Any], path: str) -> None:
    from d2caf.link.queue import QueuePolicy

    try:
        QueuePolicy(**policy_doc)
    except ConfigError as exc:
        check.fail(path + "." + str(exc).split(":", 1)[0], str(exc).split(":", 1)[-1].strip())
    except TypeError as exc:
        check.fail(path, str(exc))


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

"""The plugin registry: every pluggable part of d2caf is found here by key.

Built-in plugins are listed as ``key -> "module:attr"`` strings and imported only when a
configuration asks for them, so an instance that never talks CAN never imports python-can.
Third parties add keys through entry points (group ``d2caf.<group>``) or :meth:`PluginRegistry.register`.
A plugin is checked when it is registered or first loaded; an unknown key raises one
:class:`~d2caf.errors.PluginError` that lists the known keys.

Adapters, transports and allocators take parameters from their configuration entry. Such a
plugin may declare them (its ``parameters`` attribute, a :class:`~d2caf.parameters.Parameters`:
see :mod:`d2caf.parameters`); :meth:`PluginRegistry.parameters` gives the declaration, and the
configuration loader checks the entry with it before anything is built. A plugin that declares
nothing has its parameters passed through unchecked.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

from d2caf.errors import PluginError, UsageError
from d2caf.parameters import Parameters, declared_parameters

__all__ = ["GROUPS", "PluginGroup", "PluginRegistry", "registry"]

Checker = Callable[[Any], str | None]
"""Returns None when a plugin object has the right shape, else the reason it has not."""


def _check_callable(obj: Any) -> str | None:
    return None if callable(obj) else f"expected a callable, got {type(obj).__name__}"


def _check_class_with(*methods: str) -> Checker:
    def check(obj: Any) -> str | None:
        if not inspect.isclass(obj):
            return f"expected a class, got {type(obj).__name__}"
        missing = [name for name in methods if not callable(getattr(obj, name, None))]
        if missing:
            return f"class {obj.__qualname__} lacks method(s) {', '.join(missing)}"
        return None

    return check


def _check_has(*methods: str) -> Checker:
    def check(obj: Any) -> str | None:
        missing = [name for name in methods if not callable(getattr(obj, name, None))]
        return f"lacks method(s) {', '.join(missing)}" if missing else None

    return check


@dataclass(frozen=True)
class PluginGroup:
    """One kind of plugin: its name, its built-ins and the check every plugin of it must pass."""

    name: str
    check: Checker
    builtins: dict[str, str] = field(default_factory=dict)
    description: str = ""
    takes_parameters: bool = False
    """Its plugins are called with a configuration entry's parameters, and may declare them."""

    @property
    def entry_point_group(self) -> str:
        return f"d2caf.{self.name}"


GROUPS: dict[str, PluginGroup] = {
    group.name: group
    for group in (
        PluginGroup(
            "codecs",
            _check_callable,
            {
                "d2caf": "d2caf_codecs.sets:d2caf_message_set",
                "d2caf-wide": "d2caf_codecs.sets:d2caf_wide_message_set",
                "ccl": "d2caf_codecs.ccl_messages:ccl_message_set",
                "janus": "d2caf_codecs.janus:janus_message_set",
            },
            "message sets: a callable returning a d2caf.codec.CodecSet",
        ),
        PluginGroup(
            "field_codecs",
            _check_class_with("encode", "decode"),
            {
                "ccl.depth": "d2caf_codecs.ccl_messages:DepthCodec",
                "ccl.salinity": "d2caf_codecs.ccl_messages:SalinityCodec",
                "janus.crc8": "d2caf_codecs.janus:Crc8Codec",
            },
            "custom field codecs for compact specs: a FieldCodec subclass",
        ),
        PluginGroup(
            "spec_formats",
            _check_has("load", "check"),
            {"compact": "d2caf_codecs.compact.format:COMPACT_FORMAT"},
            "spec file formats: an object with load(path) and check(codec_set, ...)",
        ),
        PluginGroup(
            "adapters",
            _check_callable,
            {
                "mavlink": "d2caf_adapters.mavlink:mavlink_adapter",
                "can": "d2caf_adapters.can:can_adapter",
                "ccl": "d2caf_adapters.detached_ccl:ccl_adapter",
            },
            "vehicle adapters: a callable (params, *, vehicle_id, name) -> VehicleAdapter",
            takes_parameters=True,
        ),
        PluginGroup(
            "sim_vehicles",
            _check_callable,
            {},
            "a scenario's vehicle on an adapter plugin of the same key, in the simulator: a "
            "callable (vehicle_config, vehicle) -> an object with step(now_s), "
            "make_adapter(*, vehicle_id, name) -> VehicleAdapter and adapter_params (the "
            "instance configuration's adapter entry) (d2caf_sitl.squad_build.PluginVehicle)",
        ),
        PluginGroup(
            "allocators",
            _check_callable,
            {
                "lalliance": "d2caf.allocation.lalliance:lalliance_allocator",
                "solo": "d2caf.allocation.solo:solo_allocator",
                "auction": "d2caf.allocation.auction:auction_allocator",
                "cbba": "d2caf.allocation.cbba:cbba_allocator",
                "oracle": "d2caf.allocation.oracle:oracle_allocator",
            },
            "task allocators: a callable (params) -> Allocator",
            takes_parameters=True,
        ),
        PluginGroup(
            "transports",
            _check_callable,
            {
                "broker": "d2caf.runtime.zmq_link:broker_transport",
                "zmq": "d2caf.runtime.zmq_link:pubsub_transport",
                "modem": "d2caf.runtime.modem_link:modem_transport",
                "micromodem": "d2caf.runtime.modem_link:micromodem_transport",
            },
            "link transports: a callable (params, *, node, name) -> Transport",
            takes_parameters=True,
        ),
        PluginGroup(
            "modems",
            _check_callable,
            {"micromodem": "d2caf_adapters.modems.micromodem:micromodem_driver"},
            "acoustic modem drivers: a callable (params, *, where) -> d2caf.modem.ModemDriver",
        ),
        PluginGroup(
            "simulators",
            _check_callable,
            {
                "sitl": "d2caf_sitl.cli:run_sim",
                "squad": "d2caf_sitl.squad_console:run_squad_console",
                "scenarios": "d2caf_sitl.scenario_catalog:scenario_command",
            },
            "what `d2caf sim` runs: a callable (scenario_path, *, seed, allocator, report_path,"
            " plot_path, duration_s, quiet, pace, topside, port) -> report; `d2caf squad`"
            " (squad) and `d2caf scenario` (scenarios)",
        ),
        PluginGroup(
            "sweeps",
            _check_callable,
            {"sitl": "d2caf_sitl.sweep:run_sweep"},
            "what `d2caf sweep` runs: a callable (sweep_path, *, scheduler, workers, out_dir,"
            " resume, rerun_id, max_runs, quiet) -> exit status",
        ),
        PluginGroup(
            "tasks",
            _check_has("to_message", "from_message"),
            {"mcm": "d2caf.mcm_tasks:MCM_TASKS"},
            "task dictionaries: a TaskDictionary",
        ),
    )
}


@dataclass
class _Entry:
    origin: str
    target: str | None = None  # "module:attr" for lazily imported plugins
    loader: Callable[[], Any] | None = None  # entry point load
    obj: Any = None
    loaded: bool = False
    clash: str | None = None  # another distribution provides the same key


class PluginRegistry:
    """Keys to plugin objects, per group; lazy, checked, with one clear error for unknown keys."""

    def __init__(
        self, groups: Iterable[PluginGroup] = GROUPS.values(), *, entry_points: bool = True
    ):
        self._groups = {group.name: group for group in groups}
        self._entries: dict[str, dict[str, _Entry]] = {}
        for group in self._groups.values():
            entries = {
                key: _Entry(origin="d2caf (built-in)", target=target)
                for key, target in group.builtins.items()
            }
            self._entries[group.name] = entries
        if entry_points:
            self._add_entry_points()

    def _group(self, name: str) -> PluginGroup:
        try:
            return self._groups[name]
        except KeyError:
            raise PluginError(
                f"unknown plugin group {name!r}; known groups: {', '.join(sorted(self._groups))}"
            ) from None

    def _add_entry_points(self) -> None:
        for group in self._groups.values():
            for entry_point in metadata.entry_points(group=group.entry_point_group):
                dist = entry_point.dist.name if entry_point.dist is not None else "unknown"
                origin = f"distribution {dist!r} (entry point {entry_point.value})"
                entry = _Entry(origin, loader=entry_point.load)
                existing = self._entries[group.name].get(entry_point.name)
                if existing is not None:
                    # An installed package must not break `import d2caf`: the clash is reported
                    # when the key is used.
                    existing.clash = f"{origin} and {existing.origin} both provide it"
                    continue
                self._entries[group.name][entry_point.name] = entry

    def _add(self, group: str, key: str, entry: _Entry) -> None:
        entries = self._entries[group]
        if key in entries:
            raise PluginError(
                f"{group} plugin {key!r} from {entry.origin} clashes with the one from "
                f"{entries[key].origin}"
            )
        entries[key] = entry

    def register(self, group: str, key: str, obj: Any, *, origin: str = "register()") -> None:
        """Add a plugin object under ``key``; it is checked now, and duplicates are refused."""
        spec = self._group(group)
        reason = self._shape(spec, obj)
        if reason is not None:
            raise PluginError(f"{group} plugin {key!r} from {origin}: {reason}")
        self._add(group, key, _Entry(origin, obj=obj, loaded=True))

    def unregister(self, group: str, key: str) -> None:
        """Remove a plugin (no error if absent): for tests and interactive sessions."""
        self._entries[self._group(group).name].pop(key, None)

    def keys(self, group: str) -> list[str]:
        """The known keys of a group, sorted."""
        return sorted(self._entries[self._group(group).name])

    def load(self, group: str, key: str) -> Any:
        """The plugin object for ``key``, imported on first use and checked then."""
        spec = self._group(group)
        entries = self._entries[spec.name]
        entry = entries.get(key)
        if entry is None:
            known = ", ".join(sorted(entries)) or "none"
            raise PluginError(f"unknown {group} plugin {key!r}; known keys: {known}")
        if entry.clash is not None:
            raise PluginError(f"{group} plugin {key!r} is ambiguous: {entry.clash}")
        if not entry.loaded:
            entry.obj = self._import(group, key, entry)
            reason = self._shape(spec, entry.obj)
            if reason is not None:
                raise PluginError(f"{group} plugin {key!r} from {entry.origin}: {reason}")
            entry.loaded = True
        return entry.obj

    def parameters(self, group: str, key: str) -> Parameters | None:
        """The parameters the plugin ``key`` declares (loading it), ``None`` if it declares
        none or its group takes no parameters."""
        obj = self.load(group, key)
        if not self._groups[group].takes_parameters:
            return None
        return declared_parameters(obj)  # checked when it was loaded

    @staticmethod
    def _shape(spec: PluginGroup, obj: Any) -> str | None:
        """Why ``obj`` cannot be a plugin of ``spec``, or None."""
        reason = spec.check(obj)
        if reason is None and spec.takes_parameters:
            try:
                declared_parameters(obj)
            except UsageError as exc:
                reason = str(exc)
        return reason

    @staticmethod
    def _import(group: str, key: str, entry: _Entry) -> Any:
        try:
            if entry.loader is not None:
                return entry.loader()
            if entry.target is None:
                raise PluginError(f"{group} plugin {key!r} has neither a target nor a loader")
            module_name, _, attr = entry.target.partition(":")
            module = importlib.import_module(module_name)
            return getattr(module, attr)
        except Exception as exc:  # whatever a plugin module raises, the error names the plugin
            raise PluginError(
                f"{group} plugin {key!r} from {entry.origin} cannot load: "
                f"{type(exc).__name__}: {exc}"
            ) from exc


registry = PluginRegistry()
"""The process-wide registry: built-ins plus every installed entry point."""

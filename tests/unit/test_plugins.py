"""The plugin registry: lazy built-ins, checked registration, one clear error, entry points."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import pytest

import d2caf.plugins
from d2caf.errors import PluginError
from d2caf.plugins import GROUPS, PluginGroup, PluginRegistry, registry


def _callable_check(obj: Any) -> str | None:
    return None if callable(obj) else f"expected a callable, got {type(obj).__name__}"


def write_module(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str, text: str) -> str:
    """A module ``name`` in tmp_path, importable for this test only."""
    (tmp_path / f"{name}.py").write_text(text, encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, name, raising=False)
    return name


@pytest.fixture
def no_entry_points(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(d2caf.plugins.metadata, "entry_points", lambda **_: [])


# -- built-ins and unknown keys ------------------------------------------------------------------
def test_builtin_groups_and_keys() -> None:
    assert {"codecs", "field_codecs", "spec_formats", "adapters", "allocators"} <= set(GROUPS)
    assert {"d2caf", "ccl"} <= set(registry.keys("codecs"))
    assert {"ccl.depth", "ccl.salinity"} <= set(registry.keys("field_codecs"))
    assert "compact" in registry.keys("spec_formats")
    assert GROUPS["codecs"].entry_point_group == "d2caf.codecs"


def test_unknown_key_lists_the_known_keys() -> None:
    with pytest.raises(PluginError) as caught:
        registry.load("codecs", "nmea")
    text = str(caught.value)
    assert "'nmea'" in text
    assert "codecs" in text
    for key in registry.keys("codecs"):
        assert key in text


def test_unknown_key_in_an_empty_group_says_none() -> None:
    plugins = PluginRegistry([PluginGroup("widgets", _callable_check)], entry_points=False)
    with pytest.raises(PluginError, match="unknown widgets plugin 'w'; known keys: none"):
        plugins.load("widgets", "w")


def test_unknown_group_lists_the_known_groups() -> None:
    with pytest.raises(PluginError) as caught:
        registry.keys("gadgets")
    assert "'gadgets'" in str(caught.value)
    for name in GROUPS:
        assert name in str(caught.value)


# -- lazy import --------------------------------------------------------------------------------
def test_builtin_is_imported_only_on_load(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, no_entry_points: None
) -> None:
    name = write_module(
        tmp_path,
        monkeypatch,
        "d2caf_test_lazy_widget",
        "IMPORTS = []\ndef make():\n    return 42\n",
    )
    group = PluginGroup("widgets", _callable_check, {"lazy": f"{name}:make"})
    plugins = PluginRegistry([group])
    assert plugins.keys("widgets") == ["lazy"]
    assert name not in sys.modules
    factory = plugins.load("widgets", "lazy")
    assert name in sys.modules
    assert factory() == 42
    assert plugins.load("widgets", "lazy") is factory  # loaded once, then cached


def test_shipped_builtins_are_import_strings() -> None:
    for group in GROUPS.values():
        for target in group.builtins.values():
            module, _, attr = target.partition(":")
            assert module and attr, target


# -- shape checks ---------------------------------------------------------------------------------
def test_register_refuses_a_non_callable_naming_the_key() -> None:
    plugins = PluginRegistry(entry_points=False)
    with pytest.raises(PluginError) as caught:
        plugins.register("codecs", "broken_set", 42)
    assert "'broken_set'" in str(caught.value)
    assert "callable" in str(caught.value)
    assert "broken_set" not in plugins.keys("codecs")


def test_register_refuses_a_field_codec_without_methods() -> None:
    class Incomplete:
        def encode(self, value: Any) -> int:
            return 0

    plugins = PluginRegistry(entry_points=False)
    with pytest.raises(PluginError, match=r"'half'.*decode"):
        plugins.register("field_codecs", "half", Incomplete)
    with pytest.raises(PluginError, match="expected a class"):
        plugins.register("field_codecs", "instance", Incomplete())


def test_register_names_its_origin_in_errors() -> None:
    plugins = PluginRegistry(entry_points=False)
    with pytest.raises(PluginError, match="from acme-tools"):
        plugins.register("allocators", "greedy", "not callable", origin="acme-tools")


def test_register_and_load_and_unregister() -> None:
    plugins = PluginRegistry(entry_points=False)

    def allocator() -> str:
        return "ok"

    plugins.register("allocators", "mine", allocator)
    assert plugins.load("allocators", "mine") is allocator
    plugins.unregister("allocators", "mine")
    plugins.unregister("allocators", "mine")  # twice is fine
    with pytest.raises(PluginError, match="unknown allocators plugin 'mine'"):
        plugins.load("allocators", "mine")


def test_a_fresh_registry_does_not_touch_the_global_one() -> None:
    plugins = PluginRegistry()
    plugins.register("allocators", "local_only", lambda: None)
    assert "local_only" not in registry.keys("allocators")


def test_a_loaded_builtin_is_checked(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, no_entry_points: None
) -> None:
    name = write_module(tmp_path, monkeypatch, "d2caf_test_shape_widget", "VALUE = 3\n")
    plugins = PluginRegistry([PluginGroup("widgets", _callable_check, {"three": f"{name}:VALUE"})])
    with pytest.raises(PluginError, match=r"widgets plugin 'three' .*expected a callable, got int"):
        plugins.load("widgets", "three")


# -- duplicates ---------------------------------------------------------------------------------
def test_duplicate_keys_are_refused_naming_both_origins() -> None:
    plugins = PluginRegistry(entry_points=False)
    plugins.register("allocators", "greedy", lambda: 1, origin="first-dist")
    with pytest.raises(PluginError) as caught:
        plugins.register("allocators", "greedy", lambda: 2, origin="second-dist")
    text = str(caught.value)
    assert "'greedy'" in text
    assert "first-dist" in text
    assert "second-dist" in text
    assert plugins.load("allocators", "greedy")() == 1  # the first one stays


def test_a_key_clashing_with_a_builtin_is_refused() -> None:
    plugins = PluginRegistry(entry_points=False)
    with pytest.raises(PluginError, match=r"'d2caf'.*from mine.*built-in"):
        plugins.register("codecs", "d2caf", lambda: None, origin="mine")


# -- import failures ------------------------------------------------------------------------------
def test_a_missing_module_raises_plugin_error_naming_the_key(no_entry_points: None) -> None:
    group = PluginGroup("widgets", _callable_check, {"ghost": "d2caf_test_no_such_module:make"})
    plugins = PluginRegistry([group])
    with pytest.raises(PluginError) as caught:
        plugins.load("widgets", "ghost")
    assert "'ghost'" in str(caught.value)
    assert "d2caf_test_no_such_module" in str(caught.value)
    assert isinstance(caught.value.__cause__, ImportError)


def test_a_missing_attribute_raises_plugin_error_naming_the_key(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, no_entry_points: None
) -> None:
    name = write_module(tmp_path, monkeypatch, "d2caf_test_attr_widget", "x = 1\n")
    plugins = PluginRegistry([PluginGroup("widgets", _callable_check, {"nope": f"{name}:make"})])
    with pytest.raises(PluginError, match=r"widgets plugin 'nope'.*cannot load"):
        plugins.load("widgets", "nope")


@pytest.mark.parametrize(
    "text",
    ["raise RuntimeError('driver library missing')\n", "def make(:\n"],
    ids=["raises", "syntax"],
)
def test_a_module_failing_while_importing_raises_plugin_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, no_entry_points: None, text: str
) -> None:
    name = write_module(tmp_path, monkeypatch, "d2caf_test_failing_widget", text)
    plugins = PluginRegistry([PluginGroup("widgets", _callable_check, {"failing": f"{name}:make"})])
    with pytest.raises(PluginError, match="'failing'"):
        plugins.load("widgets", "failing")


# -- entry points ---------------------------------------------------------------------------------
@dataclass
class FakeDist:
    name: str


@dataclass
class FakeEntryPoint:
    """What d2caf.plugins reads from an entry point: name, value, dist, load()."""

    name: str
    value: str
    dist: FakeDist | None
    loads: int = 0

    def load(self) -> Any:
        self.loads += 1
        module, _, attr = self.value.partition(":")
        return getattr(__import__(module), attr)


def fake_entry_points(table: dict[str, list[Any]]) -> Any:
    def entry_points(*, group: str) -> list[Any]:
        return list(table.get(group, []))

    return entry_points


def test_entry_points_are_discovered_and_loaded_lazily(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    name = write_module(
        tmp_path, monkeypatch, "d2caf_test_ep_widget", "def make():\n    return 'from ep'\n"
    )
    entry = metadata.EntryPoint(name="acme", value=f"{name}:make", group="d2caf.widgets")
    monkeypatch.setattr(
        d2caf.plugins.metadata, "entry_points", fake_entry_points({"d2caf.widgets": [entry]})
    )
    plugins = PluginRegistry([PluginGroup("widgets", _callable_check)])
    assert plugins.keys("widgets") == ["acme"]
    assert name not in sys.modules
    assert plugins.load("widgets", "acme")() == "from ep"
    assert name in sys.modules


def test_entry_point_groups_are_named_after_the_plugin_group(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    asked: list[str] = []

    def entry_points(*, group: str) -> list[Any]:
        asked.append(group)
        return []

    monkeypatch.setattr(d2caf.plugins.metadata, "entry_points", entry_points)
    PluginRegistry()
    assert sorted(asked) == sorted(f"d2caf.{name}" for name in GROUPS)


def test_an_entry_point_of_the_wrong_shape_names_its_distribution(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    name = write_module(tmp_path, monkeypatch, "d2caf_test_ep_shape", "VALUE = 7\n")
    entry = FakeEntryPoint("seven", f"{name}:VALUE", FakeDist("acme-widgets"))
    monkeypatch.setattr(
        d2caf.plugins.metadata, "entry_points", fake_entry_points({"d2caf.widgets": [entry]})
    )
    plugins = PluginRegistry([PluginGroup("widgets", _callable_check)])
    assert entry.loads == 0
    with pytest.raises(PluginError) as caught:
        plugins.load("widgets", "seven")
    assert "'seven'" in str(caught.value)
    assert "acme-widgets" in str(caught.value)


def test_an_entry_point_that_cannot_import_raises_plugin_error(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    entry = FakeEntryPoint("ghost", "d2caf_test_no_such_ep_module:make", FakeDist("acme"))
    monkeypatch.setattr(
        d2caf.plugins.metadata, "entry_points", fake_entry_points({"d2caf.widgets": [entry]})
    )
    plugins = PluginRegistry([PluginGroup("widgets", _callable_check)])
    with pytest.raises(PluginError, match=r"widgets plugin 'ghost' from distribution 'acme'"):
        plugins.load("widgets", "ghost")


def test_an_entry_point_clashing_with_a_builtin_names_both(monkeypatch: pytest.MonkeyPatch) -> None:
    entry = FakeEntryPoint("d2caf", "json:dumps", FakeDist("evil-codecs"))
    monkeypatch.setattr(
        d2caf.plugins.metadata, "entry_points", fake_entry_points({"d2caf.codecs": [entry]})
    )
    plugins = PluginRegistry()  # an installed package must not break `import d2caf`
    with pytest.raises(PluginError) as caught:
        plugins.load("codecs", "d2caf")
    text = str(caught.value)
    assert "'d2caf'" in text
    assert "evil-codecs" in text
    assert "built-in" in text
    assert callable(plugins.load("codecs", "ccl"))  # the other keys still load


def test_two_entry_points_with_one_key_name_both_distributions(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    first = FakeEntryPoint("twin", "json:dumps", FakeDist("dist-one"))
    second = FakeEntryPoint("twin", "json:loads", FakeDist("dist-two"))
    monkeypatch.setattr(
        d2caf.plugins.metadata,
        "entry_points",
        fake_entry_points({"d2caf.widgets": [first, second]}),
    )
    plugins = PluginRegistry([PluginGroup("widgets", _callable_check)])
    assert plugins.keys("widgets") == ["twin"]
    with pytest.raises(PluginError) as caught:
        plugins.load("widgets", "twin")
    assert "dist-one" in str(caught.value)
    assert "dist-two" in str(caught.value)

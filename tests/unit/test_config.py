"""Instance configuration: examples load; broken configurations name the key that is wrong."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
import yaml

from d2caf.config import load_config, parse_config
from d2caf.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = sorted((ROOT / "examples").glob("*.yaml"))
KEYS = {"D2CAF_ACOUSTIC_KEY": "00" * 16, "D2CAF_SHORE_KEY": "11" * 32}

GOOD: dict[str, Any] = {
    "instance": {"id": 3, "name": "reacq-1"},
    "message_sets": ["d2caf"],
    "task_dictionary": "mcm",
    "world": {"store": "sqlite", "path": "state/r.sqlite"},
    "streams": {
        "acoustic": {
            "transport": {"kind": "broker", "endpoint": "tcp://127.0.0.1:5570"},
            "message_set": "d2caf",
            "frame": {"frame_bytes": 32, "tag_bits": 32, "auth_key_hex": "00" * 16},
            "queues": {"d2caf.Status": {"priority": 1.0, "ttl_s": 120.0}},
            "min_frame_interval_s": 3.2,
        }
    },
    "collaborators": {"stale_after_s": 300, "lost_after_s": 1200},
    "coalition": {"sync_period_s": 30},
    "status_period_s": 60,
}


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_every_example_config_loads(path: Path) -> None:
    config = load_config(path, environ=KEYS)
    assert config.streams
    # the operator's examples serve the page; a vehicle's need not
    assert config.topside or path.name.startswith(("vehicle-", "gateway-"))
    assert config.world.path is not None and config.world.path.is_relative_to(ROOT / "examples")


def test_a_good_config_gives_the_parts() -> None:
    config = parse_config(copy.deepcopy(GOOD), "good.yaml", base=Path("/base"))
    assert (config.id, config.name, config.task_dictionary) == (3, "reacq-1", "mcm")
    (stream,) = config.streams
    assert stream.name == "acoustic" and stream.transport.kind == "broker"
    assert stream.frame["auth_key"] == bytes(16) and "auth_key_hex" not in stream.frame
    assert config.world.path == Path("/base/state/r.sqlite")
    assert config.topside


def _broken(path: str, value: Any) -> dict[str, Any]:
    """GOOD with the value at a dotted path replaced (``...``: deleted)."""
    document = copy.deepcopy(GOOD)
    *parents, last = path.split(".")
    node = document
    for part in parents:
        node = node[part]
    if value is ...:
        del node[last]
    else:
        node[last] = value
    return document


BROKEN: list[tuple[str, Any, str]] = [
    ("instance", ..., "instance: missing"),
    ("instance.id", ..., "instance.id: missing"),
    ("instance.id", 70, "instance.id: expected an instance id in 0..62, got 70"),
    ("instance.id", 70_000, "instance.id: expected a whole number in 0..65534, got 70000"),
    ("instance.id", "three", "instance.id: expected a whole number"),
    ("instance.colour", "red", "instance.colour: unknown key"),
    ("message_sets", [], "message_sets: expected a non-empty list"),
    (
        "message_sets",
        ["d2caf", "nmea"],
        "message_sets[1]: unknown codecs plugin 'nmea'; known keys: ccl, d2caf",
    ),
    ("task_dictionary", "asw", "task_dictionary: unknown tasks plugin 'asw'; known keys: mcm"),
    (
        "world.store",
        "postgres",
        "world.store: expected one of memory, sqlite, got 'postgres'",
    ),
    ("world.path", ..., "world.path: missing"),
    ("streams.acoustic.transport", ..., "streams.acoustic.transport: missing"),
    (
        "streams.acoustic.transport",
        {"kind": "carrier-pigeon"},
        "streams.acoustic.transport.kind: unknown transports plugin 'carrier-pigeon'",
    ),
    ("streams.acoustic.transport", {"endpoint": "x"}, "streams.acoustic.transport.kind: missing"),
    (
        "streams.acoustic.message_set",
        "ccl",
        "streams.acoustic.message_set: 'ccl' is not one of message_sets",
    ),
    ("streams.acoustic.frame.tag_bits", 12, "streams.acoustic.frame.tag_bits:"),
    ("streams.acoustic.frame.crc", "crc-99", "streams.acoustic.frame.crc:"),
    (
        "streams.acoustic.frame.auth_key_hex",
        "zz",
        "streams.acoustic.frame.auth_key_hex: not hex text",
    ),
    (
        "streams.acoustic.frame.auth_key_env",
        "NO_SUCH_VARIABLE",
        "streams.acoustic.frame.auth_key_hex: give auth_key_hex or auth_key_env, not both",
    ),
    ("streams.acoustic.frame.speed", 3, "streams.acoustic.frame.speed: unknown key"),
    (
        "streams.acoustic.queues",
        {"d2caf.Status": {"ttl_s": -1}},
        "streams.acoustic.queues.d2caf.Status.ttl_s:",
    ),
    (
        "streams.acoustic.queues",
        {"d2caf.Status": {"urgency": 1}},
        "streams.acoustic.queues.d2caf.Status.urgency: unknown key",
    ),
    (
        "streams.acoustic.min_frame_interval_s",
        "soon",
        "streams.acoustic.min_frame_interval_s: expected seconds >= 0, got 'soon'",
    ),
    (
        "collaborators.lost_after_s",
        100,
        "collaborators.lost_after_s: must be longer than stale_after_s",
    ),
    ("coalition.sync_period_s", 0, "coalition.sync_period_s: expected seconds > 0, got 0"),
    ("coalition.quorum", 3, "coalition.quorum: unknown key"),
    ("allocator", {"kind": "random"}, "allocator.kind: unknown allocators plugin 'random'"),
    ("agents", [{"name": "auv"}], "agents[0].adapter: missing"),
    (
        "agents",
        [{"name": "auv", "adapter": {"kind": "warp-drive"}}],
        "agents[0].adapter.kind: unknown adapters plugin 'warp-drive'",
    ),
    ("agents", "auv", "agents: expected a list"),
    ("status_period_s", -5, "status_period_s: expected seconds > 0, got -5"),
    ("speed_of_light", 3e8, "speed_of_light: unknown key"),
]


@pytest.mark.parametrize(
    ("path", "value", "expected"), BROKEN, ids=[f"{p}={v!r}"[:60] for p, v, _ in BROKEN]
)
def test_a_broken_config_names_the_key(path: str, value: Any, expected: str) -> None:
    with pytest.raises(ConfigError) as caught:
        parse_config(_broken(path, value), "bad.yaml", environ={})
    lines = str(caught.value).splitlines()
    assert any(line.startswith(f"bad.yaml: {expected}") for line in lines), lines


def test_every_problem_is_reported_at_once() -> None:
    document = _broken("instance.id", 99)
    document["world"]["store"] = "tape"
    document["coalition"]["sync_period_s"] = -1
    with pytest.raises(ConfigError) as caught:
        parse_config(document, "bad.yaml")
    text = str(caught.value)
    for key in ("instance.id", "world.store", "coalition.sync_period_s"):
        assert f"bad.yaml: {key}:" in text


def test_files_that_are_not_configurations(tmp_path: Path) -> None:
    missing = tmp_path / "none.yaml"
    with pytest.raises(ConfigError, match=r"none\.yaml: cannot read"):
        load_config(missing)
    broken = tmp_path / "broken.yaml"
    broken.write_text("instance: {id: 1\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"broken.yaml: line \d+ not valid YAML"):
        load_config(broken)
    listing = tmp_path / "list.yaml"
    listing.write_text(yaml.safe_dump([1, 2]), encoding="utf-8")
    with pytest.raises(ConfigError, match="the configuration must be a mapping"):
        load_config(listing)

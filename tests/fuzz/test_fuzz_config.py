"""Fuzz the configuration loader: ``parse_config`` and ``load_config`` raise only ``ConfigError``.

Documents are arbitrary YAML-like values, and the shipped examples with one node replaced by an
arbitrary value (so that the checks deep inside a valid file are reached). Files are arbitrary
bytes, and the examples' text with bytes flipped, cut or inserted.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import example, given

from d2caf.config import InstanceConfig, load_config, parse_config
from d2caf.errors import ConfigError
from d2caf_codecs.conformance.fuzzing import budget, damaged_texts, mutated_documents, yaml_values

REPO = Path(__file__).resolve().parents[2]
EXAMPLES = sorted((REPO / "examples").glob("*.yaml"))
ENVIRON = {"D2CAF_ACOUSTIC_KEY": "ab" * 16, "D2CAF_SHORE_KEY": "cd" * 32, "EMPTY": ""}


values = yaml_values(["d2caf", "mcm", "sqlite", "broker", "tcp://127.0.0.1:*", "crc-16", "ab" * 16])


def example_documents() -> list[Any]:
    return [yaml.safe_load(path.read_text(encoding="utf-8")) for path in EXAMPLES]


def parse_only_config_error(document: Any, base: Path) -> InstanceConfig | None:
    try:
        return parse_config(document, "fuzz.yaml", base=base, environ=ENVIRON)
    except ConfigError as exc:
        assert str(exc).strip(), "a ConfigError must say what is wrong"
        return None
    except Exception as exc:  # the property: nothing else escapes the loader
        raise AssertionError(
            f"parse_config({document!r:.300}) raised {type(exc).__name__}: {exc}"
        ) from exc


def test_the_examples_load() -> None:
    assert len(EXAMPLES) >= 2
    for document in example_documents():
        assert parse_config(document, base=REPO / "examples", environ=ENVIRON) is not None


@budget(200)
@given(document=values | mutated_documents(example_documents(), values))
@example(document={"instance": {"id": 1}, "status_period_s": 10**400})  # found: OverflowError
@example(document={"instance": {"id": 1}, "coalition": {"sync_period_s": -(10**309)}})
@example(document={"instance": {"id": 1}, "streams": {"a": {"transport": "zmq", "frame": []}}})
@example(  # found by fuzzing: OverflowError in QueuePolicy
    document={
        "instance": {"id": 1},
        "streams": {"a": {"transport": "zmq", "queues": {"d2caf.Sync": {"ttl_s": 10**400}}}},
    }
)
def test_parse_config_raises_only_config_error(document: Any, tmp_path_factory: Any) -> None:
    parse_only_config_error(document, tmp_path_factory.getbasetemp())


def example_texts() -> list[bytes]:
    return [path.read_bytes() for path in EXAMPLES]


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz-config")


@budget(150)
@given(raw=damaged_texts(example_texts()))
@example(raw=b"\xff\xfe instance: {id: 1}")  # found by fuzzing: UnicodeDecodeError
@example(raw=b"[" * 2000)  # found by fuzzing: RecursionError in the YAML composer
@example(raw=b"instance: {id: 1}\nstatus_period_s: 1" + b"0" * 400)  # found: OverflowError
@example(raw=b"instance: {id: 1" + b"0" * 5000 + b"}")  # found: int's 4300-digit ValueError
def test_load_config_raises_only_config_error(raw: bytes, folder: Path) -> None:
    file = folder / "instance.yaml"
    file.write_bytes(raw)
    try:
        load_config(file, environ=ENVIRON)
    except ConfigError as exc:
        assert str(exc).strip()
    except Exception as exc:
        raise AssertionError(
            f"load_config({raw!r:.300}) raised {type(exc).__name__}: {exc}"
        ) from exc


def aliased(levels: int, key: str) -> str:
    """A YAML text of a few lines whose ``key`` is 10**levels items deep (YAML aliases)."""
    lines = ["l0: &l0 [x, x, x, x, x, x, x, x, x, x]"]
    for level in range(1, levels):
        lines.append(f"l{level}: &l{level} [" + ", ".join([f"*l{level - 1}"] * 10) + "]")
    return "\n".join([*lines, f"{key}: *l{levels - 1}"])


def test_an_aliased_billion_items_is_refused_at_once(folder: Path) -> None:
    # found by fuzzing: the error message showed the whole value (a repr of 10**9 items)
    file = folder / "laughs.yaml"
    file.write_text(aliased(9, "instance"), encoding="utf-8")
    with pytest.raises(ConfigError, match=r"instance: expected a mapping, got \[\[\["):
        load_config(file, environ=ENVIRON)

"""Fuzz the scenario loader: ``load_scenario`` raises only ``ConfigError``.

Documents are arbitrary YAML-like values and the shipped scenarios with nodes replaced by
arbitrary values; files are arbitrary bytes and the shipped scenarios' text, damaged.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import example, given, settings
from hypothesis import strategies as st

from d2caf.errors import ConfigError
from d2caf_sitl.scenario import Scenario, default_scenario_path, load_scenario

SCENARIOS = sorted(Path(str(default_scenario_path())).parent.glob("*.yaml"))


def budget(examples: int) -> settings:
    """``examples`` under the dev and ci profiles; the profile's own count under ``make fuzz``."""
    if os.environ.get("HYPOTHESIS_PROFILE") == "fuzz":
        return settings(deadline=None)
    return settings(max_examples=min(examples, settings().max_examples), deadline=None)


scalars = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.integers(min_value=-(10**400), max_value=10**400)
    | st.floats()
    | st.text(max_size=12)
    | st.sampled_from(
        ["survey", "reacquire", "gateway", "mavlink", "can", "ccl", "detached", "mine"]
    )
)
values = st.recursive(
    scalars,
    lambda children: (
        st.lists(children, max_size=4)
        | st.dictionaries(scalars.filter(lambda v: not isinstance(v, float)), children, max_size=4)
    ),
    max_leaves=12,
)


def example_documents() -> list[Any]:
    return [yaml.safe_load(path.read_text(encoding="utf-8")) for path in SCENARIOS]


def paths(node: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every path to a node of a document (the root is ``()``)."""
    found = [prefix]
    if isinstance(node, dict):
        for key, child in node.items():
            found += paths(child, (*prefix, key))
    elif isinstance(node, list):
        for index, child in enumerate(node):
            found += paths(child, (*prefix, index))
    return found


def replaced(document: Any, path: tuple[Any, ...], value: Any) -> Any:
    if not path:
        return value
    head, rest = path[0], path[1:]
    if isinstance(document, dict):
        return {k: replaced(v, rest, value) if k == head else v for k, v in document.items()}
    return [replaced(v, rest, value) if i == head else v for i, v in enumerate(document)]


@st.composite
def mutated_examples(draw: st.DrawFn) -> Any:
    document = draw(st.sampled_from(example_documents()))
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(paths(document)))
        document = replaced(document, path, draw(values))
    return document


def load_only_config_error(source: Any) -> Scenario | None:
    try:
        return load_scenario(source)
    except ConfigError as exc:
        assert str(exc).strip(), "a ConfigError must say what is wrong"
        return None
    except Exception as exc:  # the property: nothing else escapes the loader
        raise AssertionError(
            f"load_scenario({source!r:.300}) raised {type(exc).__name__}: {exc}"
        ) from exc


def test_the_shipped_scenarios_load() -> None:
    assert len(SCENARIOS) >= 2
    for document in example_documents():
        assert isinstance(load_scenario(document), Scenario)


@budget(100)
@given(document=(values | mutated_examples()).filter(lambda v: isinstance(v, dict)))
@example(document={"area": {}, "vehicles": [], "duration_s": 10**400})
@example(  # found by fuzzing: OverflowError in the sensor's number check (sitl mcm.py)
    document={"area": {}, "vehicles": [], "reacquisition_sensor": {"dwell_s": 10**400}}
)
@example(document={"area": {}, "vehicles": [], "channel": {"rate": []}})  # found: unhashable rate
@example(  # found by fuzzing: OverflowError in the number check
    document={
        "area": {"east_min_m": 0, "north_min_m": 0, "east_max_m": 10**400, "north_max_m": 9},
        "vehicles": [],
    }
)
def test_load_scenario_document_raises_only_config_error(document: Any) -> None:
    load_only_config_error(document)


def scenario_texts() -> list[bytes]:
    return [path.read_bytes() for path in SCENARIOS]


@st.composite
def file_bytes(draw: st.DrawFn) -> bytes:
    if draw(st.booleans()):
        return draw(st.binary(max_size=200))
    raw = bytearray(draw(st.sampled_from(scenario_texts())))
    for _ in range(draw(st.integers(1, 4))):
        at = draw(st.integers(0, len(raw)))
        action = draw(st.sampled_from(["flip", "cut", "insert"]))
        if action == "flip" and at < len(raw):
            raw[at] ^= 1 << draw(st.integers(0, 7))
        elif action == "cut":
            del raw[at : at + draw(st.integers(1, 40))]
        else:
            raw[at:at] = draw(
                st.binary(max_size=6) | st.sampled_from([b": ", b"\n  ", b"[", b"{", b"&a ", b"*a"])
            )
    return bytes(raw)


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz-scenario")


@budget(100)
@given(raw=file_bytes())
@example(raw=b"\xff\xfe name: x")  # found by fuzzing: UnicodeDecodeError
@example(raw=b"{" * 2000)  # found by fuzzing: RecursionError in the YAML composer
def test_load_scenario_file_raises_only_config_error(raw: bytes, folder: Path) -> None:
    file = folder / "scenario.yaml"
    file.write_bytes(raw)
    load_only_config_error(file)


def test_an_aliased_billion_items_is_refused_at_once(folder: Path) -> None:
    # found by fuzzing: the error message showed the whole value (a repr of 10**9 items)
    lines = ["  l0: &l0 [x, x, x, x, x, x, x, x, x, x]"]  # under "name", checked after "area"
    for level in range(1, 9):
        lines.append(f"  l{level}: &l{level} [" + ", ".join([f"*l{level - 1}"] * 10) + "]")
    file = folder / "laughs.yaml"
    file.write_text("\n".join(["name:", *lines, "area: *l8", "vehicles: []"]), encoding="utf-8")
    with pytest.raises(ConfigError, match="area: must be a mapping"):
        load_scenario(file)

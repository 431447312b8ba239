"""The examples in the documentation run: every fenced python block of the guides, in order."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
GUIDES = [*sorted((ROOT / "docs").glob("*.md")), ROOT / "README.md"]


def _blocks(text: str, language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", text, re.S)


@pytest.mark.parametrize("guide", GUIDES, ids=lambda path: path.name)
def test_python_examples_run(guide: Path) -> None:
    text = guide.read_text(encoding="utf-8")
    namespace: dict[str, object] = {}
    yaml_blocks = _blocks(text, "yaml")
    if yaml_blocks:
        namespace["DEMO_SPEC"] = yaml_blocks[0]
    for block in _blocks(text, "python"):
        exec(compile(block, f"{guide.name} example", "exec"), namespace)


def test_spec_format_example_compiles_and_fits() -> None:
    from d2caf_codecs.compact import message_set_from_text

    text = (ROOT / "docs" / "spec-format.md").read_text(encoding="utf-8")
    demo = message_set_from_text(_blocks(text, "yaml")[0], "spec-format.md")
    ping = demo["Ping"]
    assert ping.max_bits <= 8 * 20
    assert [message.key for message in demo.messages] == ["demo.Ping"]

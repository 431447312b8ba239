"""Reading YAML documents (configurations, specs, scenarios) with errors that name the file and line."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from d2caf.errors import D2cafError

__all__ = ["parse_yaml", "read_yaml"]


def parse_yaml(text: str, source: str, error: type[D2cafError]) -> Any:
    """The document in ``text``; a syntax error raises ``error`` naming ``source`` and the line."""
    try:
        return yaml.safe_load(text)
    except RecursionError:  # PyYAML composes nested collections recursively
        raise error(f"{source}: not valid YAML: nested too deeply") from None
    except ValueError as exc:  # an integer of more than 4300 digits (int's conversion limit)
        raise error(f"{source}: not valid YAML: {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        raise error(f"{source}:{where} not valid YAML: {getattr(exc, 'problem', exc)}") from None


def read_yaml(path: str | Path, error: type[D2cafError]) -> Any:
    """The document in the file at ``path``; unreadable files and bad YAML raise ``error``."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text: {exc.reason} at byte {exc.start}") from None
    return parse_yaml(text, str(path), error)

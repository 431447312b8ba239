"""Message and frame specs shipped with d2caf (YAML compact specs, DBC files), as package data."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["spec_names", "spec_path"]


def spec_path(filename: str) -> Path:
    """The path of a shipped spec file, e.g. ``spec_path("d2caf.yaml")``."""
    path = Path(str(resources.files(__name__).joinpath(filename)))
    if not path.is_file():
        raise FileNotFoundError(f"no shipped spec {filename!r}; shipped: {', '.join(spec_names())}")
    return path


def spec_names() -> list[str]:
    """File names of the shipped specs."""
    root = resources.files(__name__)
    return sorted(p.name for p in root.iterdir() if p.name.endswith((".yaml", ".dbc")))

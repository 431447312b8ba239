"""The built-in message sets, compiled once per process from the shipped specs."""

from __future__ import annotations

from functools import cache

from d2caf_codecs.compact import MessageSet, load_message_set
from d2caf_specs import spec_path

__all__ = ["d2caf_message_set"]


@cache
def d2caf_message_set() -> MessageSet:
    """The d2caf squad message set (``d2caf.Status``, ``d2caf.Task``, ...)."""
    return load_message_set(spec_path("d2caf.yaml"))

"""Log levels shared by every command that logs (``--log-level``): ``debug``, ``info``,
``warning``, ``error``, and the level of each event an instance or the simulator logs.

An instance's log (``d2caf run``) and the simulator's event log name their events; the level of
an event says how much it matters to someone watching: ``recorded`` and ``frame_sent`` are the
instance's bookkeeping (``debug``), so is a frame of another protocol heard on a shared medium
(``frame_foreign``, a CCL vehicle's on the channel, say), a refused frame is a ``warning``, a fault of the plan a
``warning``, an ``error`` an error, the rest (tasks, contacts, start and stop) ``info``.
"""

from __future__ import annotations

__all__ = ["LOG_LEVELS", "event_level", "level_number", "shown"]

LOG_LEVELS: tuple[str, ...] = ("debug", "info", "warning", "error")
"""From the most to the least talkative."""

_EVENT_LEVELS: dict[str, str] = {
    # an instance's log (d2caf.runtime.runner)
    "recorded": "debug",
    "frame_sent": "debug",
    "frame_refused": "warning",
    "frame_foreign": "debug",
    "error": "error",
    # the simulator's event log (d2caf_sitl.kernel)
    "position": "debug",
    "fault": "warning",
    "instance_killed": "warning",
    "instance_restarted": "warning",
    "command_link": "warning",
}


def level_number(level: str) -> int:
    """The rank of ``level`` (0 for debug); :class:`ValueError` for an unknown one."""
    try:
        return LOG_LEVELS.index(level)
    except ValueError:
        raise ValueError(f"{level!r} is not a log level ({', '.join(LOG_LEVELS)})") from None


def event_level(event: str) -> str:
    """The level of an event by its name (``info`` unless listed otherwise)."""
    return _EVENT_LEVELS.get(event, "info")


def shown(level: str, threshold: str) -> bool:
    """Whether a line of ``level`` is shown when the log level is ``threshold``."""
    return level_number(level) >= level_number(threshold)

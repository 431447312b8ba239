"""The instance timings of a large squad: its durations scaled to how often a node gets a slot.

A TDMA cycle gives each node one slot per cycle, so a node's news (its ``d2caf.Status``, what it
claims and finishes) reaches the squad at best once a cycle: 6.7 minutes for 101 nodes in 4 s
slots. The instance defaults are set for a status every minute (``status_period_s`` 60 s), and
several are counted in status periods: a teammate is stale after 5 and lost after 20, a coalition
member expires after 15 of silence, the coalition agrees over 2 and gives up after 30, and the
allocators count theirs in announcement periods (``status_period_s``). With a cycle longer than
the status period, a member would expire between two of its frames and the squad would never
stop synchronising; and once the gap is longer than the coalition's consensus window (2 status
periods), an instance can no longer hear every member's Sync within the window. So when a
node's slots are further apart than :data:`SCALE_BEYOND_PERIODS` status periods, its instance
gets a status period of that gap and every such duration in proportion. Up to that gap nothing
changes, and the defaults' margins hold: a member expires only after more than 7 slots of its
missed in a row. The time-to-live of every message queue of the instance is stretched alike:
a ``d2caf.Status`` made every 404 s that lived 120 s would expire before most nodes' slots
came round, and those nodes would never say where they are or what they do. The shipped scenarios (gaps of 12 to 88 s) and generated squads of up to 29
vehicles in 4 s slots keep the instance documents they had; 50 vehicles get a status period of
204 s, 100 vehicles of 404 s.

The rule is deterministic: the durations depend only on the schedule and the options.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from d2caf.config import CoalitionConfig, CollaboratorConfig

__all__ = ["SCALE_BEYOND_PERIODS", "scale_of", "scaled_queues", "scaled_timing"]

SCALE_BEYOND_PERIODS = 2.0
"""Status periods between a node's slots beyond which its durations are scaled: the
coalition's consensus window (120 s, 2 periods of 60 s)."""


def scale_of(status_period_s: float, slot_gap_s: float | None) -> float:
    """How much the node's slot gap stretches its durations: ``slot_gap_s / status_period_s``,
    or 1 when the gap is at most :data:`SCALE_BEYOND_PERIODS` periods (or there is no TDMA
    schedule: ``None``)."""
    if slot_gap_s is None or slot_gap_s <= SCALE_BEYOND_PERIODS * status_period_s:
        return 1.0
    return slot_gap_s / status_period_s


def scaled_queues(
    queues: Mapping[str, Mapping[str, Any]], scale: float
) -> dict[str, dict[str, Any]]:
    """The queue policies of a stream with every ``ttl_s`` (and ``resend_after_s``) times
    ``scale``."""
    stretched = {}
    for key, policy in queues.items():
        stretched[key] = {
            name: value * scale if name in ("ttl_s", "resend_after_s") else value
            for name, value in policy.items()
        }
    return stretched


def scaled_timing(status_period_s: float, slot_gap_s: float | None) -> dict[str, Any]:
    """The sections of an instance document whose durations the node's slot gap stretches:
    ``status_period_s`` and the ``collaborators`` and ``coalition`` timeouts, times
    :func:`scale_of`; empty when it is 1."""
    scale = scale_of(status_period_s, slot_gap_s)
    if scale == 1.0:
        return {}
    assert slot_gap_s is not None
    collaborators, coalition = CollaboratorConfig(), CoalitionConfig()
    return {
        "status_period_s": slot_gap_s,
        "collaborators": {
            "stale_after_s": collaborators.stale_after_s * scale,
            "lost_after_s": collaborators.lost_after_s * scale,
        },
        "coalition": {
            "sync_period_s": coalition.sync_period_s * scale,
            "consensus_window_s": coalition.consensus_window_s * scale,
            "member_timeout_s": coalition.member_timeout_s * scale,
            "max_sync_s": coalition.max_sync_s * scale,
        },
    }

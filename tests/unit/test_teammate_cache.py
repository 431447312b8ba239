"""The teammate cache: what it returns is what teammates_from returns, after any changes."""

from __future__ import annotations

from typing import Any

from hypothesis import given
from hypothesis import strategies as st

from d2caf.allocation.base import teammates_from
from d2caf.allocation.teammate_cache import TeammateCache
from d2caf.collaborators import CollaboratorManager
from d2caf.mcm_tasks import MCM_TASKS

LOCAL = 1
EXCLUDE = frozenset({LOCAL, 5})
ALIVE_WITHIN_S = 120.0

coordinate = st.floats(-2000.0, 2000.0, allow_nan=False)
current_task = st.one_of(
    st.none(),
    st.fixed_dictionaries(
        {
            "task_id": st.fixed_dictionaries(
                {"creator": st.integers(1, 3), "sequence": st.integers(0, 5)}
            ),
            "progress_pct": st.floats(0.0, 100.0),
        }
    ),
    st.just({"progress_pct": 10.0}),  # no task id: taken as none
)
status = st.fixed_dictionaries(
    {"east_m": coordinate, "north_m": coordinate},
    optional={
        "speed_mps": st.floats(0.0, 3.0),
        "energy_pct": st.floats(0.0, 100.0),
        "capability_bits": st.integers(0, 15),
        "current_task": current_task,
    },
)
event = st.one_of(
    # a Status naming its sender (2..6; 5 is excluded), heard from it or relayed by 2
    st.tuples(st.just("status"), st.integers(2, 6), st.booleans(), status),
    # a message that does not describe its source (a task heard from it)
    st.tuples(st.just("heard"), st.integers(2, 6)),
    st.tuples(st.just("wait"), st.floats(0.0, 200.0)),
    st.tuples(st.just("step")),
)


@given(st.lists(event, max_size=40))
def test_cached_teammates_equal_fresh_ones_after_any_sequence_of_changes(
    events: list[tuple[Any, ...]],
) -> None:
    manager = CollaboratorManager(LOCAL, stale_after_s=ALIVE_WITHIN_S, lost_after_s=600.0)
    cache = TeammateCache(MCM_TASKS, alive_within_s=ALIVE_WITHIN_S, exclude=EXCLUDE)
    now_s = 0.0
    for kind, *args in [("step",), *events]:
        if kind == "status":
            sender, relayed, fields = args
            message = {"sender": sender, **fields}
            manager.heard(2 if relayed else sender, "d2caf.Status", message, now_s)
        elif kind == "heard":
            manager.heard(args[0], "d2caf.Task", {"east_m": 1.0, "north_m": 2.0}, now_s)
        elif kind == "wait":
            now_s += args[0]
        manager.step(now_s)
        records = manager.collaborators()
        fresh = teammates_from(
            records, MCM_TASKS, now_s, alive_within_s=ALIVE_WITHIN_S, exclude=EXCLUDE
        )
        assert cache.teammates(records, now_s) == fresh


def test_only_the_records_that_changed_are_made_again() -> None:
    manager = CollaboratorManager(LOCAL, stale_after_s=ALIVE_WITHIN_S, lost_after_s=600.0)
    cache = TeammateCache(MCM_TASKS, alive_within_s=ALIVE_WITHIN_S, exclude=EXCLUDE)
    for sender in (2, 3, 4):
        manager.heard(sender, "d2caf.Status", {"sender": sender, "east_m": 0.0, "north_m": 0.0}, 0)
    first = cache.teammates(manager.collaborators(), 1.0)
    assert [t.vehicle_id for t in first] == [2, 3, 4] and cache.misses == 3
    assert cache.teammates(manager.collaborators(), 2.0) == first
    assert cache.misses == 3  # nothing changed: nothing made again
    manager.heard(3, "d2caf.Status", {"sender": 3, "east_m": 50.0, "north_m": 0.0}, 3.0)
    moved = cache.teammates(manager.collaborators(), 4.0)
    assert cache.misses == 4 and moved[1].east_m == 50.0
    later = cache.teammates(manager.collaborators(), 200.0)  # every one's liveness changed
    assert cache.misses == 7 and not any(t.alive for t in later)

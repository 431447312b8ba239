"""What the adapter conformance kit needs from the integrator: an :class:`AdapterHarness`.

A harness owns one vehicle (a SITL stub, or a real one on a test range) and the link to it, and
makes adapters connected to it. The kit drives everything through it: the harness keeps the clock
(virtual for a stub, the wall clock for a real vehicle) and moves the vehicle and the link on when
asked to :meth:`~AdapterHarness.advance`. The kit never sleeps and never reads a clock.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol, runtime_checkable

from d2caf.adapter import VehicleAdapter
from d2caf.tasks import Task

__all__ = ["AdapterHarness", "TaskPair"]

TaskPair = tuple[Task, Task]
"""A short and a long task of one type (the long one takes clearly longer to do)."""


@runtime_checkable
class AdapterHarness(Protocol):
    """One vehicle, its link and its adapters, on a clock the harness keeps.

    Optional: ``fail_capability() -> str | None`` makes a sensor fail and returns the task
    type the vehicle can no longer do (the kit then checks that it disappears).
    """

    name: str
    """Shown in the kit's reports (``"mavlink-sitl"``)."""

    link_timeout_s: float
    """The adapter's configured link timeout: a cut link must fail the task within it (plus
    two ``poll_period_s``: one to notice, one for the update that reports it)."""

    poll_period_s: float
    """How often the kit calls ``adapter.update`` (the agent's step period)."""

    max_task_s: float
    """No sample task takes longer than this to finish (simulated seconds)."""

    def start(self) -> float:
        """Start the vehicle and its link; return the current time."""
        ...

    def make_adapter(self) -> VehicleAdapter:
        """A new adapter connected to the vehicle. Called again to simulate a restart of the
        adapter mid-task: the previous adapter is dropped without ``close`` (as in a crash), and
        the harness must cope with that (e.g. release its socket when the next one is made)."""
        ...

    def advance(self, dt_s: float) -> float:
        """Let ``dt_s`` seconds pass for the vehicle and the link; return the current time."""
        ...

    def tasks(self) -> Mapping[str, TaskPair]:
        """Sample tasks by task type, for every type the vehicle can do: (short, long)."""
        ...

    def infeasible_task(self) -> Task | None:
        """A task of a type the vehicle cannot do (None if it can do every type)."""
        ...

    def cut_link(self) -> None:
        """From now on nothing passes between the adapter and the vehicle, either way."""
        ...

    def restore_link(self) -> None:
        """The link works again."""
        ...

    def stop(self) -> None:
        """Stop the vehicle and release everything (called once, also after a failure)."""
        ...

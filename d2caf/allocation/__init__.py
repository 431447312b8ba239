"""Task allocation: the allocator interface and the built-in allocators.

``lalliance`` (default), ``solo`` (fallback), ``auction`` (a second one to compare with), and
``oracle`` (benchmarks only: the centralised optimum, needs scipy). See :mod:`.base`.
"""

from d2caf.allocation.base import (
    HELD_STATES,
    AllocationView,
    Allocator,
    Decision,
    DecisionKind,
    Estimator,
    Teammate,
    needs_doing,
    plans_estimator,
    prepare,
    teammate_predictions,
    teammates_from,
)
from d2caf.allocation.trace import MotivationRecord, MotivationTrace, TraceEvent

__all__ = [
    "HELD_STATES",
    "AllocationView",
    "Allocator",
    "Decision",
    "DecisionKind",
    "Estimator",
    "MotivationRecord",
    "MotivationTrace",
    "Teammate",
    "TraceEvent",
    "needs_doing",
    "plans_estimator",
    "prepare",
    "teammate_predictions",
    "teammates_from",
]

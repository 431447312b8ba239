"""L-ALLIANCE's parameters (:class:`LAllianceParams`) and their declaration for the plugin
(:data:`LALLIANCE_PARAMETERS`); see :mod:`d2caf.allocation.lalliance`."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from d2caf.allocation.base import TRACE_RECORDS
from d2caf.allocation.oracle_exact import EXACT_MAX_TASKS
from d2caf.errors import ConfigError
from d2caf.parameters import Parameter, Parameters
from d2caf.validation import Boolean, Integer, Kind, Real

__all__ = ["LALLIANCE_PARAMETERS", "LAllianceParams"]


@dataclass(frozen=True)
class LAllianceParams:
    """Parameters; windows are multiples of the announcement period P (``*_periods``)."""

    theta: float = 1.0
    """The activation threshold θ."""
    tau_periods: float = 5.0
    """τ_i: a teammate counts as on a task if heard on it within τ (5 P: at 50 % loss, five
    announcements in a row are lost 3 % of the time)."""
    alone_periods: float = 6.0
    """No teammate heard within this: solo."""
    min_delay_periods: float = 0.05
    max_delay_periods: float = 3.0
    """δ_fast maps task times onto [min_delay, max_delay] seconds to reach θ (min_delay below
    the agent's decision period: the first task of the own route starts at the first decision
    after the last one ends, as the solo scheduler would)."""
    warmup_periods: float = 1.0
    """A vehicle that hears a teammate before it has started any task listens this long
    before it starts one (it has heard every teammate once, on a clean link). One that has
    heard nobody yet starts at once what the solo scheduler would."""
    replan_margin_periods: float = 0.25
    """After the warm-up, the first task (taken before anyone was heard) is yielded only if
    the squad plan with this vehicle free ends sooner by more than this than with it kept."""
    mu: int = 5
    """μ: how many past durations of (vehicle, task type) are learned from."""
    margin: float = 0.25
    """Slack on a predicted (not learned) task time, and on when a task the squad plan gives
    another member is due."""
    lambda_factor: float = 3.0
    """λ = lambda_factor · ψ: give up a task active for longer."""
    lookahead: bool = True
    """Our twist: the tasks i "does best" are those the squad plan (every member runs
    :func:`~d2caf.allocation.planning.plan_routes` on common knowledge) gives to i, first on its
    route first; needs ``estimate`` and ``own_position`` in the view. False: Parker's rule."""
    longest_first: bool = True
    """Parker's order for the tasks i does best (longest first); False: shortest first."""
    exact_plan_tasks: int = 12
    """The squad plan is solved exactly (the makespan optimum) up to this many open tasks;
    beyond, by the planner's auction and local search. 0: never exactly."""
    trace_records: int = 64

    def __post_init__(self) -> None:
        if self.min_delay_periods >= self.max_delay_periods:
            raise ConfigError(
                "allocator.max_delay_periods: must be > min_delay_periods "
                f"({self.min_delay_periods:g}), got {self.max_delay_periods:g}"
            )
        if self.lambda_factor <= 1.0:
            raise ConfigError(f"allocator.lambda_factor: must be > 1, got {self.lambda_factor:g}")


_DEFAULT = LAllianceParams()
_DECLARED: dict[str, tuple[Kind[Any], str]] = {  # name: (kind, meaning); defaults: the fields'
    "theta": (Real(above=0), "θ, the activation threshold"),
    "tau_periods": (Real(above=0), "τ: a teammate is on a task if heard on it within τ"),
    "alone_periods": (Real(above=0), "no teammate heard within it: solo"),
    "warmup_periods": (Real(at_least=0), "after a start, listen this long before taking a task"),
    "min_delay_periods": (Real(above=0), "δ_fast's shortest time to reach θ"),
    "max_delay_periods": (Real(above=0), "δ_fast's longest time to reach θ"),
    "replan_margin_periods": (
        Real(at_least=0),
        "after the warm-up, yield the first task only if the plan gains more than this",
    ),
    "mu": (Integer(at_least=1), "μ: how many past durations of a vehicle on a task type count"),
    "margin": (Real(at_least=0), "slack on a predicted task time and on a planned due time"),
    "lambda_factor": (Real(above=1), "λ = lambda_factor × ψ: give up a task active longer"),
    "lookahead": (Boolean(), "order what the vehicle does best by the squad's route plan"),
    "longest_first": (Boolean(), "Parker's order of the tasks done best; false: shortest first"),
    "exact_plan_tasks": (
        Integer(at_least=0, at_most=EXACT_MAX_TASKS),
        "solve the squad plan exactly up to this many open tasks (0: never)",
    ),
}


def _delays_in_order(values: Mapping[str, Any]) -> Iterator[tuple[str, str]]:
    low, high = values["min_delay_periods"], values["max_delay_periods"]
    if low >= high:
        yield "max_delay_periods", f"must be more than min_delay_periods ({low:g}), got {high:g}"


LALLIANCE_PARAMETERS = Parameters(
    *(
        Parameter(name, kind, getattr(_DEFAULT, name), doc)
        for name, (kind, doc) in _DECLARED.items()
    ),
    TRACE_RECORDS,
    rules=[_delays_in_order],
)
"""The ``lalliance`` plugin's parameters: :class:`LAllianceParams` (``*_periods``: announcements)."""

"""The adapter conformance kit: checks any :class:`~d2caf.adapter.VehicleAdapter` through a
harness that owns its vehicle, its link and its clock.

It checks capability reporting, prediction sanity, execute to done, cancel, link loss and a
restart mid-task (see :mod:`d2caf_adapters.conformance.kit`). Use it

- from Python::

      from d2caf_adapters.conformance import run_adapter_conformance

      report = run_adapter_conformance(MyHarness)
      print(report)          # a table: one row per check, what failed and why
      assert report.passed

- from a test module (one test method per check)::

      from d2caf_adapters.conformance import adapter_conformance_tests

      TestMyAdapter = adapter_conformance_tests(MyHarness)

- from the command line: ``pytest --d2caf-adapter-harness my_package.harness:MyHarness``
  (:mod:`d2caf_adapters.conformance.plugin`).

The harness is the integrator's: :class:`~d2caf_adapters.conformance.harness.AdapterHarness`.
Names are imported lazily, so that loading the pytest plugin costs nothing until a check runs,
and the kit itself needs no pytest.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from d2caf_adapters.conformance.harness import AdapterHarness, TaskPair
    from d2caf_adapters.conformance.kit import (
        CHECKS,
        CheckFailure,
        CheckOutcome,
        ConformanceReport,
        HarnessFactory,
        check_cancel,
        check_capabilities,
        check_execute_to_done,
        check_link_loss,
        check_predictions,
        check_restart,
        run_adapter_conformance,
    )

__all__ = [
    "CHECKS",
    "AdapterHarness",
    "CheckFailure",
    "CheckOutcome",
    "ConformanceReport",
    "HarnessFactory",
    "TaskPair",
    "adapter_conformance_tests",
    "check_cancel",
    "check_capabilities",
    "check_execute_to_done",
    "check_link_loss",
    "check_predictions",
    "check_restart",
    "run_adapter_conformance",
]

_HARNESS = {"AdapterHarness", "TaskPair"}


def __getattr__(name: str) -> Any:
    if name in __all__ and name != "adapter_conformance_tests":
        module = "harness" if name in _HARNESS else "kit"
        value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def adapter_conformance_tests(harness_factory: HarnessFactory) -> type:
    """A pytest test class, one method per check (needs pytest); bind it at module level:
    ``TestMyAdapter = adapter_conformance_tests(MyHarness)``. See
    :func:`d2caf_adapters.conformance.plugin.adapter_conformance_tests`."""
    from d2caf_adapters.conformance import plugin

    return plugin.adapter_conformance_tests(harness_factory)

"""The adapter conformance kit as a pytest plugin (installed with d2caf, loaded automatically).

Check your adapter from the command line, through a harness factory (see
:class:`~d2caf_adapters.conformance.harness.AdapterHarness`); each check is one test item,
named ``<module:callable>::<check>``::

    pytest --d2caf-adapter-harness my_package.harness:make_harness

The module must be importable (installed, or on ``PYTHONPATH``). The items are added to whatever
else pytest collects; ``-m d2caf_adapter_conformance`` keeps only them, ``-k`` selects by check
(``-k "link_loss or restart"``).

or from a test module, where it runs with the rest of your suite (one test method per check)::

    # tests/test_my_adapter.py
    from d2caf_adapters.conformance import adapter_conformance_tests

    from my_package.harness import MyHarness

    TestMyAdapter = adapter_conformance_tests(MyHarness)

The checks are those of :mod:`d2caf_adapters.conformance.kit`: ``capabilities``,
``predictions``, ``execute_to_done``, ``cancel``, ``link_loss``, ``restart``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from d2caf_adapters.conformance.kit import CheckOutcome, HarnessFactory

__all__ = [
    "MARKER",
    "AdapterCheckItem",
    "HarnessCollector",
    "adapter_conformance_tests",
    "load_harness_factory",
]

MARKER = "d2caf_adapter_conformance"
OPTION = "--d2caf-adapter-harness"


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("d2caf-adapters", "d2caf adapter conformance kit")
    group.addoption(
        OPTION,
        action="append",
        default=[],
        metavar="MODULE:CALLABLE",
        dest="d2caf_adapter_harness",
        help="run the adapter conformance kit on the harnesses this callable makes (repeatable)",
    )


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", f"{MARKER}: an adapter conformance check (d2caf plugin, {OPTION})"
    )


def load_harness_factory(reference: str) -> HarnessFactory:
    """The callable named ``"package.module:name"`` (``name`` may be dotted); ``UsageError``
    (pytest's) saying what is wrong otherwise."""
    module_name, sep, attribute = reference.partition(":")
    if not sep or not module_name or not attribute:
        raise pytest.UsageError(f"{OPTION} {reference}: expected MODULE:CALLABLE")
    try:
        target: Any = importlib.import_module(module_name)
    except ImportError as exc:
        raise pytest.UsageError(
            f"{OPTION} {reference}: cannot import {module_name} ({exc}); is it installed "
            "or on PYTHONPATH?"
        ) from exc
    for part in attribute.split("."):
        try:
            target = getattr(target, part)
        except AttributeError:
            raise pytest.UsageError(
                f"{OPTION} {reference}: {module_name} has no {attribute}"
            ) from None
    if not callable(target):
        raise pytest.UsageError(f"{OPTION} {reference}: {attribute} is not callable")
    factory: HarnessFactory = target
    return factory


def _run_check(name: str, harness_factory: HarnessFactory) -> None:
    """Run one check; a failure raises the kit's ``CheckFailure`` with its detail."""
    from d2caf_adapters.conformance.kit import CHECKS, CheckFailure

    outcome = CHECKS[name](harness_factory)
    if not outcome.passed:
        raise CheckFailure(f"{name}: {outcome.detail}")


class HarnessCollector(pytest.Collector):
    """A harness factory given with ``--d2caf-adapter-harness``: one item per check."""

    def __init__(self, *, harness_factory: HarnessFactory, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.harness_factory = harness_factory

    def collect(self) -> Iterable[pytest.Item]:
        from d2caf_adapters.conformance.kit import CHECKS

        for name in CHECKS:
            yield AdapterCheckItem.from_parent(self, name=name, check=name)


class AdapterCheckItem(pytest.Item):
    """One check of the kit on one harness factory."""

    parent: HarnessCollector

    def __init__(self, *, check: str, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_marker(MARKER)
        self.check = check

    def runtest(self) -> None:
        _run_check(self.check, self.parent.harness_factory)

    def repr_failure(
        self,
        excinfo: pytest.ExceptionInfo[BaseException],
        style: Any = None,
    ) -> Any:
        from d2caf_adapters.conformance.kit import CheckFailure

        if isinstance(excinfo.value, CheckFailure):
            return str(excinfo.value)
        return super().repr_failure(excinfo, style=style)

    def reportinfo(self) -> tuple[Path, int | None, str]:
        return self.path, None, f"adapter conformance {self.nodeid}"


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(
    session: pytest.Session, config: pytest.Config, items: list[pytest.Item]
) -> None:
    """Add the items of every ``--d2caf-adapter-harness`` (before ``-k``/``-m`` deselect any)."""
    seen: set[str] = set()
    for reference in config.getoption("d2caf_adapter_harness") or []:
        if reference in seen:
            continue
        seen.add(reference)
        factory = load_harness_factory(reference)
        collector = HarnessCollector.from_parent(
            session, name=reference, nodeid=reference, harness_factory=factory
        )
        items.extend(collector.collect())


def adapter_conformance_tests(harness_factory: HarnessFactory) -> type:
    """A pytest test class with one method per check (``test_capabilities``, ...).

    Bind it at module level in a test module: ``TestMyAdapter = adapter_conformance_tests(
    MyHarness)``; each method fails with the check's detail (what was expected, what was seen).
    """
    from d2caf_adapters.conformance.kit import CHECKS

    def method(
        name: str, check: Callable[[HarnessFactory], CheckOutcome]
    ) -> Callable[[object], None]:
        def test(self: object) -> None:
            __tracebackhide__ = True
            outcome = check(harness_factory)
            if not outcome.passed:
                pytest.fail(f"{name}: {outcome.detail}", pytrace=False)

        test.__name__ = test.__qualname__ = f"test_{name}"
        test.__doc__ = check.__doc__
        return test

    namespace: dict[str, Any] = {
        f"test_{name}": method(name, check) for name, check in CHECKS.items()
    }
    namespace["pytestmark"] = [pytest.mark.d2caf_adapter_conformance]
    namespace["__doc__"] = f"The adapter conformance kit on {harness_factory!r}."
    return type("AdapterConformanceTests", (), namespace)

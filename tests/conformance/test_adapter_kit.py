"""The adapter conformance kit: it passes the guide's example adapter, and it catches broken ones.

Each broken adapter below is the example adapter with one realistic mistake; the kit must fail
the check that covers that mistake, with a detail that says what was expected and what was seen.
Everything runs on the harness's virtual clock (a whole kit run is a few hundredths of a second).
"""

from __future__ import annotations

import inspect
import re
from dataclasses import replace
from pathlib import Path

import pytest

from d2caf.adapter import Poll, Prediction, TaskProgress
from d2caf.errors import UsageError
from d2caf.tasks import Task
from d2caf_adapters.conformance import (
    CHECKS,
    AdapterHarness,
    adapter_conformance_tests,
    run_adapter_conformance,
)
from d2caf_sitl.harnesses.goto import GoToAdapter, GoToHarness, Stop

pytest_plugins = ["pytester"]

GUIDE = Path(__file__).resolve().parents[2] / "docs" / "writing-an-adapter.md"


# -- the example passes ---------------------------------------------------------------------------
def test_the_example_adapter_passes_every_check() -> None:
    report = run_adapter_conformance(GoToHarness)
    assert report.passed, str(report)
    assert [outcome.check for outcome in report.outcomes] == list(CHECKS)
    assert all(outcome.sim_time_s > 0 for outcome in report.outcomes)
    text = str(report)
    assert "goto-sitl: 6 of 6 checks passed" in text
    assert all(re.search(rf"^  {name} +pass ", text, re.M) for name in CHECKS), text


def test_the_goto_harness_is_an_adapter_harness() -> None:
    assert isinstance(GoToHarness(), AdapterHarness)


def test_the_guide_shows_the_example_adapter_line_for_line() -> None:
    """The guide defines the adapter it runs the kit on; it must be this module's GoToAdapter."""
    blocks = re.findall(r"```python\n(.*?)```", GUIDE.read_text(encoding="utf-8"), re.S)
    source = inspect.getsource(GoToAdapter)
    assert any(source in block for block in blocks), "the guide's GoToAdapter differs from goto.py"


def test_a_subset_of_checks_can_be_run_and_unknown_names_are_refused() -> None:
    report = run_adapter_conformance(GoToHarness, checks=["cancel"])
    assert [outcome.check for outcome in report.outcomes] == ["cancel"] and report.passed
    with pytest.raises(UsageError, match=r"no adapter conformance check.*'cancl'"):
        run_adapter_conformance(GoToHarness, checks=["cancl"])


# -- broken adapters are caught ---------------------------------------------------------------------
class ProgressGoesBack(GoToAdapter):
    """Overrides update (bypassing the base's bookkeeping) and halves every other report."""

    ticks = 0

    def update(self, now_s: float) -> TaskProgress:
        progress = super().update(now_s)
        self.ticks += 1
        return replace(progress, progress_pct=progress.progress_pct / (1 + self.ticks % 2))


class NeverFinishes(GoToAdapter):
    """Does not see the vehicle's "mission finished"."""

    def poll(self, now_s: float) -> Poll:
        return replace(super().poll(now_s), finished=False)


class IgnoresCutLink(GoToAdapter):
    """Repeats the last status when nothing came (so the base never times the link out)."""

    def poll(self, now_s: float) -> Poll:
        polled = super().poll(now_s)
        return polled if polled.status is not None else replace(polled, status=self.status)


class SameDuration(GoToAdapter):
    """Predicts a fixed cost whatever the task."""

    def predict(self, task: Task, now_s: float) -> Prediction:
        return Prediction(True, duration_s=600.0, energy_wh=10.0)


class ResetsVehicleOnResume(GoToAdapter):
    """Re-initialises the vehicle (clears its mission) when it takes a task up again."""

    def reattach(self, task: Task, now_s: float) -> bool:
        self.link.send(Stop())
        return super().reattach(task, now_s)


class CrashesInPoll(GoToAdapter):
    """A driver error that escapes as something else than AdapterError, after a few polls."""

    polls = 0

    def poll(self, now_s: float) -> Poll:
        self.polls += 1
        if self.polls > 5:
            raise KeyError("telemetry field 'hdg'")
        return super().poll(now_s)


class InventsTaskTypes(GoToAdapter):
    def capabilities(self, now_s: float) -> frozenset[str]:
        return super().capabilities(now_s) | {"sweep"}


class MissesFailedSensors(GoToAdapter):
    """Reports the task types of a healthy vehicle whatever its telemetry says."""

    def capabilities(self, now_s: float) -> frozenset[str]:
        return frozenset(self.SENSOR_OF)


class PredictsTheImpossible(GoToAdapter):
    def predict(self, task: Task, now_s: float) -> Prediction:
        if task.task_type == "neutralize":
            return Prediction(True, duration_s=100.0, energy_wh=1.0)
        return super().predict(task, now_s)


BROKEN = [
    pytest.param(
        ProgressGoesBack,
        "execute_to_done",
        r"expected progress_pct never to go down, saw [\d.]+ after [\d.]+",
        id="progress-goes-back",
    ),
    pytest.param(
        NeverFinishes,
        "execute_to_done",
        r"short survey task 1/0.*expected RUNNING until it is DONE, saw FAILED \(no progress "
        r"for 600 s\)",
        id="never-finishes",
    ),
    pytest.param(
        IgnoresCutLink,
        "link_loss",
        r"expected FAILED within 40 s of the cut link \(link_timeout_s 30 \+ 2 × poll_period_s "
        r"5\), saw RUNNING .* 40 s after the cut",
        id="ignores-cut-link",
    ),
    pytest.param(
        SameDuration,
        "predictions",
        r"survey: expected the long task 1/1 to take longer than the short one 1/0, saw "
        r"duration_s 600 \(long\) and 600 \(short\)",
        id="same-duration",
    ),
    pytest.param(
        ResetsVehicleOnResume,
        "restart",
        r"expected RUNNING until it is DONE, saw FAILED \(the vehicle left mission \d+\)",
        id="resume-loses-the-task",
    ),
    pytest.param(
        CrashesInPoll,
        "execute_to_done",
        r"adapter.update\(\d+\) raised KeyError: .telemetry field 'hdg'.",
        id="crashes-in-poll",
    ),
    pytest.param(
        InventsTaskTypes,
        "capabilities",
        r"expected types of the MCM task dictionary \['survey', 'reacquire', 'identify', "
        r"'neutralize', 'clearance'\], saw unknown \['sweep'\]",
        id="invents-task-types",
    ),
    pytest.param(
        MissesFailedSensors,
        "capabilities",
        r"expected 'identify' to leave the capabilities within 40 s of "
        r"harness.fail_capability\(\), saw \['identify', 'reacquire', 'survey'\]",
        id="misses-failed-sensors",
    ),
    pytest.param(
        PredictsTheImpossible,
        "predictions",
        r"the infeasible neutralize task 1/6: expected infeasible with a reason, saw "
        r"feasible=True",
        id="predicts-the-impossible",
    ),
]


@pytest.mark.parametrize(("adapter", "check", "detail"), BROKEN)
def test_the_kit_catches_a_broken_adapter(
    adapter: type[GoToAdapter], check: str, detail: str
) -> None:
    outcome = CHECKS[check](lambda: GoToHarness(adapter))
    assert outcome.check == check
    assert not outcome.passed
    assert re.search(detail, outcome.detail), outcome.detail


def test_a_broken_adapter_fails_only_the_check_that_covers_its_mistake() -> None:
    report = run_adapter_conformance(lambda: GoToHarness(SameDuration))
    assert not report.passed
    assert [outcome.check for outcome in report.failures] == ["predictions"]
    assert re.search(r"^  predictions +FAIL .*survey: expected the long task", str(report), re.M)


# -- broken harnesses are reported, not crashes of the kit ---------------------------------------
class _StuckClock(GoToHarness):
    def advance(self, dt_s: float) -> float:
        return self.now_s


class _NoPollPeriod(GoToHarness):
    poll_period_s = 0.0


def _no_harness() -> GoToHarness:
    raise OSError("port 14550 in use")


@pytest.mark.parametrize(
    ("factory", "detail"),
    [
        (_StuckClock, r"harness.advance\(5\) at t=0 s: expected a later time, saw t=0 s"),
        (_NoPollPeriod, r"harness.poll_period_s: expected a positive number of seconds, saw 0.0"),
        (_no_harness, r"making the harness: OSError: port 14550 in use"),
    ],
    ids=["stuck-clock", "no-poll-period", "factory-raises"],
)
def test_a_broken_harness_fails_every_check_with_a_reason(
    factory: type[GoToHarness], detail: str
) -> None:
    report = run_adapter_conformance(factory)
    assert len(report.failures) == len(CHECKS)
    assert all(re.search(detail, outcome.detail) for outcome in report.outcomes), str(report)


# -- the pytest forms ---------------------------------------------------------------------------------
def test_adapter_conformance_tests_makes_one_test_method_per_check() -> None:
    cls = adapter_conformance_tests(GoToHarness)
    assert sorted(name for name in vars(cls) if name.startswith("test_")) == sorted(
        f"test_{name}" for name in CHECKS
    )


BROKEN_HARNESS_MODULE = """
from dataclasses import replace

from d2caf_sitl.harnesses.goto import GoToAdapter, GoToHarness


class IgnoresCutLink(GoToAdapter):
    def poll(self, now_s):
        polled = super().poll(now_s)
        return polled if polled.status is not None else replace(polled, status=self.status)


def make():
    return GoToHarness(IgnoresCutLink)
"""

FAST = ["-p", "no:cacheprovider"]


def test_the_class_form_passes_the_example_and_reports_a_broken_one(
    pytester: pytest.Pytester,
) -> None:
    pytester.makepyfile(broken_harness=BROKEN_HARNESS_MODULE)
    pytester.makepyfile(
        test_goto="""
        from d2caf_adapters.conformance import adapter_conformance_tests
        from d2caf_sitl.harnesses.goto import GoToHarness

        from broken_harness import make

        TestGoTo = adapter_conformance_tests(GoToHarness)
        TestBroken = adapter_conformance_tests(make)
        """
    )
    pytester.syspathinsert()
    result = pytester.runpytest("-v", *FAST)
    result.assert_outcomes(passed=2 * len(CHECKS) - 1, failed=1)
    result.stdout.fnmatch_lines(
        [f"*test_goto.py::TestGoTo::test_{name} PASSED*" for name in CHECKS], consecutive=False
    )
    result.stdout.fnmatch_lines(
        ["*link_loss: *expected FAILED within 40 s of the cut link*"], consecutive=False
    )
    result.stdout.fnmatch_lines(
        ["FAILED test_goto.py::TestBroken::test_link_loss*"], consecutive=False
    )


def test_the_command_line_option_runs_the_kit_on_a_harness(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(broken_harness=BROKEN_HARNESS_MODULE)
    pytester.syspathinsert()
    good = "d2caf_sitl.harnesses.goto:GoToHarness"
    result = pytester.runpytest("--d2caf-adapter-harness", good, "-v", *FAST)
    result.assert_outcomes(passed=len(CHECKS))
    result.stdout.fnmatch_lines([f"*{good}::{name} PASSED*" for name in CHECKS], consecutive=False)

    result = pytester.runpytest(
        "--d2caf-adapter-harness", "broken_harness:make", "-k", "link_loss or restart", *FAST
    )
    result.assert_outcomes(passed=1, failed=1, deselected=len(CHECKS) - 2)
    result.stdout.fnmatch_lines(
        [
            "*link_loss: *expected FAILED within 40 s of the cut link*",
            "FAILED broken_harness:make::link_loss*",
        ],
        consecutive=False,
    )

    result = pytester.runpytest(
        "--d2caf-adapter-harness", good, "-m", "d2caf_adapter_conformance", *FAST
    )
    result.assert_outcomes(passed=len(CHECKS))


@pytest.mark.parametrize(
    ("reference", "error"),
    [
        ("d2caf_sitl.harnesses.goto", "expected MODULE:CALLABLE"),
        ("no_such_module_here:make", "cannot import no_such_module_here"),
        ("d2caf_sitl.harnesses.goto:NoSuchHarness", "has no NoSuchHarness"),
        ("d2caf_sitl.harnesses.goto:__all__", "__all__ is not callable"),
    ],
)
def test_a_bad_harness_reference_is_a_usage_error(
    pytester: pytest.Pytester, reference: str, error: str
) -> None:
    result = pytester.runpytest("--d2caf-adapter-harness", reference, *FAST)
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    result.stderr.fnmatch_lines([f"*--d2caf-adapter-harness {reference}: *{error}*"])

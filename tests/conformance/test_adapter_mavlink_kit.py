"""The adapter conformance kit against the MAVLink adapter and its SITL harness (in memory)."""

from __future__ import annotations

from d2caf_adapters.conformance import adapter_conformance_tests, run_adapter_conformance
from d2caf_sitl.harnesses.mavlink import MavlinkHarness

TestKit = adapter_conformance_tests(MavlinkHarness)


def test_the_report_passes_also_with_a_lossy_link() -> None:
    report = run_adapter_conformance(lambda: MavlinkHarness(loss=0.2, seed=4))
    assert report.passed, str(report)

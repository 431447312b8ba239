"""The adapter conformance kit against the MAVLink adapter and its SITL harness (in memory)."""

from __future__ import annotations

from d2caf_adapters.conformance import adapter_conformance_tests, run_adapter_conformance
from d2caf_sitl.harnesses.mavlink import MavlinkHarness

TestKit = adapter_conformance_tests(MavlinkHarness)


def test_the_report_passes_also_with_a_lossy_link() -> None:
    # Each frame is lost with probability 0.2, heartbeats come at 1 Hz: with the default 5 s
    # link timeout, five heartbeats lost in a row (0.2**5 = 3e-4 a second) fail a running task
    # as "link lost" in about 3 % of the checks whatever the adapter does (5 of 90 over seeds
    # 0-29 on the adapter without its position interval request, 5 of 90 with it). A link this
    # lossy needs a longer timeout: at 8 s (0.2**8 = 3e-6 a second) none of those 90 failed.
    report = run_adapter_conformance(lambda: MavlinkHarness(loss=0.2, seed=4, link_timeout_s=8.0))
    assert report.passed, str(report)

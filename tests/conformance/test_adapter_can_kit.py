"""The CAN adapter through the adapter conformance kit, on the CAN vehicle stub (virtual buses)."""

from __future__ import annotations

from d2caf.adapter import TaskPhase
from d2caf_adapters.can import CanAdapter
from d2caf_adapters.conformance import adapter_conformance_tests
from d2caf_adapters.conformance.harness import AdapterHarness
from d2caf_sitl.harnesses.can import SUBSTEP_S, CanHarness

TestKit = adapter_conformance_tests(CanHarness)


def test_the_harness_is_an_adapter_harness() -> None:
    assert isinstance(CanHarness(), AdapterHarness)
    assert SUBSTEP_S <= 0.2


def test_harnesses_do_not_hear_each_other() -> None:
    one, two = CanHarness(), CanHarness()
    assert one.channel != two.channel
    try:
        one.start(), two.start()
        adapter = one.make_adapter()
        assert isinstance(adapter, CanAdapter)
        two.advance(3.0)
        adapter.update(two.now_s)
        assert adapter.stats["received"] == 0
        one.advance(3.0)
        adapter.update(one.now_s)
        assert adapter.stats["received"] > 0
    finally:
        one.stop()
        two.stop()


def test_a_cut_link_passes_nothing_either_way() -> None:
    harness = CanHarness()
    try:
        now = harness.start()
        adapter = harness.make_adapter()
        assert isinstance(adapter, CanAdapter)
        now = harness.advance(2.0)
        adapter.update(now)
        long = harness.tasks()["reacquire"][1]
        adapter.execute(long, now)
        now = harness.advance(1.0)
        adapter.update(now)
        stub = harness.stub
        assert stub is not None and stub.stats["accepted"] == 1
        harness.cut_link()
        received = adapter.stats["received"]
        position = stub.vehicle.state
        adapter.cancel(now)  # a HOLD that must not arrive
        for _ in range(4):
            now = harness.advance(1.0)
            adapter.update(now)
        assert adapter.stats["received"] == received  # nothing came from the vehicle
        assert stub.stats["accepted"] == 1 and stub.state.name == "TRANSIT"
        assert stub.vehicle.state.distance_m > position.distance_m  # it flew on regardless
        harness.restore_link()
        for _ in range(3):
            now = harness.advance(1.0)
            adapter.update(now)
        assert adapter.stats["received"] > received
        assert stub.state.name == "HOLDING"  # the HOLD sent again got through
        assert adapter.progress.phase is TaskPhase.STOPPED
    finally:
        harness.stop()

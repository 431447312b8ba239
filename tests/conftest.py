"""Shared test configuration: hypothesis profiles and the shipped message sets.

Profiles: ``dev`` (default, 100 examples, no deadline and no too_slow health check: a test never
depends on the machine's speed), ``ci`` (2,000 examples, the same; the Makefile
runs the suite with ``HYPOTHESIS_PROFILE=ci``) and ``fuzz`` (long runs of tests/fuzz, ``make
fuzz``: ``HYPOTHESIS_FUZZ_EXAMPLES`` examples per target, 20,000 by default, failures kept in
.hypothesis). Pick one with the ``HYPOTHESIS_PROFILE`` environment variable. The fuzz targets cap
their examples under ``dev`` and ``ci`` so that the normal suite runs them briefly.
"""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings
from hypothesis.database import DirectoryBasedExampleDatabase

from d2caf_codecs.compact import MessageSet
from d2caf_codecs.conformance import registered_message_sets

settings.register_profile(
    "ci",
    max_examples=2000,
    deadline=None,
    derandomize=False,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
# no timing in any profile: no deadline, and no too_slow health check (it times the generation
# of examples, which a loaded machine slows); a test's own suppress_health_check replaces the
# profile's list, so it names too_slow again
settings.register_profile(
    "dev", max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile(
    "fuzz",
    max_examples=int(os.environ.get("HYPOTHESIS_FUZZ_EXAMPLES", "20000")),
    deadline=None,
    print_blob=True,
    database=DirectoryBasedExampleDatabase(".hypothesis/examples"),
    suppress_health_check=[
        HealthCheck.too_slow,
        HealthCheck.data_too_large,
        HealthCheck.filter_too_much,
        HealthCheck.large_base_example,
    ],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "dev"))


def pytest_configure(config: pytest.Config) -> None:
    # `slow` (pyproject) still runs in CI; `soak` does not: `make test` deselects it (-m "not
    # soak") and `make soak` runs only it. A soak test's property keeps a smaller test in the
    # `make test` set.
    config.addinivalue_line(
        "markers", "soak: long missions and full sweeps, run by `make soak`, not by `make test`"
    )


@pytest.fixture(scope="session")
def message_sets() -> dict[str, MessageSet]:
    """Every shipped compact message set by name (``d2caf``; ``ccl`` once its module exists)."""
    return registered_message_sets()


# Files whose tests run for minutes of wall time (processes on the wall clock, whole missions,
# long property runs), longest test first (`make test`'s --durations): started first, so that
# xdist's workers do not end the run waiting on one of them alone.
_LONG_RUNNING_FILES = (
    "test_examples.py",
    "test_sweep.py",
    "test_scale_squad.py",
    "test_squad_sim.py",
    "test_micromodem_squad_processes.py",
    "test_clearance_processes.py",
    "test_squad_processes.py",
    "test_allocation_restart.py",
    "test_prediction_cache.py",
    "test_waterspace_sim.py",
    "test_golden_runs.py",
    "test_scenario_bounds.py",
    "test_fuzz_soak.py",
    "test_wheel.py",
    "test_squad_signals.py",
    "test_world_sigkill.py",
    "test_fault_runner.py",
    "test_mavlink_vehicle.py",
    "test_micromodem_pyacomms.py",
    "test_broker_processes.py",
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    def rank(item: pytest.Item) -> int:
        name = item.path.name
        return _LONG_RUNNING_FILES.index(name) if name in _LONG_RUNNING_FILES else 99

    items.sort(key=rank)  # stable: the order within a file and among the others is kept

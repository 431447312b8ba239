"""The soak: seeded missions of the small squad with random faults, invariants checked on each.

200 seeded runs under ``make fuzz`` (the ``fuzz`` hypothesis profile), 24 of them in ``make
test`` (every eighth seed of each chunk of 25: 1, 9, 17, 26, ..., the spread of the 200), which
has the rest of the soak's proofs run on single missions (tests/integration/test_soak.py). Eight
chunks, so that the xdist workers share them.
"""

from __future__ import annotations

import os

import pytest

from d2caf_sitl.scenario import Scenario
from d2caf_sitl.soak import load_soak_scenario, soak

CHUNKS = 8
SEEDS_PER_CHUNK = 25  # 200 seeds in all
FULL = os.environ.get("HYPOTHESIS_PROFILE") == "fuzz"
SEEDS_RUN_PER_CHUNK = SEEDS_PER_CHUNK if FULL else 3
SEED_STEP = 1 if FULL else 8  # make test: 3 seeds across the chunk


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_soak_scenario()


@pytest.mark.parametrize("chunk", range(CHUNKS))
def test_seeded_runs_with_random_faults_break_no_invariant(chunk: int, scenario: Scenario) -> None:
    first = 1 + chunk * SEEDS_PER_CHUNK
    seeds = [first + k * SEED_STEP for k in range(SEEDS_RUN_PER_CHUNK)]
    result = soak(seeds, scenario=scenario)
    assert len(result.runs) == SEEDS_RUN_PER_CHUNK
    assert result.violations == [], result.summary()
    # complete, unless a task died with its instance (then it cannot be)
    assert all(run.mission_complete_s is not None or run.lost_with_instance for run in result.runs)
    # faults were really injected, of several kinds, and the medium's did something
    kinds = result.faults_by_kind()
    assert sum(kinds.values()) >= SEEDS_RUN_PER_CHUNK // 2 and len(kinds) >= 3, kinds
    assert sum(sum(run.medium_stats.values()) for run in result.runs) > 0

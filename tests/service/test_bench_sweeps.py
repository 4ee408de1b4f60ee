"""The service benchmark's sweeps: every timed sweep must be new work to the service, or a round
would time reused results against plain Ray running everything."""

from __future__ import annotations

import random

import pytest

from benchmarks.service import SeedBlocks, stage_plan, sweeps


def test_sweeps_from_one_seed_source_share_no_job():
    seeds = SeedBlocks(random.Random(3))
    rounds = [sweeps(learned=10, baselines=25, seeds=seeds) for _ in range(8)]
    keys = [{stage.key for stage in stage_plan(specs)} for specs in rounds]
    assert all(len(k) == 10 * 3 + 25 for k in keys)  # 10 chains of 3 jobs, 25 baselines
    assert len(set().union(*keys)) == sum(map(len, keys))  # no job appears in two rounds


def test_seed_blocks_are_consecutive_disjoint_and_bounded():
    seeds = SeedBlocks(random.Random(0))
    first, second = seeds.take("data", 10), seeds.take("data", 5)
    assert first == list(range(first[0], first[0] + 10))
    assert second[0] == first[-1] + 1
    assert 0 <= first[0] <= seeds.limits["data"] // 2
    with pytest.raises(ValueError, match="out of data seeds"):
        seeds.take("data", seeds.limits["data"])

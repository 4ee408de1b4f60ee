"""`hjepa bench api` runs end to end on PostgreSQL at a small size (its figures are the benchmark's
business, not a test's: this only keeps the command working as the service's modules move)."""

from __future__ import annotations

import argparse

from benchmarks import api


def test_the_api_benchmark_runs_and_reports_every_figure():  # on the PostgreSQL the suite uses
    parser = argparse.ArgumentParser()
    api.add_arguments(parser)
    args = parser.parse_args(["--stored", "1000", "--requests", "8", "--claims", "40", "--claimers", "2"])
    result = api.run(args)
    assert result["runs_stored"] >= 1000 and result["claims"] >= 40
    for key in ("post_sweep_1000_runs_s", "get_runs_p50_ms", "get_runs_p99_ms", "claims_per_s",
                f"claims_per_s_batch{args.batch}"):
        assert result[key] > 0, key

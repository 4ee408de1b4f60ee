"""`hjepa fits` prints every stored fit, also one whose exponents the data could not pin."""

from __future__ import annotations

from service.cli.fits import table


def test_an_unidentified_exponent_is_named_not_a_crash():
    # a factor seen at fewer than 3 values: value, lo and hi are None (hjepa_core.scaling.result)
    fit = {"r2": 0.5, "params": {"epsilon": {"value": 0.1, "lo": 0.05, "hi": 0.2, "identified": True},
                                 "alpha_P": {"value": None, "lo": None, "hi": None, "identified": False},
                                 "alpha_D": {"value": 0.42, "lo": 0.3, "hi": None, "identified": True}}}
    row = table([{"id": 3, "sweep_id": 1, "owner": "alice", "created_at": "2026-01-02T03:04:05.678Z",
                  "run_ids": [1, 2, 3], "fit": fit}]).splitlines()[1]
    assert row.split()[:6] == ["3", "1", "alice", "2026-01-02T03:04:05", "3", "0.500"]
    assert row.endswith("alpha_P unidentified  alpha_D=0.42 [0.3, -]")

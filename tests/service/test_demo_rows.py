"""The demo's P, D and L are the fits' (`service.fits.factor_value`): what the train stage reported,
and for rows stored before it did, D as the prefix the trainer loads (`prefix_count`), not a plain
ceil(fraction x N), which is one too many wherever the product lands a hair above an integer."""

from __future__ import annotations

import math

import sqlalchemy as sa

from hjepa_core.configs.sweep import SweepSpec
from hjepa_core.data import prefix_count
from service.cli.demo import DemoSweep, format_results, run_rows
from service.tables import Run
from service.jobs.run_records import record_metrics
from service.jobs.states import RunStatus
from service.sweeps import plan_sweep
from tests.service.helpers import make_user, submit

TRAJECTORIES = 100
FRACTIONS = [0.07, 0.14, 0.28, 0.55, 0.56]  # 0.07 x 100 = 7.000000000000001: ceil says 8, the trainer loads 7


def test_the_fractions_are_ones_where_a_plain_ceil_disagrees_with_the_trainer():
    assert all(math.ceil(f * TRAJECTORIES) == prefix_count(f, TRAJECTORIES) + 1 for f in FRACTIONS)


def test_demo_rows_read_d_as_the_trainer_counts_it(db, tmp_path):
    owner, _ = make_user(db, "demo")
    spec = SweepSpec.model_validate({"name": "fractions", "grid": {"data.fraction": FRACTIONS},
                                     "base": {"task": "reach", "data": {"trajectories": TRAJECTORIES}}})
    stored = submit(db, owner, plan_sweep(spec))
    sweep = DemoSweep(tmp_path / "fractions.yaml", spec, stored.sweep_id)

    rows = run_rows(db, [sweep])  # nothing reported yet: D from the spec
    assert [r.D for r in rows] == [prefix_count(f, TRAJECTORIES) for f in FRACTIONS] == [7, 14, 28, 55, 56]
    assert {r.L for r in rows} == {2} and len({r.P for r in rows}) == 1

    reported = stored.run_ids[0]  # the train stage reported P and D: those are what the demo shows
    with db.write() as session:
        record_metrics(session, [reported], {"params": 1234.0, "trajectories": 6.0, "success_rate": 0.5,
                                             "episodes": 20.0}, step=3)
        session.execute(sa.update(Run).where(Run.id == reported).values(status=RunStatus.succeeded))
    first = run_rows(db, [sweep])[0]
    assert (first.P, first.D, first.success, first.episodes, first.status) == (1234, 6, 0.5, 20.0, "succeeded")


def test_the_results_table_shows_ever_success_final_distance_and_the_probe(db, tmp_path):
    owner, _ = make_user(db, "demo")
    spec = SweepSpec.model_validate({"name": "columns", "grid": {"data.fraction": [0.5, 1.0]}, "seeds": [0, 1],
                                     "base": {"task": "reach", "data": {"trajectories": TRAJECTORIES}}})
    stored = submit(db, owner, plan_sweep(spec))
    sweep = DemoSweep(tmp_path / "columns.yaml", spec, stored.sweep_id)
    with db.read() as session:
        first_cell = [run_id for run_id, params in session.execute(sa.select(Run.id, Run.params)
                      .where(Run.id.in_(stored.run_ids))) if params == {"data.fraction": 0.5}]
    assert len(first_cell) == 2
    with db.write() as session:
        for rank, run_id in zip((0.4, 0.6), first_cell):
            record_metrics(session, [run_id], {"success_rate": 0.5, "ever_success_rate": 0.75,
                                               "final_distance_mean": 0.042, "probe_rank_corr": rank}, step=20)
    table = format_results(run_rows(db, [sweep])).splitlines()
    assert "ever" in table[0] and "final cm" in table[0] and "probe" in table[0]
    done = next(line for line in table if "fraction=0.5" in line)
    assert done.split()[-3:] == ["0.75", "4.2", "0.50"]  # means over the cell's two seeds
    pending = next(line for line in table if "fraction=1.0" in line)
    assert pending.split()[-4:-1] == ["-", "-", "-"]

"""The demo's progress off a terminal: one plain line per change of a stage, never a redraw."""

from __future__ import annotations

from service.cli import demo


def counts(done: int, running: int, failed: int = 0, total: int = 4) -> dict[str, dict[str, int]]:
    return {"collect": {"total": 1, "done": 1, "running": 0, "failed": 0},
            "train": {"total": total, "done": done, "running": running, "failed": failed}}


def test_progress_off_a_terminal_is_one_line_per_change(monkeypatch, capsys, tmp_path):
    # the first call sizes the stages; then one per poll
    polls = iter([counts(0, 0), counts(0, 0), counts(0, 2), counts(0, 2), counts(3, 1), counts(4, 0)])
    live = iter([4, 4, 4, 1, 0])
    monkeypatch.setattr(demo, "stage_progress", lambda db, ids: next(polls))
    monkeypatch.setattr(demo, "runs_live", lambda db, ids: next(live))
    monkeypatch.setattr(demo, "POLL_S", 0.0)
    ctx = demo.DemoContext(settings=None, sweeps=[], progress=True)

    demo.watch_progress(ctx)  # capsys's stdout is not a terminal

    lines = capsys.readouterr().out.splitlines()
    assert ctx.finished
    assert lines == [
        "  collect  1/1 jobs done (running 0, failed 0)",
        "  train    0/4 jobs done (running 0, failed 0)",
        "  train    0/4 jobs done (running 2, failed 0)",  # the third poll changed nothing: no line
        "  train    3/4 jobs done (running 1, failed 0)",
        "  train    4/4 jobs done (running 0, failed 0)",
    ]


def test_quiet_prints_no_progress(monkeypatch, capsys):
    monkeypatch.setattr(demo, "stage_progress", lambda db, ids: counts(4, 0))
    monkeypatch.setattr(demo, "runs_live", lambda db, ids: 0)
    demo.watch_progress(demo.DemoContext(settings=None, sweeps=[], progress=False))
    assert capsys.readouterr().out == ""

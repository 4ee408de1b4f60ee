"""The one table renderer of the commands (hjepa_core.cli.tables, Rich)."""

from __future__ import annotations

from hjepa_core.cli.tables import render


def test_a_table_keeps_every_cell_whole_and_aligned_in_plain_text():
    long_name = "paper-table3-hierarchical-cpu-with-a-name-longer-than-any-terminal-column"
    text = render(["sweep", "name", "runs"], [[7, long_name, "running=5"], [12, "[b]not markup[/b]", None]],
                  right=["sweep"], indent=2)
    lines = text.splitlines()
    assert len(lines) == 3 and "\x1b" not in text  # one row per line; no colour outside a terminal
    assert lines[0].split() == ["sweep", "name", "runs"]
    assert lines[1].split() == ["7", long_name, "running=5"]  # not cut short as the old fixed widths did
    assert lines[2].split() == ["12", "[b]not", "markup[/b]", "-"]  # brackets are text; None is '-'
    assert all(line.startswith("  ") and line == line.rstrip() for line in lines)
    # numbers right-aligned, text left-aligned, every row's columns at the header's offsets
    assert lines[1].index("7") == lines[2].index("12") + 1 == lines[0].index("sweep") + 4
    assert lines[1].index(long_name) == lines[2].index("[b]") == lines[0].index("name")
    assert lines[1].index("running=5") == lines[0].index("runs")

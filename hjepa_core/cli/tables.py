"""The tables every command prints (`hjepa sweeps`, `runs`, `fits`, `models`, the demo's results), drawn
by one renderer, Rich's: each column as wide as its widest cell, so no name is cut short; numbers
right-aligned; one row per line. On a terminal the header is bold; anywhere else (a pipe, a file, a
test) the table is plain text without colour or box characters, so `grep` and `awk` read it."""

from __future__ import annotations

import io
import sys
from collections.abc import Iterable, Sequence
from typing import Any

from rich.console import Console
from rich.table import Table
from rich.text import Text

# Wide enough that Rich never wraps or folds a row: a long row runs on, as a terminal shows it.
NO_WRAP_WIDTH = 100_000


def render(headers: Sequence[str], rows: Iterable[Sequence[Any]], right: Iterable[str] = (), indent: int = 0) -> str:
    """The table of `rows` under `headers`, the columns named in `right` right-aligned (numbers); a cell
    None shows as '-'. Cells are text, never Rich markup: a name with brackets prints as written."""
    right = set(right)
    table = Table(box=None, pad_edge=False, padding=(0, 1), header_style="bold")
    for name in headers:
        table.add_column(Text(name), justify="right" if name in right else "left", no_wrap=True)
    for row in rows:
        table.add_row(*(Text("-" if value is None else str(value)) for value in row))
    tty = sys.stdout.isatty()
    buffer = io.StringIO()
    Console(file=buffer, width=NO_WRAP_WIDTH, force_terminal=tty, force_jupyter=False,  # a notebook gets the text too
            color_system="standard" if tty else None, highlight=False).print(table)
    return "\n".join(" " * indent + line.rstrip() for line in buffer.getvalue().splitlines())

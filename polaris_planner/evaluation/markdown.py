"""Markdown tables as the docs show them, so that a script's `--markdown` output replaces a doc's table
as it is and the docs' numbers cannot drift from the scripts that measure them."""

from __future__ import annotations

from typing import Iterable, Sequence


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    """A GitHub table: one header row, a separator, one line per row. Cells are `str()` of the values,
    with `|` escaped so that a cell never splits; every row must have the header's width."""
    header = [str(cell) for cell in header]
    lines = [_line(header), _line(["---"] * len(header))]
    for row in rows:
        cells = [str(cell) for cell in row]
        if len(cells) != len(header):
            raise ValueError(f"row {cells} has {len(cells)} cells, the header {len(header)}")
        lines.append(_line(cells))
    return "\n".join(lines)


def _line(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cell.replace("|", "\\|") for cell in cells) + " |"

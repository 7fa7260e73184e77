"""Plain-text tables for the command lines (``verifier check``, ``platoon evaluate``): every column as wide
as its widest cell, so no value ever runs into its neighbour.

A table is a header and rows of strings; numbers are right-aligned, text left-aligned, columns apart by
``GAP`` spaces, the last column unpadded.  ``Table.line`` formats one row against widths fixed in advance
(``check`` prints each row as soon as it is known), so a caller that streams rows passes the widest cell
it can expect per column.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

GAP = 2
"""Spaces between two columns."""


@dataclass(frozen=True)
class Table:
    """``header`` (k,) column titles; ``right`` (k,) which columns are right-aligned (numbers);
    ``widths`` (k,) each column's width in characters (at least its title's)."""

    header: tuple[str, ...]
    right: tuple[bool, ...]
    widths: tuple[int, ...]

    @classmethod
    def fit(cls, header: Sequence[str], rows: Sequence[Sequence[str]], right: Sequence[bool] | None = None,
            widest: Sequence[int] | None = None) -> Table:
        """The table whose columns fit ``header``, ``rows`` and, per column, ``widest`` (a width to
        reserve for rows not known yet; 0 for none)."""
        k = len(header)
        right = tuple(right) if right is not None else (False,) * k
        widest = tuple(widest) if widest is not None else (0,) * k
        if len(right) != k or len(widest) != k or any(len(r) != k for r in rows):
            raise ValueError(f"a table of {k} columns needs {k} cells per row")
        widths = tuple(max([len(header[i]), widest[i], *(len(r[i]) for r in rows)]) for i in range(k))
        return cls(tuple(header), right, widths)

    def line(self, cells: Sequence[str]) -> str:
        """One row, aligned to the widths (a cell wider than its column pushes the rest right, never
        into it)."""
        if len(cells) != len(self.widths):
            raise ValueError(f"a row of this table has {len(self.widths)} cells, got {len(cells)}")
        out = []
        for cell, width, right in zip(cells, self.widths, self.right, strict=True):
            out.append(cell.rjust(width) if right else cell.ljust(width))
        return (" " * GAP).join(out).rstrip()

    def head(self) -> str:
        """The title row."""
        return self.line(self.header)

    def lines(self, rows: Sequence[Sequence[str]]) -> list[str]:
        """The title row, then every row."""
        return [self.head(), *(self.line(r) for r in rows)]


def format_table(header: Sequence[str], rows: Sequence[Sequence[str]], right: Sequence[bool] | None = None) -> str:
    """The whole table as text (no final newline)."""
    return "\n".join(Table.fit(header, rows, right).lines(rows))


def split_row(line: str) -> list[str]:
    """A row back into its cells: cells are apart by at least ``GAP`` spaces and hold no run of ``GAP``
    spaces themselves (what the tests parse the tables with)."""
    return [c.strip() for c in line.strip().split(" " * GAP) if c.strip()]

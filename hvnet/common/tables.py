"""Markdown tables and number formatting for every report (eval, benchmarks, demo, L–V reproduction)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

__all__ = ["MISSING", "fmt_number", "markdown_table", "rows_table"]

#: What a table shows for a missing or non-finite value.
MISSING = "–"


def fmt_number(v, spec: str | None = None) -> str:
    """One table cell: None / NaN / ±inf → :data:`MISSING`; ``spec`` a format spec
    (``".3f"``, ``"d"``); without it floats get 4 significant digits (whole numbers
    from 10⁴ up), everything else ``str``."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return MISSING
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return str(v)
    if spec is not None:
        if spec == "d":
            return format(int(v), "d")
        return f"{v:.3g}" if abs(v) >= 1e6 else format(v, spec)
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]], align_numbers: bool = False) -> str:
    """A Markdown table of already formatted cells.  align_numbers: every column but the
    first right-aligned (``--:``)."""
    sep = ["---" if (i == 0 or not align_numbers) else "--:" for i in range(len(header))]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(sep) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def rows_table(rows: Sequence[Mapping], columns: Sequence[str] | None = None) -> str:
    """Rows of dicts → a Markdown table (columns: the first row's keys unless given), cells by :func:`fmt_number`."""
    if not rows:
        return "(no rows)"
    columns = list(columns or rows[0])
    return markdown_table(columns, [[fmt_number(r.get(c)) for c in columns] for r in rows])

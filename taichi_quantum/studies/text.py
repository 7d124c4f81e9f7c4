"""Markdown helpers of the generated report: numbers, tables and links into docs/theory.md."""
from __future__ import annotations

import math


#: The theory page, relative to report.md in docs/report.
PAGE = "../theory.md"


def theory_link(anchor: str, text: str) -> str:
    """A link to a section of the theory page."""
    return f"[{text}]({PAGE}#{anchor})"


def fmt(value, digits: int = 3) -> str:
    """A float to ``digits`` significant digits (NaN as "-"); anything else as str()."""
    if isinstance(value, float):
        if math.isnan(value):
            return "-"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return f"{value:.{digits}g}"
    return str(value)


def table(headers: list[str], rows: list[list]) -> str:
    """A Markdown table, each cell through :func:`fmt`."""
    def cell(value) -> str:
        return fmt(value).replace("|", "\\|")  # a bare | would end the cell

    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)

"""Markdown tables for the reports every stage writes (tabulate is not a dependency)."""

from __future__ import annotations

import pandas as pd


def markdown_table(df: pd.DataFrame, float_format: str | None = None) -> str:
    """A GitHub-flavoured Markdown table of ``df``; floats through ``float_format`` (e.g. "{:.4f}")."""
    if df.empty:
        return "_(no rows)_\n"
    cols = [str(c) for c in df.columns]

    def cell(v: object) -> str:
        text = float_format.format(v) if float_format and isinstance(v, float) else str(v)
        return text.replace("|", "\\|").replace("\n", " ")

    cells = [[cell(v) for v in row] for row in df.itertuples(index=False)]
    widths = [max(len(c), *(len(r[i]) for r in cells)) for i, c in enumerate(cols)]

    def line(vals: list[str]) -> str:
        return "| " + " | ".join(v.ljust(w) for v, w in zip(vals, widths, strict=True)) + " |"

    out = [line(cols), "| " + " | ".join("-" * w for w in widths) + " |", *(line(r) for r in cells)]
    return "\n".join(out) + "\n"

"""The report's scaling-law sections, from fit-laws' artifact read only as data: its tables as DataFrames
(``Study.fit_tables()``, the CSVs) shown in the layout of fit-laws' own tables
(:func:`e2e_scale.laws.tables.pretty`), and its manifest summary (``Study.fit_summary()``: skipped steps,
warnings, interval notes). Nothing here reads fit-laws' Markdown."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from e2e_scale.laws.report import SECTIONS as FIT_SECTIONS
from e2e_scale.laws.tables import pretty
from e2e_scale.report.writer import Writer
from e2e_scale.stages import registry
from e2e_scale.study import Study

#: shown first: the points fitted with their intervals, then the selection and the estimator comparison
#: (all four laws on the full ladder), which is the selection's picture
_FIRST = ("rungs", "selection", "comparison")
#: fit-laws' sections in the order the report shows them
FIT_ORDER = (*_FIRST, *(name for name, _ in FIT_SECTIONS if name not in _FIRST))
#: keys of fit-laws' manifest summary that hold its warnings and its interval notes as lists of lines;
#: the report shows them where fit-laws writes them and nothing where it does not
WARNINGS_KEY = "warning_messages"
NOTES_KEY = "interval_notes"
#: how fit-laws' CSVs write an infinite number of hours (``laws.tables.csv_ready``)
UNREACHABLE = "unreachable"


def from_csv(df: pd.DataFrame) -> pd.DataFrame:
    """A table as fit-laws computed it from its CSV: 'unreachable' hours back to infinity, so its column is
    numeric again; text cells a CSV left empty back to ''."""
    out = df.copy()
    for col in out.columns:
        values = out[col]
        if not (pd.api.types.is_object_dtype(values) or pd.api.types.is_string_dtype(values)):
            continue
        never = values.eq(UNREACHABLE)
        numbers = pd.to_numeric(values.where(~never), errors="coerce")
        if never.any() and (numbers.notna() | never | values.isna()).all():
            out[col] = numbers.where(~never, np.inf)
        else:
            out[col] = values.fillna("")
    return out


def table_view(name: str, df: pd.DataFrame) -> pd.DataFrame:
    """fit-laws' table ``name`` (a ``tables/<name>.csv`` DataFrame) in the layout of its report."""
    return pretty(name, from_csv(df)) if not df.empty else df


def summary_lines(summary: dict[str, Any], key: str) -> list[str]:
    """A list of lines the summary holds under ``key``; none where it holds none."""
    value = summary.get(key)
    return [str(v) for v in value] if isinstance(value, list) else []


def skipped(s: Study, step: str) -> list[str]:
    """The steps of fit-laws' protocol it skipped for ``step``, with the reason (its summary's 'skipped')."""
    out = []
    for text in s.fit_summary().get("skipped", []):
        name, _, rest = str(text).partition(" ")
        if name == step:
            out.append(f"**skipped** {rest}")
    return out


def fit_sections(w: Writer, s: Study) -> None:
    d = w.doc
    fit = s.fit_laws
    assert fit is not None
    f = s.cfg.fit_laws
    b = f.bootstrap
    d.h(2, "5. Scaling laws (fit-laws)")
    source = f"`{f.input}`" if f.input else f"the grid's evaluate runs (`{fit.path / 'points.csv'}`)"
    d.p(
        f"fit-laws artifact `{fit.path}`, fitted on {source}. Primary metric {str(f.metric).upper()} "
        f"on the {f.split} split; intervals: "
        + (
            f"{float(b.level):.0%} percentile bootstrap, {b.replicates} replicates ({b.method} resampling), "
            "each rung's value drawn from evaluate's bootstrap of it over the test samples (and the seeds "
            "resampled where there are several), the laws fitted at the hours each rung holds."
            if int(b.replicates) > 0
            else "none (fit_laws.bootstrap.replicates=0)."
        )
    )
    summary = s.fit_summary()
    warnings = summary_lines(summary, WARNINGS_KEY)
    if warnings:
        d.p("Warnings of the fit:")
        d.bullets(warnings)
    tables = s.fit_tables()
    titles = dict(FIT_SECTIONS)
    figures = registry.reader_of(fit).figures()
    for k, name in enumerate(FIT_ORDER, 1):
        d.h(3, f"5.{k} {titles[name].split('. ', 1)[-1]}")
        table = table_view(name, tables.get(name, pd.DataFrame()))
        if not table.empty:
            d.table(table)
        steps = skipped(s, name)
        if steps:
            d.bullets(steps)
        elif table.empty:
            d.p("_(no rows)_")
        for p in (fp for fp in figures if fp.stem.startswith(f"{name}_")):
            w.copy_figure(fit, f"figures/{p.name}", f"fit-laws: {p.stem}")
    notes = summary_lines(summary, NOTES_KEY)
    if notes:
        d.h(3, "Interval notes")
        d.bullets(notes)

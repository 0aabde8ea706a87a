"""Markdown for the reports every stage writes: a table writer (tabulate is not a dependency) and a small
document model (headings, paragraphs, lists, tables, images) rendered to Markdown and to one self-contained
HTML page, so a report is written once and read in either form."""

from __future__ import annotations

import base64
import html
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

#: image types the HTML page inlines with their MIME type (anything else: application/octet-stream)
MIME = {".png": "image/png", ".gif": "image/gif", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}
_CSS = (
    "body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}"
    "table{border-collapse:collapse;margin:0.8em 0;font-size:0.85em}"
    "th,td{border:1px solid #ccc;padding:0.25em 0.55em;text-align:left}th{background:#f2f2f2}"
    "figure{margin:1em 0}img{max-width:100%}figcaption{font-size:0.85em;color:#555}"
    "code{background:#f4f4f4;padding:0 0.2em}h2{border-bottom:1px solid #ddd;padding-bottom:0.2em}"
)
_INLINE = re.compile(r"`([^`]+)`|\*\*([^*]+)\*\*|\*([^*]+)\*")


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


def inline_html(text: str) -> str:
    """Markdown's inline code, bold and italics as HTML; everything else escaped."""
    out, pos = [], 0
    for m in _INLINE.finditer(text):
        out.append(html.escape(text[pos : m.start()]))
        code, bold, italic = m.groups()
        if code is not None:
            out.append(f"<code>{html.escape(code)}</code>")
        elif bold is not None:
            out.append(f"<strong>{html.escape(bold)}</strong>")
        else:
            out.append(f"<em>{html.escape(italic)}</em>")
        pos = m.end()
    out.append(html.escape(text[pos:]))
    return "".join(out)


def table_html(df: pd.DataFrame) -> str:
    """An HTML table of ``df``'s cells as strings, their inline Markdown rendered."""
    if df.empty:
        return "<p><em>(no rows)</em></p>"
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
    rows = "".join(
        "<tr>" + "".join(f"<td>{inline_html(str(v))}</td>" for v in row) + "</tr>"
        for row in df.itertuples(index=False)
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>"


@dataclass
class Block:
    """One element of a :class:`Doc`; ``level`` is a heading's depth."""

    kind: str  # h | p | list | table | image
    value: Any
    level: int = 0


@dataclass
class Doc:
    """Headings, paragraphs, bullet lists, tables and images, rendered to Markdown and to HTML."""

    blocks: list[Block] = field(default_factory=list)

    def h(self, level: int, text: str) -> None:
        self.blocks.append(Block("h", text, level))

    def p(self, text: str) -> None:
        self.blocks.append(Block("p", text))

    def bullets(self, items: Iterable[str]) -> None:
        """A bullet list; nothing at all when ``items`` is empty."""
        items = list(items)
        if items:
            self.blocks.append(Block("list", items))

    def table(self, df: pd.DataFrame) -> None:
        self.blocks.append(Block("table", df))

    def image(self, rel: str, caption: str) -> None:
        """``rel``: the image's path relative to the report's folder."""
        self.blocks.append(Block("image", (rel, caption)))

    def images(self) -> list[str]:
        return [b.value[0] for b in self.blocks if b.kind == "image"]

    def headings(self, level: int) -> list[str]:
        """The text of every heading of this level, in order (a report's section list)."""
        return [b.value for b in self.blocks if b.kind == "h" and b.level == level]

    def count(self, kind: str) -> int:
        return sum(b.kind == kind for b in self.blocks)

    def markdown(self) -> str:
        out = []
        for b in self.blocks:
            if b.kind == "h":
                out.append(f"{'#' * b.level} {b.value}")
            elif b.kind == "p":
                out.append(b.value)
            elif b.kind == "list":
                out.append("\n".join(f"- {i}" for i in b.value))
            elif b.kind == "table":
                out.append(markdown_table(b.value).rstrip("\n"))
            elif b.kind == "image":
                rel, caption = b.value
                alt = caption.replace("[", "(").replace("]", ")")  # units like [m] would end the alt text
                out.append(f"![{alt}]({rel})\n\n*{caption}*")
        return "\n\n".join(out) + "\n"

    def html(self, base: Path, title: str) -> str:
        """One self-contained page: every image read from ``base`` and inlined as a data URI."""
        body = []
        for b in self.blocks:
            if b.kind == "h":
                anchor = re.sub(r"[^a-z0-9]+", "-", b.value.lower()).strip("-")
                body.append(f'<h{b.level} id="{anchor}">{inline_html(b.value)}</h{b.level}>')
            elif b.kind == "p":
                body.append(f"<p>{inline_html(b.value)}</p>")
            elif b.kind == "list":
                body.append("<ul>" + "".join(f"<li>{inline_html(i)}</li>" for i in b.value) + "</ul>")
            elif b.kind == "table":
                body.append(table_html(b.value))
            elif b.kind == "image":
                rel, caption = b.value
                path = base / rel
                data = base64.b64encode(path.read_bytes()).decode("ascii")
                mime = MIME.get(path.suffix.lower(), "application/octet-stream")
                body.append(
                    f'<figure><img src="data:{mime};base64,{data}" alt="{html.escape(caption)}">'
                    f"<figcaption>{inline_html(caption)}</figcaption></figure>"
                )
        return (
            '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>{html.escape(title)}</title><style>{_CSS}</style></head>\n<body>\n"
            + "\n".join(body)
            + "\n</body></html>\n"
        )

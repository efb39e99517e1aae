"""A small report document: sections of text, tables and figures, written as Markdown and as
one self-contained HTML page (figures inlined as data URIs).

The page is laid out for reading on a screen or printed: text at most 1200 px wide, tables
that wrap their cells rather than run past the page (long words and paths break anywhere),
command lines that wrap inside their box, figures scaled to the page with a caption each.
A table cell may be a :class:`Cell`: a value with a note (a spread, a reference value) in a
smaller font on its own line."""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lmaps.formats._atomic import atomic_path

__all__ = ["Cell", "ReportDoc", "ReportSection", "sig"]

_STYLE = (
    "body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222;line-height:1.4}"
    "table{border-collapse:collapse;margin:1em 0;font-size:13px;max-width:100%}"
    # cells wrap between words (a column is never narrower than its longest word); a file path
    # or a hash (Cell kind "code") breaks anywhere, so that it never widens the table
    "td,th{border:1px solid #bbb;padding:4px 8px;vertical-align:top;overflow-wrap:break-word;hyphens:auto}"
    "th{background:#eee;text-align:left}td.num{text-align:right;font-variant-numeric:tabular-nums}"
    "td.code{font-family:monospace;font-size:12px;word-break:break-all}"
    "small{color:#555;font-size:85%}"
    "figure{margin:1.5em 0}img{max-width:100%;height:auto}figcaption{font-size:14px;color:#333;margin-top:.3em}"
    "pre{background:#f6f6f6;padding:1em;white-space:pre-wrap;overflow-wrap:anywhere;font-size:12px}"
    "pre .line{display:block;padding-left:3em;text-indent:-3em;margin-bottom:.25em}"
    "p,li{overflow-wrap:anywhere}"
)


def sig(x: float | None, digits: int = 3) -> str:
    """``x`` to ``digits`` significant figures for a reader (no exponent between 1e-4 and
    1e6; an int in that range as it is: counts are exact); "–" for None or NaN."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    if isinstance(x, int | np.integer) and abs(int(x)) < 10**6:
        return str(int(x))  # a count is exact
    x = float(f"{float(x):.{digits}g}")  # rounded first: 0.99999 is 1.00, not 1.000
    if x == 0 or not math.isfinite(x):
        return f"{x:g}"
    if 1e-4 <= abs(x) < 1e6:
        decimals = max(digits - 1 - math.floor(math.log10(abs(x))), 0)
        return f"{x:.{decimals}f}"
    return f"{x:.{digits - 1}e}"


@dataclass(frozen=True)
class Cell:
    """A table cell: ``text`` and a ``note`` shown smaller under it (Markdown: in brackets);
    ``kind`` "code" for a path or a hash (monospace, broken anywhere to fit)."""

    text: str
    note: str = ""
    kind: str = ""

    def markdown(self) -> str:
        return f"{self.text} <small>({self.note})</small>" if self.note else self.text

    def html(self) -> str:
        note = f"<br><small>{html.escape(self.note)}</small>" if self.note else ""
        return html.escape(self.text) + note


def _cell(c: object) -> tuple[str, str]:
    """Markdown and HTML of one cell; numbers right-aligned in HTML."""
    if isinstance(c, Cell):
        kind = c.kind or ("num" if _numeric(c.text) else "")
        return c.markdown(), f"<td class='{kind}'>{c.html()}</td>" if kind else f"<td>{c.html()}</td>"
    text = str(c)
    return text, f"<td class='num'>{html.escape(text)}</td>" if _numeric(text) else f"<td>{html.escape(text)}</td>"


def _numeric(text: str) -> bool:
    """A number or numbers such as "1731 / 2403" or "41.9 %": right-aligned."""
    return text.replace(" ", "").replace("/", "").replace("%", "").replace(".", "").replace("-", "").isdigit()


@dataclass(frozen=True)
class ReportSection:
    """Blocks of a report rendered elsewhere (a batch worker draws a recording's section, figures
    inlined); :meth:`ReportDoc.extend` adds them in order."""

    md: tuple[str, ...]
    html: tuple[str, ...]


@dataclass
class ReportDoc:
    title: str
    _md: list[str] = field(default_factory=list)
    _html: list[str] = field(default_factory=list)

    def section(self) -> ReportSection:
        """The blocks added so far, to be carried to another document."""
        return ReportSection(tuple(self._md), tuple(self._html))

    def extend(self, section: ReportSection) -> None:
        self._md.extend(section.md)
        self._html.extend(section.html)

    def heading(self, text: str) -> None:
        self._md.append(f"## {text}")
        self._html.append(f"<h2>{html.escape(text)}</h2>")

    def text(self, text: str) -> None:
        self._md.append(text)
        self._html.append(f"<p>{html.escape(text)}</p>")

    def bullets(self, items: Sequence[str]) -> None:
        self._md.append("\n".join(f"- {x}" for x in items))
        self._html.append("<ul>" + "".join(f"<li>{html.escape(x)}</li>" for x in items) + "</ul>")

    def code(self, text: str) -> None:
        self._md.append(f"```\n{text}\n```")
        # one block per line with a hanging indent: a wrapped command line stays visibly one line
        lines = "".join(f"<span class='line'>{html.escape(x)}</span>" for x in text.splitlines())
        self._html.append(f"<pre>{lines}</pre>")

    def table(self, head: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
        md = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        cells = [[_cell(c) for c in r] for r in rows]
        md += ["| " + " | ".join(m for m, _ in r) + " |" for r in cells]
        self._md.append("\n".join(md))
        h = "".join(f"<th>{html.escape(c)}</th>" for c in head)
        b = "".join("<tr>" + "".join(x for _, x in r) + "</tr>" for r in cells)
        self._html.append(f"<table><thead><tr>{h}</tr></thead><tbody>{b}</tbody></table>")

    def figure(self, path: Path, caption: str) -> None:
        self._md.append(f"![{caption}]({path.name})\n\n*{caption}*")
        data = base64.b64encode(path.read_bytes()).decode()
        self._html.append(
            f"<figure><img alt='{html.escape(caption)}' src='data:image/png;base64,{data}'>"
            f"<figcaption>{html.escape(caption)}</figcaption></figure>"
        )

    def write(self, md_path: Path, html_path: Path) -> None:
        md = f"# {self.title}\n\n" + "\n\n".join(self._md) + "\n"
        page = (
            "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
            "<meta name='viewport' content='width=device-width, initial-scale=1'>"
            f"<title>{html.escape(self.title)}</title>"
            # no favicon request: a self-contained page asks the network for nothing
            "<link rel='icon' href='data:,'>"
            f"<style>{_STYLE}</style></head><body><h1>{html.escape(self.title)}</h1>"
            + "".join(self._html)
            + "</body></html>\n"
        )
        with atomic_path(md_path) as tmp:
            tmp.write_text(md)
        with atomic_path(html_path) as tmp:
            tmp.write_text(page)

"""A small report document: sections of text, tables and figures, written as Markdown and as
one self-contained HTML page (figures inlined as data URIs)."""

from __future__ import annotations

import base64
import html
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from lmaps.formats._atomic import atomic_path

_STYLE = (
    "body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}"
    "table{border-collapse:collapse;margin:1em 0;font-size:13px}td,th{border:1px solid #bbb;padding:4px 8px}"
    "th{background:#eee}figure{margin:1em 0}img{max-width:100%}pre{background:#f6f6f6;padding:1em}"
)


@dataclass
class ReportDoc:
    title: str
    _md: list[str] = field(default_factory=list)
    _html: list[str] = field(default_factory=list)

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
        self._html.append(f"<pre>{html.escape(text)}</pre>")

    def table(self, head: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
        md = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        md += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
        self._md.append("\n".join(md))
        h = "".join(f"<th>{html.escape(c)}</th>" for c in head)
        b = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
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
            f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(self.title)}</title>"
            f"<style>{_STYLE}</style></head><body><h1>{html.escape(self.title)}</h1>"
            + "".join(self._html)
            + "</body></html>\n"
        )
        with atomic_path(md_path) as tmp:
            tmp.write_text(md)
        with atomic_path(html_path) as tmp:
            tmp.write_text(page)

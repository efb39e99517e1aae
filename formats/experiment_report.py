"""The report of `lmaps experiment paper`: results.json, report.md and a self-contained
report.html (figures inlined), with the tables in the paper's layout."""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from lmaps.formats._atomic import atomic_path

LEVELS = ("none", "opt1", "opt2", "opt1+2")
LEVEL_HEAD = ("Opt –", "Opt 1", "Opt 2", "Opt 1+2")
ROWS = (
    ("ptm", "partial", "PTM (partial)"),
    ("tfm", "partial", "TFM (partial)"),
    ("ptm", "complete", "PTM (compl.)"),
    ("tfm", "complete", "TFM (compl.)"),
)
TITLES = {
    "brownian": "Table 3: map building with Brownian motion",
    "raster": "Table 4: map building with horizontal-parallel motion",
}


def _find(
    rows: Sequence[dict[str, Any]], path: str, expl: str, level: str, view: str
) -> dict[str, Any] | None:
    for r in rows:
        if (r["path"], r["exploration"], r["level"], r["view"]) == (path, expl, level, view):
            return r
    return None


def _cell(r: dict[str, Any]) -> tuple[str, str]:
    if "correct_sd" in r:
        ours = f"{r['correct']:.0f} ± {r['correct_sd']:.0f} / {r['incorrect']:.0f} ± {r['incorrect_sd']:.0f}"
    else:
        ours = f"{r['correct']:.0f} / {r['incorrect']:.0f}"
    return ours, f"{r['paper_correct']} / {r['paper_incorrect']}"


def table_rows(rows: Sequence[dict[str, Any]], path: str) -> list[list[str]]:
    """[label, cell per level] with 'ours (paper)' cells."""
    out = []
    for view, expl, label in ROWS:
        line = [label]
        for level in LEVELS:
            r = _find(rows, path, expl, level, view)
            if r is None:
                line.append("–")
                continue
            ours, paper = _cell(r)
            line.append(f"{ours} (paper {paper})")
        out.append(line)
    return out


def _md_table(head: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in body]
    return "\n".join(lines)


def _html_table(head: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in head)
    b = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>" for row in body)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{b}</tbody></table>"


def write_report(
    out: Path, report: dict[str, Any], figures: Sequence[tuple[str, Path]]
) -> tuple[Path, Path, Path]:
    """Write results.json (the rows), report.md and report.html into ``out``."""
    rows = report["rows"]
    with atomic_path(out / "results.json") as tmp:
        tmp.write_text(json.dumps(rows, indent=2) + "\n")
    sections: list[tuple[str, str, str]] = []  # (title, markdown, html)

    def add(title: str, md: str, ht: str) -> None:
        sections.append((title, md, ht))

    add("Summary", report["summary"], "<p>" + html.escape(report["summary"]) + "</p>")
    for path in ("brownian", "raster"):
        body = table_rows(rows, path)
        note = report["case_notes"].get(path, "")
        add(
            TITLES[path],
            note + "\n\n" + _md_table(["", *LEVEL_HEAD], body),
            f"<p>{html.escape(note)}</p>" + _html_table(["", *LEVEL_HEAD], body),
        )
    checks = [["yes" if c["holds"] else "**no**", c["claim"], c["detail"]] for c in report["checks"]]
    add(
        "The paper's conclusions, checked",
        _md_table(["holds", "claim", "ours"], checks),
        _html_table(["holds", "claim", "ours"], [[c[0].strip("*"), c[1], c[2]] for c in checks]),
    )
    add(
        "Where we differ, and why",
        "\n".join(f"- {x}" for x in report["differences"]),
        "<ul>" + "".join(f"<li>{html.escape(x)}</li>" for x in report["differences"]) + "</ul>",
    )
    sens_head = [
        "parameter",
        "value",
        "raster partial PTM Opt 2",
        "raster compl. TFM Opt –",
        "raster compl. TFM Opt 1",
        "raster compl. TFM Opt 1+2",
        "Brownian partial TFM Opt 1+2",
        "Brownian compl. PTM Opt 2",
        "contacts compl. raster / Brownian",
        "conclusions not holding",
    ]
    sens = [
        [
            s["parameter"],
            str(s["value"]),
            *(
                f"{s[k][0]:.0f} / {s[k][1]:.0f}"
                for k in (
                    "raster_partial_ptm_opt2",
                    "raster_complete_tfm_none",
                    "raster_complete_tfm_opt1",
                    "raster_complete_tfm_opt12",
                    "brownian_partial_tfm_opt12",
                    "brownian_complete_ptm_opt2",
                )
            ),
            f"{s['raster_complete_contacts']:.0f} / {s['brownian_complete_contacts']:.0f}",
            "; ".join(s["checks_failed"]) or "none",
        ]
        for s in report["sensitivity"]
    ]
    add(
        "Sensitivity to the choices the paper leaves open",
        report["sensitivity_note"] + "\n\n" + _md_table(sens_head, sens),
        f"<p>{html.escape(report['sensitivity_note'])}</p>" + _html_table(sens_head, sens),
    )
    params = [[k, json.dumps(v)] for k, v in report["setup"].items()]
    add(
        "Parameters used",
        _md_table(["parameter", "value"], params),
        _html_table(["parameter", "value"], params),
    )
    add("Runs", report["runs_note"], "<p>" + html.escape(report["runs_note"]) + "</p>")
    fig_md = "\n\n".join(f"![{t}]({p.name})\n\n*{t}*" for t, p in figures)
    fig_html = "".join(
        f"<figure><img alt='{html.escape(t)}' src='data:image/png;base64,"
        f"{base64.b64encode(p.read_bytes()).decode()}'><figcaption>{html.escape(t)}</figcaption></figure>"
        for t, p in figures
    )
    add("Figures (like the paper's Figure 6)", fig_md, fig_html)
    add("Provenance", report["provenance"], "<pre>" + html.escape(report["provenance"]) + "</pre>")
    md = f"# {report['title']}\n\n" + "\n\n".join(f"## {t}\n\n{m}" for t, m, _ in sections) + "\n"
    style = (
        "body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}"
        "table{border-collapse:collapse;margin:1em 0;font-size:13px}td,th{border:1px solid #bbb;padding:4px 8px}"
        "th{background:#eee}figure{margin:1em 0}img{max-width:100%}pre{background:#f6f6f6;padding:1em}"
    )
    body = "".join(f"<h2>{html.escape(t)}</h2>{h}" for t, _, h in sections)
    page = (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(report['title'])}</title>"
        f"<style>{style}</style></head><body><h1>{html.escape(report['title'])}</h1>{body}</body></html>\n"
    )
    with atomic_path(out / "report.md") as tmp:
        tmp.write_text(md)
    with atomic_path(out / "report.html") as tmp:
        tmp.write_text(page)
    return out / "results.json", out / "report.md", out / "report.html"

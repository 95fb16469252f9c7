"""``report.md`` and ``report.html`` from the tables and figures: the same sections in both; the
HTML page carries its figures inline (base64 PNG), so it is one file a reader can mail or open
anywhere."""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from pathlib import Path

from quadrl.report import tables


@dataclass
class Section:
    title: str
    text: str = ""
    rows: list[dict] | None = None
    figures: list[tuple[str, str]] = field(default_factory=list)
    """``(file name under figures/, caption)``."""


@dataclass
class Report:
    title: str
    preamble: list[tuple[str, str]]
    """``(label, value)`` lines: command, commit, time, seed..."""
    sections: list[Section]


def markdown(report: Report) -> str:
    lines = [f"# {report.title}", ""]
    lines += [f"- **{label}**: {value}" for label, value in report.preamble]
    for section in report.sections:
        lines += ["", f"## {section.title}", ""]
        if section.text:
            lines += [section.text, ""]
        if section.rows:
            lines += [tables.markdown(section.rows), ""]
        for name, caption in section.figures:
            lines += [f"![{caption}](figures/{name})", "", f"*{caption}*", ""]
    return "\n".join(lines).rstrip() + "\n"


_STYLE = """
body { font-family: system-ui, sans-serif; max-width: 1200px; margin: 2em auto; padding: 0 1em; color: #222; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: left; }
th { background: #f2f2f2; }
figure { margin: 1.5em 0; }
figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-style: italic; color: #555; }
code { background: #f6f6f6; padding: 0 0.2em; }
"""

# Marks the page once it has loaded: how many figures decoded and how many script errors
# happened, so a headless browser (the test suite's Chromium) can check the page really renders.
_CHECK = """
window.__errors = 0;
window.addEventListener('error', function () { window.__errors += 1; }, true);
window.addEventListener('load', function () {
  var images = Array.prototype.slice.call(document.images);
  var decoded = images.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
  document.body.setAttribute('data-figures', String(images.length));
  document.body.setAttribute('data-figures-decoded', String(decoded));
  document.body.setAttribute('data-errors', String(window.__errors));
});
"""


def _inline(text: str) -> str:
    """Markdown-ish ``code`` spans and **bold** to HTML, everything else escaped."""
    parts = html.escape(text).split("`")
    out = "".join(f"<code>{p}</code>" if k % 2 else p for k, p in enumerate(parts))
    bold = out.split("**")
    return "".join(f"<strong>{p}</strong>" if k % 2 else p for k, p in enumerate(bold))


def html_page(report: Report, figures_dir: Path) -> str:
    body = [f"<h1>{html.escape(report.title)}</h1>", "<ul>"]
    body += [f"<li><strong>{html.escape(label)}</strong>: {_inline(value)}</li>" for label, value in report.preamble]
    body.append("</ul>")
    for section in report.sections:
        body.append(f"<h2>{html.escape(section.title)}</h2>")
        for paragraph in filter(None, section.text.split("\n\n")):
            body.append(f"<p>{_inline(paragraph)}</p>")
        if section.rows:
            body.append(tables.html_table(section.rows))
        for name, caption in section.figures:
            data = base64.b64encode((figures_dir / name).read_bytes()).decode("ascii")
            body.append(f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
                        f"<figcaption>{html.escape(caption)}</figcaption></figure>")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(report.title)}</title><style>{_STYLE}</style><script>{_CHECK}</script></head>"
            f"<body>{''.join(body)}</body></html>\n")

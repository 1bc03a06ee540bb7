"""Generic report helpers: one document, rendered as Markdown and as self-contained HTML.

Build a :class:`Document` from blocks (headings, paragraphs, tables, figures,
equations, code), then write it with :meth:`Document.write`, which produces
``NAME.md`` (figures linked as relative files) and ``NAME.html`` (figures
embedded as base64 PNG, no external resource). Also: CSV writing and
matplotlib set-up helpers shared by every report of rfbump.
"""

from __future__ import annotations

import base64
import csv
import html
import os
import pathlib
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; max-width: 62rem;
       margin: 2rem auto; padding: 0 1rem; line-height: 1.5; color: #1b1b1b; }
h1, h2, h3 { line-height: 1.2; }
table { border-collapse: collapse; margin: 1rem 0; font-size: 0.92rem; }
th, td { border: 1px solid #bbb; padding: 0.3rem 0.55rem; vertical-align: top; }
th { background: #eef1f5; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
tr.differs td { background: #fff3e6; }
figure { margin: 1.2rem 0; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.9rem; color: #444; }
pre, code { background: #f5f5f5; }
pre { padding: 0.6rem; overflow-x: auto; }
.eq { font-family: "Cambria Math", "STIX Two Math", serif; font-size: 1.05rem;
      margin: 0.6rem 1.5rem; white-space: pre-line; }
.note { border-left: 4px solid #e08a00; padding: 0.2rem 0.8rem; background: #fffaf0; }
"""


@dataclass
class Document:
    """A report as an ordered list of blocks, rendered to Markdown and HTML."""

    title: str
    blocks: list[tuple[str, Any]] = field(default_factory=list)

    def heading(self, text: str, level: int = 2) -> None:
        """Add a heading (level 2 to 4; level 1 is the title)."""
        self.blocks.append(("heading", (level, text)))

    def para(self, text: str) -> None:
        """Add a paragraph of plain text (inline ``code`` spans allowed)."""
        self.blocks.append(("para", text))

    def note(self, text: str) -> None:
        """Add a highlighted note (e.g. where the paper is wrong)."""
        self.blocks.append(("note", text))

    def equation(self, text: str) -> None:
        """Add a displayed equation in plain Unicode (readable in both formats)."""
        self.blocks.append(("equation", text))

    def bullets(self, items: Iterable[str]) -> None:
        """Add a bulleted list."""
        self.blocks.append(("bullets", list(items)))

    def table(
        self,
        header: Sequence[str],
        rows: Iterable[Sequence[Any]],
        highlight: Sequence[bool] | None = None,
    ) -> None:
        """Add a table; numbers are right-aligned in HTML; ``highlight`` marks rows."""
        rows_l = [list(r) for r in rows]
        self.blocks.append(("table", (list(header), rows_l, list(highlight or []))))

    def figure(self, path: pathlib.Path, caption: str) -> None:
        """Add a PNG figure (linked in Markdown, embedded in HTML)."""
        self.blocks.append(("figure", (path, caption)))

    def code(self, text: str) -> None:
        """Add a preformatted block."""
        self.blocks.append(("code", text))

    # -- rendering ------------------------------------------------------------------

    def to_markdown(self, base: pathlib.Path) -> str:
        """Render as Markdown; figure paths relative to ``base``."""
        out = [f"# {self.title}", ""]
        for kind, val in self.blocks:
            if kind == "heading":
                level, text = val
                out += ["#" * level + " " + text, ""]
            elif kind == "para":
                out += [val, ""]
            elif kind == "note":
                out += ["> " + val, ""]
            elif kind == "equation":
                out += ["```text", val, "```", ""]
            elif kind == "bullets":
                out += [f"- {item}" for item in val] + [""]
            elif kind == "table":
                header, rows, _ = val
                out.append("| " + " | ".join(header) + " |")
                out.append("|" + "|".join("---" for _ in header) + "|")
                for r in rows:
                    cells = [_fmt(c).replace("|", "\\|") for c in r]
                    out.append("| " + " | ".join(cells) + " |")
                out.append("")
            elif kind == "figure":
                path, caption = val
                rel = os.path.relpath(path, base)
                out += [f"![{caption}]({rel})", "", f"*{caption}*", ""]
            elif kind == "code":
                out += ["```text", val, "```", ""]
        return "\n".join(out)

    def to_html(self) -> str:
        """Render as one self-contained HTML page (figures embedded as base64 PNG)."""
        e = html.escape
        body = [f"<h1>{e(self.title)}</h1>"]
        for kind, val in self.blocks:
            if kind == "heading":
                level, text = val
                body.append(f"<h{level}>{e(text)}</h{level}>")
            elif kind == "para":
                body.append(f"<p>{_inline_code(e(val))}</p>")
            elif kind == "note":
                body.append(f'<p class="note">{_inline_code(e(val))}</p>')
            elif kind == "equation":
                body.append(f'<p class="eq">{e(val)}</p>')
            elif kind == "bullets":
                items = "".join(f"<li>{_inline_code(e(i))}</li>" for i in val)
                body.append(f"<ul>{items}</ul>")
            elif kind == "table":
                header, rows, hl = val
                th = "".join(f"<th>{e(h)}</th>" for h in header)
                trs = []
                for i, r in enumerate(rows):
                    cls = ' class="differs"' if i < len(hl) and hl[i] else ""
                    tds = "".join(
                        f'<td class="num">{e(_fmt(c))}</td>'
                        if isinstance(c, int | float)
                        else f"<td>{e(_fmt(c))}</td>"
                        for c in r
                    )
                    trs.append(f"<tr{cls}>{tds}</tr>")
                body.append(f"<table><thead><tr>{th}</tr></thead><tbody>{''.join(trs)}</tbody>")
                body[-1] += "</table>"
            elif kind == "figure":
                path, caption = val
                data = base64.b64encode(pathlib.Path(path).read_bytes()).decode("ascii")
                body.append(
                    f'<figure><img alt="{e(caption)}" src="data:image/png;base64,{data}">'
                    f"<figcaption>{e(caption)}</figcaption></figure>"
                )
            elif kind == "code":
                body.append(f"<pre>{e(val)}</pre>")
        return (
            '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>{e(self.title)}</title><style>{_CSS}</style></head>"
            f"<body>{''.join(body)}</body></html>\n"
        )

    def write(self, out_dir: pathlib.Path, name: str = "report") -> tuple[pathlib.Path, ...]:
        """Write ``name.md`` and ``name.html`` into ``out_dir`` (atomically); return paths."""
        md = out_dir / f"{name}.md"
        page = out_dir / f"{name}.html"
        write_text_atomic(md, self.to_markdown(out_dir))
        write_text_atomic(page, self.to_html())
        return md, page


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.6g}" if abs(value) < 1e6 else f"{value:.4g}"
    return str(value)


def _inline_code(escaped: str) -> str:
    parts = escaped.split("`")
    return "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))


def write_text_atomic(path: pathlib.Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file and rename (no half-written file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    done = False
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
        os.replace(tmp, path)
        done = True
    finally:
        if not done:
            pathlib.Path(tmp).unlink(missing_ok=True)


def write_csv(path: pathlib.Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    """Write a CSV file atomically (header row first)."""
    import io

    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for r in rows:
        writer.writerow(r)
    write_text_atomic(path, buf.getvalue())


def matplotlib_agg() -> Any:
    """Return ``matplotlib.pyplot`` on the non-interactive Agg backend, house style set."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update(
        {
            "figure.figsize": (8.0, 5.0),
            "figure.dpi": 110,
            "savefig.dpi": 130,
            "font.size": 11,
            "axes.grid": True,
            "grid.alpha": 0.35,
            "axes.titlesize": 12.5,
            "legend.fontsize": 9.5,
        }
    )
    return plt

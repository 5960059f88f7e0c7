"""The run report: one self-contained HTML page and a markdown twin, from a run's result documents.

The report knows only the format of :mod:`selfpose.evaluate.results`: it reads
every :class:`~selfpose.evaluate.results.Section` of ``<run>/results/``, draws
each plot with matplotlib to ``<run>/report/plots/<section>-<i>.png`` and
writes

- ``report.html``: tables, plots and images, every picture embedded as a
  base64 data URI and the style sheet inline, so the one file works copied
  anywhere and offline (no external CSS, scripts or fonts);
- ``report.md``: the same tables as pipe tables, pictures referenced by paths
  relative to the markdown file.

An image file that is missing or unreadable does not stop the report: its
place shows a note and the page lists every such file at the top.
"""

from __future__ import annotations

import base64
import html
import io
import math
import os
import re
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from PIL import Image as PILImage
from PIL import UnidentifiedImageError

from selfpose.cache import atomic_write_bytes
from selfpose.evaluate.errors import ReportError
from selfpose.evaluate.results import RESULTS_DIR, Cell, Image, Plot, Section, Table, read_sections

REPORT_DIR = "report"
PLOTS_DIR = "plots"
HTML_NAME = "report.html"
MISSING_CELL = "–"  # what a table shows for None (JSON's NaN)
SIGNIFICANT_DIGITS = 3
PLOT_SIZE_IN = (5.6, 3.5)  # inches; with PLOT_DPI a 616×385 px picture, readable at half a page's width
PLOT_DPI = 110
# Beyond these magnitudes fixed decimals stop reading well and scientific notation takes over.
FIXED_NOTATION_RANGE = (1e-3, 1e6)
IMAGE_TYPES = {
    ".png": "image/png",
    ".jpg": "image/jpeg",
    ".jpeg": "image/jpeg",
    ".gif": "image/gif",
    ".webp": "image/webp",
    ".svg": "image/svg+xml",
}


@dataclass(frozen=True)
class Picture:
    """A picture of the report: a drawn plot or a section's image file.

    ``path`` is the file on disk (absolute or relative to the working folder);
    ``data`` its bytes, or None when it cannot be shown, ``problem`` then says why.
    """

    path: Path
    caption: str
    mime: str
    data: bytes | None
    problem: str = ""


@dataclass(frozen=True)
class _Part:
    """One section as the report shows it: the document and its pictures, ready to render."""

    section: Section
    anchor: str
    plots: list[Picture]
    images: list[Picture]


# ---------------------------------------------------------------------------- numbers


def format_number(value: float) -> str:
    """``value`` in fixed notation with three significant digits (0.853, 87.5, 5.00), whole numbers from 100 on (1235).

    Scientific notation outside 1e-3…1e6; NaN as a dash.
    """
    if math.isnan(value):
        return MISSING_CELL
    if math.isinf(value):
        return "∞" if value > 0 else "−∞"
    if value == 0:
        return "0"
    low, high = FIXED_NOTATION_RANGE
    if not low <= abs(value) < high:
        return f"{value:.{SIGNIFICANT_DIGITS - 1}e}"
    magnitude = math.floor(math.log10(abs(value)))
    decimals = max(0, SIGNIFICANT_DIGITS - 1 - magnitude)
    text = f"{value:.{decimals}f}"
    return "0" if float(text) == 0 else text  # -0.000 reads as a sign error


def format_cell(value: Cell) -> str:
    """A table cell as text: None as a dash, floats by :func:`format_number`, integers and strings as they are."""
    if value is None:
        return MISSING_CELL
    if isinstance(value, float):
        return format_number(value)
    return str(value)


def numeric_columns(table: Table) -> list[bool]:
    """Per column: whether every cell is a number or None (and one at least a number); such columns align right."""
    flags = []
    for j in range(len(table.columns)):
        cells = [row[j] for row in table.rows]
        numbers = [isinstance(c, int | float) and not isinstance(c, bool) for c in cells]
        flags.append(any(numbers) and all(n or c is None for n, c in zip(numbers, cells)))
    return flags


# ---------------------------------------------------------------------------- pictures


def draw_plot(plot: Plot) -> bytes:
    """PNG bytes of ``plot``: one line with markers per series; a None in x or y leaves a gap."""
    figure = Figure(figsize=PLOT_SIZE_IN, dpi=PLOT_DPI, layout="constrained")
    axes = figure.add_subplot()
    for series in plot.series:
        if len(series.x) != len(series.y):
            raise ReportError(f"plot {plot.title!r}: series {series.label!r} has {len(series.x)} x and {len(series.y)} y values")
        x = np.array([np.nan if v is None else v for v in series.x], dtype=float)
        y = np.array([np.nan if v is None else v for v in series.y], dtype=float)
        axes.plot(x, y, marker="o", markersize=3.5, linewidth=1.6, label=series.label or None)
    if not plot.series:
        axes.text(0.5, 0.5, "no data", ha="center", va="center", transform=axes.transAxes, color="0.5")
    axes.set_title(plot.title, fontsize="medium")
    axes.set_xlabel(plot.x_label)
    axes.set_ylabel(plot.y_label)
    if plot.y_range is not None:
        axes.set_ylim(*plot.y_range)
    axes.grid(alpha=0.3)
    if any(s.label for s in plot.series):
        axes.legend(fontsize="small")
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()


def image_problem(path: Path) -> str:
    """Why the image file at ``path`` cannot be shown ("" when it can): missing, an unknown type, unreadable."""
    mime = IMAGE_TYPES.get(path.suffix.lower())
    if not path.is_file():
        return "missing file"
    if mime is None:
        return f"not an image type the report embeds ({path.suffix or 'no suffix'})"
    if mime == "image/svg+xml":
        return ""
    try:
        with PILImage.open(path) as image:
            image.verify()
    except (UnidentifiedImageError, OSError, SyntaxError) as e:
        return f"unreadable image ({e})"
    return ""


def _image_picture(run_dir: Path, image: Image) -> Picture:
    path = run_dir / image.path
    problem = image_problem(path)
    data = None if problem else path.read_bytes()
    return Picture(path, image.caption, IMAGE_TYPES.get(path.suffix.lower(), ""), data, problem)


def _plot_pictures(run_dir: Path, section: Section) -> list[Picture]:
    pictures = []
    for i, plot in enumerate(section.plots):
        try:
            data = draw_plot(plot)
        except ReportError as e:
            raise ReportError(f"{run_dir / RESULTS_DIR / section.name}.json: {e}") from None
        path = run_dir / REPORT_DIR / PLOTS_DIR / f"{section.name}-{i}.png"
        atomic_write_bytes(path, data)
        pictures.append(Picture(path, plot.title, "image/png", data))
    return pictures


def _anchor(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]", "-", name) or "section"


def _sections(run_dir: Path) -> list[Section]:
    if not run_dir.is_dir():
        raise ReportError(f"{run_dir}: no such run folder")
    try:
        sections = read_sections(run_dir)
    except (ValueError, KeyError, TypeError) as e:  # JSONDecodeError is a ValueError
        raise ReportError(f"{run_dir / RESULTS_DIR}: a result document cannot be read ({e})") from None
    if not sections:
        raise ReportError(f"{run_dir}: no result documents in {run_dir / RESULTS_DIR} (the experiments write them); nothing to report")
    return sections


def missing_images(run_dir: str | Path) -> list[str]:
    """Each image of the run's sections that the report cannot show, as ``"<path>: <why>"`` (paths relative to the run)."""
    run_dir = Path(run_dir)
    found = []
    for section in _sections(run_dir):
        for image in section.images:
            problem = image_problem(run_dir / image.path)
            if problem:
                found.append(f"{image.path}: {problem}")
    return found


# ---------------------------------------------------------------------------- HTML

_STYLE = """
:root { color-scheme: light; --ink: #1d232a; --muted: #5b6570; --rule: #d9dee3; --band: #f4f6f8; --accent: #2457a6; }
* { box-sizing: border-box; }
body { margin: 0; color: var(--ink); background: #fff;
       font: 15px/1.5 system-ui, -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial, sans-serif; }
main { max-width: 1180px; margin: 0 auto; padding: 24px 28px 64px; }
header { border-bottom: 2px solid var(--ink); margin-bottom: 18px; }
h1 { font-size: 1.7em; margin: 0 0 4px; }
h2 { font-size: 1.3em; margin: 36px 0 10px; padding-bottom: 4px; border-bottom: 1px solid var(--rule); }
.meta { color: var(--muted); margin: 0 0 12px; }
code { font-family: ui-monospace, "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: 0.92em; }
nav ol { margin: 6px 0 0; padding-left: 1.4em; columns: 2 280px; }
a { color: var(--accent); text-decoration: none; } a:hover { text-decoration: underline; }
.problems { border: 1px solid #d9822b; background: #fff6ea; padding: 10px 14px; margin: 14px 0; }
.problems ul { margin: 4px 0 0; }
.table-wrap { overflow-x: auto; margin: 12px 0 4px; }
table { border-collapse: collapse; font-variant-numeric: tabular-nums; }
caption { text-align: left; font-weight: 600; padding: 0 0 6px; }
th, td { padding: 4px 12px; border-bottom: 1px solid var(--rule); text-align: left; white-space: nowrap; }
thead th { border-bottom: 2px solid var(--ink); }
tbody tr:nth-child(even) { background: var(--band); }
td.num, th.num { text-align: right; }
.note { color: var(--muted); font-size: 0.92em; margin: 2px 0 14px; }
.grid { display: grid; gap: 14px; margin: 14px 0; grid-template-columns: repeat(auto-fill, minmax(240px, 1fr)); }
.grid.plots { grid-template-columns: repeat(auto-fill, minmax(440px, 1fr)); }
.grid.pair { grid-template-columns: repeat(2, minmax(0, 1fr)); }
figure { margin: 0; }
figure img { display: block; width: 100%; height: auto; border: 1px solid var(--rule); background: #fff; }
figcaption { color: var(--muted); font-size: 0.9em; margin-top: 4px; }
.missing { display: flex; align-items: center; justify-content: center; min-height: 120px; padding: 10px;
           border: 2px dashed #d9822b; background: #fff6ea; color: #8a4b08; text-align: center; word-break: break-all; }
.source { color: var(--muted); font-size: 0.85em; }
"""


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _html_table(table: Table) -> str:
    numeric = numeric_columns(table)
    cls = [' class="num"' if n else "" for n in numeric]
    head = "".join(f"<th{c}>{_e(name)}</th>" for name, c in zip(table.columns, cls))
    body = "".join("<tr>" + "".join(f"<td{c}>{_e(format_cell(v))}</td>" for v, c in zip(row, cls)) + "</tr>" for row in table.rows)
    out = f'<div class="table-wrap"><table><caption>{_e(table.title)}</caption><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></div>'
    if table.note:
        out += f'<p class="note">{_e(table.note)}</p>'
    return out


def _html_figure(picture: Picture, shown_path: str, captioned: bool = True) -> str:
    caption = f"<figcaption>{_e(picture.caption)}</figcaption>" if captioned and picture.caption else ""
    if picture.data is None:
        body = f'<div class="missing">image not shown: {_e(shown_path)} ({_e(picture.problem)})</div>'
    else:
        uri = f"data:{picture.mime};base64,{base64.b64encode(picture.data).decode('ascii')}"
        body = f'<img src="{uri}" alt="{_e(picture.caption or shown_path)}">'
    return f"<figure>{body}{caption}</figure>"


def _html_section(part: _Part, run_dir: Path) -> str:
    s = part.section
    out = [f'<section id="{_e(part.anchor)}"><h2>{_e(s.title)}</h2>']
    out += [f"<p>{_e(p)}</p>" for p in s.text]
    out += [_html_table(t) for t in s.tables]
    if part.plots:
        # a plot's title is drawn in its picture, so its figure needs no caption
        figures = "".join(_html_figure(p, _run_relative(p.path, run_dir), captioned=False) for p in part.plots)
        out.append(f'<div class="grid plots">{figures}</div>')
    if part.images:
        kind = "pair" if len(part.images) == 2 else "gallery"
        figures = "".join(_html_figure(p, _run_relative(p.path, run_dir)) for p in part.images)
        out.append(f'<div class="grid {kind}">{figures}</div>')
    if s.figures:
        out.append(f'<p class="source">Raw numbers: <code>{_e(RESULTS_DIR)}/{_e(s.name)}.json</code></p>')
    out.append("</section>")
    return "\n".join(out)


def _problems(parts: list[_Part], run_dir: Path) -> list[str]:
    return [f"{_run_relative(p.path, run_dir)}: {p.problem}" for part in parts for p in part.images if p.data is None]


def _html_page(title: str, written: str, run_dir: Path, parts: list[_Part]) -> str:
    contents = "".join(f'<li><a href="#{_e(p.anchor)}">{_e(p.section.title)}</a></li>' for p in parts)
    problems = _problems(parts, run_dir)
    warning = ""
    if problems:
        items = "".join(f"<li><code>{_e(p)}</code></li>" for p in problems)
        warning = f'<div class="problems"><strong>{len(problems)} image(s) could not be shown:</strong><ul>{items}</ul></div>'
    body = "\n".join(_html_section(p, run_dir) for p in parts)
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>{_e(title)}</title>\n<style>{_STYLE}</style>\n</head>\n<body>\n<main>\n"
        f'<header><h1>{_e(title)}</h1><p class="meta">Written {_e(written)} from <code>{_e(run_dir)}</code> · {len(parts)} sections</p></header>\n'
        f'<nav aria-label="Contents"><strong>Contents</strong><ol>{contents}</ol></nav>\n{warning}\n{body}\n'
        "</main>\n</body>\n</html>\n"
    )


# ---------------------------------------------------------------------------- markdown


def _md_text(text: object) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _md_link(path: Path, base: Path) -> str:
    link = Path(os.path.relpath(path, base)).as_posix()
    return f"<{link}>" if re.search(r"\s", link) else link


def _md_table(table: Table) -> str:
    align = ["---:" if n else "---" for n in numeric_columns(table)]
    lines = [f"**{_md_text(table.title)}**", ""]
    lines.append("| " + " | ".join(_md_text(c) for c in table.columns) + " |")
    lines.append("| " + " | ".join(align) + " |")
    lines += ["| " + " | ".join(_md_text(format_cell(v)) for v in row) + " |" for row in table.rows]
    if table.note:
        lines += ["", f"*{table.note}*"]
    return "\n".join(lines)


def _md_picture(picture: Picture, base: Path, run_dir: Path) -> str:
    if picture.data is None:
        return f"*(image not shown: {_md_text(_run_relative(picture.path, run_dir))}, {picture.problem})*"
    return f"![{_md_text(picture.caption)}]({_md_link(picture.path, base)})"


def _md_images(pictures: list[Picture], base: Path, run_dir: Path) -> str:
    """One picture on its own; several as a table of pictures over their captions, so pairs stand side by side."""
    if len(pictures) == 1:
        p = pictures[0]
        return _md_picture(p, base, run_dir) + (f"\n\n*{p.caption}*" if p.caption else "")
    per_row = 2 if len(pictures) in (2, 4) else 3
    rows = [pictures[i : i + per_row] for i in range(0, len(pictures), per_row)]
    lines = ["| " + " | ".join([""] * per_row) + " |", "| " + " | ".join(["---"] * per_row) + " |"]
    for row in rows:
        pad = [""] * (per_row - len(row))
        lines.append("| " + " | ".join([_md_picture(p, base, run_dir) for p in row] + pad) + " |")
        lines.append("| " + " | ".join([_md_text(p.caption) for p in row] + pad) + " |")
    return "\n".join(lines)


def _md_page(title: str, written: str, run_dir: Path, parts: list[_Part], base: Path) -> str:
    out = [f"# {title}", "", f"Written {written} from `{run_dir}` · {len(parts)} sections", "", "**Contents**", ""]
    out += [f"{i}. [{_md_text(p.section.title)}](#{p.anchor})" for i, p in enumerate(parts, 1)]
    problems = _problems(parts, run_dir)
    if problems:
        out += ["", f"> **{len(problems)} image(s) could not be shown:**", ">"]
        out += [f"> - `{p}`" for p in problems]
    for part in parts:
        s = part.section
        out += ["", f'<a id="{part.anchor}"></a>', "", f"## {s.title}"]
        for paragraph in s.text:
            out += ["", paragraph]
        for table in s.tables:
            out += ["", _md_table(table)]
        for plot in part.plots:
            out += ["", _md_picture(plot, base, run_dir)]
        if part.images:
            out += ["", _md_images(part.images, base, run_dir)]
        if s.figures:
            out += ["", f"Raw numbers: `{RESULTS_DIR}/{s.name}.json`"]
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------------------- the report


def _run_relative(path: Path, run_dir: Path) -> str:
    try:
        return path.relative_to(run_dir).as_posix()
    except ValueError:
        return str(path)


def write_report(run_dir: str | Path, out: str | Path | None = None, title: str | None = None) -> tuple[Path, Path]:
    """Write the report of ``run_dir``; returns ``(html_path, md_path)``.

    ``out`` is the HTML file (default ``<run_dir>/report/report.html``; an
    existing folder gets ``report.html`` inside); the markdown twin is written
    beside it with the suffix ``.md``. Plots are drawn to
    ``<run_dir>/report/plots/``. ``title`` defaults to the run folder's name.
    Raises :class:`ReportError` when the folder holds no result documents.
    """
    run_dir = Path(run_dir)
    sections = _sections(run_dir)
    html_path = run_dir / REPORT_DIR / HTML_NAME if out is None else Path(out)
    if html_path.is_dir():
        html_path = html_path / HTML_NAME
    md_path = html_path.with_suffix(".md")
    title = title or f"selfpose run {run_dir.resolve().name}"
    written = datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    parts = [_Part(s, _anchor(s.name), _plot_pictures(run_dir, s), [_image_picture(run_dir, i) for i in s.images]) for s in sections]
    atomic_write_bytes(html_path, _html_page(title, written, run_dir, parts).encode("utf-8"))
    atomic_write_bytes(md_path, _md_page(title, written, run_dir, parts, md_path.parent).encode("utf-8"))
    return html_path, md_path

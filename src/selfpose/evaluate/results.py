"""Result documents: what an experiment writes and the report renders.

Every experiment (Table I, the pose figure, Table II, label accuracy, ...)
writes one :class:`Section` as JSON under ``<run>/results/<name>.json``: its
tables, its plots as data (the report draws them), images saved beside it, a
few paragraphs, and the raw figures. The report (:mod:`selfpose.evaluate.report`)
knows nothing of the experiments, only of this format, so a new experiment
needs no change there.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from selfpose.cache import atomic_write_bytes

RESULTS_DIR = "results"

Cell = str | int | float | None


@dataclass
class Table:
    """A table: ``columns`` names, ``rows`` of cells (numbers are formatted by the report)."""

    title: str
    columns: list[str]
    rows: list[list[Cell]]
    note: str = ""

    def __post_init__(self) -> None:
        for row in self.rows:
            if len(row) != len(self.columns):
                raise ValueError(f"table {self.title!r}: a row has {len(row)} cells for {len(self.columns)} columns")


@dataclass
class Series:
    label: str
    x: list[float]
    y: list[float]


@dataclass
class Plot:
    """A line plot as data; the report draws it with matplotlib."""

    title: str
    x_label: str
    y_label: str
    series: list[Series]
    y_range: tuple[float, float] | None = None


@dataclass
class Image:
    """An image file, ``path`` relative to the run folder."""

    path: str
    caption: str = ""


@dataclass
class Section:
    """One experiment's results: ``name`` is its file name and anchor, ``order`` its place in the report."""

    name: str
    title: str
    text: list[str] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    plots: list[Plot] = field(default_factory=list)
    images: list[Image] = field(default_factory=list)
    figures: dict[str, Any] = field(default_factory=dict)  # the raw numbers, for scripts
    order: int = 100


def _finite(value: Any) -> Any:
    """JSON has no NaN: non-finite floats become None (the report shows them as a dash)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def write_section(run_dir: str | Path, section: Section) -> Path:
    """Write ``section`` atomically to ``<run_dir>/results/<name>.json``; returns the path."""
    path = Path(run_dir) / RESULTS_DIR / f"{section.name}.json"
    atomic_write_bytes(path, json.dumps(_finite(asdict(section)), indent=1).encode())
    return path


def read_section(path: str | Path) -> Section:
    raw = json.loads(Path(path).read_text())
    return Section(
        name=raw["name"],
        title=raw["title"],
        text=list(raw.get("text", [])),
        tables=[Table(**t) for t in raw.get("tables", [])],
        plots=[Plot(**{**p, "series": [Series(**s) for s in p["series"]], "y_range": tuple(p["y_range"]) if p.get("y_range") else None}) for p in raw.get("plots", [])],
        images=[Image(**i) for i in raw.get("images", [])],
        figures=raw.get("figures", {}),
        order=int(raw.get("order", 100)),
    )


def read_sections(run_dir: str | Path) -> list[Section]:
    """Every section of a run, in report order (then by name)."""
    folder = Path(run_dir) / RESULTS_DIR
    sections = [read_section(p) for p in sorted(folder.glob("*.json"))] if folder.is_dir() else []
    return sorted(sections, key=lambda s: (s.order, s.name))

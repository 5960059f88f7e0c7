"""The run report: a tiny run of result documents rendered to HTML and markdown, then opened in headless Chromium."""

from __future__ import annotations

import base64
import io
import math
import os
import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from PIL import Image as PILImage
from selenium import webdriver
from selenium.common.exceptions import WebDriverException
from selenium.webdriver.chrome.service import Service

from selfpose.cli import app
from selfpose.cli.common import run_guarded
from selfpose.evaluate.errors import ReportError
from selfpose.evaluate.report import format_cell, format_number, missing_images, write_report
from selfpose.evaluate.results import Image, Plot, Section, Series, Table, write_section

BROWSER_PACKAGES = ("chromium", "chromium-driver")  # Debian's; the Makefile's `browser` target installs the same
OBJECTS = ["cracker_box", "mustard_bottle", "potted_meat_can"]
SHARES = ["synthetic", "+20%", "+40%", "+60%", "+80%", "+100%"]


def _picture(path: Path, colour: tuple[int, int, int], seed: int) -> None:
    """A small PNG with a coloured block on noise, so a browser has something real to decode."""
    pixels = np.random.default_rng(seed).integers(0, 255, (24, 32, 3), dtype=np.uint8)
    pixels[6:18, 8:24] = colour
    path.parent.mkdir(parents=True, exist_ok=True)
    PILImage.fromarray(pixels).save(path)


def _run(tmp_path: Path) -> Path:
    """A run with the sections the experiments write: stage times, Table I with NaN, a plot with a gap, a pair, a gallery."""
    run = tmp_path / "run"
    write_section(run, Section("summary", "Run summary", text=["Quick profile, 2 CPU cores."], order=0,
                               tables=[Table("Stage times", ["stage", "seconds", "frames"], [["collect", 1234.56, 28], ["train", 87.531, None]])]))
    f1 = [[name, *(0.61 + 0.05 * j + 0.01 * i for j in range(len(SHARES)))] for i, name in enumerate(OBJECTS)]
    f1[1][3] = math.nan  # an object the +40% run never scored
    f1.append(["mean", *(float(np.nanmean([row[j] for row in f1])) for j in range(1, len(SHARES) + 1))])
    write_section(run, Section("table1", "Table I: segmentation F1", order=10, figures={"f1": f1},
                               tables=[Table("F1 per object", ["object", *SHARES], f1, note="F1 at IoU 0.5.")]))
    write_section(run, Section("poses", "Pose accuracy", order=20, plots=[
        Plot("ADD AUC against real data", "% real data", "AUC", [Series("ADD", [0, 20, 40], [0.42, math.nan, 0.61]), Series("ADD-S", [0, 20, 40], [0.6, 0.7, 0.75])], (0.0, 1.0)),
        Plot("AUC against particles", "particles", "AUC", [Series("", [50, 100, 200], [0.5, 0.55, 0.58])]),
    ]))
    _picture(run / "example" / "synthetic.png", (220, 40, 40), 0)
    _picture(run / "example" / "finetuned.png", (40, 200, 60), 1)
    write_section(run, Section("example", "Where fine-tuning helps", order=30, images=[
        Image("example/synthetic.png", "synthetic networks: wrong pose"), Image("example/finetuned.png", "fine-tuned: right pose")]))
    for i in range(3):
        _picture(run / "gallery" / f"frame{i}.png", (40, 40, 60 * i + 80), 10 + i)
    write_section(run, Section("gallery", "Outlines after fine-tuning", order=40, images=[Image(f"gallery/frame{i}.png", f"frame {i}") for i in range(3)]))
    return run


class _Page(HTMLParser):
    """The parts of a report page a test checks: image sources, anchors, links, table row counts, external references."""

    def __init__(self) -> None:
        super().__init__()
        self.images: list[str] = []
        self.ids: list[str] = []
        self.links: list[str] = []
        self.rows: list[int] = []
        self.external: list[str] = []
        self.text: list[str] = []
        self._in_body = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if "id" in a:
            self.ids.append(a["id"])
        if tag == "img":
            self.images.append(a["src"])
        if tag == "a":
            self.links.append(a["href"])
        if tag in ("link", "script", "iframe") or (tag == "img" and not a["src"].startswith("data:")):
            self.external.append(tag)
        if tag == "tbody":
            self.rows.append(0)
            self._in_body = True
        if tag == "tr" and self._in_body:
            self.rows[-1] += 1

    def handle_data(self, data: str) -> None:
        self.text.append(data)

    def handle_endtag(self, tag: str) -> None:
        if tag == "tbody":
            self._in_body = False


def test_numbers_read_as_three_significant_digits():
    assert [format_number(v) for v in (0.85349, 87.531, 5.0, 1234.56, 0.012345, -0.0001, 0.0)] == ["0.853", "87.5", "5.00", "1235", "0.0123", "-1.00e-04", "0"]
    assert format_number(-0.0004) != "-0.000"
    assert [format_cell(v) for v in (None, math.nan, 28, "+20%", math.inf)] == ["–", "–", "28", "+20%", "∞"]


def test_report_holds_tables_plots_and_embedded_images(tmp_path):
    run = _run(tmp_path)
    html_path, md_path = write_report(run, title="Quick run")
    assert (html_path, md_path) == (run / "report" / "report.html", run / "report" / "report.md")
    page = html_path.read_text()
    parsed = _Page()
    parsed.feed(page)

    # self-contained: every picture a data URI (2 plots, 2 + 3 images), nothing fetched from elsewhere
    assert len(parsed.images) == 7 and all(src.startswith("data:image/png;base64,") for src in parsed.images)
    assert parsed.external == [] and "http://" not in page and "https://" not in page and "url(" not in page
    decoded = [PILImage.open(io.BytesIO(base64.b64decode(src.split(",", 1)[1]))) for src in parsed.images]
    assert [im.size for im in decoded[2:]] == [(32, 24)] * 5
    assert decoded[0].size[0] > 400 and np.asarray(decoded[0].convert("L")).std() > 10  # a drawn plot, not a blank canvas

    # contents link to each section's anchor, in report order
    assert [link for link in parsed.links if link.startswith("#")] == ["#summary", "#table1", "#poses", "#example", "#gallery"]
    assert {"summary", "table1", "poses", "example", "gallery"} <= set(parsed.ids)
    assert "<h1>Quick run</h1>" in page and "Written " in page

    # tables: rows as written, numbers formatted, NaN as a dash, never "nan"
    assert parsed.rows == [2, 4]
    assert "<td class=\"num\">1235</td>" in page and "<td class=\"num\">87.5</td>" in page
    assert "<td class=\"num\">–</td>" in page and "<td class=\"num\">28</td>" in page
    assert "nan" not in " ".join(parsed.text).lower()
    assert "F1 at IoU 0.5." in page and "Quick profile, 2 CPU cores." in page
    assert 'class="grid pair"' in page and 'class="grid gallery"' in page
    assert "image not shown" not in page and missing_images(run) == []

    # plots drawn to files under the run's report folder
    plots = sorted((run / "report" / "plots").glob("*.png"))
    assert [p.name for p in plots] == ["poses-0.png", "poses-1.png"]

    md = md_path.read_text()
    assert "| object | synthetic | +20% | +40% | +60% | +80% | +100% |" in md
    assert "| --- | ---: | ---: | ---: | ---: | ---: | ---: |" in md
    assert re.search(r"^\| mustard_bottle \| 0\.620 \| 0\.670 \| – \|", md, re.M)
    assert re.search(r"^\| mean \| ", md, re.M) and "nan" not in md.lower()
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert len(links) == 7 and all((md_path.parent / link).is_file() for link in links)
    assert "plots/poses-0.png" in links and "../example/synthetic.png" in links
    assert "[Table I: segmentation F1](#table1)" in md and '<a id="table1"></a>' in md


def test_missing_image_is_shown_and_listed_not_fatal(tmp_path):
    run = _run(tmp_path)
    (run / "gallery" / "frame1.png").unlink()
    (run / "gallery" / "frame2.png").write_bytes(b"not a png")
    html_path, md_path = write_report(run, out=tmp_path / "elsewhere" / "page.html")
    assert md_path == tmp_path / "elsewhere" / "page.md"
    page, md = html_path.read_text(), md_path.read_text()
    assert "2 image(s) could not be shown" in page and "2 image(s) could not be shown" in md
    assert "gallery/frame1.png: missing file" in page and "gallery/frame1.png: missing file" in md
    assert "gallery/frame2.png: unreadable image" in page
    assert page.count('class="missing"') == 2
    assert [m.split(":")[0] for m in missing_images(run)] == ["gallery/frame1.png", "gallery/frame2.png"]
    # the images that are there still travel with a report written outside the run
    assert "../run/example/synthetic.png" in md and page.count("data:image/png;base64,") == 5


def test_empty_run_is_a_one_line_error_naming_the_folder(tmp_path, monkeypatch, capsys):
    with pytest.raises(ReportError, match=re.escape(str(tmp_path))):
        write_report(tmp_path)
    with pytest.raises(ReportError, match="no such run folder"):
        write_report(tmp_path / "absent")
    monkeypatch.setattr(sys, "argv", ["selfpose", "report", str(tmp_path)])
    with pytest.raises(SystemExit) as exit_:
        run_guarded(app)
    err = capsys.readouterr().err
    assert exit_.value.code == 1 and err.startswith("error: ") and str(tmp_path) in err and err.count("\n") == 1


def test_cli_prints_where_it_wrote(tmp_path, monkeypatch, capsys):
    run = _run(tmp_path)
    monkeypatch.setattr(sys, "argv", ["selfpose", "report", str(run), "--title", "CLI run"])
    with pytest.raises(SystemExit) as exit_:
        run_guarded(app)
    out = capsys.readouterr().out
    assert exit_.value.code == 0
    assert f"report: {run / 'report' / 'report.html'}" in out and f"markdown: {run / 'report' / 'report.md'}" in out
    assert "<h1>CLI run</h1>" in (run / "report" / "report.html").read_text()


# ---------------------------------------------------------------------------- in a browser


def _browser_binaries() -> tuple[str, str] | None:
    chromium, driver = shutil.which("chromium"), shutil.which("chromedriver")
    return (chromium, driver) if chromium and driver else None


def _install_browser() -> str:
    """Install Debian's chromium when it is missing and we may (root, apt-get); returns why not, or ""."""
    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        return "chromium is not installed and this user cannot apt-get it (run `make browser` as root)"
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    done = subprocess.run(["apt-get", "install", "-y", "-qq", *BROWSER_PACKAGES], env=env, capture_output=True, text=True, timeout=900)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or [f"exit status {done.returncode}"])[-1]
        return f"apt-get install {' '.join(BROWSER_PACKAGES)} failed: {last}"
    return ""


@pytest.fixture(scope="module")
def browser():
    if _browser_binaries() is None:
        why = _install_browser()
        if _browser_binaries() is None:
            pytest.skip(why or "chromium or chromedriver still missing after apt-get install")
    chromium, driver_path = _browser_binaries()
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1280,1000", "--hide-scrollbars"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    try:
        driver = webdriver.Chrome(options=options, service=Service(executable_path=driver_path))
    except WebDriverException as e:
        pytest.fail(f"chromium is installed but does not start headless: {e.msg}")
    driver.set_page_load_timeout(30)
    yield driver
    driver.quit()


def test_report_renders_in_headless_chromium(tmp_path, browser):
    html_path, _ = write_report(_run(tmp_path))
    # copied away from the run: a self-contained page must not care
    alone = tmp_path / "alone" / "report.html"
    alone.parent.mkdir()
    shutil.copy(html_path, alone)
    browser.get(alone.as_uri())

    images = browser.execute_script("return Array.from(document.images, i => [i.complete, i.naturalWidth]);")
    assert len(images) == 7 and all(complete and width > 0 for complete, width in images), images
    rows = browser.execute_script("return Array.from(document.querySelectorAll('table'), t => t.tBodies[0].rows.length);")
    assert rows == [2, 4]
    # the pair stands side by side: same top, the second to the right of the first
    pair = browser.execute_script(
        "return Array.from(document.querySelectorAll('#example .grid.pair img'), i => { const r = i.getBoundingClientRect(); return [r.top, r.left, r.width]; });")
    assert len(pair) == 2 and abs(pair[0][0] - pair[1][0]) < 1 and pair[1][1] >= pair[0][1] + pair[0][2] and pair[0][2] > 200
    assert browser.execute_script("return document.querySelectorAll('.missing').length;") == 0

    severe = [entry for entry in browser.get_log("browser") if entry["level"] == "SEVERE"]
    assert severe == []

    shot = np.asarray(PILImage.open(io.BytesIO(browser.get_screenshot_as_png())).convert("L"), dtype=float)
    assert shot.shape[0] > 500 and shot.var() > 100  # text, rules and pictures, not a blank page

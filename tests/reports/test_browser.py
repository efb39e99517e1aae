"""The reports as a reader's browser shows them.

Debian's headless Chromium (``apt-get install chromium chromium-driver``), driven by selenium
through ``/usr/bin/chromedriver``, opens the pipeline report with ground truth (sample_data),
without it (a copy without the truth.h5 files) and the experiment report, at a desktop and a
narrow window width. Every image must load (natural width > 0), nothing may run past the page
width (no horizontal scroll, no element wider than the body), the console must show no error,
and every figure must have a caption. Full-page screenshots are saved as test artefacts into
``$LMAPS_SCREENSHOTS`` (default: a pytest temporary folder); their paths are printed.

The driver's path is passed explicitly, so Selenium Manager never downloads a driver or a
browser; the reports are self-contained files, so the page asks the network for nothing.
Without Chromium, chromedriver or selenium the test is skipped with the reason (CI sets
``LMAPS_REQUIRE_BROWSER=1`` to turn the skip into a failure).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.browser

SAMPLES = Path(__file__).resolve().parents[2] / "sample_data"
WIDTHS = (1280, 820)  # a desktop window, and a narrow one (half a screen, a tablet)


def _find(*names: str) -> str | None:
    for n in names:
        found = shutil.which(n) or (f"/usr/bin/{n}" if Path(f"/usr/bin/{n}").is_file() else None)
        if found:
            return found
    return None


def _unavailable(why: str) -> None:
    if os.environ.get("LMAPS_REQUIRE_BROWSER") == "1":
        pytest.fail(f"LMAPS_REQUIRE_BROWSER=1 but {why}")
    pytest.skip(why)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        _unavailable("selenium is not installed (pip install selenium)")
    chromium = _find("chromium", "chromium-browser")
    driver_path = _find("chromedriver")
    if chromium is None or driver_path is None:
        _unavailable("no Chromium / chromedriver (Debian: apt-get install chromium chromium-driver)")
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--hide-scrollbars", "--force-device-scale-factor=1", f"--window-size={WIDTHS[0]},1000"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(executable_path=driver_path), options=options)
    try:
        yield driver
    finally:
        driver.quit()


@pytest.fixture(scope="module")
def shots(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = os.environ.get("LMAPS_SCREENSHOTS")
    out = Path(folder) if folder else tmp_path_factory.mktemp("screenshots")
    out.mkdir(parents=True, exist_ok=True)
    return out


@pytest.fixture(scope="module")
def reports(tmp_path_factory: pytest.TempPathFactory, browser: Any) -> dict[str, Path]:
    """The three reports, written by the steps as `lmaps pipeline` and `lmaps experiment paper`
    write them (the experiment with 2 Brownian seeds and a 1-seed sensitivity study)."""
    from lmaps.workflow.pipeline import PipelineOptions, run_pipeline
    from lmaps.workflow.simulate import ExperimentPaperOptions, experiment_paper

    work = tmp_path_factory.mktemp("reports")
    bare = work / "no-truth"
    shutil.copytree(SAMPLES, bare, ignore=shutil.ignore_patterns("truth.h5"))
    run_pipeline(PipelineOptions(SAMPLES, work / "with-truth"))
    run_pipeline(PipelineOptions(bare, work / "without-truth"))
    experiment_paper(ExperimentPaperOptions(out=work / "experiment", seeds=2, sensitivity_seeds=1))
    return {
        "pipeline-with-truth": work / "with-truth" / "report.html",
        "pipeline-without-truth": work / "without-truth" / "report.html",
        "experiment": work / "experiment" / "report.html",
    }


_IMAGES = "return [...document.images].map(i => [i.complete, i.naturalWidth, i.alt.slice(0, 60)]);"
_FIGURES = ("return [...document.querySelectorAll('figure')].map(f => "
            "[!!f.querySelector('img'), (f.querySelector('figcaption') || {textContent: ''}).textContent.trim()]);")
_OVERFLOW = """
const doc = document.documentElement, body = document.body.getBoundingClientRect();
const wide = [...document.body.querySelectorAll('*')].filter(e => {
  const r = e.getBoundingClientRect();
  return r.width > body.width + 1 || r.right > body.right + 1 || r.left < body.left - 1;
}).map(e => e.tagName + ' ' + (e.textContent || '').trim().slice(0, 50));
return [doc.scrollWidth, doc.clientWidth, wide];
"""


def _full_page(driver: Any, path: Path) -> None:
    """A screenshot of the whole page (not just the window) through the DevTools protocol."""
    import base64

    size = driver.execute_cdp_cmd("Page.getLayoutMetrics", {})["cssContentSize"]
    shot = driver.execute_cdp_cmd("Page.captureScreenshot", {
        "format": "png", "captureBeyondViewport": True,
        "clip": {"x": 0, "y": 0, "width": size["width"], "height": size["height"], "scale": 1},
    })
    path.write_bytes(base64.b64decode(shot["data"]))


@pytest.mark.parametrize("name", ["pipeline-with-truth", "pipeline-without-truth", "experiment"])
def test_report_reads_in_a_browser(name: str, browser: Any, reports: dict[str, Path], shots: Path) -> None:
    page = reports[name]
    browser.get_log("browser")  # drop what earlier pages logged
    for width in WIDTHS:
        browser.set_window_size(width, 1000)
        browser.get(page.as_uri())
        images = browser.execute_script(_IMAGES)
        assert images, f"{name}: no image"
        broken = [alt for complete, natural, alt in images if not complete or natural <= 0]
        assert not broken, f"{name}: images that do not load: {broken}"
        figures = browser.execute_script(_FIGURES)
        assert figures and all(has_img and caption for has_img, caption in figures), (
            f"{name}: a figure without an image or a caption: {figures}")
        scroll, client, wide = browser.execute_script(_OVERFLOW)
        assert scroll <= client, f"{name} at {width} px: the page scrolls sideways ({scroll} > {client} px)"
        assert not wide, f"{name} at {width} px: elements wider than the page: {wide[:5]}"
        errors = [e for e in browser.get_log("browser") if e.get("level") == "SEVERE"]
        assert not errors, f"{name}: console errors: {errors}"
        shot = shots / f"{name}-{width}px.png"
        _full_page(browser, shot)
        assert shot.stat().st_size > 10_000
        print(f"screenshot: {shot}")

"""report.html and index.html in a real headless Chromium (Debian's chromium and chromium-driver,
driven by selenium): no console errors, every image decodes, the table sorts, the plots are drawn,
and a screenshot is a real picture."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"


@pytest.fixture(scope="module")
def browser() -> Iterator[webdriver.Chrome]:
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1280,2000",
                 "--allow-file-access-from-files"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(options=options, service=Service(CHROMEDRIVER))
    try:
        yield driver
    finally:
        driver.quit()


def open_page(browser: webdriver.Chrome, page: Path) -> list[dict]:
    """Load ``page``; returns the console messages it logged (errors, failed loads among them)."""
    browser.get_log("browser")  # drop what earlier pages left
    browser.get(page.as_uri())
    browser.execute_script("return document.readyState")
    browser.execute_async_script(
        "var done = arguments[0]; var imgs = Array.from(document.images);"
        "Promise.all(imgs.map(i => i.complete ? 1 : new Promise(r => { i.onload = r; i.onerror = r; }))).then(() => done(1));")
    return browser.get_log("browser")


def broken_images(browser: webdriver.Chrome) -> list[str]:
    return browser.execute_script("return Array.from(document.images).filter(i => !i.complete || i.naturalWidth === 0).map(i => i.src);")


def screenshot(browser: webdriver.Chrome, path: Path) -> np.ndarray:
    path.write_bytes(browser.get_screenshot_as_png())
    pixels = oiio.ImageBuf(str(path)).get_pixels(oiio.FLOAT)
    assert pixels is not None
    return np.asarray(pixels)[..., :3]


def test_index_lists_failures_first_sorts_and_shows_thumbnails(preview_batch: Path, browser: webdriver.Chrome, tmp_path: Path) -> None:
    logs = open_page(browser, preview_batch / "index.html")
    assert [entry for entry in logs if entry["level"] in ("SEVERE", "WARNING")] == []
    rows = browser.find_elements(By.CSS_SELECTOR, "#clips tbody tr")
    assert len(rows) == 3
    assert "failed" in rows[0].text and "truncated_take" in rows[0].text
    assert broken_images(browser) == []
    thumbnails = browser.find_elements(By.CSS_SELECTOR, "#clips img")
    assert len(thumbnails) == 2 and all(t.size["height"] > 40 for t in thumbnails)
    # Clicking a column sorts by it, numerically; clicking again reverses.
    header = next(h for h in browser.find_elements(By.CSS_SELECTOR, "#clips th") if h.text.startswith("frames"))
    column = [h.text for h in browser.find_elements(By.CSS_SELECTOR, "#clips th")].index(header.text)

    def frames() -> list[str]:
        return [r.find_elements(By.TAG_NAME, "td")[column].get_attribute("data-sort") for r in browser.find_elements(By.CSS_SELECTOR, "#clips tbody tr")]

    header.click()
    ascending = [float(v) for v in frames() if v]
    assert ascending == sorted(ascending) and len(ascending) == 2
    header.click()
    assert [float(v) for v in frames() if v] == sorted(ascending, reverse=True)
    shot = screenshot(browser, tmp_path / "index.png")
    table = browser.find_element(By.ID, "clips").rect
    assert table["height"] > 100 and table["width"] > 600
    region = shot[int(table["y"]): int(table["y"] + table["height"]), int(table["x"]): int(table["x"] + table["width"])]
    assert region.std() > 0.05  # the rows, badges and thumbnails are drawn


@pytest.mark.parametrize("clip", ["walk", "cmu_cgspeed_02_01_walk", "truncated_take"])
def test_every_report_page_loads_clean_with_its_plots(preview_batch: Path, browser: webdriver.Chrome, tmp_path: Path, clip: str) -> None:
    page = preview_batch / clip / "report.html"
    logs = open_page(browser, page)
    assert [entry for entry in logs if entry["level"] in ("SEVERE", "WARNING")] == []
    assert broken_images(browser) == []
    report = json.loads((preview_batch / clip / "report.json").read_text())
    shot = screenshot(browser, tmp_path / f"{clip}.png")
    assert shot.std() > 0.05
    if report["status"] != "ok":
        assert report["reason"] in browser.find_element(By.CLASS_NAME, "reason").text
        return
    plots = browser.find_elements(By.CSS_SELECTOR, "section.plots svg")
    assert len(plots) >= 4  # level band and contacts, error per segment, hip height, root assist
    assert all(p.size["width"] > 500 and p.size["height"] > 50 for p in plots)
    lines = browser.find_elements(By.CSS_SELECTOR, "section.plots polyline")
    assert len(lines) >= 6 + 2 + 1  # six segments, simulated and reference hip, the assist
    gif = browser.find_element(By.CSS_SELECTOR, 'img[src$="_preview.gif"]')
    assert browser.execute_script("return arguments[0].naturalWidth", gif) == 320  # Chromium decodes the GIF
    # The plotted series are the timeline's: the hip-height line has one point per sample.
    timeline = json.loads((preview_batch / clip / "preview" / "timeline.json").read_text())
    hip = browser.find_elements(By.CSS_SELECTOR, 'section.plots svg[aria-label="Hip height"] polyline')[0]
    assert len(hip.get_attribute("points").split()) == len(timeline["t"])
    # The root assist in body weights: its force, vertical and horizontal parts, and the flat
    # body-weight line it is read against.
    assist = browser.find_elements(By.CSS_SELECTOR, 'section.plots svg[aria-label="Root assist force, in body weights"] polyline')
    assert len(assist) == 4
    weight_line = {point.split(",")[1] for point in assist[-1].get_attribute("points").split()}
    assert len(weight_line) == 1
    assert len({point.split(",")[1] for point in assist[0].get_attribute("points").split()}) > 10  # the force varies
    mapping_rows = browser.find_elements(By.CSS_SELECTOR, "section table tbody tr")
    if report.get("mapping"):
        assert len(mapping_rows) >= 15  # one per mapped rig bone


def test_the_browser_check_sees_script_errors_and_missing_images(browser: webdriver.Chrome, tmp_path: Path) -> None:
    """The checks above would catch a broken page: a script error and a missing image both show."""
    page = tmp_path / "broken.html"
    page.write_text('<!DOCTYPE html><html><body><img src="missing.png"><script>undefinedFunction();</script></body></html>')
    logs = open_page(browser, page)
    assert any("undefinedFunction" in entry["message"] for entry in logs if entry["level"] == "SEVERE")
    assert len(broken_images(browser)) == 1

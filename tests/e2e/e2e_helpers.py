"""Helpers for the browser tests: the 3D lab's page opened and ready, and ways to find and
type into its controls as a learner would, and to read its plots."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import wait_for

ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--no-first-run",
]
LOAD_TIMEOUT_MS = 90_000  # the page takes about 6 s on software WebGL; a busy machine far more
SIZES = {"laptop": (1280, 800), "projector": (1920, 1080), "phone": (390, 844)}


def wait_until(predicate, timeout_s: float, what: str, interval_s: float = 0.1):
    """conftest's ``wait_for``, polling a browser at 0.1 s by default."""
    return wait_for(predicate, timeout_s, what, every_s=interval_s)


def new_page(browser, size: str = "laptop", context=None):
    """A page in a new browser context (its own cookies: one person), or in ``context``."""
    w, h = SIZES[size]
    ctx = context or browser.new_context(viewport={"width": w, "height": h},
                                         has_touch=size == "phone")
    page = ctx.new_page()
    page.set_default_timeout(LOAD_TIMEOUT_MS)
    return page


@contextlib.contextmanager
def chromium_page(width: int, height: int, timeout_ms: float) -> Iterator:
    """A page of ``width``×``height`` in a headless Chromium of its own, waiting up to
    ``timeout_ms`` for anything by default; the browser is closed when the block ends."""
    from playwright.sync_api import sync_playwright

    ARTIFACTS.mkdir(exist_ok=True)
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.set_default_timeout(timeout_ms)
            yield page
        finally:
            browser.close()


def open_lab(page, url: str, marker: str = "Lean gain Kp") -> None:
    """Open the 3D lab and wait for its panel (``marker`` is a label in it) and plots."""
    page.goto(url)
    page.get_by_text(marker).first.wait_for()
    wait_until(lambda: page.evaluate(
        "() => Object.keys((window.__viserTestpoints || {}).uplots || {}).length") >= 2,
        30, "the plots to be drawn")


def control_box(page, label: str):
    """The number box of the control labelled ``label`` (a slider's box, or a number input)."""
    lab = page.locator("label", has_text=label).first
    lab.scroll_into_view_if_needed()
    target = page.locator(f'[id="{lab.get_attribute("for")}"]')
    if target.evaluate("e => e.tagName") == "INPUT":
        return target
    return target.locator("xpath=..").locator("input[inputmode=decimal]")


def type_into(page, box, text: str) -> None:
    """Select what the box holds and type ``text`` key by key (no Enter)."""
    box.click()
    box.press("Control+a")
    page.keyboard.type(text, delay=60)


def charts(page) -> list[dict]:
    """Every uPlot chart: its x scale, data extent and y axis tick labels with their room."""
    return page.evaluate("""() => Object.entries((window.__viserTestpoints||{}).uplots||{})
      .map(([uuid, {chart}]) => {
        const xs = chart.data[0], y = chart.axes[1];
        const ctx = document.createElement('canvas').getContext('2d');
        ctx.font = y.font[0];
        const widths = (y._values || []).map(v => ctx.measureText(String(v)).width);
        const room = y._size - (y.ticks.show ? y.ticks.size : 0) - y.gap
          - (y.label ? y.labelSize : 0);
        return {uuid, title: chart.root.querySelector('.u-title')?.textContent || '',
                xmin: chart.scales.x.min, xmax: chart.scales.x.max,
                dmin: xs[0], dmax: xs[xs.length - 1], n: xs.length,
                ylabels: (y._values || []).map(String), widest: Math.max(0, ...widths),
                room, width: chart.width};
      })""")


@pytest.fixture(scope="module")
def chromium() -> Iterator:
    from playwright.sync_api import sync_playwright

    ARTIFACTS.mkdir(exist_ok=True)
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()

"""The Stability tab in a real headless Chromium: the map computed and drawn, a cell picked
and its gains put on the bike (seen through the HTTP API), the poles and root locus drawn.

Screenshots go to ``artifacts/e2e_stability_*.png``.
"""

from __future__ import annotations

import io

import httpx
import numpy as np
import pytest
from conftest import wait_for
from e2e_helpers import ARTIFACTS, chromium_page
from PIL import Image

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(600)]  # two worker processes start

LOAD_TIMEOUT_MS = 90_000  # a busy machine: the page, then the panel, can be slow


def _image_pixels(locator) -> np.ndarray:
    """What an <img> element shows, as RGB."""
    return np.asarray(Image.open(io.BytesIO(locator.screenshot())).convert("RGB"), dtype=float)



def _biggest_image(page, index: int = 0):
    """The ``index``-th largest <img> in the panel (the map is the first, poles second)."""
    boxes = page.evaluate("""() => [...document.querySelectorAll('img')].map((im, i) => {
        const r = im.getBoundingClientRect(); return [i, r.width * r.height, im.naturalWidth]; })""")
    boxes = sorted((b for b in boxes if b[2] >= 400), key=lambda b: -b[1])
    if len(boxes) <= index:
        return None
    return page.locator("img").nth(boxes[index][0])


def _slider(page, label: str):
    slider_id = page.locator("label", has_text=label).first.get_attribute("for")
    return page.locator(f'[id="{slider_id}"]').locator('[role="slider"]')


def test_stability_map_drawn_and_a_cell_sets_the_gains(live_server):
    url = live_server.url

    def params() -> dict:
        return httpx.get(f"{url}/api/params", timeout=10).json()["controller"]

    before = params()
    with chromium_page(1100, 900, LOAD_TIMEOUT_MS) as page:
        page.goto(f"{url}/lab/")
        page.wait_for_selector("canvas")
        page.get_by_role("tab", name="Stability").click()
        page.get_by_role("button", name="Compute map").click()

        # The map is computed in the background and drawn within a few seconds.
        wait_for(lambda: page.get_by_text("bikes, 4 s each").count() > 0, 120,
                 "the map's status line", every_s=0.25)
        image = wait_for(lambda: _biggest_image(page, 0), 30, "the map image")
        image.scroll_into_view_if_needed()
        pixels = _image_pixels(image)
        red = (pixels[:, :, 0] > 150) & (pixels[:, :, 1] < 80)
        green = (pixels[:, :, 1] > 80) & (pixels[:, :, 0] < 60)
        assert red.mean() > 0.05 and green.mean() > 0.1, "the map shows falls and stands"
        image.screenshot(path=ARTIFACTS / "e2e_stability_map.png")

        # Pick the cell 8 columns and 20 rows from the map's origin, then set its gains.
        for label, steps in (("Cell: Lean gain Kp", 8), ("Cell: Lean-rate gain Kd", 20)):
            thumb = _slider(page, label)
            thumb.scroll_into_view_if_needed()
            thumb.focus()
            page.keyboard.press("Home")
            for _ in range(steps):
                page.keyboard.press("ArrowRight")
        kp_cell, kd_cell = 6.0 * 8 / 31, 0.6 * 20 / 31
        wait_for(lambda: page.get_by_text("Picked cell").count() > 0, 10, "the picked cell")
        page.get_by_role("button", name="Set these gains").click()
        got = wait_for(lambda: (c := params()) and c["kp_nm_rad"] != before["kp_nm_rad"] and c,
                       10, "the bike's gains to change", every_s=0.1)
        assert got["kp_nm_rad"] == pytest.approx(kp_cell, abs=1e-5)
        assert got["kd_nm_s_rad"] == pytest.approx(kd_cell, abs=1e-5)
        wait_for(lambda: page.get_by_text("Picked cell").count() > 0, 10, "the cell's line")
        image = _biggest_image(page, 0)
        image.scroll_into_view_if_needed()
        image.screenshot(path=ARTIFACTS / "e2e_stability_picked.png")

        # Poles and root locus for the gains in force.
        page.get_by_role("button", name="Show poles (live)").click()
        wait_for(lambda: page.get_by_text("Largest |z|").count() > 0, 120, "the pole note",
                 every_s=0.25)
        assert page.get_by_text("Lowest Kp that balances").count() > 0
        poles = wait_for(lambda: _biggest_image(page, 1), 30, "the pole picture")
        poles.scroll_into_view_if_needed()
        shot = _image_pixels(poles)
        assert shot.std() > 20, "the pole picture is drawn"
        poles.screenshot(path=ARTIFACTS / "e2e_stability_poles.png")
        page.screenshot(path=ARTIFACTS / "e2e_stability_panel.png")

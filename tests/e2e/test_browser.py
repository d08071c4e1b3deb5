"""End to end in a real headless Chromium: the landing page, the 3D lab drawn with WebGL,
the Kp slider moved and the Push button clicked in viser's panel, and the server seen to
have both through the HTTP API.

Screenshots go to ``artifacts/e2e_*.png``.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest import wait_for
from e2e_helpers import ARTIFACTS, chromium_page
from PIL import Image

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]

LOAD_TIMEOUT_MS = 45_000  # the page takes about 6 s on software WebGL; a busy machine more
KP_LABEL = "Lean gain Kp (N·m/"  # the label is "Lean gain Kp (N·m/rad)", a <wbr> in the unit


def _screenshot(page, path: Path | None = None) -> np.ndarray:
    """The page as RGB (and saved to ``path``)."""
    png = page.screenshot(path=path)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)


def _scene_pixels(page, shot: np.ndarray) -> np.ndarray:
    """The middle of the 3D canvas (left of the panel, below the notice)."""
    box = page.evaluate("""() => { const r = document.querySelector('canvas')
        .getBoundingClientRect(); return [r.x, r.y, r.width, r.height]; }""")
    x, y, w, h = (int(v) for v in box)
    assert w > 200 and h > 200, f"the canvas is {w}×{h}"
    return shot[y + int(0.2 * h):y + int(0.8 * h), x + int(0.25 * w):x + int(0.6 * w)]


def _drawn(pixels: np.ndarray) -> bool:
    """A drawn scene: varied pixels, and some dark ones (the bike's motor and wheels)."""
    grey = pixels.mean(axis=2)
    return grey.std() > 20 and (grey < 100).mean() > 0.01


def _telemetry(url: str, seconds: float = 5.0) -> dict[str, np.ndarray]:
    r = httpx.get(f"{url}/api/telemetry.csv", params={"seconds": seconds}, timeout=10)
    r.raise_for_status()
    rows = list(csv.reader(io.StringIO(r.text)))
    header, body = rows[0], np.array(rows[1:], dtype=float)
    return {name: body[:, i] for i, name in enumerate(header)}


def test_lab_in_chromium_drives_the_session(live_server):
    url = live_server.url
    kp_before = httpx.get(f"{url}/api/params").json()["controller"]["kp_nm_rad"]

    with chromium_page(1100, 720, LOAD_TIMEOUT_MS) as page:

        # The landing page links to the 3D lab.
        page.goto(f"{url}/")
        link = page.locator("#open-lab")
        assert "Open the 3D lab" in link.inner_text()
        page.screenshot(path=ARTIFACTS / "e2e_landing.png")
        link.click()
        page.wait_for_url(f"{url}/lab/")

        # The WebGL canvas is there and drawn.
        page.wait_for_selector("canvas")
        assert page.evaluate("""() => { const c = document.querySelector('canvas');
            return !!(c.getContext('webgl2') || c.getContext('webgl')); }""")
        page.get_by_text(KP_LABEL).first.wait_for()
        wait_for(lambda: _drawn(_scene_pixels(page, _screenshot(page, ARTIFACTS
                                                               / "e2e_lab.png"))),
                 30, "the 3D scene to be drawn", every_s=0.5)

        # Move the Kp slider: drag its thumb along the track, as a learner would.
        slider_id = page.locator("label", has_text=KP_LABEL).first.get_attribute("for")
        slider = page.locator(f'[id="{slider_id}"]')
        thumb = slider.locator('[role="slider"]')
        slider.scroll_into_view_if_needed()
        geo = slider.evaluate("""(el) => {
            const t = el.querySelector('[role=slider]'), tb = t.getBoundingClientRect();
            const k = el.querySelector('.mantine-Slider-track').getBoundingClientRect();
            return {now: +t.getAttribute('aria-valuenow'), lo: +t.getAttribute('aria-valuemin'),
                    hi: +t.getAttribute('aria-valuemax'), thumb: [tb.x + tb.width / 2,
                    tb.y + tb.height / 2], track: [k.x, k.y + k.height / 2, k.width]}; }""")
        assert geo["now"] == pytest.approx(kp_before)
        target_frac = (4.5 - geo["lo"]) / (geo["hi"] - geo["lo"])
        page.mouse.move(*geo["thumb"])
        page.mouse.down()
        page.mouse.move(geo["track"][0] + target_frac * geo["track"][2], geo["track"][1],
                        steps=2)
        page.mouse.up()
        shown = float(thumb.get_attribute("aria-valuenow"))
        assert abs(shown - kp_before) > 1.0, "the slider did not move"
        # The number box beside the slider follows it.
        number_box = slider.locator("xpath=..").locator("input[inputmode=decimal]")
        assert float(number_box.input_value()) == pytest.approx(shown)

        def server_kp() -> float:
            return httpx.get(f"{url}/api/params").json()["controller"]["kp_nm_rad"]

        wait_for(lambda: server_kp() == pytest.approx(shown, abs=1e-9), 10,
                 f"the server's Kp to become {shown}", every_s=0.1)
        page.screenshot(path=ARTIFACTS / "e2e_kp.png")

        # The bike stands still before the push...
        wait_for(lambda: np.abs(_telemetry(url, 1.0)["lean_deg"]).max() < 0.3, 15,
                 "the bike to stand still before the push", every_s=0.1)
        t_click = httpx.get(f"{url}/api/state").json()["t_s"]
        # ...then "◀ Left" shoves its top to the left: the lean goes positive.
        page.get_by_role("button", name="◀ Left").click()
        page.screenshot(path=ARTIFACTS / "e2e_push.png")

        def leaned_left() -> float | None:
            tel = _telemetry(url, 20.0)  # a loaded machine: the click can take seconds
            after = tel["lean_deg"][tel["t_s"] > t_click]
            return after.max() if after.size and after.max() > 0.3 else None

        peak = wait_for(leaned_left, 30, "the push to show in the telemetry", every_s=0.1)
        tel = _telemetry(url, 20.0)
        after = tel["lean_deg"][tel["t_s"] > t_click]
        assert peak > -after.min(), "a push to the left leans the bike to the left first"
        state = httpx.get(f"{url}/api/state").json()
        assert not state["fallen"] and state["armed"]

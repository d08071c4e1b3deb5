"""Lesson 1 in a real headless Chromium: a student opens the Lessons tab of the 3D lab,
enters a prediction, runs the drop, and the check says "pass" with both numbers; the
teacher's grid on /teacher shows that student's progress. Screenshots of the step, the
grid and the printed worksheet go to ``artifacts/lessons_*.png``.
"""

from __future__ import annotations

import math
import re

import pytest
from e2e_helpers import ARTIFACTS, CHROMIUM, CHROMIUM_ARGS, new_page, open_lab, wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(480)]
SLOW_MS = 120_000  # a busy machine renders software WebGL slowly
TOKEN = "Hq7-tXe2_Wm9pLc4RvBn6KsJ"


@pytest.fixture(scope="module")
def classroom(server_factory):
    return server_factory(mode="per_student", token=TOKEN, trust_loopback=False,
                          max_sessions=10, max_bikes_per_client=10)


def choose(page, label: str, option: str) -> None:
    """Pick ``option`` in the viser dropdown labelled ``label``."""
    lab = page.locator("label", has_text=label).first
    box = page.locator(f'[id="{lab.get_attribute("for")}"]')
    box.scroll_into_view_if_needed()
    box.click()
    page.get_by_role("option", name=option).first.click()


def test_lesson_1_in_the_panel_and_the_teachers_grid(classroom):
    from playwright.sync_api import sync_playwright

    ARTIFACTS.mkdir(exist_ok=True)
    url = classroom.url
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = new_page(browser, "projector")
            page.set_default_timeout(SLOW_MS)
            open_lab(page, f"{url}/lab/")
            # The lab asks a student for a name, for the teacher's tables.
            name_box = page.locator("#bikelab-name-input")
            name_box.wait_for()
            name_box.fill("Ada")
            page.locator("#bikelab-name button").click()
            page.locator("#bikelab-name").wait_for(state="detached")
            page.get_by_role("tab", name="Lessons").click()
            choose(page, "Lesson", "1. Why it falls")
            page.get_by_text("Predict the fall").first.wait_for()
            # The lesson's set-up is on this student's bike: the controller is off.
            state = page.evaluate("() => fetch('/api/state').then(r => r.json())")
            sid = state["session_id"]
            params = page.evaluate("() => fetch('/api/params').then(r => r.json())")
            assert params["controller"]["kind"] == "off"
            # The equations are MathML, drawn by the browser itself.
            assert page.locator("math").count() > 0

            # The student's prediction, worked out from the Parameters tab's numbers.
            d = page.evaluate("() => fetch('/api/params/derived').then(r => r.json())")
            lam = math.sqrt(d["gravity_moment_nm"] / d["pivot_inertia_kgm2"])
            guess = round(math.acosh(6) / lam, 3)
            lab = page.locator("label", has_text="Predicted fall time").first
            box = lab.locator("xpath=ancestor::div[.//input][1]").locator("input").first
            box.fill(str(guess))
            page.get_by_role("button", name="Run", exact=True).click()
            page.get_by_text("Run done").first.wait_for()
            page.get_by_role("button", name="Check", exact=True).click()
            verdict = page.get_by_text(re.compile(r"pass: fall time 5° → 30°")).first
            verdict.wait_for()
            text = verdict.inner_text()
            step = page.evaluate(
                "() => fetch('/api/lessons/01-falling/steps/0').then(r => r.json())")
            measured = step["results"][0]["target"]
            assert f"{guess:.3g} s" in text and f"{measured:.3g} s" in text, text
            page.get_by_text("Pass.").first.wait_for()
            page.mouse.move(10, 400)  # no tooltip over the step
            verdict.scroll_into_view_if_needed()
            page.screenshot(path=ARTIFACTS / "lessons_step.png")

            # The teacher signs in; the grid shows this student's one step of two.
            teacher = new_page(browser, "laptop")
            teacher.set_default_timeout(SLOW_MS)
            teacher.goto(f"{url}/teacher")
            teacher.locator("#token").fill(TOKEN)
            teacher.locator("#login-btn").click()
            teacher.locator("#lessons-grid table").wait_for()
            row = teacher.locator(f"#lessons-grid tr[data-session='{sid}']")
            wait_until(lambda: row.count() == 1, 15, "the student's row in the grid")
            assert row.locator("td").first.inner_text().startswith("Ada")
            cell = row.locator("td[data-lesson='01-falling']")
            wait_until(lambda: cell.inner_text().strip() == "1/2", 10, "the grid to show 1/2")
            teacher.locator("#lessons-grid").scroll_into_view_if_needed()
            teacher.screenshot(path=ARTIFACTS / "lessons_teacher_grid.png", full_page=True)

            # The worksheet, as printed.
            sheet = new_page(browser, "laptop")
            sheet.set_default_timeout(SLOW_MS)
            sheet.goto(f"{url}/lessons/01-falling/print")
            sheet.emulate_media(media="print")
            assert sheet.locator("math").count() > 3
            sheet.screenshot(path=ARTIFACTS / "lessons_worksheet.png", full_page=True)
        finally:
            browser.close()

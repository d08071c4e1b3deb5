"""A whole per-student lesson driven through the browser, as a teacher and three students
would: names entered, a preset broadcast (and a late joiner who gets it), a lock set from
the picker and enforced in a student's panel, a challenge met by one student and shown in
the teacher's table, and the projector opened on that student's bike with its actual gains.

Screenshots of the lab, the teacher's page and the projector at 1280×800, 1920×1080 and
390×844 go to ``artifacts/lesson_*.png``; the layout facts they show are asserted too.
"""

from __future__ import annotations

import secrets
import time

import e2e_helpers
import pytest
from conftest import start_live_server, wait_for
from e2e_helpers import ARTIFACTS, SIZES, control_box, new_page, open_lab, type_into, wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(600)]
chromium = e2e_helpers.chromium  # the module's one browser (a fixture)
TOKEN = secrets.token_urlsafe(24)


def sign_in(browser, url: str, size: str = "laptop"):
    page = new_page(browser, size)
    page.goto(f"{url}/teacher")
    page.fill("#token", TOKEN)
    page.click("#login-btn")
    page.locator("#class").wait_for(state="visible")
    return page


def join(browser, url: str, name: str, size: str = "laptop"):
    """A student opens the lab and gives a name; returns the page (its context is the
    student: closing the page keeps the seat, a new page in the context is the same bike)."""
    page = new_page(browser, size)
    open_lab(page, f"{url}/lab/")
    page.locator("#bikelab-name-input").fill(name)
    page.locator("#bikelab-name button").click()
    page.locator("#bikelab-name").wait_for(state="detached")
    return page


def row(teacher, name: str):
    return teacher.locator("#rows tr", has_text=name)


def body_font_px(page, text: str) -> float:
    return page.get_by_text(text).first.evaluate("e => parseFloat(getComputedStyle(e).fontSize)")


def clipped_buttons(page) -> list[str]:
    """Buttons that stick out of the window, or whose label is cut off by the button."""
    return page.evaluate("""() => [...document.querySelectorAll('button')].filter(b => {
        const r = b.getBoundingClientRect(), css = getComputedStyle(b);
        if (!r.width || css.visibility === 'hidden') return false;
        const cuts = css.overflow !== 'visible' || css.textOverflow === 'ellipsis';
        return r.right > innerWidth + 1 || r.left < -1 || (cuts && b.scrollWidth > b.clientWidth + 1);
      }).map(b => b.textContent.trim())""")


@pytest.fixture(scope="module")
def server():
    srv = start_live_server(mode="per_student", token=TOKEN, max_bikes_per_client=10)
    yield srv
    srv.stop()


def test_a_whole_lesson_with_three_students(chromium, server):
    url, lab = server.url, server.lab

    def bike(name: str):
        return next((s for s in lab.registry.all() if lab.seats.name_of(s.id) == name), None)

    # On this small machine at most one 3D page is open at a time: a student who closes
    # the page keeps the bike, and comes back to it.
    teacher = sign_in(chromium, url)
    ada = join(chromium, url, "Ada")
    row(teacher, "Ada").wait_for()
    ada_ctx = ada.context
    ada.close()
    ben = join(chromium, url, "Ben")
    row(teacher, "Ben").wait_for()
    ben_ctx = ben.context
    ben.close()
    a, b = bike("Ada"), bike("Ben")

    # The teacher broadcasts a preset; both bikes take it, and so does a late joiner.
    teacher.fill("#preset", '{"controller": {"kp_nm_rad": 3.5}}')
    teacher.click("#send-preset")
    wait_for(lambda: a.params.controller.kp_nm_rad == 3.5 == b.params.controller.kp_nm_rad, 10,
             "the preset on both bikes")
    cy = join(chromium, url, "Cy", size="phone")
    row(teacher, "Cy").wait_for()
    assert bike("Cy").params.controller.kp_nm_rad == 3.5, "the late joiner missed the preset"
    wait_until(lambda: control_box(cy, "Lean gain Kp").input_value() == "3.5", 10,
               "Cy's panel to show Kp 3.5")
    cy.wait_for_timeout(1500)
    cy.screenshot(path=ARTIFACTS / "lesson_lab_phone.png")
    canvas_top = cy.evaluate("() => document.querySelector('canvas').getBoundingClientRect().top")
    assert canvas_top < SIZES["phone"][1] / 3, "on a phone the bike is above the controls"
    assert not clipped_buttons(cy), f"clipped buttons on a phone: {clipped_buttons(cy)}"
    cy.context.close()

    # A lock from the picker, enforced in Ada's panel.
    teacher.locator("#picker label", has_text="Lean gain Kp").locator("input").check()
    teacher.click("#send-locks")
    wait_until(lambda: "controller.kp_nm_rad" in teacher.locator("#locked-now").inner_text(), 10,
               "the lock")
    ada = new_page(None, context=ada_ctx)
    open_lab(ada, f"{url}/lab/")
    ada.get_by_text("locked").first.wait_for()
    box = control_box(ada, "Lean gain Kp")
    type_into(ada, box, "6")
    box.press("Enter")
    ada.get_by_text("locked by the teacher").first.wait_for()
    assert a.params.controller.kp_nm_rad == 3.5
    box = control_box(ada, "Lean-rate gain Kd")
    type_into(ada, box, "0.2")
    box.press("Enter")
    wait_for(lambda: a.params.controller.kd_nm_s_rad == 0.2, 10, "Ada's Kd")
    ada.screenshot(path=ARTIFACTS / "lesson_lab_laptop.png")
    ada.close()

    # A challenge; Ben meets it (balanced after a push), Ada has not pushed.
    teacher.fill("#challenge", "Stay up for 3 s after a 0.05 N·s push")
    teacher.fill("#balance-s", "3")
    teacher.fill("#push-ns", "0.05")
    teacher.click("#send-challenge")
    ben = new_page(None, context=ben_ctx)
    open_lab(ben, f"{url}/lab/")
    ben.get_by_text("Challenge from your teacher").first.wait_for()
    # 0.06 N·s: over the challenge's 0.05 and well inside what Kp 3.5 catches.
    box = control_box(ben, "Push (N·s)")
    type_into(ben, box, "0.06")
    box.press("Enter")
    ben.get_by_role("button", name="◀ Left").click()
    wait_until(lambda: "yes" in row(teacher, "Ben").locator("td.challenge").inner_text(), 30,
               "Ben's challenge to show as met in the teacher's table")
    assert 0.055 < lab.classroom.progress(b.id).challenge_push_ns < 0.065  # the push typed
    assert row(teacher, "Ada").locator("td.challenge").inner_text().strip() == "no"
    ben.close()

    # Sorting the table by the challenge column puts Ben first (descending).
    head = teacher.locator("#table th[data-key=challenge_met]")
    head.click()
    head.click()
    assert "Ben" in teacher.locator("#rows tr").first.inner_text()
    teacher.screenshot(path=ARTIFACTS / "lesson_teacher_laptop.png", full_page=True)

    # The projector on Ada's bike: her gains and her bike's state, no new bike.
    bikes = len(lab.registry.all())
    with teacher.context.expect_page() as opened:
        row(teacher, "Ada").get_by_role("link", name="show on projector").click()
    projector = opened.value
    projector.set_default_timeout(e2e_helpers.LOAD_TIMEOUT_MS)
    projector.set_viewport_size({"width": 1920, "height": 1080})
    wait_until(lambda: "Kd 0.200" in projector.locator("body").inner_text(), 30,
               "the projector to show Ada's Kd 0.200")
    text = projector.locator("body").inner_text()
    assert "Kp 3.50" in text and "BALANCING" in text
    assert len(lab.registry.all()) == bikes, "the projector made a ghost bike"
    assert body_font_px(projector, "Controller") >= 24, "projector text is read from 8 m"
    projector.wait_for_timeout(2000)
    projector.screenshot(path=ARTIFACTS / "lesson_projector.png")
    projector.close()

    # The teacher's page at projector and phone sizes.
    teacher.set_viewport_size({"width": 1920, "height": 1080})
    time.sleep(0.5)
    assert body_font_px(teacher, "The class") >= 24
    teacher.screenshot(path=ARTIFACTS / "lesson_teacher_projector.png")
    teacher.set_viewport_size({"width": 390, "height": 844})
    time.sleep(0.5)
    assert not clipped_buttons(teacher), f"clipped buttons: {clipped_buttons(teacher)}"
    teacher.screenshot(path=ARTIFACTS / "lesson_teacher_phone.png", full_page=True)
    teacher.context.close()
    ada_ctx.close()
    ben_ctx.close()

"""Issue 10's classroom defects, in a real headless Chromium, with a bike per student and
the teacher signed in with the token (loopback is not the teacher in this mode):

1. "show on projector" shows the student's own bike (its gains and its state), and leaves
   no ghost bike behind;
7. a student who joins after a broadcast starts from the broadcast preset;
8. locks apply to a student on the loopback set-up (every browser on one laptop).
"""

from __future__ import annotations

import secrets
import time

import e2e_helpers
import pytest
from conftest import start_live_server, wait_for
from e2e_helpers import control_box, new_page, open_lab, type_into, wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(300)]
chromium = e2e_helpers.chromium  # the module's one browser (a fixture)
TOKEN = secrets.token_urlsafe(24)


@pytest.fixture(scope="module")
def server():
    srv = start_live_server(mode="per_student", token=TOKEN, max_bikes_per_client=10)
    yield srv
    srv.stop()


def sign_in(browser, url: str):
    """The teacher's page, signed in; returns (page, its context)."""
    page = new_page(browser)
    page.goto(f"{url}/teacher")
    page.fill("#token", TOKEN)
    page.click("#login-btn")
    page.locator("#class").wait_for(state="visible")
    return page


def join(browser, url: str, name: str):
    """A student opens the lab and gives a name; returns the page."""
    page = new_page(browser)
    open_lab(page, f"{url}/lab/")
    page.locator("#bikelab-name-input").fill(name)
    page.locator("#bikelab-name button").click()
    page.locator("#bikelab-name").wait_for(state="detached")
    return page


def bike_named(server, name: str):
    lab = server.lab
    for s in lab.registry.all():
        if lab.seats.name_of(s.id) == name:
            return s
    return None


def test_1_the_projector_shows_the_students_own_bike(chromium, server):
    student = join(chromium, server.url, "Pia")
    bike = wait_for(lambda: bike_named(server, "Pia"), 10, "Pia's bike")
    bike.update_params({"controller": {"kind": "pid", "kp_nm_rad": 1.2}})
    bike.reset(3.0)
    wait_for(lambda: bike.state().fallen, 10, "Pia's bike to fall (Kp 1.2 is below m·g·l)")
    student.context.close()
    teacher = sign_in(chromium, server.url)
    row = teacher.locator("tr", has_text="Pia")
    row.wait_for()
    bikes_before = len(server.lab.registry.all())
    with teacher.context.expect_page() as opened:
        row.get_by_role("link", name="show on projector").click()
    projector = opened.value
    projector.set_default_timeout(e2e_helpers.LOAD_TIMEOUT_MS)
    projector.get_by_text("Controller pid").first.wait_for()
    wait_until(lambda: "Kp 1.20" in projector.locator("body").inner_text(), 20,
               "the projector to show Pia's Kp 1.20")
    assert "FALLEN" in projector.locator("body").inner_text()
    assert len(server.lab.registry.all()) == bikes_before, "the projector made a ghost bike"
    teacher.context.close()


def test_7_a_late_joiner_starts_from_the_broadcast_preset(chromium, server):
    teacher = sign_in(chromium, server.url)
    teacher.fill("#preset", '{"controller": {"kp_nm_rad": 3.5, "kd_nm_s_rad": 0.25}}')
    teacher.click("#send-preset")
    wait_until(lambda: "Preset sent" in teacher.locator("#msg").inner_text(), 10, "the broadcast")
    late = join(chromium, server.url, "Lou")
    bike = wait_for(lambda: bike_named(server, "Lou"), 10, "Lou's bike")
    assert bike.params.controller.kp_nm_rad == 3.5 and bike.params.controller.kd_nm_s_rad == 0.25
    box = control_box(late, "Lean gain Kp")
    wait_until(lambda: box.input_value() == "3.5", 10, "Lou's panel to show Kp 3.5")
    late.context.close()
    teacher.context.close()


def test_8_locks_apply_to_a_student_on_loopback(chromium, server):
    student = join(chromium, server.url, "Max")
    bike = wait_for(lambda: bike_named(server, "Max"), 10, "Max's bike")
    teacher = sign_in(chromium, server.url)
    teacher.locator("#picker summary", has_text="Controller").first.wait_for()
    teacher.locator("#picker label", has_text="Lean gain Kp").locator("input").check()
    teacher.click("#send-locks")
    wait_until(lambda: "controller.kp_nm_rad" in teacher.locator("#locked-now").inner_text(), 10,
               "the lock to be applied")
    kp = bike.params.controller.kp_nm_rad
    student.get_by_text("locked").first.wait_for()  # the panel marks the locked control
    box = control_box(student, "Lean gain Kp")
    type_into(student, box, "5")
    box.press("Enter")
    time.sleep(2.0)
    assert bike.params.controller.kp_nm_rad == kp, "a locked parameter changed"
    # Unlocked ones still change.
    box = control_box(student, "Lean-rate gain Kd")
    type_into(student, box, "0.2")
    box.press("Enter")
    wait_for(lambda: bike.params.controller.kd_nm_s_rad == 0.2, 10, "Kd to change")
    teacher.click("#clear-locks")
    student.context.close()
    teacher.context.close()

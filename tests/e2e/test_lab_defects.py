"""Issue 10's numbered defects of the 3D lab, each seen in a real headless Chromium:

2. the plots keep their data and time axis after a tab switch;
3. a number box applies the whole value, on Enter or on leaving it, and refuses only that;
4. the Speed box shows the speed in force;
5. boxes show the value in force to the schema's step, in full (nothing cut off);
6. plot axis labels are never clipped.
"""

from __future__ import annotations

import time

import e2e_helpers
import pytest
from conftest import start_live_server, wait_for
from e2e_helpers import charts, control_box, new_page, open_lab, type_into, wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(180)]
chromium = e2e_helpers.chromium  # the module's one browser (a fixture)


@pytest.fixture(scope="module")
def server():
    srv = start_live_server()
    yield srv
    srv.stop()


@pytest.fixture
def page(chromium, server):
    page = new_page(chromium)
    open_lab(page, f"{server.url}/lab/")
    yield page
    page.context.close()


def _on_the_data(c: dict) -> bool:
    """The time axis shows the newest data (not a stale second far from it)."""
    span = c["dmax"] - c["dmin"]
    return span > 1.0 and c["xmax"] >= c["dmax"] - 0.5 and c["xmax"] - c["xmin"] >= 0.5 * span


def test_2_plots_survive_a_tab_switch(page, server):
    wait_until(lambda: all(_on_the_data(c) for c in charts(page)[:2]), 20, "live plots")
    page.get_by_role("tab", name="All parameters").click()
    time.sleep(2.0)
    page.get_by_role("tab", name="Lab").click()
    time.sleep(1.5)
    t_now = server.session.state().t_s
    shown = [c for c in charts(page) if c["title"] in ("Lean", "Wheel speed")]
    assert len(shown) == 2
    for c in shown:
        assert _on_the_data(c), f"{c['title']} plot: axis {c['xmin']:.1f}..{c['xmax']:.1f} s"
        assert abs(c["dmax"] - t_now) < 2.0, "the plot follows the simulation's time"


def test_3_a_number_box_applies_the_whole_value_on_enter_or_blur(page, server):
    s = server.session
    s.update_params({"motor": {"battery_v": 9.0}})
    page.get_by_role("tab", name="All parameters").click()
    page.get_by_text("Motor and bridge").first.click()
    box = control_box(page, "Battery voltage")
    wait_until(lambda: box.input_value() == "9", 5, "the box to show 9 V")
    before = s.params_version
    type_into(page, box, "15")
    time.sleep(0.8)
    assert s.params.motor.battery_v == 9.0, "nothing is applied while typing"
    assert s.params_version == before
    box.press("Enter")
    wait_for(lambda: s.params.motor.battery_v == 15.0, 20, "15 V to be applied on Enter")
    assert s.params_version == before + 1, "one change: the whole value, no partial one"
    assert page.get_by_text("Not applied").count() == 0

    # Leaving the box applies too; a value out of range is refused whole, not clamped.
    type_into(page, box, "30")
    page.keyboard.press("Tab")
    page.get_by_text("Not applied").first.wait_for()
    assert s.params.motor.battery_v == 15.0
    wait_until(lambda: box.input_value() == "15", 5, "the box to snap back to 15")
    type_into(page, box, "12.5")
    page.keyboard.press("Tab")
    wait_for(lambda: s.params.motor.battery_v == 12.5, 20, "12.5 V applied on blur")


def test_4_the_speed_box_shows_the_speed_in_force(page, server):
    s = server.session
    box = control_box(page, "Speed (×)")
    type_into(page, box, "0.5")
    box.press("Enter")
    wait_for(lambda: s.speed == 0.5, 20, "speed 0.5")
    wait_until(lambda: box.input_value() == "0.5", 5, "the box to show 0.5")
    type_into(page, box, "0.1")
    box.press("Enter")
    wait_for(lambda: s.speed == 0.1, 20, "speed 0.1")
    type_into(page, box, "1")
    box.press("Enter")
    wait_for(lambda: s.speed == 1.0, 20, "speed 1")
    time.sleep(0.5)
    assert box.input_value() == "1" and s.speed == 1.0


def test_5_boxes_show_the_value_in_force_in_full(page, server):
    s = server.session
    s.update_params({"motor": {"k_t_nm_a": 0.0535, "viscous_friction_nm_s_rad": 8e-5}})
    page.get_by_role("tab", name="All parameters").click()
    page.get_by_text("Motor and bridge").first.click()
    for label, shown in (("Torque constant k_t", "0.0535"), ("Wheel friction b", "0.00008"),
                         ("Winding resistance R", "2.18")):
        box = control_box(page, label)
        wait_until(lambda b=box, v=shown: b.input_value() == v, 5, f"{label} to show {shown}")
        inner, full = box.evaluate("e => [e.clientWidth, e.scrollWidth]")
        assert full <= inner, f"{label}: {shown!r} is cut off ({full} px in {inner} px)"


def test_6_plot_axis_labels_are_not_clipped(page, server):
    s = server.session
    s.update_params({"controller": {"kind": "off"}})
    try:
        s.reset(-5.0)  # falls to the right: lean about −34°, steady
        wait_for(lambda: s.state().fallen, 10, "the bike to fall")
        time.sleep(2.0)
        shown = [c for c in charts(page) if c["width"] > 0]  # a closed folder draws nothing
        assert len(shown) >= 2
        for c in shown:
            assert c["ylabels"], f"{c['title']}: no tick labels"
            assert c["widest"] <= c["room"], (
                f"{c['title']}: tick label {max(c['ylabels'], key=len)!r} needs "
                f"{c['widest']:.0f} px, the axis leaves {c['room']:.0f}")
    finally:
        s.update_params({"controller": {"kind": "pid_wheel"}})
        s.reset(0.0)

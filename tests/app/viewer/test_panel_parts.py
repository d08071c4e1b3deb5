"""The panel's pure parts: event marks from telemetry rows, the standing-wheel line, preset
files, the gains line."""

from __future__ import annotations

import numpy as np
import pytest

from app.core.params import LabParams, ParamError, apply_patch
from app.core.row import INDEX, WIDTH
from app.viewer.panel.files import preset_patch
from app.viewer.panel.plots import events
from app.viewer.panel.run import gains_line


def _rows(n: int) -> np.ndarray:
    rows = np.zeros((n, WIDTH))
    rows[:, INDEX["t_s"]] = np.arange(n) * 0.005
    rows[:, INDEX["armed"]] = 1
    return rows


def test_events_mark_a_push_the_cut_off_the_re_arm_and_a_reset():
    rows = _rows(100)
    rows[10:12, INDEX["push_force_n"]] = 16.0  # one push over two periods: one mark
    rows[40:60, INDEX["armed"]] = 0
    rows[70:80, INDEX["fallen"]] = 1
    marks = events(rows)
    assert np.flatnonzero(marks["push"]).tolist() == [10]
    assert np.flatnonzero(marks["cut-off"]).tolist() == [40]
    assert np.flatnonzero(marks["re-arm"]).tolist() == [60]
    assert np.flatnonzero(marks["reset"]).tolist() == [80]


def test_a_push_the_thinned_rows_miss_is_marked_from_its_time():
    rows = _rows(100)[::7]  # every 7th period, as the live plots draw them
    marks = events(rows, push_times=(0.101,))
    hit = np.flatnonzero(marks["push"])
    assert len(hit) == 1 and abs(rows[hit[0], INDEX["t_s"]] - 0.101) <= 0.0175
    assert not events(rows, push_times=(5.0,))["push"].any()  # outside the window: no mark


def test_a_preset_file_is_json_or_refused_in_one_line():
    assert preset_patch('{"controller": {"kp_nm_rad": 2}}') == {"controller": {"kp_nm_rad": 2}}
    for bad in ("not json", "[1, 2]", '"text"'):
        with pytest.raises(ParamError):
            preset_patch(bad)


def test_the_gains_line_names_only_the_gains_that_act():
    p = LabParams()
    assert gains_line(p).startswith("Controller **pid_wheel**: Kp 2.96")
    assert "Kw" in gains_line(p)
    seed = apply_patch(p, {"controller": {"kind": "seed"}})
    assert "Kp" not in gains_line(seed) and "c 2.0" in gains_line(seed)
    assert gains_line(apply_patch(p, {"controller": {"kind": "off"}})) == "Controller **off**"


def test_the_schema_s_fields_by_name_are_built_once_and_cannot_be_changed():
    from app.core.params import field_index, field_info, fields

    index = field_index()
    assert index is field_index()  # cached
    assert list(index) == [f.name for f in fields()]  # every leaf, in declaration order
    assert field_info("controller.kp_nm_rad") is index["controller.kp_nm_rad"]
    with pytest.raises(TypeError):
        index["controller.kp_nm_rad"] = None  # read-only
    with pytest.raises(KeyError, match=r"no parameter 'controller\.kq'"):
        field_info("controller.kq")

"""The access rules' view of a bike, held to who is asking: where a lesson's set-up goes
(the bike itself for its student or the teacher, else the view whose rights refuse)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from app.runtime.lessons import LessonBike
from app.web.access import TEACHER, Caller, Policy, Refused, Role, SessionView


class _Bike:
    """Just enough of a Session: an id, parameters and the two calls a lesson makes."""

    def __init__(self, sid: str) -> None:
        self.id = sid
        self.params = SimpleNamespace()
        self.calls: list[tuple[str, object]] = []

    def update_params(self, patch):
        self.calls.append(("update_params", patch))
        return self.params

    def reset(self, lean_deg: float = 0.0) -> None:
        self.calls.append(("reset", lean_deg))


def _view(bike: _Bike, caller: Caller, locked: frozenset[str] = frozenset()) -> SessionView:
    return SessionView(bike, caller, lambda: Policy(locked=locked))


@pytest.mark.parametrize("caller", [TEACHER, Caller(Role.STUDENT, owns="s1")], ids=["teacher", "owner"])
def test_a_lessons_set_up_goes_onto_the_bike_itself_even_where_locked(caller):
    bike = _Bike("s1")
    view = _view(bike, caller, locked=frozenset({"controller.kp_nm_rad"}))
    assert view.lesson_target is bike
    LessonBike(view).update_params({"controller": {"kp_nm_rad": 1.0}})
    LessonBike(view).reset(2.0)
    assert bike.calls == [("update_params", {"controller": {"kp_nm_rad": 1.0}}), ("reset", 2.0)]


def test_on_a_bike_not_the_callers_a_lessons_set_up_is_refused_by_the_callers_rights():
    bike = _Bike("shared")
    view = _view(bike, Caller(Role.STUDENT, owns="s1"))
    assert view.lesson_target is view
    with pytest.raises(Refused):
        LessonBike(view).update_params({"controller": {"kp_nm_rad": 1.0}})
    assert bike.calls == []

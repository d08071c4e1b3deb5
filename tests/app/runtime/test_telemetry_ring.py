"""The telemetry ring against a list model: append, extend, wrap, last rows, seconds, stride."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.core.row import FIELDS, WIDTH
from app.runtime.telemetry import TelemetryRing

DT = 0.005


def row(k: int) -> list[float]:
    return [k * DT] + [float(k * 10 + j) for j in range(1, WIDTH)]


ops = st.lists(st.one_of(st.tuples(st.just("append"), st.just(1)),
                         st.tuples(st.just("extend"), st.integers(0, 40)),
                         st.tuples(st.just("clear"), st.just(0))), max_size=40)


def play(capacity: int, script) -> tuple[TelemetryRing, list[list[float]]]:
    ring, model = TelemetryRing(FIELDS, capacity), []
    k = 0
    for op, n in script:
        if op == "append":
            ring.append(row(k))
            model.append(row(k))
            k += 1
        elif op == "extend":
            rows = [row(k + i) for i in range(n)]
            ring.extend(np.array(rows).reshape(n, WIDTH))
            model.extend(rows)
            k += n
        else:
            ring.clear()
            model.clear()
    return ring, model[-capacity:] if model else []


@settings(max_examples=150, deadline=None)
@given(capacity=st.integers(2, 30), script=ops, n=st.integers(0, 40))
def test_ring_keeps_the_newest_rows_in_order(capacity, script, n):
    ring, model = play(capacity, script)
    assert len(ring) == len(model)
    assert ring.last_rows().tolist() == model
    want = model[-n:] if n else []
    assert ring.last_rows(n).tolist() == want


@settings(max_examples=150, deadline=None)
@given(capacity=st.integers(2, 30), script=ops, seconds=st.floats(0.0, 0.3),
       max_rows=st.one_of(st.none(), st.integers(1, 20)))
def test_last_seconds_and_stride_match_the_model(capacity, script, seconds, max_rows):
    ring, model = play(capacity, script)
    got = ring.last_seconds(seconds, max_rows=max_rows).tolist()
    if not model:
        assert got == []
        return
    t_end = model[-1][0]
    window = [r for r in model if r[0] >= t_end - seconds - 1e-12]
    # The ring picks every k-th row counting back from the newest, k from the window size.
    n = min(len(model), int(seconds / DT) + 2) if len(model) > 1 else len(model)
    stride = max(1, n // max_rows) if max_rows else 1
    picked = model[len(model) - n:][::-1][::stride][::-1]
    expected = [r for r in picked if r[0] >= picked[-1][0] - seconds]
    assert got == expected
    assert got[-1] == model[-1]  # the newest row is always there
    assert all(r in window for r in got)


def test_capacity_below_two_is_refused():
    with pytest.raises(ValueError):
        TelemetryRing(FIELDS, 1)

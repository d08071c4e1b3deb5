"""One Row for a control period: the headless CSV and the server's CSV are the same file
layout, at full precision, and a bike's rows are the same whichever writes them."""

from __future__ import annotations

import csv
import io
import math

import httpx
import pytest

from app.cli import main as cli_main
from app.core.params import LabParams
from app.core.row import FIELDS, INDEX, NAN, WIDTH, Row, csv_line, to_csv
from app.runtime.runner import InProcessRunner
from app.runtime.session import Session


def test_row_fields_are_the_columns_and_a_row_reads_back():
    assert len(FIELDS) == WIDTH == len(set(FIELDS))
    assert [INDEX[f] for f in FIELDS] == list(range(WIDTH))
    row = Row.of([0.1 * k for k in range(WIDTH)])
    assert row.values()[INDEX["lean_deg"]] == pytest.approx(0.1)
    assert isinstance(row.pwm_duty, int) and isinstance(row.t_s, float)
    with pytest.raises(ValueError, match="values"):
        Row.of([0.0] * (WIDTH - 1))


def test_csv_writes_full_precision_and_nan_for_the_unknown():
    values = [1 / 3] * WIDTH
    values[INDEX["lean_deg"]] = NAN
    values[INDEX["pwm_duty"]] = 200.0
    cells = csv_line(values).strip().split(",")
    assert float(cells[INDEX["t_s"]]) == 1 / 3  # bit for bit, not 6 digits
    assert cells[INDEX["lean_deg"]] == "nan" and cells[INDEX["pwm_duty"]] == "200"


def test_simulate_csv_and_the_telemetry_csv_are_the_same_rows(tmp_path, capsys):
    path = tmp_path / "run.csv"
    assert cli_main(["simulate", "--duration", "0.5", "--seed", "4", "--lean0-deg", "2",
                     "--csv", str(path)]) == 0
    capsys.readouterr()
    headless = path.read_text()
    session = Session(InProcessRunner(LabParams(), seed=4, lean_deg=2.0))
    for _ in range(100):  # 100 control periods of 5 ms, one per tick
        session.tick(0.005)
    served = session.telemetry.to_csv(session.history())
    a, b = headless.splitlines(), served.splitlines()
    assert a[0] == b[0] == ",".join(FIELDS)
    # The session also records its state at t = 0; after that, the same run bit for bit.
    assert b[2:] == a[1:len(b) - 1]
    assert len(a) == 101


def test_the_served_csv_has_the_row_columns(live_server):
    r = httpx.get(f"{live_server.url}/api/telemetry.csv", params={"seconds": 0.2}, timeout=5)
    assert r.status_code == 200
    rows = list(csv.reader(io.StringIO(r.text)))
    assert rows[0] == list(FIELDS)
    assert all(len(line) == WIDTH for line in rows[1:]) and len(rows) > 5
    t = [float(line[INDEX["t_s"]]) for line in rows[1:]]
    assert all(math.isfinite(x) for x in t) and t == sorted(t)


def test_to_csv_of_no_rows_is_the_header():
    assert to_csv([]) == ",".join(FIELDS) + "\n"

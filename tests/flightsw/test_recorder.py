import csv
import os

import numpy as np
import pytest

from flightsw.recorder import Recorder


def test_rows_flushed_in_order_header_once_new_file(tmp_path):
    r = Recorder(tmp_path, "wheels", ["time_s", "a"], capacity=8)
    for k in range(5):
        row = r.row(); row[0] = k * 0.1; row[1] = k * k; r.commit()
    assert r.flush() == 5
    for k in range(5, 12):
        row = r.row(); row[0] = k * 0.1; row[1] = k * k; r.commit()
    r.close()
    rows = list(csv.reader(open(r.path)))
    assert rows[0] == ["time_s", "a"] and len(rows) == 13
    assert [float(x[1]) for x in rows[1:]] == [k * k for k in range(12)]
    r2 = Recorder(tmp_path, "wheels", ["time_s", "a"], capacity=8)
    r2.close()
    assert r2.path != r.path and len(os.listdir(tmp_path)) == 2


def test_overflow_counted(tmp_path):
    r = Recorder(tmp_path, "x", ["t"], capacity=4)
    for k in range(6):
        r.row()[0] = k; r.commit()
    assert r.overflows == 2
    r.close()
    vals = [float(x[0]) for x in list(csv.reader(open(r.path)))[1:]]
    assert vals == [2, 3, 4, 5]


def test_bad_columns(tmp_path):
    with pytest.raises(ValueError, match="columns"):
        Recorder(tmp_path, "x", ["a", "a"])


def factory_commit():
    import tempfile
    r = Recorder(tempfile.mkdtemp(), "alloc", ["t", "a", "b"], capacity=64)

    def step():
        row = r.row(); row[0] = 1.0; row[1] = 2.0; r.commit()
    return step


def test_row_commit_zero_allocations():
    from flightsw.bench.alloc import allocations_per_cycle
    res = allocations_per_cycle("tests.flightsw.test_recorder:factory_commit", n1=500, n2=2500, warm=100)
    if res["allocations_per_cycle"] is None:
        pytest.skip(res.get("allocations_error"))
    assert res["allocations_per_cycle"] < 0.05


def test_flush_after_close_starts_no_second_file(tmp_path):
    """The service flushes every recorder once more after the closers ran: no empty file."""
    from flightsw.recorder import Recorder
    rec = Recorder(tmp_path, "late", ["time_s", "x"], capacity=8)
    row = rec.row()
    row[0] = 1.0
    row[1] = 2.0
    rec.commit()
    rec.close()
    assert rec.flush() == 0
    files = sorted(tmp_path.glob("late-*.csv"))
    assert len(files) == 1
    assert files[0].read_text().splitlines() == ["time_s,x", "1.0,2.0"]

"""The log reader: a log of N rows is read into exactly (N, columns) float64, a chunk of text
at a time, without a second copy of the numbers; every bad cell is still named by its line and
column wherever the chunks fall; the numbers are those numpy's loadtxt gives on the whole file
(what the reader did before), on the shipped foreign logs too."""
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import foreign  # noqa: E402

from ground.identify import logs  # noqa: E402
from ground.identify.logs import LogError, read_spacecraft_log, read_wheel_log  # noqa: E402

N_WHEELS = 3
# the file's own column order is not the reader's (an extra column, the current first)
HEADER = (["time_s", "note_x"] + [f"rw{i}_{q}" for i in range(1, N_WHEELS + 1)
                                  for q in ("current_A", "cmd_velocity_rad_s", "velocity_rad_s")])


def _write(path: Path, n: int, trailing_newline: bool = True, blank_every: int = 0):
    """A wheel log of n rows with numbers of every form (exponents, signs, integers);
    returns the cells as text, row by row."""
    rng = np.random.default_rng(3)
    rows = []
    for k in range(n):
        cells = [repr(0.05 * k), f"{rng.normal():.3e}"]
        for i in range(N_WHEELS):
            cells += [f"{rng.normal(0, 0.3):.9g}", f"{100 * (-1) ** i + 5 * np.sin(k / 30):.10g}",
                      str(int(rng.integers(-300, 300))) if k % 7 == 0 else f"{rng.normal(90, 20):.12g}"]
        rows.append(cells)
    lines = [",".join(HEADER)]
    for k, cells in enumerate(rows):
        lines.append(",".join(cells))
        if blank_every and k % blank_every == blank_every - 1:
            lines.append("")
    path.write_text("\n".join(lines) + ("\n" if trailing_newline else ""))
    return rows


@pytest.fixture
def small_chunks(monkeypatch):
    # chunks of 2 KiB: a log of a few hundred rows spans dozens of them
    monkeypatch.setattr(logs, "READ_CHUNK_BYTES", 2048)


@pytest.mark.parametrize("trailing_newline,blank_every", [(True, 0), (False, 0), (True, 37)])
def test_n_rows_read_into_n_by_columns_float64_without_a_copy(tmp_path, small_chunks,
                                                                trailing_newline, blank_every):
    n = 1237
    log = tmp_path / "log.csv"
    cells = _write(log, n, trailing_newline, blank_every)
    names, data = logs._read(log)
    assert data.shape == (n, len(HEADER)) and data.dtype == np.float64
    # each cell is the number its text says (Python's float, an independent parser)
    expect = np.array([[float(c) for c in row] for row in cells])
    assert np.array_equal(data, expect)
    w = read_wheel_log(log, "velocity")
    col = {h: j for j, h in enumerate(HEADER)}
    for i in range(1, N_WHEELS + 1):
        assert np.array_equal(w.cmd[i - 1], expect[:, col[f"rw{i}_cmd_velocity_rad_s"]])
        assert np.array_equal(w.velocity_rad_s[i - 1], expect[:, col[f"rw{i}_velocity_rad_s"]])
        assert np.array_equal(w.current_A[i - 1], expect[:, col[f"rw{i}_current_A"]])
    assert np.array_equal(w.t_s, expect[:, 0])
    # the wheel arrays are (N, n) blocks of one buffer of the numbers (the reader holds the
    # data once): command, speed and current all inside it, none a copy
    def buffer(a):
        while a.base is not None:
            a = a.base
        return a
    bufs = [buffer(a) for a in (w.cmd, w.velocity_rad_s, w.current_A)]
    for a in (w.cmd, w.velocity_rad_s, w.current_A):
        assert a.shape == (N_WHEELS, n) and a.flags.c_contiguous
    assert bufs[0] is bufs[1] is bufs[2]
    # (one allocation, a row per line of the file at most)
    assert bufs[0].nbytes <= (log.read_text().count("\n") + 1) * len(HEADER) * 8


def _edit(log: Path, line: int, column: str, value: str) -> None:
    lines = log.read_text().split("\n")
    f = lines[line - 1].split(",")
    f[HEADER.index(column)] = value
    lines[line - 1] = ",".join(f)
    log.write_text("\n".join(lines))


@pytest.mark.parametrize("value,words", [("nan", "not a finite number"), ("-inf", "not a finite number"),
                                         ("1e300", "beyond"), ("abc", "'abc' is not a number")])
def test_a_bad_cell_in_a_later_chunk_is_named_by_its_line_and_column(tmp_path, small_chunks, value, words):
    log = tmp_path / "log.csv"
    _write(log, 900)
    line = 731                                      # dozens of chunks into the file
    _edit(log, line, "rw2_velocity_rad_s", value)
    with pytest.raises(LogError) as e:
        read_wheel_log(log, "velocity")
    assert e.value.line == line and e.value.column == "rw2_velocity_rad_s", str(e.value)
    assert words in str(e.value)


def test_a_truncated_row_in_a_later_chunk_is_named_by_its_line(tmp_path, small_chunks):
    log = tmp_path / "log.csv"
    _write(log, 900)
    lines = log.read_text().split("\n")
    lines[612] = ",".join(lines[612].split(",")[:4])      # line 613
    log.write_text("\n".join(lines))
    with pytest.raises(LogError) as e:
        read_wheel_log(log, "velocity")
    assert e.value.line == 613 and "4 fields" in str(e.value), str(e.value)


def test_the_first_of_two_bad_cells_is_named(tmp_path, small_chunks):
    """Row-major order, as before: the earlier line, and on one line the earlier column."""
    log = tmp_path / "log.csv"
    _write(log, 600)
    _edit(log, 500, "rw3_current_A", "nan")
    _edit(log, 400, "rw2_velocity_rad_s", "inf")
    _edit(log, 400, "rw1_current_A", "nan")
    with pytest.raises(LogError) as e:
        read_wheel_log(log, "velocity")
    assert (e.value.line, e.value.column) == (400, "rw1_current_A"), str(e.value)


@pytest.mark.foreign
def test_the_foreign_logs_read_as_loadtxt_reads_the_whole_file():
    """Every log of ../shared/data/foreign/: the reader's numbers are bit for bit those of
    numpy's loadtxt on the whole file (the reader before it went a chunk at a time)."""
    d = foreign.foreign_dir()
    if not any((d / f"{a}.tar.gz").exists() for a in foreign.ARCHIVES):
        pytest.skip(f"no foreign archives in {d}")
    with tempfile.TemporaryDirectory() as tmp:
        cases = foreign.unpack(Path(tmp))
        assert cases
        for case in cases:
            log = case / "LOG.csv"
            names = log.read_text().split("\n", 1)[0].strip().split(",")
            whole = np.loadtxt(log, delimiter=",", skiprows=1, ndmin=2, encoding="utf-8-sig")
            col = {h: whole[:, j] for j, h in enumerate(names)}
            if any(h.startswith("rw") for h in names):
                mode = "velocity" if "rw1_cmd_velocity_rad_s" in names else "current"
                w = read_wheel_log(log, mode)
                want = "cmd_velocity_rad_s" if mode == "velocity" else "cmd_current_A"
                got = [w.t_s] + [a[i] for a in (w.cmd, w.velocity_rad_s, w.current_A)
                                 for i in range(w.n_wheels)]
                ref = [col["time_s"]] + [col[f"rw{i + 1}_{q}"]
                                         for q in (want, "velocity_rad_s", "current_A")
                                         for i in range(w.n_wheels)]
            else:
                n = sum(1 for h in names if h.startswith("u") and h.endswith("_Nm"))
                s = read_spacecraft_log(log, n)
                got = [s.t_s, s.omega_rad_s, s.Omega_rad_s, s.u_Nm]
                ref = [col["time_s"], np.column_stack([col[f"w{a}_rad_s"] for a in "xyz"]),
                       np.column_stack([col[f"Omega{i}_rad_s"] for i in range(1, n + 1)]),
                       np.column_stack([col[f"u{i}_Nm"] for i in range(1, n + 1)])]
            for g, r in zip(got, ref):
                assert np.array_equal(g, r), case.name

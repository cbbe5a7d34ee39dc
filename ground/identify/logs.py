"""Reading and validating the logs `groundsim identify` takes (CSV with a header line).

Wheel log: ``time_s``, then per wheel i = 1..N ``rw{i}_cmd_velocity_rad_s`` (velocity mode)
or ``rw{i}_cmd_current_A`` (current mode), ``rw{i}_velocity_rad_s``, ``rw{i}_current_A``.
Spacecraft log: ``time_s``, ``wx_rad_s``, ``wy_rad_s``, ``wz_rad_s``, ``mrp1..3``,
``Omega{i}_rad_s``, ``u{i}_Nm``, ``r_x_m``, ``r_y_m``, ``r_z_m``.
Other columns are ignored (the flight service's wheel log carries more). Every problem is a
:class:`LogError` naming the file and, where it applies, the line (1-based, header = line 1).
"""
from __future__ import annotations

import io
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np


class LogError(ValueError):
    def __init__(self, file, reason: str, line: int | None = None, column: str | None = None):
        self.file, self.reason, self.line, self.column = str(file), reason, line, column
        where = f"{file}:{line}" if line is not None else str(file)
        col = f" (column {column})" if column else ""
        super().__init__(f"{where}: {reason}{col}")


@dataclass
class WheelLog:
    path: str
    mode: str                 # "velocity" | "current"
    t_s: np.ndarray           # (n,)
    cmd: np.ndarray           # (N, n) rad/s or A
    velocity_rad_s: np.ndarray  # (N, n) measured
    current_A: np.ndarray     # (N, n) measured

    @property
    def n_wheels(self) -> int:
        return self.cmd.shape[0]


@dataclass
class SpacecraftLog:
    path: str
    t_s: np.ndarray           # (n,)
    omega_rad_s: np.ndarray   # (n, 3)
    mrp: np.ndarray           # (n, 3)
    Omega_rad_s: np.ndarray   # (n, N)
    u_Nm: np.ndarray          # (n, N)
    r_m: np.ndarray           # (n, 3)

    @property
    def n_wheels(self) -> int:
        return self.u_Nm.shape[1]


MAX_LOG_BYTES = 512 * 2**20     # (read a chunk at a time into one float64 array, ~0.6x the file)
MIN_ROWS = 50                   # fewer rows fit noise: every effect's parameters and a clean BIC
MAX_ABS_VALUE = 1e15            # no wheel or spacecraft quantity in SI units comes near this
MAX_GAP_STEPS = 1000.0          # a time step this many times the median one is a gap, not a log
READ_CHUNK_BYTES = 1 << 22      # text parsed at a time (the reader's memory beside the data)


def _decode_check(p: Path) -> int:
    """A file that is not UTF-8 (a spreadsheet's export, a binary file): name the line. Not a
    regular file (/dev/zero), or larger than MAX_LOG_BYTES: refused before it is read. Read in
    chunks (the memory of one chunk, whatever the file's size). Returns the number of line
    breaks (an upper bound of the rows, for the reader's one allocation)."""
    import codecs
    import stat
    try:
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):
            raise LogError(p, "not a regular file (a device, pipe or folder)")
        if st.st_size > MAX_LOG_BYTES:
            raise LogError(p, f"{st.st_size} bytes: larger than the {MAX_LOG_BYTES} a log may have "
                              "(decimate it or split it by time)")
        dec = codecs.getincrementaldecoder("utf-8")()
        offset, lines = 0, 1
        with open(p, "rb") as f:
            while True:
                chunk = f.read(1 << 24)
                try:
                    dec.decode(chunk, final=not chunk)
                except UnicodeDecodeError as e:
                    at = max(0, e.start - len(dec.getstate()[0]))      # (bytes held from the last chunk)
                    raise LogError(p, f"not UTF-8 text (byte 0x{chunk[at]:02x} at offset {offset + at}); "
                                      "save the log as UTF-8 CSV", lines + chunk.count(b"\n", 0, at)) from None
                if not chunk:
                    break
                offset += len(chunk)
                lines += chunk.count(b"\n")
        return lines - 1
    except FileNotFoundError:
        raise LogError(p, "file not found") from None
    except OSError as e:
        raise LogError(p, f"cannot read: {e.strerror}") from None


def _text_chunks(f, size):
    """(text, number of its first line's predecessors among the data lines) of whole lines,
    about ``size`` bytes each, from a binary file positioned after the header."""
    rest, before = b"", 0
    while True:
        block = f.read(size)
        if not block:
            if rest:
                yield rest, before
            return
        block = rest + block
        cut = block.rfind(b"\n") + 1
        if cut == 0:
            rest = block
            continue
        rest = block[cut:]
        yield block[:cut], before
        before += block.count(b"\n", 0, cut)


def _field_check(p, chunk: bytes, first_line: int, n_fields: int) -> None:
    """Rows with the wrong number of fields, named by their own line (1-based, header = 1);
    whitespace-only lines are not rows. Vectorised over the chunk's bytes (commas per line
    from a running count at the line breaks)."""
    b = np.frombuffer(chunk, dtype=np.uint8)
    ends = np.flatnonzero(b == 10)
    if ends.size == 0 or ends[-1] != b.size - 1:
        ends = np.append(ends, b.size)           # the file's last line, without its line break
    starts = np.concatenate([[0], ends[:-1] + 1])
    count = np.concatenate([[0], np.cumsum(b == 44, dtype=np.int32)])
    commas = count[ends] - count[starts]
    for k in np.flatnonzero(commas + 1 != n_fields):
        if chunk[starts[k]: ends[k]].strip():
            raise LogError(p, f"malformed row: {int(commas[k]) + 1} fields, the header has "
                              f"{n_fields} (a truncated or joined row?)", first_line + int(k))


def _parse_error(p, e: ValueError, names, line0: int) -> LogError:
    """numpy's loadtxt message as a LogError naming the line and column; ``line0``: the
    file line of the chunk's first line."""
    msg = str(e)
    # numpy names the line 1-based within the text it parsed ("... at line N") or the data
    # row 0-based ("at row N")
    m2 = re.search(r"line (\d+)", msg)
    m = re.search(r"at row (\d+)", msg)
    line = int(m2.group(1)) + line0 - 1 if m2 else (int(m.group(1)) + line0 if m else None)
    mv = re.search(r"could not convert string '([^']*)'", msg)
    mc = re.search(r"column (\d+)", msg)
    col = names[int(mc.group(1)) - 1] if mc and 0 < int(mc.group(1)) <= len(names) else None
    if mv:
        return LogError(p, f"malformed row: {mv.group(1)!r} is not a number", line, col)
    return LogError(p, f"malformed row: {msg.splitlines()[0]}", line)


def _read(path, columns=None, order=None) -> tuple[list[str], np.ndarray]:
    """(column names, data) in identify's format; ``columns``: a
    :class:`ground.identify.columns.ColumnMap` for a log in another tool's convention.

    The data is one float64 array of shape (rows, columns) in column-major order (each
    column contiguous), filled a chunk of text at a time (``READ_CHUNK_BYTES``, parsed by
    numpy's loadtxt as a whole file was before): the reader holds the array and one chunk,
    never the text or a second copy. ``order(names)``: the file's column indices in the order
    to store them (every column once); the names come back in that order."""
    p = Path(path)
    n_breaks = _decode_check(p)
    if columns is not None:
        from ground.identify.columns import read_mapped
        names, data, lines = read_mapped(p, columns, LogError)
        return names, _check_rows(p, names, data, lines)
    with p.open("rb") as f:
        header = f.readline().decode("utf-8-sig")          # (a spreadsheet's BOM)
        names = [h.strip() for h in header.strip().split(",")]
        if not header.strip() or not names or names[0] != "time_s":
            raise LogError(p, "the first line must be a CSV header starting with time_s (a log in "
                              "another tool's convention: describe it with --columns MAP.yaml)", 1)
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise LogError(p, f"duplicate column {dup!r} in the header", 1)
        perm = list(order(names)) if order is not None else list(range(len(names)))
        k = len(names)
        # rows the array can take: a line per line break after the header's, and one more
        # if the last line has none
        pos = f.tell()
        f.seek(-1, 2)
        cap = max(n_breaks - 1 + (f.read(1) != b"\n"), 1)
        f.seek(pos)
        X = np.empty((k, cap))                    # column-major storage: X[j] is column perm[j]
        rows = 0
        for text, before in _text_chunks(f, READ_CHUNK_BYTES):
            line0 = before + 2                    # the chunk's first line in the file
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")          # (a chunk of blank lines)
                    a = np.loadtxt(io.StringIO(text.decode("utf-8")), delimiter=",", ndmin=2,
                                   dtype=float)
            except ValueError as e:
                # a row with the wrong number of fields is named as such, by its own line
                # (numpy would name the row where the count changed), else numpy's reason
                _field_check(p, text, line0, k)
                raise _parse_error(p, e, names, line0) from None
            if a.size == 0:
                continue
            if a.shape[1] != k:
                _field_check(p, text, line0, k)
                raise LogError(p, f"rows have {a.shape[1]} fields, the header {k}", line0)
            if rows + a.shape[0] > X.shape[1]:          # (lines the count did not see: a lone CR)
                X = np.concatenate([X[:, :rows], np.empty((k, rows + 2 * a.shape[0]))], axis=1)
            X[:, rows: rows + a.shape[0]] = a[:, perm].T
            rows += a.shape[0]
    if rows == 0:
        raise LogError(p, "no data rows (the file has only a header)", 2)
    if rows < X.shape[1]:
        # fewer rows than line breaks (blank lines, no header newline): the columns moved
        # down to be contiguous again, in place (each column's new place starts at or
        # before its old one)
        flat = X.reshape(-1)
        for j in range(1, k):
            flat[j * rows: (j + 1) * rows] = X[j, :rows]
        X = flat[: k * rows].reshape(k, rows)
    names = [names[i] for i in perm]
    data = X.T
    return names, _check_rows(p, names, data, None, perm)


def _first_bad(data, test, file_column=None):
    """(row, column) of the first cell in the file (row-major order) where ``test(column)``
    is true, or None: a column at a time (no temporary of the data's size).
    ``file_column[c]``: the file's index of stored column c (the reader may arrange them)."""
    hit, rank = None, None
    for c in range(data.shape[1]):
        m = test(data[:, c])
        if m.any():
            key = (int(np.argmax(m)), c if file_column is None else file_column[c])
            if hit is None or key < rank:
                hit, rank = (key[0], c), key
    return hit


def _check_rows(p, names, data, lines, file_column=None) -> np.ndarray:
    """Finite, plausible numbers, time increasing without gaps, enough rows; ``lines``: each
    row's line in the file (1-based), None: row k on line k + 2 (a header, no blank lines);
    ``file_column``: each stored column's index in the file."""
    def line(r):
        return int(lines[r]) if lines is not None else r + 2
    bad = _first_bad(data, lambda x: ~np.isfinite(x), file_column)
    if bad is not None:
        r, c = bad
        raise LogError(p, f"value is {data[r, c]} (not a finite number)", line(r), names[c])
    big = _first_bad(data, lambda x: np.abs(x) > MAX_ABS_VALUE, file_column)
    if big is not None:
        r, c = big
        raise LogError(p, f"value {data[r, c]:g} is beyond {MAX_ABS_VALUE:g} (a corrupt cell?)", line(r), names[c])
    if data.shape[1] > 1 and bool(np.all(np.ptp(data[:, 1:], axis=0) == 0)):
        raise LogError(p, "every signal column is constant (all "
                          f"{data[0, 1]:g}): nothing to identify from")
    if data.shape[0] < MIN_ROWS:
        raise LogError(p, f"only {data.shape[0]} rows: too short to identify anything (at least {MIN_ROWS})")
    t = data[:, 0]
    dt = np.diff(t)
    if (dt <= 0).any():
        r = int(np.argmax(dt <= 0))
        raise LogError(p, f"time_s is not increasing ({t[r + 1]!r} after {t[r]!r})", line(r + 1), "time_s")
    step = float(np.median(dt))
    if (dt > MAX_GAP_STEPS * step).any():
        r = int(np.argmax(dt > MAX_GAP_STEPS * step))
        raise LogError(p, f"a gap of {dt[r]:g} s in time_s after {t[r]!r} (the median step is {step:g} s): "
                          "identify each part on its own", line(r + 1), "time_s")
    return data


def _col(p, names, data, name, why=""):
    if name not in names:
        raise LogError(p, f"missing column {name!r}{why}", 1)
    return data[:, names.index(name)]


def _count_wheels(names, pattern) -> int:
    found = {int(m.group(1)) for n in names if (m := re.fullmatch(pattern, n))}
    return max(found) if found else 0


def read_wheel_log(path, mode: str, columns=None) -> WheelLog:
    """Read a wheel log in the given command mode ("velocity" | "current"); ``columns``: a
    column map for a log in another convention (:mod:`ground.identify.columns`)."""
    if columns is not None and columns.level != "wheel":
        raise LogError(path, f"the column map {columns.source} describes a spacecraft log, the "
                             "model is wheel-level")
    if columns is not None:
        dim = columns.quantities["command1"].dimension
        if (dim == "rate") != (mode == "velocity"):
            raise LogError(path, f"the column map {columns.source} gives the command in a unit of "
                                 f"{'angular rate (velocity mode)' if dim == 'rate' else 'current (current mode)'}, "
                                 f"the model's command_mode is {mode!r}")
    want = "cmd_velocity_rad_s" if mode == "velocity" else "cmd_current_A"
    other = "cmd_current_A" if mode == "velocity" else "cmd_velocity_rad_s"

    def wheel_order(names):
        # time, every wheel's command, speed, current (each kind in wheel order), the rest:
        # then each kind is one contiguous block of the column-major data (no copy)
        m = _count_wheels(names, r"rw(\d+)_velocity_rad_s")
        first = [0] + [names.index(c) for q in (want, "velocity_rad_s", "current_A")
                       for c in (f"rw{i}_{q}" for i in range(1, m + 1)) if c in names]
        return first + [j for j in range(len(names)) if j not in set(first)]
    names, data = _read(path, columns, order=wheel_order if columns is None else None)
    n = _count_wheels(names, r"rw(\d+)_velocity_rad_s")
    if n == 0:
        raise LogError(path, "missing column 'rw1_velocity_rad_s' (no wheel columns found)", 1)
    cmd, vel, cur = [], [], []
    for i in range(1, n + 1):
        if f"rw{i}_{want}" not in names and f"rw{i}_{other}" in names:
            raise LogError(path, f"the model's command_mode is {mode!r} but the log has "
                                 f"rw{i}_{other} instead of rw{i}_{want}", 1, f"rw{i}_{other}")
        cmd.append(_col(path, names, data, f"rw{i}_{want}", f" ({mode} mode)"))
        vel.append(_col(path, names, data, f"rw{i}_velocity_rad_s"))
        cur.append(_col(path, names, data, f"rw{i}_current_A"))
        if np.ptp(vel[-1]) == 0 and np.ptp(cur[-1]) == 0:
            # a wheel that never moved and drew no current: no fit can see anything in it
            raise LogError(path, f"wheel {i}: rw{i}_velocity_rad_s and rw{i}_current_A are constant "
                                 f"({vel[-1][0]:g}, {cur[-1][0]:g}) in every row: nothing to identify "
                                 "(a wheel that was off: leave its columns out)", None, f"rw{i}_velocity_rad_s")
    return WheelLog(str(path), mode, np.ascontiguousarray(data[:, 0]),
                    _rows_of(data, names, [f"rw{i}_{want}" for i in range(1, n + 1)]),
                    _rows_of(data, names, [f"rw{i}_velocity_rad_s" for i in range(1, n + 1)]),
                    _rows_of(data, names, [f"rw{i}_current_A" for i in range(1, n + 1)]))


def _rows_of(data, names, cols) -> np.ndarray:
    """The columns ``cols`` of ``data`` as a C-contiguous (len(cols), rows) array: a view when
    they are adjacent in column-major data (what the wheel reader stores), else a copy."""
    j = [names.index(c) for c in cols]
    if data.flags.f_contiguous and j == list(range(j[0], j[0] + len(j))):
        return data.T[j[0]: j[0] + len(j)]
    return np.ascontiguousarray(np.array([data[:, i] for i in j]))


# a `groundsim run` time series (ground/timeseries.py) read as a spacecraft log
RUN_TIMESERIES_COLUMNS = {"wx_rad_s": "omega_BN_B_x", "wy_rad_s": "omega_BN_B_y",
                          "wz_rad_s": "omega_BN_B_z", "mrp1": "sigma_BN1", "mrp2": "sigma_BN2",
                          "mrp3": "sigma_BN3"}


def read_spacecraft_log(path, n_wheels: int, columns=None) -> SpacecraftLog:
    """The identify format, or the ``timeseries.csv`` of a `groundsim run` (ω, σ_BN, Ω and
    the controller's u_cmd; it has no position, so gravity_gradient is not tried), or a log in
    another convention described by ``columns`` (:mod:`ground.identify.columns`; its position
    is optional)."""
    if columns is not None and columns.level != "spacecraft":
        raise LogError(path, f"the column map {columns.source} describes a wheel log, the "
                             "model is spacecraft-level")
    if columns is not None:
        nmap = len(columns.quantities["wheel_speed"].columns)
        if nmap != n_wheels:
            raise LogError(path, f"the column map {columns.source} names {nmap} wheel speeds and "
                                 f"torques, the model has {n_wheels} wheels")
    names, data = _read(path, columns)
    run_ts = "omega_BN_B_x" in names and "wx_rad_s" not in names

    def g(c):
        if run_ts:
            c = RUN_TIMESERIES_COLUMNS.get(c, c)
            m = re.fullmatch(r"u(\d+)_Nm", c)
            if m:
                c = f"u_cmd{m.group(1)}_Nm"
        return _col(path, names, data, c)
    w = np.column_stack([g("wx_rad_s"), g("wy_rad_s"), g("wz_rad_s")])
    s = np.column_stack([g("mrp1"), g("mrp2"), g("mrp3")])
    O = np.column_stack([g(f"Omega{i}_rad_s") for i in range(1, n_wheels + 1)])
    u = np.column_stack([g(f"u{i}_Nm") for i in range(1, n_wheels + 1)])
    if run_ts or (columns is not None and "r_x_m" not in names):
        r = np.full((data.shape[0], 3), np.nan)
    else:
        r = np.column_stack([g("r_x_m"), g("r_y_m"), g("r_z_m")])
    extra = _count_wheels(names, r"u_cmd(\d+)_Nm" if run_ts else r"u(\d+)_Nm")
    if extra > n_wheels:
        raise LogError(path, f"the log has {extra} wheels (u{extra}_Nm), the model {n_wheels}", 1)
    return SpacecraftLog(str(path), np.ascontiguousarray(data[:, 0]), w, s, O, u, r)


def sniff_level(path) -> str | None:
    """'wheel' or 'spacecraft' from the header, None if neither."""
    try:
        with open(path) as f:
            names = [h.strip() for h in f.readline().strip().split(",")]
    except OSError:
        return None
    if "wx_rad_s" in names or "u1_Nm" in names or "omega_BN_B_x" in names:
        return "spacecraft"
    if any(re.fullmatch(r"rw\d+_.*", n) for n in names):
        return "wheel"
    return None


SPACECRAFT_COLUMNS_3 = ("wx_rad_s", "wy_rad_s", "wz_rad_s", "mrp1", "mrp2", "mrp3")


def spacecraft_columns(n_wheels: int) -> list[str]:
    return (["time_s", *SPACECRAFT_COLUMNS_3] + [f"Omega{i}_rad_s" for i in range(1, n_wheels + 1)]
            + [f"u{i}_Nm" for i in range(1, n_wheels + 1)] + ["r_x_m", "r_y_m", "r_z_m"])


def spacecraft_table_from_timeseries(ts, orbit_elements) -> tuple[list[str], np.ndarray]:
    """The spacecraft-level log of a ground run (:class:`ground.timeseries.TimeSeries`).

    ``u{i}_Nm`` is the controller's torque command (``u_cmd``, the paper's u, before the
    health factor the truth applies); ``r_*_m`` is the ECI position of
    :func:`ground.orbit.orbit_rv` at each sample time (``orbit_elements`` =
    ``OrbitConfig.elements()``).
    """
    from ground.orbit import orbit_rv
    n = ts.n
    t = ts.col("time_s")
    r = np.zeros((t.size, 3))
    v = np.zeros(3)
    for k in range(t.size):
        orbit_rv(float(t[k]), orbit_elements, r[k], v)
    data = np.column_stack(
        [t, ts.col("omega_BN_B_x"), ts.col("omega_BN_B_y"), ts.col("omega_BN_B_z"),
         ts.col("sigma_BN1"), ts.col("sigma_BN2"), ts.col("sigma_BN3"),
         ts.cols("Omega", "_rad_s"), ts.cols("u_cmd", "_Nm"), r])
    return spacecraft_columns(n), data


def spacecraft_log_from_timeseries(ts, orbit_elements, path) -> Path:
    """Write the spacecraft-level log (CSV, the columns of :func:`spacecraft_columns`)."""
    names, data = spacecraft_table_from_timeseries(ts, orbit_elements)
    p = Path(path)
    with p.open("w") as f:
        f.write(",".join(names) + "\n")
        np.savetxt(f, data, delimiter=",", fmt="%.12g")
    return p


def spacecraft_model_from_satellite(sat, effects=()) -> dict:
    """A spacecraft-level model mapping (the satellite file plus ``effects``)."""
    return {"inertia_kg_m2": [list(map(float, r)) for r in sat.inertia_kg_m2],
            "wheels": {"spin_axes": [list(map(float, a)) for a in sat.wheels.spin_axes],
                       "inertia_kg_m2": float(sat.wheels.inertia_kg_m2),
                       "max_torque_Nm": float(sat.wheels.max_torque_Nm),
                       "max_speed_rad_s": float(sat.wheels.max_speed_rad_s)},
            "initial": {"mrp": list(map(float, sat.initial.mrp)),
                        "omega_rad_s": list(map(float, sat.initial.omega_rad_s)),
                        "wheel_speed_rad_s": list(map(float, sat.initial.wheel_speed_rad_s))},
            "effects": [dict(e) for e in effects]}

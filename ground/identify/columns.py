"""A log in another tool's convention: which of its columns hold what identify reads, in
which units and forms (``groundsim identify LOG --columns MAP.yaml``).

Another simulator or test bench names its columns its own way, writes degrees per second or
rpm, milliseconds, mN·m, kilometres, a quaternion with the scalar first or last, semicolons or
spaces between fields and comment lines around the header. The map says so once; the log is
then read into the identify format (``ground.identify.logs``: SI units, MRP attitude) and
checked as a log in that format is, every problem naming the file, its line and the column.

Spacecraft log (``position`` is optional; without it no gravity gradient is tried)::

    columns:
      delimiter: ";"            # ",", ";", "tab" or "whitespace" (default ",")
      comment: "#"              # lines starting with it are skipped (default: none)
      time: {column: t, unit: ms}
      body_rate: {columns: [p, q, r], unit: deg/s}          # ω of the body, body axes
      attitude: {columns: [qx, qy, qz, qw], form: quaternion_scalar_last, rotation: BN}
      wheel_speed: {columns: [w1, w2, w3, w4], unit: rpm}   # each wheel relative to the body
      wheel_torque: {columns: [T1, T2, T3, T4], unit: mN*m, scale: -1}
      position: {columns: [x, y, z], unit: km}              # inertial (ECI)

Wheel log (one entry per wheel; the command's unit says the mode: a rate for velocity mode, a
current for current mode)::

    columns:
      time: {column: time, unit: s}
      wheels:
        - {command: cmd1, velocity: v1, current: i1}
        - {command: cmd2, velocity: v2, current: i2}
      command: {unit: rpm}
      velocity: {unit: rpm}
      current: {unit: mA}

Beside ``columns:``, a map may state the log's conventions (then they are not fitted; a stated
one the data disagree with is reported, ``contradicted_by_data``)::

    conventions:
      alignment_periods: 1      # wheel: the row's measurements are taken a period later
      speed: interval_mean      # wheel: sample | interval_mean
      current: sampled          # wheel: sampled | averaged
      wheel_speed: relative     # spacecraft: relative | inertial

(the names identify reports, ``speed_alignment_periods`` … , are accepted as well).

``scale`` multiplies after the unit (e.g. −1 for a torque logged with the other sign: identify's
``u`` is the torque the wheel's motor puts on the body, u = −J_RW Ω̇ without friction).
Attitude forms: ``mrp`` (3 columns), ``quaternion_scalar_first`` / ``quaternion_scalar_last``
(4 columns, the Euler parameters β of the same rotation: σ = β_vec / (1 + β0), taking the
short-way set); ``rotation: BN`` (default) is the body's attitude relative to the inertial
frame, [BN] taking inertial components to body components; ``NB`` is its inverse (the
conjugate quaternion, the negated MRP): a quaternion of the other convention (an active, or
JPL, one) is read with ``NB``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from flightsw.configschema import ConfigError

# unit -> factor to SI, per dimension
UNITS = {
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9, "min": 60.0},
    "rate": {"rad/s": 1.0, "deg/s": np.pi / 180.0, "rpm": 2.0 * np.pi / 60.0},
    "torque": {"N*m": 1.0, "Nm": 1.0, "N·m": 1.0, "mN*m": 1e-3, "mNm": 1e-3, "mN·m": 1e-3,
               "uN*m": 1e-6, "uNm": 1e-6},
    "current": {"A": 1.0, "mA": 1e-3},
    "length": {"m": 1.0, "km": 1e3},
}
DELIMITERS = {",": ",", ";": ";", "tab": "\t", "whitespace": None}
FORMS = {"mrp": 3, "quaternion_scalar_first": 4, "quaternion_scalar_last": 4}
_SC_KEYS = {"time", "body_rate", "attitude", "wheel_speed", "wheel_torque", "position"}
_WHEEL_KEYS = {"time", "wheels", "command", "velocity", "current"}


@dataclass
class Quantity:
    columns: list[str]
    factor: float = 1.0               # unit × scale: the log's value times this is SI
    dimension: str = ""


@dataclass
class ColumnMap:
    source: str
    level: str                        # "spacecraft" | "wheel"
    delimiter: str | None = ","
    comment: str | None = None
    quantities: dict[str, Quantity] = field(default_factory=dict)
    attitude_form: str = "mrp"
    attitude_rotation: str = "BN"
    # logging conventions the map states (``conventions:`` beside ``columns:``), in the names
    # identify reports (ground/identify/conventions.py): not fitted then
    conventions: dict = field(default_factory=dict)


def _err(file, key, reason):
    return ConfigError(file, key, reason)


def _unit(file, key, spec, dimension, allowed=("columns", "unit", "scale")):
    for k in spec:
        if k not in allowed:
            raise _err(file, f"columns.{key}.{k}", "unknown key; known: " + ", ".join(allowed))
    u = spec.get("unit", next(iter(UNITS[dimension])))
    if u not in UNITS[dimension]:
        raise _err(file, f"columns.{key}.unit", f"{u!r} is not a unit of {dimension}; one of "
                   + ", ".join(UNITS[dimension]))
    scale = spec.get("scale", 1.0)
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not np.isfinite(scale) or scale == 0:
        raise _err(file, f"columns.{key}.scale", f"must be a finite non-zero number, not {scale!r}")
    return UNITS[dimension][u] * float(scale)


def _names(file, key, value, count=None):
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v for v in value):
        raise _err(file, key, "must be a column name or a list of column names")
    if count is not None and len(value) != count:
        raise _err(file, key, f"needs {count} columns, has {len(value)}")
    return list(value)


def load_column_map(path) -> ColumnMap:
    """Read and check a column map (see the module docstring); ConfigError on any problem."""
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise _err(p, "", "file not found") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise _err(p, "", f"not a readable YAML file: {e}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("columns"), dict):
        raise _err(p, "columns", "the file must hold a mapping under 'columns:'")
    for k in doc:
        if k not in ("columns", "conventions"):
            raise _err(p, k, "unknown key; known: columns, conventions")
    c = doc["columns"]
    level = "wheel" if "wheels" in c else "spacecraft"
    from ground.identify.conventions import stated_conventions
    stated = stated_conventions(doc.get("conventions"), level, p, "conventions")
    allowed = (_WHEEL_KEYS if level == "wheel" else _SC_KEYS) | {"delimiter", "comment"}
    for k in c:
        if k not in allowed:
            raise _err(p, f"columns.{k}", f"unknown key for a {level} log; known: "
                       + ", ".join(sorted(allowed)))
    delim = c.get("delimiter", ",")
    if delim not in DELIMITERS:
        raise _err(p, "columns.delimiter", f"{delim!r}: one of " + ", ".join(repr(d) for d in DELIMITERS))
    comment = c.get("comment")
    if comment is not None and (not isinstance(comment, str) or not comment.strip()):
        raise _err(p, "columns.comment", "must be a non-empty string")
    m = ColumnMap(str(p), level, DELIMITERS[delim], comment, conventions=stated)
    t = c.get("time")
    if not isinstance(t, dict) or "column" not in t:
        raise _err(p, "columns.time", "needed: {column: NAME, unit: s|ms|us|min}")
    m.quantities["time"] = Quantity(_names(p, "columns.time.column", t["column"], 1),
                                    _unit(p, "time", t, "time", ("column", "unit", "scale")), "time")
    if level == "spacecraft":
        dims = {"body_rate": ("rate", 3), "wheel_speed": ("rate", None),
                "wheel_torque": ("torque", None), "position": ("length", 3)}
        for key in ("body_rate", "attitude", "wheel_speed", "wheel_torque"):
            if key not in c:
                raise _err(p, f"columns.{key}", "needed for a spacecraft log")
        for key, (dim, count) in dims.items():
            if key in c:
                spec = c[key]
                if not isinstance(spec, dict) or "columns" not in spec:
                    raise _err(p, f"columns.{key}", "needed: {columns: [NAMES...], unit: ...}")
                m.quantities[key] = Quantity(_names(p, f"columns.{key}.columns", spec["columns"], count),
                                             _unit(p, key, spec, dim), dim)
        if len(m.quantities["wheel_speed"].columns) != len(m.quantities["wheel_torque"].columns):
            raise _err(p, "columns.wheel_torque", "needs as many columns as wheel_speed")
        a = c["attitude"]
        if not isinstance(a, dict) or "columns" not in a:
            raise _err(p, "columns.attitude", "needed: {columns: [NAMES...], form: ..., rotation: BN|NB}")
        form = a.get("form", "mrp")
        if form not in FORMS:
            raise _err(p, "columns.attitude.form", f"{form!r}: one of " + ", ".join(FORMS))
        rot = a.get("rotation", "BN")
        if rot not in ("BN", "NB"):
            raise _err(p, "columns.attitude.rotation", f"{rot!r}: BN or NB")
        for k in a:
            if k not in ("columns", "form", "rotation"):
                raise _err(p, f"columns.attitude.{k}", "unknown key; known: columns, form, rotation")
        m.attitude_form, m.attitude_rotation = form, rot
        m.quantities["attitude"] = Quantity(_names(p, "columns.attitude.columns", a["columns"],
                                                   FORMS[form]), 1.0, "attitude")
    else:
        wheels = c["wheels"]
        if not isinstance(wheels, list) or not wheels:
            raise _err(p, "columns.wheels", "needed: a list of {command, velocity, current} per wheel")
        cmd_spec = c.get("command", {})
        if not isinstance(cmd_spec, dict):
            raise _err(p, "columns.command", "needed: {unit: ...}")
        cu = cmd_spec.get("unit", "rad/s")
        dim = "rate" if cu in UNITS["rate"] else "current" if cu in UNITS["current"] else None
        if dim is None:
            raise _err(p, "columns.command.unit", f"{cu!r}: a rate ({', '.join(UNITS['rate'])}) for "
                       f"velocity mode or a current ({', '.join(UNITS['current'])}) for current mode")
        fac = {"command": _unit(p, "command", cmd_spec, dim, ("unit", "scale"))}
        for key, d in (("velocity", "rate"), ("current", "current")):
            spec = c.get(key, {})
            if not isinstance(spec, dict):
                raise _err(p, f"columns.{key}", "needed: {unit: ...}")
            fac[key] = _unit(p, key, spec, d, ("unit", "scale"))
        for i, w in enumerate(wheels):
            if not isinstance(w, dict) or set(w) != {"command", "velocity", "current"}:
                raise _err(p, f"columns.wheels[{i}]", "needs exactly command, velocity, current")
            for key, d in (("command", dim), ("velocity", "rate"), ("current", "current")):
                m.quantities[f"{key}{i + 1}"] = Quantity(
                    _names(p, f"columns.wheels[{i}].{key}", w[key], 1), fac[key], d)
    used: dict[str, str] = {}
    for key, q in m.quantities.items():
        for col in q.columns:
            if col in used:
                raise _err(p, f"columns.{key}", f"column {col!r} is already named for {used[col]}")
            used[col] = key
    return m


def _split(line: str, delimiter):
    return [f.strip() for f in (line.split() if delimiter is None else line.split(delimiter))]


def read_mapped(path, m: ColumnMap, error):
    """The log as (identify's column names, data in SI, the file line of each row).
    ``error(file, reason, line, column)`` builds the exception to raise (logs.LogError)."""
    p = Path(path)
    text = p.read_text(encoding="utf-8-sig")                   # (a spreadsheet's BOM)
    lines = [s[:-1] if s.endswith("\r") else s for s in text.split("\n")]
    skip = (lambda s: not s.strip() or (m.comment is not None and s.lstrip().startswith(m.comment)))
    k = 0
    while k < len(lines) and skip(lines[k]):
        k += 1
    if k == len(lines):
        raise error(p, "no header line (the file is empty or all comments)", None, None)
    header = _split(lines[k], m.delimiter)
    header_line = k + 1
    need = [c for q in m.quantities.values() for c in q.columns]
    for c in need:
        if header.count(c) > 1:
            raise error(p, f"column {c!r}, which the column map names, is in the header twice",
                        header_line, None)
    for c in need:
        if c not in header:
            close = [h for h in header if h.lower() == c.lower()]
            hint = f" (the header has {close[0]!r})" if close else ""
            if not close and all(_is_number(h) for h in header):
                hint = " (the first line that is not a comment looks like data: is the header commented out?)"
            raise error(p, f"missing column {c!r} named by the column map {m.source}{hint}",
                        header_line, None)
    idx = [header.index(c) for c in need]
    rows, where = [], []
    for j in range(k + 1, len(lines)):
        s = lines[j]
        if skip(s):
            continue
        f = _split(s, m.delimiter)
        if len(f) != len(header):
            raise error(p, f"malformed row: {len(f)} fields, the header has {len(header)} "
                           "(a truncated or joined row, or another delimiter?)", j + 1, None)
        vals = []
        for i, col in zip(idx, need):
            try:
                vals.append(float(f[i]))
            except ValueError:
                raise error(p, f"malformed row: {f[i]!r} is not a number", j + 1, col) from None
        rows.append(vals)
        where.append(j + 1)
    if not rows:
        raise error(p, "no data rows (the file has only a header)", header_line + 1, None)
    raw = np.array(rows, dtype=float)
    bad = ~np.isfinite(raw)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise error(p, f"value is {raw[r, c]} (not a finite number)", where[r], need[c])
    cols: dict[str, np.ndarray] = {}
    pos = 0
    for key, q in m.quantities.items():
        block = raw[:, pos:pos + len(q.columns)] * q.factor
        pos += len(q.columns)
        cols[key] = block
    if m.level == "spacecraft" and m.attitude_form != "mrp":
        norm = np.linalg.norm(cols["attitude"], axis=1)
        bad = np.flatnonzero(np.abs(norm - 1.0) > 1e-2)
        if bad.size:
            r = int(bad[0])
            raise error(p, f"the attitude quaternion has norm {norm[r]:.6g}, not 1 (within 1e-2): "
                           "are these the quaternion's columns?", where[r], m.quantities["attitude"].columns[0])
    names, data = _to_identify(m, cols)
    return names, data, np.array(where)


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def quaternion_to_mrp(beta: np.ndarray) -> np.ndarray:
    """(n, 4) Euler parameters, scalar first, -> (n, 3) MRP of the same rotation, short way
    (|σ| <= 1): σ = β_vec / (1 + β0) after making β0 >= 0. Rows are normalised first."""
    b = beta / np.linalg.norm(beta, axis=1)[:, None]
    b = np.where(b[:, :1] < 0.0, -b, b)
    return b[:, 1:] / (1.0 + b[:, :1])


def _to_identify(m: ColumnMap, cols):
    names = ["time_s"]
    parts = [cols["time"]]
    if m.level == "spacecraft":
        n = cols["wheel_speed"].shape[1]
        names += ["wx_rad_s", "wy_rad_s", "wz_rad_s"]
        parts.append(cols["body_rate"])
        a = cols["attitude"]
        if m.attitude_form == "mrp":
            s = a.copy()
            ss = np.einsum("ij,ij->i", s, s)
            s = np.where((ss > 1.0)[:, None], -s / np.maximum(ss, 1e-300)[:, None], s)
        else:
            beta = a if m.attitude_form == "quaternion_scalar_first" else a[:, [3, 0, 1, 2]]
            s = quaternion_to_mrp(beta)
        if m.attitude_rotation == "NB":
            s = -s
        names += ["mrp1", "mrp2", "mrp3"]
        parts.append(s)
        names += [f"Omega{i}_rad_s" for i in range(1, n + 1)] + [f"u{i}_Nm" for i in range(1, n + 1)]
        parts += [cols["wheel_speed"], cols["wheel_torque"]]
        if "position" in cols:
            names += ["r_x_m", "r_y_m", "r_z_m"]
            parts.append(cols["position"])
    else:
        i = 1
        while f"command{i}" in cols:
            mode = "cmd_velocity_rad_s" if m.quantities[f"command{i}"].dimension == "rate" else "cmd_current_A"
            names += [f"rw{i}_{mode}", f"rw{i}_velocity_rad_s", f"rw{i}_current_A"]
            parts += [cols[f"command{i}"], cols[f"velocity{i}"], cols[f"current{i}"]]
            i += 1
    return names, np.column_stack(parts)


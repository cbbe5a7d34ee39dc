"""Checks of the ground tools' command-line values, after argparse and before any work.

Each returns None when the value is usable, else ``"--flag: reason"``: the commands print it
as ``error: ...`` and exit 2 (a careless command line is a one-line refusal, not a traceback
or a run that diverges later and blames something else). See docs/reliability-inputs.md.
"""
from __future__ import annotations

import math
import os
import socket
import stat
from pathlib import Path


def out_dir(flag: str, value) -> str | None:
    """An output folder: created if missing; refused when it names an existing non-folder."""
    if value is None:
        return None
    p = Path(value)
    if p.exists() and not p.is_dir():
        return f"{flag}: {p} exists and is not a folder (the output is a folder of files)"
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                return f"{flag}: {parent} is not a folder"
            break
    return None


def number(flag: str, value, *, gt: float | None = None, ge: float | None = None,
           le: float | None = None) -> str | None:
    if value is None:
        return None
    if not math.isfinite(value):
        return f"{flag}: must be a finite number, got {value}"
    if gt is not None and not value > gt:
        return f"{flag}: must be > {gt:g}, got {value:g}"
    if ge is not None and not value >= ge:
        return f"{flag}: must be >= {ge:g}, got {value:g}"
    if le is not None and not value <= le:
        return f"{flag}: must be <= {le:g}, got {value:g}"
    return None


def host_port(flag: str, value, resolve: bool = True) -> str | None:
    """HOST:PORT with a port 1..65535 and (resolve) a host the resolver knows."""
    if value is None:
        return None
    host, sep, port = str(value).rpartition(":")
    if not sep or not host:
        return f"{flag}: expected HOST:PORT, got {value!r}"
    try:
        p = int(port)
    except ValueError:
        return f"{flag}: the port {port!r} is not a number (expected HOST:PORT)"
    if not 1 <= p <= 65535:
        return f"{flag}: the port must be 1..65535, got {p}"
    if resolve:
        try:
            socket.getaddrinfo(host, p, socket.AF_INET, socket.SOCK_DGRAM)
        except (socket.gaierror, UnicodeError) as e:
            return f"{flag}: cannot resolve host {host!r} ({e})"
    return None


def input_file(flag: str, value) -> str | None:
    """A file to read: it must exist and be a regular file (not /dev/zero, a pipe, a folder).
    Names (a shipped scenario, "builtin") without a path separator or suffix are not files."""
    if value is None:
        return None
    p = Path(value)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        return None                  # the loader names a missing file (or resolves a name)
    except OSError as e:
        return f"{flag}: {p}: cannot read: {e.strerror}"
    if not stat.S_ISREG(st.st_mode):
        kind = "a folder" if stat.S_ISDIR(st.st_mode) else "a device or pipe"
        return f"{flag}: {p} is {kind}, not a file"
    return None


def first(*problems) -> str | None:
    for p in problems:
        if p is not None:
            return p
    return None


def run_args(args) -> str | None:
    """``groundsim run``'s values."""
    return first(
        out_dir("--out", args.out),
        None if args.seed >= 0 else f"--seed: must be >= 0 (a noise generator seed), got {args.seed}",
        number("--takeover-s", args.takeover_s, ge=0.0),
        number("--speed-filter-s", args.speed_filter_s, ge=0.0),
        number("--live-rate", args.live_rate, gt=0.0),
        host_port("--flight", args.flight),
        None if args.flight is None or args.key_file else
        "--key-file: --flight needs the link's pre-shared key (--key-file FILE)",
        host_port("--listen", args.listen),
        host_port("--live", args.live),
        input_file("--scenario", args.scenario),
        input_file("--emulator", args.emulator),
        input_file("--wheel-model", args.wheel_model),
        input_file("--key-file", args.key_file),
    )


def scheduler_reachable(flag: str, value, timeout_s: float = 5.0) -> str | None:
    """A Dask scheduler address tcp://HOST:PORT that accepts a TCP connection now (refused or
    silent: one line at once, not Dask's 30 s connect timeout and its traceback)."""
    if value is None or value == "jobqueue":
        return None
    scheme, sep, rest = str(value).partition("://")
    if not sep or scheme != "tcp":
        return f"{flag}: expected tcp://HOST:PORT or jobqueue, got {value!r}"
    bad = host_port(flag, rest)
    if bad is not None:
        return bad
    host, _, port = rest.rpartition(":")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as e:
        why = "connection refused" if isinstance(e, ConnectionRefusedError) else (e.strerror or str(e) or "timed out")
        return f"{flag}: no Dask scheduler at {value} ({why})"
    return None


MAX_WINDOW_S = 3600.0        # identify --window-s: longer than any log's useful window


def identify_args(a) -> str | None:
    """``groundsim identify``'s values."""
    return first(
        out_dir("--out", a.out),
        input_file("LOG", a.log),
        input_file("--model", a.model),
        input_file("--columns", a.columns),
        None if a.screen_samples >= 1 else f"--screen-samples: must be >= 1, got {a.screen_samples}",
        number("--window-s", a.window_s, gt=0.0, le=MAX_WINDOW_S),
        number("--bic-threshold", a.bic_threshold, ge=0.0),
    )

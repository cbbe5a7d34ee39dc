"""The Python half of ``tools/install-target`` (run with the installed venv's interpreter, as a
script of the checkout: ``tools/`` is not part of the installed distribution).

``python tools/target_check.py SUBCOMMAND``:

- ``install-config SRC DST --etc DIR --state-dir DIR [--user NAME]``: writes the shipped config to
  DST (0644) unless DST exists (a lab's edits are kept), with /etc/flightsw and
  /var/lib/flightsw replaced by DIR when they differ; creates the link key it names (0600,
  owned by NAME when that account exists) unless it exists.
- ``render-unit SRC DST --prefix DIR --etc DIR``: the unit with ExecStart= and --config pointing
  at this install.
- ``warm-up [--config FILE]``: compiles every kernel of FILE's tasks (default: the shipped
  config/flightsw.yaml's) into ``$NUMBA_CACHE_DIR`` (the service's own warm-up,
  :func:`flightsw.warmup.warm_up`; with real drives configured, also as with
  ``can.interface: rwhil-emulated``, so that the emulated dry run starts from the cache too) and prints :func:`flightsw.jitstats.summary`
  as JSON. ``warm-up --expect-cached`` exits 1 when anything was compiled (the cache did not
  serve a fresh process, as the service's first start would be).
- ``bench --config FILE [--user NAME]``: is the machine ready for the bench? The CAN interface
  (SocketCAN channel exists and is up), real-time scheduling at the configured priority with
  the unit's limits and no capability (tried in a child process as NAME), mlockall, and the
  kernel's RT throttling. Prints one ``ok`` / ``FAILED`` line each, with the fix; exit 0 all ok,
  3 something failed (the install itself is complete).

Targets (the aarch64 resolution test reads this table): JetPack release, Ubuntu, its glibc
(manylinux tag the wheels must carry) and the Python the installer uses there.
"""
from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import json
import os
import pwd
import resource
import sys
from pathlib import Path

# (name, ubuntu, glibc (major, minor), python the installer uses, how it gets it)
TARGETS = (
    ("JetPack 4.6 (L4T R32)", "18.04", (2, 27), "3.12", "uv (system python3 is 3.6)"),
    ("JetPack 5.1 (L4T R35)", "20.04", (2, 31), "3.12", "uv (system python3 is 3.8)"),
    ("JetPack 6 (L4T R36)", "22.04", (2, 35), "3.10", "distribution python3 3.10 + python3-venv"),
)
UV_PYTHON = "3.12"          # the version tools/install-target asks uv for (keep equal to its UV_PYTHON)
UNIT_LIMIT_RTPRIO = 90      # deploy/flightsw.service LimitRTPRIO=
DEFAULT_ETC = "/etc/flightsw"
DEFAULT_STATE = "/var/lib/flightsw"
DEFAULT_PREFIX = "/opt/rwhil"


def _account(name: str | None):
    if not name:
        return None
    try:
        return pwd.getpwnam(name)
    except KeyError:
        return None


# ---- install-config / render-unit -------------------------------------------------------------

def install_config(src: Path, dst: Path, etc: str, state: str, user: str | None) -> int:
    from flightsw.config import ConfigError, load_flight_config
    from flightsw.link.auth import write_key_file
    if dst.exists():
        print(f"config: {dst} exists, kept as it is (the shipped one is {src})")
    else:
        text = src.read_text()
        if etc.rstrip("/") != DEFAULT_ETC:
            text = text.replace(DEFAULT_ETC + "/", etc.rstrip("/") + "/")
        if state.rstrip("/") != DEFAULT_STATE:
            text = text.replace(DEFAULT_STATE + "/", state.rstrip("/") + "/")
        dst.parent.mkdir(parents=True, exist_ok=True)
        tmp = dst.with_name(dst.name + ".tmp")
        tmp.write_text(text)
        tmp.chmod(0o644)
        tmp.replace(dst)
        print(f"config: installed {dst} (from {src})")
    try:
        cfg = load_flight_config(dst)
    except ConfigError:
        return 0                     # check-config reports it, with file, key and reason
    key = cfg.link.key_file
    if key and not Path(key).exists():         # link_in needs it (enabled or named by a rate group)
        Path(key).parent.mkdir(parents=True, exist_ok=True)
        write_key_file(key)
        acct = _account(user)
        if acct is not None and os.geteuid() == 0:
            os.chown(key, acct.pw_uid, acct.pw_gid)
        print(f"link key: generated {key} (mode 0600{', owner ' + user if acct else ''}); copy it to the "
              f"ground computer over a secure channel (scp) and keep it 0600 there")
    elif key:
        print(f"link key: {key} exists, kept")
    return 0


def render_unit(src: Path, dst: Path, prefix: str, etc: str) -> int:
    text = src.read_text()
    text = text.replace(DEFAULT_PREFIX + "/.venv/", prefix.rstrip("/") + "/.venv/")
    text = text.replace(DEFAULT_PREFIX + "/deploy/", prefix.rstrip("/") + "/deploy/")
    text = text.replace("--config " + DEFAULT_ETC + "/", "--config " + etc.rstrip("/") + "/")
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text(text)
    dst.chmod(0o644)
    return 0


# ---- warm-up -------------------------------------------------------------------------------------

def warm_up(expect_cached: bool, config: str | None = None) -> int:
    import flightsw
    from flightsw import jitstats
    from flightsw.config import load_flight_config
    from flightsw.warmup import warm_up as service_warm_up
    # numba keys its cache by the source file's path: the kernels must be those the service
    # imports (the venv's site-packages), not a checkout that happens to be the current directory
    if not Path(flightsw.__file__).resolve().is_relative_to(Path(sys.prefix).resolve()):
        print(f"FAILED: flightsw imported from {flightsw.__file__}, not from this venv ({sys.prefix}): "
              f"run from another directory", file=sys.stderr)
        return 1
    cfg = load_flight_config(config or str(Path(__file__).resolve().parents[1] / "config" / "flightsw.yaml"))
    seconds = service_warm_up(cfg)
    from flightsw import canbus
    from flightsw.config import EMULATED_INTERFACES
    if cfg.can.interface not in EMULATED_INTERFACES and canbus.interface_class("rwhil-emulated") is not None:
        # the same install also runs with emulated drives (``can.interface: rwhil-emulated``, the
        # dry run without hardware): the cache holds their physics kernels too
        import dataclasses
        seconds += service_warm_up(dataclasses.replace(
            cfg, can=dataclasses.replace(cfg.can, interface="rwhil-emulated", options={"truth": "builtin"})))
    s = jitstats.summary()
    s["warm_up_s"] = round(seconds, 3)
    print(json.dumps(s))
    if expect_cached and s["compiled"]:
        print(f"FAILED: numba cache: a fresh process compiled {s['compiled']} kernel(s) again "
              f"({', '.join(s['compiled_functions'])}) although the cache in {s['cache_dir']} was just "
              f"filled: the service would compile at every start", file=sys.stderr)
        return 1
    return 0


# ---- bench readiness ------------------------------------------------------------------------------

def _try_realtime(priority: int, user: str | None) -> dict:
    """In a child: the unit's limits, the service account, no capability; then SCHED_FIFO and
    mlockall as the service does them. Returns what happened."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                                  # child: never returns
        os.close(r)
        out: dict = {}
        try:
            try:
                resource.setrlimit(resource.RLIMIT_RTPRIO, (UNIT_LIMIT_RTPRIO, UNIT_LIMIT_RTPRIO))
                resource.setrlimit(resource.RLIMIT_MEMLOCK, (resource.RLIM_INFINITY, resource.RLIM_INFINITY))
                out["limits"] = "unit"
            except (ValueError, OSError) as e:
                out["limits"] = f"inherited (cannot raise them here: {e})"
            acct = _account(user)
            if acct is not None and os.geteuid() == 0 and out["limits"] == "unit":
                os.setgroups([])
                os.setgid(acct.pw_gid)
                os.setuid(acct.pw_uid)          # drops every capability
                out["as"] = user
            else:
                out["as"] = pwd.getpwuid(os.geteuid()).pw_name
            out["rtprio_limit"] = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
                out["fifo"] = "ok"
            except OSError as e:
                out["fifo"] = os.strerror(e.errno)
            libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
            out["mlockall"] = "ok" if libc.mlockall(1 | 2) == 0 else os.strerror(ctypes.get_errno())
        except BaseException as e:             # noqa: BLE001 - reported to the parent
            out["error"] = repr(e)
        os.write(w, json.dumps(out).encode())
        os._exit(0)
    os.close(w)
    data = b""
    while chunk := os.read(r, 4096):
        data += chunk
    os.close(r)
    os.waitpid(pid, 0)
    return json.loads(data or b"{}")


def bench(config: str, user: str | None) -> int:
    from flightsw.config import ConfigError, load_flight_config
    from flightsw.wheels_cli import bus_description, can_interface_problem
    try:
        cfg = load_flight_config(config)
    except ConfigError as e:
        print(f"FAILED: config: {e}")
        return 3
    failed = 0

    def report(ok: bool, what: str, text: str) -> None:
        nonlocal failed
        failed += not ok
        print(f"{'ok    ' if ok else 'FAILED'}  {what}: {text}")

    c = cfg.can
    from flightsw.config import EMULATED_INTERFACES
    if c.interface in EMULATED_INTERFACES:
        report(True, "CAN", f"{bus_description(cfg)}: nothing to check")
    else:
        problem = can_interface_problem(c.interface, c.channel, c.bitrate)
        report(problem is None, "CAN", problem or f"{bus_description(cfg)}; first check: "
               f"flightsw wheels scan --config {config}")

    s = cfg.scheduler
    try:
        throttle = int(Path("/proc/sys/kernel/sched_rt_runtime_us").read_text())
    except (OSError, ValueError):
        throttle = None
    if throttle == 0:
        report(False, "RT throttling", "kernel.sched_rt_runtime_us = 0: real-time tasks get no CPU time; "
               "set it back to 950000 (sysctl -w kernel.sched_rt_runtime_us=950000)")
    elif throttle is not None:
        report(True, "RT throttling", f"kernel.sched_rt_runtime_us = {throttle}"
               + (" (unlimited: a runaway loop can hang the board; 950000 keeps 5 % for the OS)"
                  if throttle < 0 else ""))
    if s.policy == "fifo" or s.mlockall:
        rt = _try_realtime(s.priority, user)
        if rt.get("limits") == "unit":
            who = (f"as {rt.get('as')} with the unit's limits (LimitRTPRIO={UNIT_LIMIT_RTPRIO}, "
                   f"LimitMEMLOCK=infinity) and no capability")
        else:
            who = f"as {rt.get('as')} with its own limits (RLIMIT_RTPRIO {rt.get('rtprio_limit')}) and capabilities"
        if "error" in rt:
            report(False, "real-time", f"could not test: {rt['error']}")
        if s.policy == "fifo" and "fifo" in rt:
            if rt["fifo"] == "ok":
                report(True, "real-time", f"SCHED_FIFO {s.priority} works {who}")
            else:
                report(False, "real-time", f"no RT limits: SCHED_FIFO {s.priority} refused {who}: {rt['fifo']}. "
                       f"The unit grants LimitRTPRIO={UNIT_LIMIT_RTPRIO}; by hand use `ulimit -r "
                       f"{UNIT_LIMIT_RTPRIO}` (root) or /etc/security/limits.d; a kernel with "
                       f"CONFIG_RT_GROUP_SCHED also needs a cpu.rt_runtime_us budget for the service's cgroup")
        if s.mlockall and "mlockall" in rt:
            report(rt["mlockall"] == "ok", "mlockall",
                   f"works {who}" if rt["mlockall"] == "ok" else
                   f"refused {who}: {rt['mlockall']}; the unit grants LimitMEMLOCK=infinity")
        if rt.get("limits", "").startswith("inherited"):
            print(f"note    real-time: the unit's limits could not be tried on this machine ({rt['limits']}; "
                  f"raising a hard limit needs CAP_SYS_RESOURCE): the lines above are for the installing user")
    return 3 if failed else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python tools/target_check.py")
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("install-config")
    a.add_argument("src", type=Path)
    a.add_argument("dst", type=Path)
    a.add_argument("--etc", default=DEFAULT_ETC)
    a.add_argument("--state-dir", default=DEFAULT_STATE)
    a.add_argument("--user")
    b = sub.add_parser("render-unit")
    b.add_argument("src", type=Path)
    b.add_argument("dst", type=Path)
    b.add_argument("--prefix", default=DEFAULT_PREFIX)
    b.add_argument("--etc", default=DEFAULT_ETC)
    w = sub.add_parser("warm-up")
    w.add_argument("--expect-cached", action="store_true")
    w.add_argument("--config", help="the service's YAML file (default: the shipped config/flightsw.yaml)")
    c = sub.add_parser("bench")
    c.add_argument("--config", required=True)
    c.add_argument("--user")
    args = ap.parse_args(argv)
    if args.cmd == "install-config":
        return install_config(args.src, args.dst, args.etc, args.state_dir, args.user)
    if args.cmd == "render-unit":
        return render_unit(args.src, args.dst, args.prefix, args.etc)
    if args.cmd == "warm-up":
        return warm_up(args.expect_cached, args.config)
    return bench(args.config, args.user)


if __name__ == "__main__":
    sys.exit(main())

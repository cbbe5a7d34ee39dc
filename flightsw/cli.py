"""`flightsw` command line: run | check-config | bench NAME | wheels scan|test.

Each subcommand lives in its own module and is imported only when asked for, so that
``flightsw check-config`` stays fast and a missing optional piece cannot break the others.
"""
from __future__ import annotations

import argparse
import difflib
import importlib
import sys

# subcommand -> "module:function"; the function takes argv (list[str]) and returns an exit code.
SUBCOMMANDS = {
    "run": ("flightsw.service:main", "run the flight service (what systemd starts)"),
    "check-config": ("flightsw.cli:check_config_main", "validate a config file (exit 0 good, 2 bad)"),
    "bench": ("flightsw.bench:main", "benchmarks: scheduler | wheels | controller | cycle (JSON)"),
    "wheels": ("flightsw.wheels_cli:main", "bench tools for the drives: scan | test"),
}


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """The help style of every ``flightsw`` and ``groundsim`` subcommand: each option's help
    ends with its default (argparse's ArgumentDefaultsHelpFormatter), except where the help
    already states it or there is none to state (no value, a flag that is off)."""

    def _get_help_string(self, action):
        h = action.help or ""
        if "default" in h.lower() or any(action.default is v for v in (None, False, argparse.SUPPRESS)):
            return h
        return super()._get_help_string(action)


def check_config_main(argv: list[str]) -> int:
    """Validate a config as the service would take it (exit 0 good, 2 bad); warnings on stderr.

    Beyond the schema: an empty file and an unstated hardware choice are errors; the link's key
    file must exist, parse and be closed to group/others; ``allow_sources`` must resolve. The
    hardware is announced (EMULATED when a virtual bus or the emulated drives run); the CAN
    interface must be one python-can has here, and checks its own options (an emulator truth file). A loop CPU
    outside this process's allowed set (``os.sched_getaffinity``) is a warning: the service
    refuses to start with it in the same environment (a systemd unit's ``CPUAffinity=`` must
    include it).
    """
    from flightsw.config import ConfigError, emulated_hardware, load_flight_config, runs_wheels

    ap = argparse.ArgumentParser(prog="flightsw check-config", formatter_class=HelpFormatter,
                                 description="Validate a flight config as the service would take it.")
    ap.add_argument("file", help="the flight config YAML (e.g. config/flightsw.yaml)")
    args = ap.parse_args(argv)
    try:
        cfg = load_flight_config(args.file, require_hardware=True)
        _check_link(cfg, args.file)
        if runs_wheels(cfg):
            from can.interfaces import BACKENDS

            from flightsw import canbus
            if canbus.interface_class(cfg.can.interface) is None:
                known = ", ".join(sorted(BACKENDS))
                raise ConfigError(args.file, "can.interface",
                                  f"python-can cannot load an interface {cfg.can.interface!r} here (not one "
                                  f"of its own nor of an installed plugin, or its module does not import; "
                                  f"named: {known})")
            canbus.check_options(cfg.can, cfg.wheels.node_ids)     # e.g. an emulator truth file's errors
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    import os
    aff = cfg.scheduler.cpu_affinity
    if aff and hasattr(os, "sched_getaffinity"):
        allowed = os.sched_getaffinity(0)
        outside = sorted(set(aff) - allowed)
        if outside:
            print(f"warning: {args.file}: scheduler.cpu_affinity: CPU {outside} is outside this process's "
                  f"allowed set {sorted(allowed)}; the service refuses to start with it there "
                  f"(a systemd unit's CPUAffinity= must include it)", file=sys.stderr)
    n = len(cfg.controller.spin_axes)
    print(f"{args.file}: ok ({n} wheels, base period {cfg.scheduler.base_period_s * 1e3:g} ms, "
          f"{len(cfg.scheduler.rate_groups)} rate groups, clock {cfg.scheduler.clock})")
    emu = emulated_hardware(cfg)
    if emu is not None:
        print(f"hardware: EMULATED: {emu}")
    elif runs_wheels(cfg):
        print(f"hardware: real drives on {cfg.can.interface}:{cfg.can.channel}")
    else:
        print("hardware: none (no wheels task)")
    return 0


def _check_link(cfg, file) -> None:
    """Key file and allow-list of a config whose rate groups run the link (ConfigError)."""
    from flightsw.config import ConfigError
    link_tasks = {"link_in", "link_out"}
    if not (cfg.link.enabled or any(link_tasks & set(g.tasks) for g in cfg.scheduler.rate_groups)):
        return
    if not cfg.link.key_file:
        raise ConfigError(file, "link.key_file", "required when link tasks are configured")
    from flightsw.link.auth import load_key_file
    try:
        load_key_file(cfg.link.key_file)          # exists, closed to group/others, parses
    except ConfigError as e:
        raise ConfigError(file, "link.key_file", f"{cfg.link.key_file}: {e.reason}") from None
    from flightsw.link.udp import _parse_sources
    try:
        _parse_sources(cfg.link.allow_sources)
    except ValueError as e:
        raise ConfigError(file, "link.allow_sources", str(e)) from None


def dispatch(prog: str, table: dict, argv: list[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in table:
        print(f"usage: {prog} COMMAND [options]\n\ncommands:")
        for name, (_, helptext) in table.items():
            print(f"  {name:<14} {helptext}")
        print(f"\n'{prog} COMMAND --help' shows a command's options and their defaults.")
        if argv and argv[0] not in ("-h", "--help"):
            near = difflib.get_close_matches(argv[0], list(table), n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            print(f"\n{prog}: unknown command {argv[0]!r}{hint}", file=sys.stderr)
            return 2
        return 0 if argv else 2
    target, _ = table[argv[0]]
    mod_name, func_name = target.split(":")
    func = getattr(importlib.import_module(mod_name), func_name)
    return int(func(argv[1:]) or 0)


def main(argv: list[str] | None = None) -> int:
    return dispatch("flightsw", SUBCOMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())

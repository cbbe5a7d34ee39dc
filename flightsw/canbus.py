"""The wheels' CAN bus, opened by its python-can interface name (``cfg.can``), and nothing else.

The flight names an interface (``socketcan`` on the Jetson, a USB adapter's backend, python-can's
``virtual``, python-can-remote's ``remote``, or an interface plugin such as ``rwhil-emulated``,
the emulated drives of the simulation side) and passes ``can.options`` to it as keyword
arguments; it imports no interface itself. What the drives are is the bus's business.

One contract beyond python-can's, looked up on the bus object and the interface class, never
imported: a bus whose devices run in this process (an emulated bus) offers
``start_devices(clock, node_ids)``, which returns those devices, to be pumped while the drives
come up (``poll()``), stepped right after the wheel task (``step(t_s)``, ``name``) and closed
after the bus (``close()``). Its class may offer ``check_options(node_ids, **options)`` (raise
ConfigError; ``flightsw check-config``) and ``warm_kernels()`` (the warm-up). A real bus has
none of these, and nothing changes for it.
"""
from __future__ import annotations

import importlib


def bus_kwargs(c) -> dict:
    """``can.Bus`` keyword arguments of ``c`` (a CanConfig) beside the interface name."""
    kwargs = {"channel": c.channel}
    if c.interface != "virtual":
        kwargs["bitrate"] = c.bitrate
    kwargs.update(c.options)
    return kwargs


def open_bus(c):
    """``can.Bus`` as ``c`` (a CanConfig) names it."""
    import can
    return can.Bus(interface=c.interface, **bus_kwargs(c))


def interface_class(name: str):
    """The class python-can opens for interface ``name`` (its own or a plugin's), or None when
    no installed package provides it."""
    from can.interfaces import BACKENDS
    entry = BACKENDS.get(name)
    if entry is None:
        return None
    module, cls = entry
    try:
        return getattr(importlib.import_module(module), cls)
    except ImportError:
        return None


def check_options(c, node_ids) -> None:
    """The interface's own check of ``c.options`` (ConfigError), where it has one."""
    check = getattr(interface_class(c.interface), "check_options", None)
    if check is not None:
        check(node_ids, **c.options)


def warm_kernels(c) -> None:
    """The interface's kernels compiled (or loaded), where it has any (an emulated bus)."""
    warm = getattr(interface_class(c.interface), "warm_kernels", None)
    if warm is not None:
        warm()


def start_devices(bus, clock, node_ids):
    """The devices ``bus`` runs in this process on ``clock`` (None for a real bus)."""
    start = getattr(bus, "start_devices", None)
    return start(clock, node_ids) if start is not None else None

"""``interface="rwhil-emulated"``: a python-can bus with emulated EPOS4 drives on it.

Registered as a python-can interface plugin (pyproject.toml, ``can.interface`` entry points),
so the flight opens it by name, the way it opens ``socketcan``, and imports nothing of the
emulator: ``can.interface: rwhil-emulated`` in its config, with the drives' truth as the
interface's keyword argument ``truth`` (``can.options.truth``: ``builtin``, the EC 60 flat
preset, or an emulator truth YAML; :mod:`truth`) and, optionally, ``transport`` (``inproc``, the
default: :mod:`inproc_bus`; ``virtual``: python-can's virtual bus).

The bus itself is an :class:`InProcessBus` (the master's end of the channel). The drives run
in the flight's process, on the flight's clock and nodes, so they start when the flight hands
those over: :meth:`EmulatedBus.start_devices` opens the drives' own end of the channel and
returns the :class:`Epos4Emulator` serving it (``poll()``, ``step(t_s)``, ``close()``; the
flight pumps it during bring-up and steps it after its wheel task, as it does nothing else).
:meth:`EmulatedBus.check_options` checks ``truth`` without opening anything (``flightsw
check-config``); :meth:`EmulatedBus.warm_kernels` compiles the drives' kernels (the flight's
warm-up).
"""
from __future__ import annotations

from typing import Optional

from can.interfaces.virtual import VirtualBus

from flightsw.configschema import ConfigError
from ground.drives.epos4.inproc_bus import InProcessBus

BUILTIN = "builtin"
# the channel under the drives and the master: rwhil_inproc (the default, as the SIL runs) or
# python-can's own virtual bus (its per-receiver deepcopy included: what the driver benchmark
# has always measured against)
TRANSPORTS = {"inproc": InProcessBus, "virtual": VirtualBus}


class _Drives:
    """The emulated drives behind a bus of this process (mixed into the transport's class)."""

    truth: str
    devices: Optional[object]

    @staticmethod
    def check_options(node_ids, truth: str = BUILTIN, transport: str = "inproc", **_ignored) -> None:
        """Raise ConfigError when ``truth`` is not a valid truth file for ``node_ids`` or
        ``transport`` is not one of :data:`TRANSPORTS`."""
        if transport not in TRANSPORTS:
            raise ConfigError(None, "can.options.transport",
                              f"must be one of {sorted(TRANSPORTS)}, got {transport!r}")
        if truth != BUILTIN:
            from ground.drives.epos4.truth import load_truth
            load_truth(truth, node_ids)

    def start_devices(self, clock, node_ids):
        """The emulated drives ``node_ids`` on this channel, on ``clock`` (once per bus); a
        truth file's errors raise ConfigError before the drives' end of the channel opens."""
        if self.devices is not None:
            raise RuntimeError("the emulated drives of this bus already run")
        from ground.drives.epos4.emulator import Epos4Emulator
        self.check_options(node_ids, self.truth)
        ebus = self._transport(channel=self.channel_id)
        try:
            if self.truth == BUILTIN:
                self.devices = Epos4Emulator.builtin(ebus, node_ids, clock)
            else:
                self.devices = Epos4Emulator.from_file(ebus, node_ids, clock, self.truth)
        except BaseException:
            ebus.shutdown()
            raise
        return self.devices


class EmulatedBus(_Drives, InProcessBus):
    """The master's end of an in-process channel whose drives are emulated (module docstring).
    ``transport="virtual"`` gives the same on python-can's virtual bus (an instance of
    :class:`EmulatedVirtualBus`)."""

    _transport = InProcessBus

    def __new__(cls, channel: str = "rwhil", truth: str = BUILTIN, transport: str = "inproc", **kwargs):
        if cls is EmulatedBus and transport == "virtual":
            return EmulatedVirtualBus(channel=channel, truth=truth, **kwargs)
        return super().__new__(cls)

    def __init__(self, channel: str = "rwhil", truth: str = BUILTIN, transport: str = "inproc", **kwargs):
        if transport not in TRANSPORTS:
            raise ValueError(f"rwhil-emulated: transport must be one of {sorted(TRANSPORTS)}, got {transport!r}")
        super().__init__(channel=channel, **kwargs)
        self.channel_info = f"rwhil emulated EPOS4 drives, channel {channel!r}"
        self.truth = truth
        self.devices = None

    @staticmethod
    def warm_kernels() -> None:
        """Compile (or load) the drives' physics, readout and advance kernels (called by the
        flight's warm-up when its bus is this interface)."""
        import numpy as np

        from ground.drives.epos4.physics import WheelAdvance, WheelPhysics, WheelTruth
        from ground.drives.epos4.readouts import ReadoutTable
        ph = WheelPhysics(WheelTruth.ec60_flat())
        ph.set_command("velocity", 10.0)
        ph.advance(0.01)
        _ = (ph.speed_rad_s, ph.measured_speed_rad_s, ph.hall_speed_rad_s, ph.current_A)
        ReadoutTable([ph]).read()                       # the drive's readouts
        WheelAdvance([ph], [np.zeros(1)]).run(0.01)     # its advance with 0x6064's increments


class EmulatedVirtualBus(_Drives, VirtualBus):
    """:class:`EmulatedBus` on python-can's virtual bus (``transport="virtual"``)."""

    _transport = VirtualBus

    def __init__(self, channel: str = "rwhil", truth: str = BUILTIN, **kwargs):
        super().__init__(channel=channel, **kwargs)
        self.channel_id = channel
        self.truth = truth
        self.devices = None

"""The python-can interface rwhil-emulated (ground/drives/epos4/emulated_bus.py), opened by name
as the flight opens it: the real EPOS4 driver brings the emulated drives up through it and
they answer its SYNCs, on both transports; its option checks; a bad truth file leaves nothing
open on the channel."""
import uuid

import can
import numpy as np
import pytest

from flightsw.clock import ManualClock
from flightsw.configschema import ConfigError
from flightsw.drivers.epos4.driver import Epos4Driver

IDS = (1, 2, 3, 4)


@pytest.mark.parametrize("transport, cls", [("inproc", "EmulatedBus"), ("virtual", "EmulatedVirtualBus")])
def test_the_driver_brings_the_drives_up_through_the_interface(transport, cls):
    clk = ManualClock(0.0)
    bus = can.Bus(interface="rwhil-emulated", channel=f"eb-{uuid.uuid4().hex}", transport=transport)
    assert type(bus).__name__ == cls and isinstance(bus, can.BusABC)
    emu = bus.start_devices(clk, IDS)
    try:
        assert sorted(emu.nodes) == list(IDS)
        drv = Epos4Driver(bus, IDS, clk, pump=emu.poll)
        drv.bring_up()
        drv.cmd[:] = (50.0, -50.0, 50.0, -50.0)
        for k in range(1, 41):                      # 2 s of 50 ms cycles
            clk.t_s = 0.05 * k
            drv.cycle(clk.t_s)
            emu.step(clk.t_s)
        speeds = np.array([emu.speed_rad_s(n) for n in IDS])
        assert np.allclose(speeds, drv.cmd, atol=1.0)      # the drives followed the driver
        assert all(drv.available)
        with pytest.raises(RuntimeError, match="already"):
            bus.start_devices(clk, IDS)
    finally:
        bus.shutdown()
        emu.close()


def test_options_are_checked_without_opening_anything(tmp_path):
    from ground.drives.epos4.emulated_bus import EmulatedBus
    EmulatedBus.check_options(IDS, truth="builtin", transport="virtual")
    with pytest.raises(ConfigError, match="transport"):
        EmulatedBus.check_options(IDS, transport="tcp")
    bad = tmp_path / "truth.yaml"
    bad.write_text("nodes:\n  - {node_id: 9}\n")             # a node the flight does not have
    with pytest.raises(ConfigError, match="node 9 is not on the bus"):
        EmulatedBus.check_options(IDS, truth=str(bad))


def test_a_bad_truth_file_leaves_only_the_masters_end_open(tmp_path):
    from ground.drives.epos4 import inproc_bus
    bad = tmp_path / "truth.yaml"
    bad.write_text("dt_s: -1\n")
    ch = f"eb-{uuid.uuid4().hex}"
    bus = can.Bus(interface="rwhil-emulated", channel=ch, truth=str(bad))
    with pytest.raises(ConfigError, match="dt_s"):
        bus.start_devices(ManualClock(0.0), IDS)
    assert inproc_bus._CHANNELS[ch] == [bus]            # the drives' end never opened
    bus.shutdown()
    assert ch not in inproc_bus._CHANNELS

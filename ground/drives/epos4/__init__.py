"""Emulated EPOS4 drives and their motors (the device side of CANopen; the master is
:mod:`flightsw.drivers.epos4`). The flight reaches them only through python-can: the
interface ``rwhil-emulated`` (:mod:`ground.drives.epos4.emulated_bus`)."""

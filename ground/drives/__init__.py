"""The simulation side of the wheels' CAN bus: emulated devices, the device side of CANopen."""

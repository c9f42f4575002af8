"""The robot's bus: DBC, codec, end-to-end protection, transports, device drivers.

Knows nothing of learning or of the simulator."""

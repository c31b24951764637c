"""Hand backends: the one interface every hand (simulated, serial, plugin) implements."""

from handctl.hardware.base import HandBackend, HandReading, MotorReading

__all__ = ["HandBackend", "HandReading", "MotorReading"]

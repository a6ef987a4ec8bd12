"""Dynamixel XM430-W210-T current-mode driver with an emulated Protocol 2.0 motor bus for tests."""

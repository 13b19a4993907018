"""Devices: camera, rangefinder, phone attitude, HID trigger. Pure Python (no Qt)."""

"""Devices: camera, rangefinder, phone attitude, HID trigger. Pure Python (no Qt).

Open any device with :func:`open_device` (``surveyor.devices.registry``); the interfaces are in
:mod:`surveyor.devices.base`. See ``docs/devices.md``.
"""

from surveyor.devices.registry import open_device, parse_device_url

__all__ = ["open_device", "parse_device_url"]

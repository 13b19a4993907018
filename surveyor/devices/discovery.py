"""What is plugged in: serial ports (incl. Bluetooth SPP), HID devices and cameras (``devices list``)."""

from __future__ import annotations

import glob
import sys
from dataclasses import dataclass


@dataclass(frozen=True)
class Found:
    """One device found: the URL to open it with and a description."""

    kind: str
    url: str
    description: str


def serial_ports() -> list[Found]:
    """Serial and Bluetooth SPP ports (pyserial's enumeration plus ``/dev/rfcomm*``)."""
    from serial.tools import list_ports

    found = [
        Found("rangefinder", f"serial:{port.device}?protocol=…", port.description or "serial port")
        for port in sorted(list_ports.comports(), key=lambda p: p.device)
    ]
    known = {f.url for f in found}
    for path in sorted(glob.glob("/dev/rfcomm*")):  # bound RFCOMM links are not always listed
        url = f"serial:{path}?protocol=…"
        if url not in known:
            found.append(Found("rangefinder", url, "Bluetooth SPP (rfcomm)"))
    return found


def hid_devices() -> list[Found]:
    """HID devices hidapi can see (a shutter remote shows as a keyboard/consumer control)."""
    try:
        import hid
    except ImportError:
        return []
    found: dict[str, Found] = {}
    for info in hid.enumerate():
        url = f"hid:{info['vendor_id']:04x}:{info['product_id']:04x}"
        name = (
            " ".join(filter(None, [info.get("manufacturer_string"), info.get("product_string")]))
            or "HID device"
        )
        found.setdefault(url, Found("trigger", url, f"{name} (usage page 0x{info.get('usage_page', 0):02x})"))
    return sorted(found.values(), key=lambda f: f.url)


def cameras() -> list[Found]:
    """Video devices: ``/dev/video*`` on Linux (no camera is opened); elsewhere the usual indices."""
    if sys.platform.startswith("linux"):
        return [
            Found("camera", f"opencv:{path}", "V4L2 video device")
            for path in sorted(glob.glob("/dev/video*"))
        ]
    return [Found("camera", "opencv:0", "default camera (not probed)")]


class OptionalPackageMissing(RuntimeError):
    """A finder needs an optional extra that is not installed (the message says which)."""


def ble_rangefinders(timeout_s: float = 4.0) -> list[Found]:
    """Bosch GLM and Leica DISTO rangefinders advertising over Bluetooth LE (needs ``bleak``)."""
    try:
        import bleak  # noqa: F401 - optional extra
    except ImportError:
        raise OptionalPackageMissing("not scanned; install the extra: pip install surveyor[ble]") from None
    from surveyor.devices.ble import scan

    found = scan(timeout_s)
    return [Found("rangefinder", f"ble:{addr}?protocol={protocol}", name) for addr, protocol, name in found]

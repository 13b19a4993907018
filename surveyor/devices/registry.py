"""One registry that opens any device from a URL-like string (stored in settings and captures).

::

    camera       opencv:0   opencv:/dev/video2?width=1920&height=1080   file:DIR   virtual:
    rangefinder  serial:/dev/ttyUSB0?protocol=jrt&baud=19200   serial:/dev/rfcomm0?protocol=glm
                 serial:COM7?protocol=disto   ble:AA:BB:CC:DD:EE:FF?protocol=glm|disto
                 keyboard:   virtual:
    phone        phyphox:http://PHONE:8080   sensorlogger:http://0.0.0.0:8000
                 sensorstream:udp://0.0.0.0:5555   file:LOG.csv   virtual:
    trigger      hid:2717:0040   keys:

``open_device(kind, url, **context)`` parses the string, checks its parameters (unknown ones are
an error, so a typo never goes unnoticed) and calls the implementation's factory with the
context: ``clock`` (host clock), and for virtual devices ``operator``
(:class:`~surveyor.devices.virtual.VirtualOperatorPose`), ``building``, ``camera_model``,
``rng``; for phones ``declination_rad`` and ``R_pc`` (camera → phone mount rotation).
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass, field
from urllib.parse import parse_qsl

from surveyor.errors import UserInputError

KINDS = ("camera", "rangefinder", "phone", "trigger")

# kind -> scheme -> "module:factory"; factories take (DeviceURL, **context) and return a device.
# Imported lazily so listing schemes never needs OpenCV, hidapi or pyserial.
SCHEMES: dict[str, dict[str, str]] = {
    "camera": {
        "opencv": "surveyor.devices.camera:open_opencv_camera",
        "file": "surveyor.devices.camera:open_file_camera",
        "virtual": "surveyor.devices.virtual:open_virtual_camera",
    },
    "rangefinder": {
        "serial": "surveyor.devices.rangefinder:open_serial_rangefinder",
        "ble": "surveyor.devices.ble:open_ble_rangefinder",
        "keyboard": "surveyor.devices.rangefinder:open_keyboard_rangefinder",
        "virtual": "surveyor.devices.virtual:open_virtual_rangefinder",
    },
    "phone": {
        "phyphox": "surveyor.devices.phone_phyphox:open_phyphox",
        "sensorlogger": "surveyor.devices.phone_push:open_sensorlogger",
        "sensorstream": "surveyor.devices.phone_udp:open_sensorstream",
        "file": "surveyor.devices.phone_file:open_phone_file",
        "virtual": "surveyor.devices.virtual:open_virtual_phone",
    },
    "trigger": {
        "hid": "surveyor.devices.trigger:open_hid_trigger",
        "keys": "surveyor.devices.trigger:open_key_trigger",
    },
}


@dataclass(frozen=True)
class DeviceURL:
    """A parsed device string ``scheme:target?key=value&…``.

    ``target`` may itself be a URL (``phyphox:http://10.0.0.5:8080``); the parameters are taken
    from the last ``?``.
    """

    text: str
    scheme: str
    target: str
    params: dict[str, str] = field(default_factory=dict)

    def check_params(self, allowed: set[str] | frozenset[str]) -> None:
        """Raise :class:`UserInputError` for a parameter the implementation does not know."""
        unknown = sorted(set(self.params) - set(allowed))
        if unknown:
            known = ", ".join(sorted(allowed)) or "none"
            raise UserInputError(f"{self.text}: unknown parameter(s) {', '.join(unknown)} (known: {known})")

    def get_str(self, name: str, default: str) -> str:
        return self.params.get(name, default)

    def get_float(
        self, name: str, default: float, low: float | None = None, high: float | None = None
    ) -> float:
        """The parameter as a finite number (``default`` when absent), checked against ``[low, high]``.

        ``low`` is exclusive (a period, a timeout or a range must be positive); ``high`` inclusive.
        """
        value = self.params.get(name)
        if value is None:
            return default
        try:
            number = float(value)
        except ValueError:
            raise UserInputError(f"{self.text}: {name}={value!r} is not a number") from None
        if not math.isfinite(number):  # "nan" and "inf" parse as floats but are no setting
            raise UserInputError(f"{self.text}: {name}={value!r} is not a finite number")
        if (low is not None and number <= low) or (high is not None and number > high):
            limits = f"above {low:g}" + (f" and at most {high:g}" if high is not None else "")
            raise UserInputError(f"{self.text}: {name}={value} must be {limits}")
        return number

    def get_int(self, name: str, default: int) -> int:
        value = self.params.get(name)
        if value is None:
            return default
        try:
            return int(value, 0)
        except ValueError:
            raise UserInputError(f"{self.text}: {name}={value!r} is not an integer") from None


def parse_device_url(text: str) -> DeviceURL:
    """Split ``scheme:target?params`` (raises :class:`UserInputError` when it has no scheme)."""
    text = text.strip()
    scheme, sep, rest = text.partition(":")
    if not sep or not scheme.isidentifier():
        raise UserInputError(f"device {text!r}: expected SCHEME:TARGET, e.g. serial:/dev/ttyUSB0 or virtual:")
    target, query = rest, ""
    if "?" in rest:
        target, _, query = rest.rpartition("?")
    params = dict(parse_qsl(query, keep_blank_values=True))
    return DeviceURL(text=text, scheme=scheme.lower(), target=target, params=params)


def open_device(kind: str, url: str, **context):
    """Open the device of ``kind`` described by ``url``.

    Parameters
    ----------
    kind:
        ``"camera"``, ``"rangefinder"``, ``"phone"`` or ``"trigger"``.
    url:
        Device string (see the module docstring).
    **context:
        Passed to the factory: ``clock``, ``operator``, ``building``, ``camera_model``, ``rng``,
        ``declination_rad``, ``R_pc`` … (each factory takes what it needs, ignores the rest).

    Returns
    -------
    A device implementing the kind's Protocol from :mod:`surveyor.devices.base`. It starts its
    own thread and connects in the background: watch ``status``.

    Raises
    ------
    UserInputError
        Unknown kind or scheme, or a bad parameter.
    """
    if kind not in SCHEMES:
        raise UserInputError(f"unknown device kind {kind!r} (known: {', '.join(KINDS)})")
    parsed = parse_device_url(url)
    factories = SCHEMES[kind]
    if parsed.scheme not in factories:
        raise UserInputError(
            f"{kind} {url!r}: unknown scheme {parsed.scheme!r} (known: {', '.join(sorted(factories))})"
        )
    module_name, _, attribute = factories[parsed.scheme].partition(":")
    factory = getattr(importlib.import_module(module_name), attribute)
    return factory(parsed, **context)

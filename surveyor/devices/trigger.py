"""Capture triggers: a Bluetooth camera-shutter remote through hidapi, or keys forwarded by the GUI.

Shutter remotes ("AB Shutter3" and friends) send Consumer-page *Volume Increment* or keyboard
*Enter*. In the focused window the GUI maps its key events to :data:`TRIGGER_KEYS` names and calls
:meth:`KeyTrigger.press`; ``hid:VID:PID`` listens in the background instead (hidapi; Linux needs
read access to ``/dev/hidraw*``). Report bytes differ between remotes, so the rule is the robust
one from ``shared/protocols/hid-and-ecompass.md``: a report with a non-zero payload after an
all-zero (release) report is a press. Presses closer than ``debounce_s`` are merged.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Protocol

from surveyor.devices.base import CallbackList, Clock, DeviceBase, DeviceError, DeviceState, TriggerEvent
from surveyor.devices.registry import DeviceURL
from surveyor.devices.worker import ReconnectingWorker
from surveyor.errors import UserInputError

TRIGGER_KEYS = ("Volume Up", "Enter", "Return")
"""Key names the GUI forwards (``Qt.Key_VolumeUp``, ``Qt.Key_Enter``, ``Qt.Key_Return``)."""

_HID_USAGE_NAMES = {0xE9: "Volume Up", 0x28: "Enter"}


class Debouncer:
    """Accepts a press only if ``debounce_s`` has passed since the last accepted one."""

    def __init__(self, debounce_s: float = 0.2) -> None:
        self.debounce_s = debounce_s
        self._last = -float("inf")

    def accept(self, t: float) -> bool:
        if t - self._last < self.debounce_s:
            return False
        self._last = t
        return True


class _TriggerBase(DeviceBase):
    kind = "trigger"

    def __init__(self, url: str, clock: Clock | None, debounce_s: float) -> None:
        super().__init__(url, clock)
        self._presses = CallbackList()
        self._debouncer = Debouncer(debounce_s)
        self.presses = 0
        self.bounces = 0

    @property
    def debounce_s(self) -> float:
        return self._debouncer.debounce_s

    def add_press_callback(self, callback: Callable[[TriggerEvent], None]) -> Callable[[], None]:
        """``callback(TriggerEvent)`` for every accepted press (on the device's thread)."""
        return self._presses.add(callback)

    def _press(self, key: str, t: float | None = None) -> bool:
        t = self.clock() if t is None else t
        if not self._debouncer.accept(t):
            self.bounces += 1
            return False
        self.presses += 1
        self._presses(TriggerEvent(key, t))
        return True


class KeyTrigger(_TriggerBase):
    """Key presses forwarded by the GUI; only :data:`TRIGGER_KEYS` trigger."""

    def __init__(self, url: str, clock: Clock | None = None, debounce_s: float = 0.2) -> None:
        super().__init__(url, clock, debounce_s)
        self._set_status(DeviceState.READY, "press Volume Up or Enter")

    def press(self, key: str, timestamp: float | None = None) -> bool:
        """Forward a key; True when it triggered (a trigger key, not a bounce)."""
        if key not in TRIGGER_KEYS:
            return False
        return self._press(key, timestamp)


class HidReportInterpreter:
    """Turns raw HID input reports into press key names (``None`` for releases and repeats)."""

    def __init__(self) -> None:
        self._released = True

    def feed(self, report: bytes) -> str | None:
        # The first byte may be a report ID, so a report is a release when everything after it
        # is zero (or everything is).
        released = not any(report[1:]) or not any(report)
        if released:
            self._released = True
            return None
        if not self._released:
            return None  # still held / auto-repeat
        self._released = False
        for usage, name in _HID_USAGE_NAMES.items():
            if usage in report:
                return name
        return "Button"


class HidDevice(Protocol):
    """The part of hidapi's ``hid.device`` the trigger uses."""

    def open(self, vendor_id: int, product_id: int) -> None: ...
    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]: ...
    def close(self) -> None: ...


class HidTrigger(_TriggerBase):
    """Background hidapi listener for a shutter remote ``VID:PID``.

    ``device_factory`` returns an object with hidapi's ``open(vid, pid)``, ``read(size,
    timeout_ms)`` and ``close()`` (default ``hid.device``); tests pass a fake.
    """

    def __init__(
        self,
        url: str,
        vendor_id: int,
        product_id: int,
        clock: Clock | None = None,
        *,
        debounce_s: float = 0.2,
        device_factory: Callable[[], HidDevice] | None = None,
        retry_s: float = 0.5,
    ) -> None:
        super().__init__(url, clock, debounce_s)
        self.vendor_id, self.product_id = vendor_id, product_id
        self._factory = device_factory
        self._device: HidDevice | None = None
        self._interpreter = HidReportInterpreter()
        self._worker = ReconnectingWorker(
            self,
            self._connect,
            self._serve_once,
            self._disconnect,
            retry_s=retry_s,
            describe=f"HID {vendor_id:04x}:{product_id:04x}",
        )
        self._worker.start()

    def _connect(self) -> None:
        factory = self._factory
        if factory is None:
            try:
                import hid
            except ImportError as error:
                raise DeviceError(f"hidapi is not installed: {error}") from None
            factory = hid.device
        device = factory()
        try:
            device.open(self.vendor_id, self.product_id)
        except OSError as error:
            raise DeviceError(
                f"cannot open HID {self.vendor_id:04x}:{self.product_id:04x}: {error} "
                "(paired? permission on /dev/hidraw*?)"
            ) from None
        self._device = device
        self._interpreter = HidReportInterpreter()

    def _disconnect(self) -> None:
        if self._device is not None:
            with contextlib.suppress(OSError):
                self._device.close()
            self._device = None

    def _serve_once(self) -> None:
        device = self._device
        if device is None:  # the worker serves only after _connect succeeded
            raise DeviceError("HID remote not connected")
        report = device.read(64, timeout_ms=100)  # raises OSError when the remote is gone
        if report:
            key = self._interpreter.feed(bytes(report))
            if key is not None:
                self._press(key)

    def close(self) -> None:
        self._worker.stop()
        super().close()


def open_key_trigger(url: DeviceURL, clock: Clock | None = None, **_context) -> KeyTrigger:
    """Factory for ``keys:?debounce_s=0.2``."""
    url.check_params(frozenset({"debounce_s"}))
    return KeyTrigger(url.text, clock, url.get_float("debounce_s", 0.2))


def open_hid_trigger(url: DeviceURL, clock: Clock | None = None, **context) -> HidTrigger:
    """Factory for ``hid:VID:PID?debounce_s=0.2`` (hexadecimal ids, e.g. ``hid:2717:0040``)."""
    url.check_params(frozenset({"debounce_s"}))
    try:
        vendor, product = (int(part, 16) for part in url.target.split(":"))
    except ValueError:
        raise UserInputError(f"{url.text}: expected hid:VID:PID in hexadecimal, e.g. hid:2717:0040") from None
    return HidTrigger(
        url.text,
        vendor,
        product,
        clock,
        debounce_s=url.get_float("debounce_s", 0.2),
        device_factory=context.get("hid_factory"),
    )

"""The device hub: opens the four devices by URL and turns their callbacks into Qt signals.

Devices run their own I/O threads (``surveyor.devices``); their callbacks arrive on those threads,
so every callback here only emits a signal, which Qt queues to the main thread. The GUI thread
only ever calls the devices' non-blocking accessors (``latest()``, ``samples(since)``); blocking
calls (``read_frame``, ``capture_still``, ``measure_distance_m``) run in workers.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np
from PySide6.QtCore import QObject, QTimer, Signal, Slot

from surveyor.errors import UserInputError

log = logging.getLogger(__name__)

KINDS = ("camera", "rangefinder", "phone", "trigger")


class DeviceHub(QObject):
    """Owns the open devices.

    Parameters
    ----------
    settings:
        The :class:`~surveyor.ui.context.SettingsModel` with the device URLs.
    demo:
        Open every device as ``virtual:`` (and the trigger as ``keys:``), driven by one shared
        virtual operator pose in one virtual building.
    options:
        ``camera_size=(w, h)`` renders the virtual camera smaller (tests), ``seed`` seeds the
        virtual building and sensor noise.

    Signals
    -------
    status_changed(str, str, str):
        kind, state, reason (queued from the device thread).
    samples(list):
        New phone :class:`~surveyor.devices.base.SensorSample` objects since the last poll.
    distance(object):
        A new :class:`~surveyor.devices.base.DistanceReading`.
    pressed(str):
        The shutter remote was pressed (the key name).
    """

    status_changed = Signal(str, str, str)
    samples = Signal(list)
    distance = Signal(object)
    pressed = Signal(str)
    started = Signal()
    reading_text = Signal(str, str, float)  # kind, text, age reference (time.monotonic)

    def __init__(
        self, settings, *, demo: bool = False, options: dict | None = None, parent: QObject | None = None
    ) -> None:
        super().__init__(parent)
        self.settings = settings
        self.demo = demo
        self.options = dict(options or {})
        self.devices: dict[str, object] = {}
        self.errors: dict[str, str] = {}
        self.operator = None
        self.building = None
        self.camera_model = None
        self.references = None  # FloorReferences of the virtual building (demo)
        #: Host clock of the devices (seconds); a manual clock in tests and screenshots.
        self.clock = self.options.get("clock") or time.time
        self.last_frame = None  # newest preview frame (BGR), for live queries
        self.last_attitude = None  # newest phone R_wc, for live queries
        self._states: dict[str, tuple[str, str]] = {}
        self._removers: list = []
        self._since = 0.0
        self._last_distance_t = -math.inf
        self._poll = QTimer(self)
        self._poll.setInterval(100)
        self._poll.timeout.connect(self._poll_devices)
        self.status_changed.connect(self._log_status)

    # -- life cycle ----------------------------------------------------------------------
    def url_for(self, kind: str) -> str:
        if self.demo:
            return "keys:" if kind == "trigger" else "virtual:"
        return getattr(self.settings.value, f"{kind}_url")

    def start(self) -> None:
        """Open every device (each connects in the background) and start polling."""
        self.close_all()
        context = self._device_context()
        for index, kind in enumerate(KINDS):
            url = self.url_for(kind)
            try:
                from surveyor.devices.registry import open_device

                device = open_device(kind, url, **self._context_for(kind, url, context, index))
            except (UserInputError, ImportError, OSError) as error:
                self.errors[kind] = str(error)
                log.warning("%s %s: %s", kind, url, error)
                self.status_changed.emit(kind, "error", str(error))
                continue
            self.devices[kind] = device
            self._watch(kind, device)
        self._since = self.clock()
        self._poll.start()
        self.started.emit()

    def _device_context(self) -> dict:
        context: dict = {"clock": self.options.get("clock")}
        if any(self.url_for(kind).startswith("virtual:") for kind in KINDS):
            from surveyor.ui.demo_world import make_virtual_world, virtual_floor_references

            world = make_virtual_world(self.options)
            self.building, self.operator, self.camera_model = world.building, world.operator, world.camera
            self.references = virtual_floor_references()
            context.update(building=world.building, operator=world.operator, camera_model=world.camera)
        return context

    def _context_for(self, kind: str, url: str, context: dict, index: int) -> dict:
        out = {k: v for k, v in context.items() if v is not None}
        # Each device its own generator: numpy generators are not thread-safe.
        out["rng"] = np.random.default_rng([int(self.options.get("seed", 0)), index])
        if kind == "phone" and not url.startswith("virtual:"):
            # A real site's declination; the virtual phone knows the virtual site's own.
            out["declination_rad"] = math.radians(self.settings.value.declination_deg)
        return out

    def _watch(self, kind: str, device) -> None:
        # States are polled (``_poll_devices``): one path whether or not the device has a thread.
        if kind == "trigger" and hasattr(device, "add_press_callback"):
            self._removers.append(device.add_press_callback(lambda event: self.pressed.emit(event.key)))

    def close_all(self) -> None:
        """Close every device (joins their threads) and stop polling."""
        self._poll.stop()
        for remove in self._removers:
            remove()
        self._removers.clear()
        for kind, device in list(self.devices.items()):
            try:
                device.close()
            except Exception as error:  # closing must never stop the others from closing
                log.warning("closing %s: %s", kind, error)
        self.devices.clear()
        self._states.clear()

    def get(self, kind: str):
        """The open device of ``kind`` or ``None``."""
        return self.devices.get(kind)

    def press(self, key: str) -> bool:
        """Forward a shutter key typed into the window to the ``keys:`` trigger; ``True`` when it
        counted as a press (its callback then arrives as :attr:`pressed`), ``False`` for a bounce
        or when the trigger is not a keyboard one."""
        press = getattr(self.devices.get("trigger"), "press", None)
        return bool(press is not None and press(key))

    # -- status bar --------------------------------------------------------------------------
    def bind_status(self, status_bar) -> None:
        """Show states and readings in a :class:`~surveyor.ui.status.DeviceStatusBar`."""
        indicators = status_bar.indicators
        self.status_changed.connect(lambda kind, state, reason: indicators[kind].set_state(state, reason))
        self.reading_text.connect(lambda kind, text, t: indicators[kind].set_reading(text, t))

    def note_frame(self, fps: float) -> None:
        """Called by the preview when frames arrive, so the camera's status shows its rate."""
        self.reading_text.emit("camera", f"{fps:.0f} fps", time.monotonic())

    @Slot(str, str, str)
    def _log_status(self, kind: str, state: str, reason: str) -> None:
        log.info("%s %s%s", kind, state, f" ({reason})" if reason else "")

    # -- polling (non-blocking accessors only) -------------------------------------------------
    def age_s(self, timestamp: float) -> float:
        """Age of a device timestamp on the devices' clock, seconds."""
        return self.clock() - timestamp

    def _poll_devices(self) -> None:
        for kind, device in self.devices.items():
            status = device.status  # virtual devices on a manual clock refresh their state on access
            state = (status.state.value, status.reason)
            if self._states.get(kind) != state:
                self._states[kind] = state
                self.status_changed.emit(kind, *state)
        phone = self.devices.get("phone")
        if phone is not None:
            try:
                new = phone.samples(self._since)
            except Exception as error:  # a failing source shows in its status, not as a crash
                log.debug("phone samples: %s", error)
                new = []
            if new:
                self._since = new[-1].t
                self.samples.emit(new)
                age = self.age_s(new[-1].t)
                self.reading_text.emit("phone", f"{len(new)} samples", time.monotonic() - age)
        rangefinder = self.devices.get("rangefinder")
        if rangefinder is not None:
            reading = rangefinder.latest()
            if reading is not None and reading.timestamp > self._last_distance_t:
                self._last_distance_t = reading.timestamp
                self.distance.emit(reading)
                age = self.age_s(reading.timestamp)
                self.reading_text.emit("rangefinder", f"{reading.distance_m:.3f} m", time.monotonic() - age)

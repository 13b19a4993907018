"""The background thread every live device uses: connect, serve, and reconnect after a fault."""

from __future__ import annotations

import threading
from collections.abc import Callable

from surveyor.devices.base import DeviceBase, DeviceError, DeviceState, plain_reason


class ReconnectingWorker:
    """Runs ``connect()`` then ``serve_once()`` in a loop on a daemon thread, reconnecting on errors.

    Parameters
    ----------
    device:
        Receives the status changes (``connecting`` → ``ready``; ``disconnected`` with the
        exception text when connecting or serving fails).
    connect:
        Opens the port/socket; raises on failure.
    serve_once:
        One bounded step of I/O (should return within ~0.2 s); raises when the link is lost.
        It may set ``ready``/``busy``/``error`` itself.
    disconnect:
        Releases what ``connect`` opened; must not raise.
    retry_s:
        Pause between connection attempts. Keep it below 1 s so a device that comes back is
        seen well within the 2 s the session expects.
    describe:
        What is being opened, for the ``connecting`` reason.
    """

    def __init__(
        self,
        device: DeviceBase,
        connect: Callable[[], None],
        serve_once: Callable[[], None],
        disconnect: Callable[[], None],
        *,
        retry_s: float = 0.5,
        describe: str = "",
    ) -> None:
        self._device = device
        self._connect = connect
        self._serve_once = serve_once
        self._disconnect = disconnect
        self._retry_s = retry_s
        self._describe = describe or device.url
        self.stop_event = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"device {device.url}", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout_s: float = 3.0) -> None:
        """Ask the loop to end and wait for the thread (it wakes within one ``serve_once``)."""
        self.stop_event.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        while not self.stop_event.is_set():
            self._device._set_status(DeviceState.CONNECTING, f"opening {self._describe}")
            try:
                self._connect()
            except Exception as error:  # any failure to open is a status, never a crash
                reason = plain_reason(error)
                if not isinstance(error, DeviceError):  # ours already say what failed
                    reason = f"cannot open {self._describe}: {reason}"
                self._device._set_status(DeviceState.DISCONNECTED, reason)
                self.stop_event.wait(self._retry_s)
                continue
            self._device._set_status(DeviceState.READY)
            try:
                while not self.stop_event.is_set():
                    self._serve_once()
            except Exception as error:  # the link dropped: report, release, retry
                self._device._set_status(DeviceState.DISCONNECTED, plain_reason(error))
            finally:
                self._disconnect()
            if not self.stop_event.is_set():
                self.stop_event.wait(self._retry_s)

"""Device-side emulators of the rangefinder protocols, and a pseudo-terminal to run them on.

Used by the tests (a real :class:`~surveyor.devices.rangefinder.SerialRangefinder` talks to an
emulated module over a pty pair, with garbage, split frames, unplugging and power loss) and by
benchmarks. POSIX only (``os.openpty``).
"""

from __future__ import annotations

import os
import select
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from surveyor.devices.wire import (
    PROTOCOLS,
    addr80_frame,
    egismos_frame,
    glm_frame,
    jrt_frame,
)

DistanceSource = Callable[[], float | None]
"""Returns the distance the emulated module measures (m), or None for "out of range"."""


class RangefinderEmulator:
    """The module side of a protocol: answers host commands with reply bytes.

    Parameters
    ----------
    protocol:
        A name in :data:`~surveyor.devices.wire.PROTOCOLS`.
    distance_m:
        What a measurement returns; None makes the module report its "out of range" error.
    """

    def __init__(self, protocol: str, distance_m: DistanceSource) -> None:
        if protocol not in PROTOCOLS:
            raise ValueError(f"unknown protocol {protocol!r}")
        self.protocol = protocol
        self.distance_m = distance_m
        self.continuous = False
        self.laser_on = False
        self.requests: list[bytes] = []
        self._rx = bytearray()
        host = PROTOCOLS[protocol]()
        # Host command bytes → handler; the emulator recognises exact commands in its input.
        commands: dict[bytes, Callable[[], bytes]] = {host.measure_command(): self._measure}
        commands[host.laser_command(True)] = lambda: self._laser(True)
        commands[host.laser_command(False)] = lambda: self._laser(False)
        if host.supports_continuous:  # after the laser: DISTO's "p" is both stop and laser off
            commands[host.continuous_command()] = self._start
            commands[host.stop_command()] = self._stop
        probe = host.probe_command()
        if probe is not None:
            commands[probe] = self._probe
        if protocol == "jrt":
            commands[b"\x55"] = lambda: b"\x00"
        if protocol == "letter":
            for letter in b"MF":
                commands[bytes([letter])] = self._measure
        if protocol == "disto":
            commands[b"cfm\n"] = lambda: b""
        self._commands = commands

    # --- frames -------------------------------------------------------------------------------

    def distance_frame(self, distance_m: float, continuous: bool = False) -> bytes:
        """The reply carrying ``distance_m``."""
        mm = round(distance_m * 1000.0)
        match self.protocol:
            case "jrt":
                return jrt_frame(0x00, 0x0022, [mm >> 16, mm & 0xFFFF, 84])
            case "addr80":
                return addr80_frame(0x80, 0x06, 0x83 if continuous else 0x82, *f"{distance_m:07.3f}".encode())
            case "letter":
                return f"D:{distance_m:6.3f}m,0079\r\n".encode()
            case "egismos":
                return egismos_frame(0x01, 0x45 if continuous else 0x44, str(mm).encode())
            case "glm":
                return glm_frame(0x00, 0x04, *round(distance_m / 0.05e-3).to_bytes(4, "little"))
            case _:
                return f"31..00+{mm:08d} 51....+0000+000\r\n".encode()

    def error_frame(self) -> bytes:
        """The module's "out of range / weak signal" error reply."""
        match self.protocol:
            case "jrt":
                return jrt_frame(0x80, 0x0000, [0x05])
            case "addr80":
                return addr80_frame(0x80, 0x06, 0x82, *b"ERR--15")
            case "letter":
                return b"D:Er08!\r\n"
            case "egismos":
                return egismos_frame(0x01, 0x44, b"ERR255")
            case "glm":
                return glm_frame(10, 0)
            case _:
                return b"@E204\r\n"

    def reading_frame(self, continuous: bool = False) -> bytes:
        distance = self.distance_m()
        return self.error_frame() if distance is None else self.distance_frame(distance, continuous)

    # --- behaviour ----------------------------------------------------------------------------

    def receive(self, data: bytes) -> bytes:
        """Feed host bytes; return the reply bytes."""
        self._rx += data
        out = b""
        while True:
            hits = [(self._rx.find(c), c) for c in self._commands if self._rx.find(c) >= 0]
            if not hits:
                break
            index, command = min(hits, key=lambda hit: (hit[0], -len(hit[1])))
            del self._rx[: index + len(command)]
            self.requests.append(command)
            out += self._commands[command]()
        if len(self._rx) > 64:
            del self._rx[:-16]
        return out

    def _measure(self) -> bytes:
        return self.reading_frame()

    def _start(self) -> bytes:
        self.continuous = True
        return b""

    def _stop(self) -> bytes:
        self.continuous = False
        match self.protocol:
            case "addr80":
                return addr80_frame(0x80, 0x04, 0x82)
            case "egismos":
                return egismos_frame(0x01, 0x46, b"\x01")
            case "disto":
                self.laser_on = False
                return b"?\r\n"
        return b""

    def _laser(self, on: bool) -> bytes:
        self.laser_on = on
        match self.protocol:
            case "jrt":
                return jrt_frame(0x00, 0x01BE, [1 if on else 0])
            case "addr80":
                return addr80_frame(0x80, 0x06, 0x85, 0x01)
            case "letter":
                # As the vendor's page words them: "O" → ",OK", "C" → ", OK" (wf-fdjz.com).
                return b"O,OK\r\n" if on else b"C, OK\r\n"
            case "egismos":
                return egismos_frame(0x01, 0x42 if on else 0x43, b"\x01")
            case "glm":
                return glm_frame(0x00, 0x00)
            case _:
                return b"?\r\n"

    def _probe(self) -> bytes:
        match self.protocol:
            case "jrt":
                return jrt_frame(0x80, 0x0000, [0x00])
            case "letter":
                return "S18.0\u2019C, 2.7V\r\n".encode()  # typographic apostrophe, as documented
            case _:
                return egismos_frame(0x01, 0x01, b"\x02\x01")


class PtyRangefinder:
    """Runs a :class:`RangefinderEmulator` on a pseudo-terminal, like a module on a USB adapter.

    The host opens :attr:`path` (a symlink to the pty's slave side, so that :meth:`replug` can
    bring the "device" back under the same name, as udev does).

    Parameters
    ----------
    link:
        Where to put the symlink.
    emulator:
        The module.
    rng:
        Randomness for the faults below.
    garbage_probability:
        Chance that garbage precedes a reply: random bytes without the protocol's sync bytes,
        or a truncated copy of the reply.
    split_replies:
        Write each reply in random pieces, with a short pause between them.
    interval_s:
        Period of continuous-mode frames.
    """

    def __init__(
        self,
        link: Path,
        emulator: RangefinderEmulator,
        rng: np.random.Generator,
        *,
        garbage_probability: float = 0.0,
        split_replies: bool = False,
        interval_s: float = 0.05,
    ) -> None:
        self.path = Path(link)
        self.emulator = emulator
        self.rng = rng
        self.garbage_probability = garbage_probability
        self.split_replies = split_replies
        self.interval_s = interval_s
        self.powered = True
        self.garbage_sent = 0
        self._lock = threading.Lock()
        self._master = self._slave = -1
        self._plugged = threading.Event()
        self._stop = threading.Event()
        self._sync = PROTOCOLS[emulator.protocol]().sync_bytes
        self.replug()
        self._thread = threading.Thread(target=self._run, name="pty rangefinder", daemon=True)
        self._thread.start()

    def replug(self) -> None:
        """Plug the device (back) in: a new pty behind the same :attr:`path`."""
        import tty

        with self._lock:
            master, slave = os.openpty()
            tty.setraw(slave)
            tty.setraw(master)
            temporary = self.path.with_suffix(".new")
            temporary.unlink(missing_ok=True)
            temporary.symlink_to(os.ttyname(slave))
            os.replace(temporary, self.path)
            self._master, self._slave = master, slave
            self._plugged.set()

    def unplug(self) -> None:
        """Pull the cable: the pty disappears, the host's next read fails."""
        with self._lock:
            self._plugged.clear()
            self.path.unlink(missing_ok=True)
            for fd in (self._master, self._slave):
                if fd >= 0:
                    os.close(fd)
            self._master = self._slave = -1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.unplug()

    def _run(self) -> None:
        next_frame = time.monotonic()
        while not self._stop.is_set():
            if not self._plugged.wait(0.02):
                continue
            with self._lock:
                master = self._master
            if master < 0:
                continue
            try:
                ready, _, _ = select.select([master], [], [], 0.01)
                if ready:
                    data = os.read(master, 1024)
                    if self.powered:
                        self._send(master, self.emulator.receive(data))
                now = time.monotonic()
                if self.emulator.continuous and self.powered and now >= next_frame:
                    next_frame = now + self.interval_s
                    self._send(master, self.emulator.reading_frame(continuous=True))
            except OSError:
                continue  # unplugged under our feet, or the host has not opened the port yet

    def _send(self, master: int, reply: bytes) -> None:
        if not reply:
            return
        if self.rng.random() < self.garbage_probability:
            if self.rng.random() < 0.5 or len(reply) < 2:
                noise = bytes(b for b in self.rng.integers(0, 256, 12).tolist() if b not in self._sync)
            else:
                # A truncated frame, cut before its value is complete (a longer cut of an ASCII
                # reply would still hold a whole, valid reading).
                noise = reply[: int(self.rng.integers(1, min(len(reply), 9)))]
            reply = noise + reply
            self.garbage_sent += 1
        if not self.split_replies:
            os.write(master, reply)
            return
        cuts = sorted({int(c) for c in self.rng.integers(1, len(reply), 2)}) if len(reply) > 2 else []
        start = 0
        for cut in [*cuts, len(reply)]:
            os.write(master, reply[start:cut])
            start = cut
            time.sleep(0.002)  # let the host read the pieces separately

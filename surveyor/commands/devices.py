"""``surveyor devices list`` and ``surveyor devices test URL``: the commands a field engineer runs first."""

from __future__ import annotations

import argparse
import math
import sys
import time

from surveyor.devices.base import DeviceError, DeviceState, plain_reason
from surveyor.devices.registry import KINDS, SCHEMES, open_device
from surveyor.errors import UserInputError
from surveyor.terminal import for_terminal

MAX_TEST_SECONDS = 3600.0
"""Longest ``--seconds`` / ``--timeout``: a test longer than an hour is a typo (``--seconds 3e6``)."""

# Schemes that name their kind; "virtual:" and "file:" exist for several kinds and need --kind.
_KIND_OF_SCHEME = {
    scheme: kind
    for kind, schemes in SCHEMES.items()
    for scheme in schemes
    if sum(scheme in other for other in SCHEMES.values()) == 1
}


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("devices", help="list and test cameras, rangefinders, phones, triggers")
    commands = parser.add_subparsers(dest="devices_command", metavar="list|test", required=True)
    listing = commands.add_parser("list", help="serial ports, HID devices and cameras found")
    listing.set_defaults(func=list_handler)
    test = commands.add_parser(
        "test",
        help="open a device and print its readings for a few seconds",
        description="Open a device by URL (e.g. serial:/dev/ttyUSB0?protocol=jrt, phyphox:http://PHONE:8080, "
        "virtual: --kind rangefinder) and print what it reads. Exits 1 with the reason if the device "
        "does not answer, 2 if the URL or an option is wrong.",
    )
    test.add_argument("url", help="device URL")
    test.add_argument("--kind", choices=KINDS, help="needed for virtual: and file:")
    test.add_argument("--seconds", type=float, default=3.0, help="how long to read (default 3)")
    test.add_argument(
        "--timeout", type=float, default=5.0, help="how long to wait for the device (default 5)"
    )
    test.set_defaults(func=test_handler)


def list_handler(args: argparse.Namespace) -> int:
    from surveyor.devices import discovery

    sections = (
        ("Serial / Bluetooth SPP ports", discovery.serial_ports),
        ("HID devices", discovery.hid_devices),
        ("Cameras", discovery.cameras),
        ("Bluetooth LE rangefinders", discovery.ble_rangefinders),
    )
    for title, finder in sections:
        try:
            found = finder()
        except discovery.OptionalPackageMissing as missing:
            print(f"{title}: {missing}")
            continue
        except Exception as error:  # no such facility here (no Bluetooth adapter…): say so
            print(f"{title}: cannot enumerate ({for_terminal(plain_reason(error))})")
            continue
        print(f"{title}:" if found else f"{title}: none found")
        for item in found:
            print(f"  {for_terminal(item.url):<40} {for_terminal(item.description)}")
    print("Always available: virtual: (any kind), keyboard: (rangefinder), keys: (trigger)")
    return 0


def _kind(args: argparse.Namespace) -> str:
    if args.kind:
        return args.kind
    scheme = args.url.partition(":")[0].lower()
    if scheme in _KIND_OF_SCHEME:
        return _KIND_OF_SCHEME[scheme]
    if scheme == "file" and args.url.lower().partition("?")[0].endswith((".csv", ".zip", ".json")):
        return "phone"  # phone logs; a folder (file:DIR) may be images or a log: --kind says which
    raise UserInputError(f"{args.url}: say which kind of device with --kind ({', '.join(KINDS)})")


def _duration(option: str, seconds: float) -> float:
    if not math.isfinite(seconds) or not 0.0 < seconds <= MAX_TEST_SECONDS:
        raise UserInputError(
            f"{option} {seconds:g}: give a number of seconds above 0 and at most {MAX_TEST_SECONDS:g}"
        )
    return seconds


def _failed(message: str) -> int:
    """The device did not answer or stopped: one line like every CLI error, but exit 1 (try again)."""
    print(f"surveyor: error: {for_terminal(message)}", file=sys.stderr)
    return 1


def test_handler(args: argparse.Namespace) -> int:
    try:
        return _test(args)
    except UserInputError as error:  # the URL is echoed back: show its control characters
        raise UserInputError(for_terminal(error)) from None


def _test(args: argparse.Namespace) -> int:
    seconds = _duration("--seconds", args.seconds)
    timeout_s = _duration("--timeout", args.timeout)
    kind = _kind(args)
    device = open_device(kind, args.url)
    url = for_terminal(args.url)
    try:
        if not device.wait_for_state(DeviceState.READY, timeout_s=timeout_s):
            return _failed(f"{kind} {args.url}: {device.status}")
        print(f"{kind} {url}: {for_terminal(device.status)}")
        test = {
            "camera": _test_camera,
            "rangefinder": _test_rangefinder,
            "phone": _test_phone,
            "trigger": _test_trigger,
        }[kind]
        try:
            readings = test(device, seconds)
        except StreamDied as died:
            _print_rejects(device)
            return _failed(str(died))
        _print_rejects(device)
        if kind != "trigger" and readings == 0:
            return _failed(f"{kind} {args.url}: no readings ({device.status})")
        return 0
    finally:
        device.close()


def _print_rejects(device) -> None:
    counts = device.rejects.counts()
    if counts:
        print("rejected: " + ", ".join(f"{reason} ×{n}" for reason, n in sorted(counts.items())))


def _until(seconds: float):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        yield deadline - time.monotonic()


def _test_rangefinder(rf, seconds: float) -> int:
    from surveyor.devices.rangefinder import KeyboardRangefinder

    count = 0
    if isinstance(rf, KeyboardRangefinder):
        print("type distances, one per line (Ctrl-D ends)")
        for line in sys.stdin:
            reading = rf.submit_text(line)
            if reading is None:
                print(f"error: {rf.rejects.last}")
            else:
                count += 1
                print(f"distance {reading.distance_m:.3f} m")
        return count
    for _ in _until(seconds):
        try:
            reading = rf.measure_distance_m(timeout_s=2.0)
        except DeviceError as error:
            print(f"error: {error}")
            if rf.status.state == DeviceState.DISCONNECTED:
                print(f"surveyor: {rf.url}: {rf.status}", file=sys.stderr)
                break
            continue
        count += 1
        quality = f" (signal {reading.quality:g})" if reading.quality is not None else ""
        print(f"distance {reading.distance_m:.3f} m{quality}", flush=True)
        time.sleep(0.1)  # pacing: ten lines a second are readable
    return count


def _print_attitude(estimate) -> None:
    degrees = math.degrees
    print(
        f"attitude yaw {degrees(estimate.yaw_rad):7.2f}° pitch {degrees(estimate.pitch_rad):6.2f}° "
        f"roll {degrees(estimate.roll_rad):6.2f}° spread {degrees(estimate.spread_rad):.2f}° "
        f"n={estimate.n_acc}/{estimate.n_mag} |g| {estimate.g_norm_mps2:.2f} m/s² "
        f"|B| {estimate.field_uT:.1f} µT"
        + ("  HOLD STILL" if estimate.hold_still else ""),
        flush=True,
    )


STALE_AFTER_S = 2.0
"""A live phone stream with no sample for this long is stale: its attitude is never printed."""


def _test_phone(phone, seconds: float) -> int:
    from surveyor.devices.phone_file import PhoneLogFile

    if isinstance(phone, PhoneLogFile):
        return _test_phone_log(phone)
    count = 0
    for _ in _until(seconds):
        time.sleep(0.5)  # pacing the printout, not waiting for a condition
        quiet_s = phone.seconds_since_data() if hasattr(phone, "seconds_since_data") else 0.0
        if phone.status.state != DeviceState.READY or quiet_s > STALE_AFTER_S:
            print(f"stale: no live samples ({phone.status})", flush=True)
            continue
        try:
            _print_attitude(phone.attitude_at(phone.newest_t() - 0.3, 0.6))
            count += 1
        except DeviceError as error:
            print(f"error: {error} ({phone.status})")
    quiet_s = phone.seconds_since_data() if hasattr(phone, "seconds_since_data") else 0.0
    if phone.status.state != DeviceState.READY or quiet_s > STALE_AFTER_S:
        raise StreamDied(f"{phone.url}: the stream stopped ({phone.status})")
    return count


class StreamDied(DeviceError):
    """The device was live and then stopped sending (``devices test`` exits 1)."""


def _test_phone_log(phone) -> int:
    samples = phone.samples(-math.inf)
    t0, t1 = samples[0].t, samples[-1].t
    print(f"{phone.format}: {len(samples)} samples over {t1 - t0:.1f} s")
    count = 0
    for k in range(5):
        try:
            _print_attitude(phone.attitude_at(t0 + (t1 - t0) * (k + 0.5) / 5, 0.6))
            count += 1
        except DeviceError as error:
            print(f"error: {error}")
    return count


def _test_camera(camera, seconds: float) -> int:
    count = 0
    start = time.monotonic()
    for _ in _until(seconds):
        try:
            frame = camera.read_frame(timeout_s=2.0)
        except DeviceError as error:
            print(f"error: {error}")
            continue
        count += 1
        height, width = frame.image.shape[:2]
        print(f"frame {width}x{height} ({count / max(time.monotonic() - start, 1e-3):.1f} fps)", flush=True)
    still = camera.capture_still()
    print(f"still {still.image.shape[1]}x{still.image.shape[0]}")
    return count + 1


def _test_trigger(trigger, seconds: float) -> int:
    presses = []

    def pressed(event) -> None:
        presses.append(event)
        print(f"press {event.key}", flush=True)

    trigger.add_press_callback(pressed)
    print(f"press the remote's button within {seconds:g} s")
    for _ in _until(seconds):
        time.sleep(0.05)  # presses arrive by callback
    print(f"{len(presses)} presses")
    return len(presses)

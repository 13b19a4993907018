"""Real-time soak of the live device stack: a capture a second while the links fail at random.

``python -m benchmarks.devices_soak --minutes 10`` runs :func:`surveyor.devices.capture_loop.run_capture_loop`
in real time against **real threaded devices on loopback**:

* a JRT rangefinder (:class:`~surveyor.devices.rangefinder.SerialRangefinder`) on a pty pair,
  in continuous mode, with garbage and split frames on the line, unplugged at random for 1–4 s;
* a SensorStream UDP phone (:class:`~surveyor.devices.phone_udp.SensorStreamReceiver`) fed at
  50 Hz from the virtual phone (:mod:`surveyor.sim`), which stops sending at random for 1–4 s.

It prints how many captures were stored and dropped (by reason), the oldest distance and the
attitude spread among the stored ones, every outage injected and whether each capture during
one was dropped, the parser rejects and the status changes. The fast (virtual-clock) version of
the same loop is ``tests/test_devices_virtual.py::test_capture_soak_ten_minutes_with_random_dropouts``.

``python -m benchmarks.devices_soak --flood-seconds 30`` instead floods a SensorStream receiver on
loopback as fast as one Python sender can, twice in fresh processes — with the bounded sample
buffer (:data:`surveyor.devices.phone.MAX_SAMPLES_PER_SENSOR`) and, as the baseline in the same
run, with the bound lifted (what today's main did) — and prints resident memory over time,
samples taken and dropped, and whether the receiver still answers ``attitude_at`` promptly.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import socket
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np

from surveyor.devices.capture_loop import run_capture_loop
from surveyor.devices.clock import RealClock
from surveyor.devices.registry import open_device
from surveyor.devices.simulators import PtyRangefinder, RangefinderEmulator
from surveyor.geometry.attitude import look_rotation
from surveyor.sim.building import VirtualBuilding
from surveyor.sim.world import make_phone


class Outages:
    """Random outages of one link, recorded as (start, end) wall-clock intervals."""

    def __init__(self, rng: np.random.Generator, mean_up_s: float = 25.0) -> None:
        self.rng = rng
        self.mean_up_s = mean_up_s
        self.intervals: list[tuple[float, float]] = []

    def down_at(self, t: float, margin_s: float = 0.0) -> bool:
        return any(a - margin_s <= t < b + margin_s for a, b in self.intervals)


def chaos_rangefinder(device: PtyRangefinder, outages: Outages, stop: threading.Event) -> None:
    while not stop.wait(outages.rng.exponential(outages.mean_up_s)):
        start = time.time()
        device.unplug()
        stop.wait(outages.rng.uniform(1.0, 4.0))
        device.replug()
        outages.intervals.append((start, time.time()))


def phone_sender(port: int, outages: Outages, stop: threading.Event, seed: int) -> None:
    building = VirtualBuilding(seed, wall_texel_m=0.05, floor_texel_m=0.1)
    rng = np.random.default_rng(seed)
    phone = make_phone(building, rng)
    R_wc, C_w = look_rotation(0.4, -0.05), np.array([6.0, 0.3, 1.5])
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    next_outage = time.time() + outages.rng.exponential(outages.mean_up_s)
    clock_start = time.time()  # the phone's own clock: seconds since its app started, offset from ours
    try:
        while not stop.is_set():
            if time.time() >= next_outage:
                start = time.time()
                stop.wait(outages.rng.uniform(1.0, 4.0))
                outages.intervals.append((start, time.time()))
                next_outage = time.time() + outages.rng.exponential(outages.mean_up_s)
            reading = phone.read(R_wc, C_w, rng)
            for acc, mag in zip(reading.acc, reading.mag - reading.hard_iron_uT, strict=True):
                phone_t = 1000.0 + time.time() - clock_start
                line = "{:.5f}, 3, {:7.3f}, {:7.3f}, {:7.3f}, 5, {:7.3f},{:7.3f},{:7.3f}".format(
                    phone_t, *acc, *mag
                )
                sock.sendto(line.encode(), ("127.0.0.1", port))
                stop.wait(0.02)
    finally:
        sock.close()


def resident_mb() -> float:
    """This process's resident memory (Linux ``/proc``), MB."""
    with open("/proc/self/statm") as statm:
        pages = int(statm.read().split()[1])
    return pages * (4096 / 2**20)


def flood_once(seconds: float, bounded: bool, results) -> None:
    """One flood in this (fresh) process; puts a result dict on ``results``."""
    from surveyor.devices import phone as phone_module

    if not bounded:
        phone_module.MAX_SAMPLES_PER_SENSOR = 10**12  # the baseline: no bound, as before issue 13
    source = open_device("phone", "sensorstream:udp://127.0.0.1:0")
    while source.port == 0:
        time.sleep(0.01)
    start_mb = resident_mb()
    acc, mag = (0.0, 4.0, 8.9), (20.0, -5.0, -40.0)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t0, sent, k, memory = time.time(), 0, 0, []
    while time.time() - t0 < seconds:
        lines = [
            f"{1000.0 + 1e-4 * (k + i):.5f}, 3, {acc[0]:7.3f}, {acc[1]:7.3f}, {acc[2]:7.3f}, "
            f"5, {mag[0]:7.3f},{mag[1]:7.3f},{mag[2]:7.3f}"
            for i in range(20)
        ]
        k += 20
        sock.sendto("\n".join(lines).encode(), ("127.0.0.1", source.port))
        sent += 20
        if k % 20_000 == 0:
            memory.append(resident_mb())
    sock.close()
    time.sleep(0.5)
    asked = time.perf_counter()
    try:
        source.attitude_at(source.newest_t() - 0.05, 0.1)
        answer = "ok"
    except Exception as error:  # report, do not crash the benchmark
        answer = f"{type(error).__name__}: {error}"
    attitude_ms = (time.perf_counter() - asked) * 1e3
    results.put({
        "bounded": bounded, "seconds": seconds, "sent": sent, "accepted": source.accepted,
        "buffered": max(len(series.t) for series in source._series.values()),
        "dropped_oldest": source.rejects.counts().get("buffer full (oldest dropped)", 0),
        "start_mb": start_mb, "end_mb": resident_mb(), "max_mb": max(memory, default=start_mb),
        "attitude": answer, "attitude_ms": attitude_ms, "state": str(source.status),
    })
    source.close()


def flood(seconds: float) -> None:
    context = multiprocessing.get_context("spawn")
    results = context.Queue()
    rows = []
    for bounded in (True, False):
        process = context.Process(target=flood_once, args=(seconds, bounded, results))
        process.start()
        rows.append(results.get(timeout=seconds + 120))
        process.join()
    print(f"loopback UDP flood, {seconds:g} s each, one Python sender, fresh process per run")
    print("| buffer | lines sent | samples accepted | kept | oldest dropped | RSS start → max → end (MB) "
          "| attitude_at after |")
    print("|---|---|---|---|---|---|---|")
    for row in rows:
        name = "bounded (this change)" if row["bounded"] else "unbounded (baseline)"
        print(f"| {name} | {row['sent']} | {row['accepted']} | {row['buffered']} | {row['dropped_oldest']} "
              f"| {row['start_mb']:.0f} → {row['max_mb']:.0f} → {row['end_mb']:.0f} "
              f"| {row['attitude']} in {row['attitude_ms']:.1f} ms |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--flood-seconds", type=float, default=0.0, help="run the UDP flood comparison")
    args = parser.parse_args()
    if args.flood_seconds > 0:
        flood(args.flood_seconds)
        return
    # One generator per thread: numpy generators are not thread-safe.
    rng, rf_chaos_rng, phone_chaos_rng = (np.random.default_rng([args.seed, k]) for k in range(3))
    stop = threading.Event()
    rf_outages, phone_outages = Outages(rf_chaos_rng), Outages(phone_chaos_rng)
    with tempfile.TemporaryDirectory() as folder:
        laser = PtyRangefinder(
            Path(folder) / "ttyLASER",
            RangefinderEmulator("jrt", lambda: 4.321),
            rng,
            garbage_probability=0.2,
            split_replies=True,
        )
        rf = open_device("rangefinder", f"serial:{laser.path}?protocol=jrt")
        phone = open_device("phone", "sensorstream:udp://127.0.0.1:0")
        while phone.port == 0:
            time.sleep(0.01)
        threads = [
            threading.Thread(target=chaos_rangefinder, args=(laser, rf_outages, stop), daemon=True),
            threading.Thread(
                target=phone_sender, args=(phone.port, phone_outages, stop, args.seed), daemon=True
            ),
        ]
        for thread in threads:
            thread.start()
        time.sleep(2.0)  # let both streams start
        rf.start_continuous()
        n = int(args.minutes * 60)
        started = time.time()
        result = run_capture_loop(rf, phone, RealClock(), n_captures=n, interval_s=1.0)
        elapsed = time.time() - started
        stop.set()
        for thread in threads:
            thread.join(5.0)
        rf.close()
        phone.close()
        laser.close()

    print(f"{n} captures in {elapsed:.0f} s ({elapsed / n:.3f} s per capture, target 1.000)")
    print(f"stored {len(result.stored)}, dropped {len(result.dropped)}")
    for reason, count in Counter(d.reason.split(" (")[0] for d in result.dropped).most_common():
        print(f"  dropped {count:4d} × {reason}")
    if result.stored:
        ages = [c.shutter_t - c.distance.timestamp for c in result.stored]
        spreads = [math.degrees(c.attitude.spread_rad) for c in result.stored]
        print(
            f"distance age at shutter: max {max(ages):.3f} s (limit 0.5 s); "
            f"attitude spread max {max(spreads):.2f}°"
        )
    for name, outages in (("rangefinder", rf_outages), ("phone", phone_outages)):
        inside = [c for c in result.stored if outages.down_at(c.shutter_t, margin_s=-0.6)]
        print(
            f"{name}: {len(outages.intervals)} outages, "
            f"{sum(b - a for a, b in outages.intervals):.0f} s down; "
            f"stored captures well inside an outage: {len(inside)} (must be 0)"
        )
    print(f"rangefinder rejects: {dict(rf.rejects.counts())}")
    print(f"phone rejects: {dict(phone.rejects.counts())}")
    print(f"status changes seen by the loop: {len(result.status_changes)}")


if __name__ == "__main__":
    main()

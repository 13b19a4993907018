"""Virtual devices in the virtual building: camera, rangefinder and phone at a settable pose.

They wrap the physics of :mod:`surveyor.sim` (rendering, ray casting with the rangefinder's
noise, the phone's noisy accelerometer/magnetometer in the building's disturbed field) behind
the same interfaces as the real devices. The demo/GUI moves the surveyor by setting the
:class:`VirtualOperatorPose`; a :class:`FaultSchedule` makes a device drop out, like a Bluetooth
link that fails, for the fault tests and the capture soak.

They have no I/O, so they need no thread: readings are produced on demand from ``clock()``
(inject a manual clock and ten virtual minutes run in a second). ``tick_s`` starts a small
thread that refreshes the state on the real clock so status callbacks fire without polling
(the registry does this for the GUI unless a clock is injected).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import threading
from collections.abc import Sequence

import numpy as np

from surveyor.devices.base import Clock, DeviceBase, DeviceError, DeviceState, DistanceReading, Frame
from surveyor.devices.phone import PHONE_PARAMS, PhoneSourceBase, phone_options
from surveyor.devices.rangefinder import RangefinderBase
from surveyor.devices.registry import DeviceURL
from surveyor.errors import UserInputError
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import CameraModel, paper_camera


class VirtualOperatorPose:
    """Where the surveyor stands and looks: the camera pose ``(R_wc, C_w)`` (thread-safe).

    The rangefinder is aimed along ``rangefinder_axis_c`` (camera axes; default the optical axis).
    """

    def __init__(
        self,
        R_wc: np.ndarray | None = None,
        C_w: Sequence[float] | None = None,
        rangefinder_axis_c: Sequence[float] = (0.0, 0.0, 1.0),
    ) -> None:
        self._lock = threading.Lock()
        self._R_wc = np.array(look_rotation(0.0) if R_wc is None else R_wc, np.float64)
        self._C_w = np.array((2.0, 0.0, 1.5) if C_w is None else C_w, np.float64)
        self.rangefinder_axis_c = np.asarray(rangefinder_axis_c, np.float64)

    def set(self, R_wc: np.ndarray | None = None, C_w: Sequence[float] | None = None) -> None:
        with self._lock:
            if R_wc is not None:
                self._R_wc = np.array(R_wc, np.float64)
            if C_w is not None:
                self._C_w = np.array(C_w, np.float64)

    def get(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of ``(R_wc (3, 3), C_w (3,))``."""
        with self._lock:
            return self._R_wc.copy(), self._C_w.copy()


@dataclasses.dataclass(frozen=True)
class FaultSchedule:
    """Intervals ``[start, end)`` (clock seconds) during which a device is unreachable."""

    outages: tuple[tuple[float, float], ...] = ()

    def down(self, t: float) -> bool:
        return any(start <= t < end for start, end in self.outages)

    @classmethod
    def random(
        cls,
        rng: np.random.Generator,
        start: float,
        duration_s: float,
        mean_up_s: float = 40.0,
        down_s: tuple[float, float] = (1.0, 8.0),
    ) -> FaultSchedule:
        """Outages at exponential intervals (mean ``mean_up_s``), each lasting uniform ``down_s``."""
        outages = []
        t = start + rng.exponential(mean_up_s)
        while t < start + duration_s:
            length = rng.uniform(*down_s)
            outages.append((t, t + length))
            t += length + rng.exponential(mean_up_s)
        return cls(tuple(outages))


class _Virtual(DeviceBase):
    """State from the fault schedule, refreshed on every access (and by an optional ticker)."""

    def _start_virtual(self, faults: FaultSchedule | None, tick_s: float | None, what: str) -> None:
        """Call at the end of ``__init__`` (after the concrete base class is initialised)."""
        self.faults = faults or FaultSchedule()
        self._what = what
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None
        self._refresh()
        if tick_s:
            self._ticker = threading.Thread(
                target=self._tick, args=(tick_s,), name=f"virtual {self.url}", daemon=True
            )
            self._ticker.start()

    def _tick(self, tick_s: float) -> None:
        while not self._stop.wait(tick_s):
            self._refresh()

    def _refresh(self) -> bool:
        """Update the state from the schedule; True when the device is up."""
        if self.faults.down(self.clock()):
            self._set_status(DeviceState.DISCONNECTED, f"{self._what}: link lost (simulated outage)")
            return False
        self._set_status(DeviceState.READY)
        return True

    @property
    def status(self):
        if hasattr(self, "_stop") and not self._stop.is_set():
            self._refresh()
        return super().status

    def close(self) -> None:
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join(2.0)
        super().close()


DEFAULT_PREVIEW_SCALE = 0.25
"""Preview frames of the virtual camera, relative to the stills' size."""


class VirtualCamera(_Virtual):
    """Renders the virtual building at the operator's pose: previews at ``preview_scale``.

    ``preview_scale`` (0 < s ≤ 1) sizes the :meth:`read_frame` previews relative to ``camera``
    (the stills'); the preview camera is ``camera.scaled(…)``, the same lens at that resolution.
    """

    kind = "camera"

    def __init__(
        self,
        url: str,
        operator: VirtualOperatorPose,
        building,
        camera: CameraModel,
        *,
        preview_scale: float = DEFAULT_PREVIEW_SCALE,
        clock: Clock | None = None,
        faults: FaultSchedule | None = None,
        tick_s: float | None = None,
    ) -> None:
        DeviceBase.__init__(self, url, clock)
        self.operator = operator
        self.building = building
        self.camera = camera
        width = max(16, round(camera.width * preview_scale))
        self.preview_camera = camera.scaled(width, max(12, round(camera.height * width / camera.width)))
        self._start_virtual(faults, tick_s, "virtual camera")

    def _render(self, camera: CameraModel, still: bool) -> Frame:
        if not self._refresh():
            raise DeviceError(str(self.status))
        R_wc, C_w = self.operator.get()
        try:
            image = self.building.render(R_wc, C_w, camera)
        except ValueError as error:
            raise DeviceError(f"virtual camera: {error}") from None
        return Frame(image, self.clock(), still)

    def read_frame(self, timeout_s: float = 1.0) -> Frame:
        return self._render(self.preview_camera, False)

    def capture_still(self, timeout_s: float = 5.0) -> Frame:
        return self._render(self.camera, True)


class VirtualRangefinderDevice(_Virtual, RangefinderBase):
    """The virtual rangefinder (:class:`surveyor.sim.sensors.VirtualRangefinder`) at the operator pose.

    Continuous mode produces a reading every ``interval_s`` of ``clock`` (on demand).
    """

    supports_continuous = True
    supports_laser = True

    def __init__(
        self,
        url: str,
        operator: VirtualOperatorPose,
        model,
        rng: np.random.Generator,
        *,
        clock: Clock | None = None,
        faults: FaultSchedule | None = None,
        interval_s: float = 0.2,
        tick_s: float | None = None,
    ) -> None:
        RangefinderBase.__init__(self, url, clock)
        self.operator = operator
        self.model = model
        self.rng = rng
        self.interval_s = interval_s
        self.laser_on = False
        self._continuous = False
        self._rng_lock = threading.Lock()
        self._start_virtual(faults, tick_s, "virtual rangefinder")

    def measure_distance_m(self, timeout_s: float = 3.0) -> DistanceReading:
        if not self._refresh():
            raise DeviceError(f"rangefinder not connected ({self.status})")
        R_wc, C_w = self.operator.get()
        with self._rng_lock:
            distance = self.model.read_distance_m(C_w, R_wc @ self.operator.rangefinder_axis_c, self.rng)
        if not math.isfinite(distance):
            raise DeviceError("rangefinder error: target out of range")
        reading = DistanceReading(distance, self.clock())
        self._publish(reading)
        return reading

    def latest(self, max_age_s: float | None = None) -> DistanceReading | None:
        if self._continuous and self._refresh():
            previous = super().latest()
            if previous is None or self.clock() - previous.timestamp >= self.interval_s:
                try:
                    self.measure_distance_m()
                except DeviceError as error:
                    self.rejects.reject("device error", str(error))
        return super().latest(max_age_s)

    def start_continuous(self) -> None:
        self._continuous = True

    def stop_continuous(self) -> None:
        self._continuous = False

    def set_laser(self, on: bool) -> None:
        self.laser_on = on


RESEAT_DISTANCE_M = 0.1
"""The virtual phone's accelerometer bias is redrawn when the operator moves it this far (m)."""


class VirtualPhoneSource(_Virtual, PhoneSourceBase):
    """The virtual phone (:class:`surveyor.sim.sensors.VirtualPhone`) fixed to the camera.

    Samples at ``rate_hz`` are generated up to ``clock()`` whenever they are asked for, at the
    operator's pose of that moment; during an outage none are produced. The magnetometer is
    delivered calibrated (the phone's hard-iron estimate subtracted), like Android's. The
    accelerometer bias is constant while the phone stays at one place (see
    :data:`RESEAT_DISTANCE_M`), so a still phone shows only the sensors' white noise.

    ``barometer`` (a :class:`surveyor.sim.barometer.VirtualBarometer`: the weather, 0.12 hPa per
    metre of height, noise and this phone's offset) adds ``"pressure"`` samples (hPa) at its rate,
    at the operator's height and the clock's time; :meth:`pressure_at` reads them.
    """

    def __init__(
        self,
        url: str,
        operator: VirtualOperatorPose,
        phone,
        rng: np.random.Generator,
        *,
        clock: Clock | None = None,
        faults: FaultSchedule | None = None,
        rate_hz: float = 50.0,
        tick_s: float | None = None,
        barometer=None,
        **options,
    ) -> None:
        PhoneSourceBase.__init__(self, url, clock, **options)
        self.barometer = barometer
        self._next_pressure_t: float | None = None
        # Its own noise stream: the attitude samples stay exactly what they were without a barometer.
        self._pressure_rng = np.random.default_rng(0x6261_726F)
        self.operator = operator
        self.rng = rng
        self.rate_hz = rate_hz
        self._chunk = 10
        # phone.read() draws a new accelerometer bias per call (one per capture in the benchmark
        # world). A stream calls it every chunk (0.2 s), which would make a still phone's tilt
        # jump by ≈ 0.3° five times a second (a fake "hold still"); here the bias belongs to the
        # phone's seat in the mount and is drawn again only when the operator moves the phone to
        # another place (more than RESEAT_DISTANCE_M).
        self._bias_sigma_mps2 = phone.noise.acc_bias_sigma_mps2
        self.phone = dataclasses.replace(
            phone, noise=dataclasses.replace(phone.noise, samples=self._chunk, acc_bias_sigma_mps2=0.0)
        )
        self._bias = np.zeros(3)
        self._bias_C_w: np.ndarray | None = None
        self._next_t: float | None = None
        self._gen_lock = threading.Lock()
        self.dropped_samples = 0
        self._start_virtual(faults, tick_s, "virtual phone")

    def _generate(self) -> None:
        now = self.clock()
        with self._gen_lock:
            if self._next_t is None:
                self._next_t = now - 1.0  # a second of history, as if it had been streaming
            self._next_t = max(self._next_t, now - 5.0)  # never backfill more than a few seconds
            dt = 1.0 / self.rate_hz
            R_wc, C_w = self.operator.get()
            if self._bias_C_w is None or np.linalg.norm(C_w - self._bias_C_w) > RESEAT_DISTANCE_M:
                self._bias = self.rng.normal(0.0, self._bias_sigma_mps2, 3)
                self._bias_C_w = C_w
            while self._next_t <= now:
                times = self._next_t + dt * np.arange(self._chunk)
                times = times[times <= now]
                reading = self.phone.read(R_wc, C_w, self.rng)
                acc = reading.acc + self._bias
                mag = reading.mag - reading.hard_iron_uT
                for k, t in enumerate(times):
                    if self.faults.down(float(t)):
                        self.dropped_samples += 1
                        continue
                    self._add_sample("acc", float(t), tuple(acc[k]))
                    self._add_sample("mag", float(t), tuple(mag[k]))
                self._next_t = float(times[-1]) + dt
            if self.barometer is not None:
                self._generate_pressure(now, float(C_w[2]))

    def _generate_pressure(self, now: float, z_m: float) -> None:
        """Barometer samples up to ``now`` at height ``z_m`` (called with the generation lock held)."""
        dt = 1.0 / self.barometer.spec.rate_hz
        if self._next_pressure_t is None:
            self._next_pressure_t = now - 1.0
        self._next_pressure_t = max(self._next_pressure_t, now - 5.0)
        if self._next_pressure_t > now:
            return
        n = int((now - self._next_pressure_t) / dt) + 1
        for k in range(n):
            t = self._next_pressure_t + k * dt
            if self.faults.down(t):
                continue
            times, values = self.barometer.read(z_m, t, self._pressure_rng)
            self.pressure.add(float(times[0]), float(values[0]))
        self._next_pressure_t += n * dt

    def pressure_at(self, t: float, window_s: float = 1.0) -> float:
        """Median pressure (hPa) around ``t`` (:class:`StaleReadingError` without a barometer)."""
        self._refresh()
        return super().pressure_at(t, window_s)

    def _refresh(self) -> bool:
        self._generate()
        return super()._refresh()

    def samples(self, since: float):
        self._refresh()
        return super().samples(since)

    def attitude_at(self, t: float, window_s: float = 0.6):
        self._refresh()
        return super().attitude_at(t, window_s)

    def newest_t(self) -> float:
        self._refresh()
        return super().newest_t()


# --------------------------------------------------------------------------------------------
# Factories (registry)


@functools.lru_cache(maxsize=2)
def default_building(seed: int = 0):
    """The virtual building of ``seed`` (cached: it takes seconds to build its textures)."""
    from surveyor.sim.building import VirtualBuilding

    return VirtualBuilding(seed)


_VIRTUAL_PARAMS = frozenset({"seed"})


def _common(url: DeviceURL, context: dict) -> dict:
    seed = url.get_int("seed", 0)
    building = context.get("building") or default_building(seed)
    rng = context.get("rng") or np.random.default_rng(seed)
    clock = context.get("clock")
    return {
        "operator": context.get("operator") or VirtualOperatorPose(),
        "building": building,
        "rng": rng,
        "clock": clock,
        "faults": context.get("faults"),
        # Without an injected clock the device lives on real time: tick so callbacks fire.
        "tick_s": None if clock is not None else 0.2,
    }


def open_virtual_camera(url: DeviceURL, **context) -> VirtualCamera:
    """Factory for ``virtual:?seed=N&preview_scale=S`` cameras.

    Context: operator, building, camera_model (default the paper camera), clock, faults.

    ``preview_scale`` (0 < S ≤ 1, default 0.25) is the size of :meth:`VirtualCamera.read_frame`
    previews relative to the stills: larger looks less blocky in the GUI and renders slower
    (about S² of a still's 0.2 s).
    """
    url.check_params(_VIRTUAL_PARAMS | {"preview_scale"})
    preview_scale = url.get_float("preview_scale", DEFAULT_PREVIEW_SCALE)
    if not 0.0 < preview_scale <= 1.0:
        raise UserInputError(f"{url.text}: preview_scale must be in (0, 1], got {preview_scale:g}")
    c = _common(url, context)
    return VirtualCamera(
        url.text,
        c["operator"],
        c["building"],
        context.get("camera_model") or paper_camera(),
        preview_scale=preview_scale,
        clock=c["clock"],
        faults=c["faults"],
        tick_s=c["tick_s"],
    )


def open_virtual_rangefinder(url: DeviceURL, **context) -> VirtualRangefinderDevice:
    """Factory for ``virtual:?seed=N`` rangefinders (context: operator, building, rng, clock, faults)."""
    from surveyor.sim.sensors import VirtualRangefinder

    url.check_params(_VIRTUAL_PARAMS)
    c = _common(url, context)
    return VirtualRangefinderDevice(
        url.text,
        c["operator"],
        VirtualRangefinder(c["building"]),
        c["rng"],
        clock=c["clock"],
        faults=c["faults"],
        tick_s=c["tick_s"],
    )


def open_virtual_phone(url: DeviceURL, **context) -> VirtualPhoneSource:
    """Factory for ``virtual:?seed=N&barometer=1`` phones; declination/bearing default to the
    virtual site's. The phone has a barometer (``barometer=0``: none) in the weather of ``seed``
    with its own offset; context ``barometer`` gives one (a :class:`VirtualBarometer`)."""
    from surveyor.sim.barometer import VirtualBarometer, Weather
    from surveyor.sim.world import BENCHMARK_NOISE, make_phone

    url.check_params(_VIRTUAL_PARAMS | PHONE_PARAMS | {"barometer"})
    site = BENCHMARK_NOISE.site
    context = {
        "declination_rad": site.declination_rad,
        "x_axis_bearing_rad": site.x_axis_bearing_rad,
        **context,
    }
    options = phone_options(url, context)  # validates before the (slow) default building is built
    c = _common(url, context)
    phone = make_phone(c["building"], c["rng"], mount=options["mount"])
    barometer = context.get("barometer")
    if barometer is None and url.get_str("barometer", "1") not in ("0", "false", "no"):
        seed = url.get_int("seed", 0)
        barometer = VirtualBarometer.create(Weather(seed), np.random.default_rng([seed, 0x6261]))
    return VirtualPhoneSource(
        url.text,
        c["operator"],
        phone,
        c["rng"],
        clock=c["clock"],
        faults=c["faults"],
        tick_s=c["tick_s"],
        barometer=barometer,
        **options,
    )

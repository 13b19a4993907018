"""Sensors: live plots of the phone's accelerometer, magnetometer (with |B|), attitude, and the
rangefinder history; logging of the raw samples to the project file.

Samples arrive from the :class:`~surveyor.ui.devices.DeviceHub` (polled off the devices' own
threads); the attitude comes from the phone source's own ``attitude_at`` (the e-compass in the
core). The tab keeps a rolling window of :data:`WINDOW_S` seconds.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QTimer
from PySide6.QtWidgets import QGridLayout, QHBoxLayout, QLabel, QPushButton, QVBoxLayout

from surveyor.errors import SurveyorError, UserInputError
from surveyor.ui.context import AppContext
from surveyor.ui.tabs.base import Tab

log = logging.getLogger(__name__)

WINDOW_S = 30.0
#: The rangefinder reports only when it measures (a few readings a minute): its plot keeps the
#: last readings whatever their age, each drawn as a dot.
RANGE_READINGS = 60
AXIS_PENS = (pg.mkPen("#d03030", width=1.5), pg.mkPen("#30a030", width=1.5), pg.mkPen("#3050d0", width=1.5))
DB_SENSOR = {"acc": "accelerometer", "mag": "magnetometer"}


def _plot(title: str, unit: str, names: tuple[str, ...]) -> tuple[pg.PlotWidget, list[pg.PlotDataItem]]:
    widget = pg.PlotWidget(title=title)
    item = widget.getPlotItem()
    item.setLabel("bottom", "time", units="s")
    item.setLabel("left", title.split(" (")[0], units=unit)
    item.showGrid(x=True, y=True, alpha=0.25)
    item.addLegend(offset=(5, 5))
    pens = [*AXIS_PENS, pg.mkPen("#000000", width=2)]
    curves = [item.plot(name=name, pen=pens[i]) for i, name in enumerate(names)]
    return widget, curves


class SensorsTab(Tab):
    """Live sensor plots and the sensor log."""

    def __init__(self, context: AppContext) -> None:
        super().__init__(context, "sensorsTab")
        self.devices = context.devices
        clock = self.devices.clock
        self.t0 = clock()  # plots show seconds since the tab was made
        self.acc: deque = deque()
        self.mag: deque = deque()
        self.att: deque = deque()
        self.dist: deque = deque(maxlen=RANGE_READINGS)
        self.logging = False
        self._log_buffer: list = []
        self._log_session = ""

        self.acc_plot, self.acc_curves = _plot("Accelerometer (m/s²)", "m/s²", ("x", "y", "z"))
        self.mag_plot, self.mag_curves = _plot("Magnetometer (µT)", "µT", ("x", "y", "z", "|B|"))
        self.att_plot, self.att_curves = _plot("Camera attitude (°)", "°", ("heading", "pitch", "roll"))
        self.dist_plot, self.dist_curves = _plot(
            f"Rangefinder (m), last {RANGE_READINGS} readings", "m", ("distance",)
        )
        self.dist_curves[0].setSymbol("o")
        self.dist_curves[0].setSymbolSize(6)
        self.dist_curves[0].setSymbolBrush(pg.mkBrush("#d03030"))
        for plot in (self.acc_plot, self.mag_plot, self.att_plot, self.dist_plot):
            plot.getPlotItem().getAxis("left").enableAutoSIPrefix(False)

        self.readout = QLabel("no phone data yet", objectName="sensorReadout")
        self.log_button = QPushButton("Start logging to the project", objectName="logButton", checkable=True)
        self.log_button.toggled.connect(self.set_logging)
        self.log_info = QLabel("")
        top = QHBoxLayout()
        top.addWidget(self.readout, 1)
        top.addWidget(self.log_info)
        top.addWidget(self.log_button)
        grid = QGridLayout()
        grid.addWidget(self.acc_plot, 0, 0)
        grid.addWidget(self.mag_plot, 0, 1)
        grid.addWidget(self.att_plot, 1, 0)
        grid.addWidget(self.dist_plot, 1, 1)
        layout = QVBoxLayout(self)
        layout.addLayout(top)
        layout.addLayout(grid, 1)

        self.devices.samples.connect(self.add_samples)
        self.devices.distance.connect(self.add_distance)
        self._timer = QTimer(self)
        self._timer.setInterval(200)  # redraw at 5 Hz: plots stay cheap whatever the sample rate
        self._timer.timeout.connect(self.refresh)
        self._timer.start()

    # -- data in --------------------------------------------------------------------------
    def add_samples(self, samples: list) -> None:
        for s in samples:
            if s.sensor == "acc":
                self.acc.append((s.t, *s.xyz))
            elif s.sensor == "mag":
                self.mag.append((s.t, *s.xyz))
        if self.logging:
            self._log_buffer.extend(samples)

    def add_distance(self, reading) -> None:
        self.dist.append((reading.timestamp, reading.distance_m))
        if self.logging:
            self._log_buffer.append(reading)

    def _attitude(self) -> None:
        phone = self.devices.get("phone")
        if phone is None or not self.acc:
            return
        t = self.acc[-1][0]
        try:
            estimate = phone.attitude_at(t)
        except SurveyorError:
            return  # not enough samples yet: the plot simply waits
        heading = math.degrees(estimate.yaw_rad)
        self.att.append((t, heading, math.degrees(estimate.pitch_rad), math.degrees(estimate.roll_rad)))
        self.readout.setText(
            f"heading {heading:6.1f}°  pitch {math.degrees(estimate.pitch_rad):5.1f}°  "
            f"roll {math.degrees(estimate.roll_rad):5.1f}°  |g| {estimate.g_norm_mps2:.2f} m/s²  "
            f"|B| {estimate.field_uT:.1f} µT"
        )

    # -- drawing --------------------------------------------------------------------------
    def refresh(self) -> None:
        now = max([d[-1][0] for d in (self.acc, self.dist) if d] or [self.t0])
        for buffer in (self.acc, self.mag, self.att):
            while buffer and buffer[0][0] < now - WINDOW_S:
                buffer.popleft()
        if self.logging and len(self._log_buffer) >= 200:
            self._flush_log()
        self._attitude()
        if not self.isVisible():
            return  # keep buffering, draw only what is looked at
        self._draw(self.acc, self.acc_curves)
        self._draw(self.mag, self.mag_curves[:3])
        if self.mag:
            data = np.asarray(self.mag)
            self.mag_curves[3].setData(data[:, 0] - self.t0, np.linalg.norm(data[:, 1:4], axis=1))
        self._draw(self.att, self.att_curves)
        self._draw(self.dist, self.dist_curves)

    def _draw(self, buffer: deque, curves) -> None:
        if not buffer:
            return
        data = np.asarray(buffer, dtype=np.float64)
        for i, curve in enumerate(curves):
            curve.setData(data[:, 0] - self.t0, data[:, i + 1])

    # -- logging --------------------------------------------------------------------------
    def set_logging(self, on: bool) -> None:
        if on:
            try:
                self.context.project.require()
            except UserInputError as error:
                self.log_button.setChecked(False)
                self.error("Sensor log", error)
                return
            self._log_session = time.strftime("log-%Y%m%d-%H%M%S")
            self._log_buffer = []
            self.logging = True
            self.log_button.setText("Stop logging")
            self.log_info.setText(f"logging to session {self._log_session}")
        elif self.logging:
            self._flush_log()
            self.logging = False
            self.log_button.setText("Start logging to the project")
            self.log_info.setText(f"saved session {self._log_session}")

    def _flush_log(self) -> None:
        """Write the buffered samples in one transaction (small batches keep the GUI responsive)."""
        from db import SensorSample

        rows = []
        for s in self._log_buffer:
            if hasattr(s, "distance_m"):
                rows.append(
                    SensorSample(
                        "rangefinder", s.timestamp, s.distance_m, source=self.devices.url_for("rangefinder")
                    )
                )
            else:
                rows.append(
                    SensorSample(
                        DB_SENSOR.get(s.sensor, s.sensor), s.t, *s.xyz, source=self.devices.url_for("phone")
                    )
                )
        self._log_buffer = []
        if not rows:
            return
        try:
            self.context.project.require().add_sensor_samples(rows, session=self._log_session)
        except (UserInputError, OSError) as error:
            self.log_button.setChecked(False)
            self.error("Sensor log", error)

    def shutdown(self) -> None:
        self._timer.stop()
        if self.logging:
            self.set_logging(False)

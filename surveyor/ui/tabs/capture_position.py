"""The Capture tab's position: rangefinder readings measured (off the GUI thread) or typed in,
fed to the tab's :class:`~surveyor.survey.session.CaptureSession`, and the resulting fix shown.

Problems (no rangefinder, a failed reading, a mistyped distance) are said in the position panel
and the log, never in a modal dialog in the middle of a walk.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

from PySide6.QtCore import QObject
from PySide6.QtWidgets import QLabel

from surveyor.errors import UserInputError
from surveyor.qt.worker import TaskRunner
from surveyor.survey.position import RangeReading, expected_distance_m, parse_distance_m
from surveyor.survey.quality import worst
from surveyor.ui import jobs
from surveyor.ui.settings import format_length
from surveyor.ui.tabs.capture_panels import PositionDetails, colour
from surveyor.ui.virtual_operator import rangefinder_aimer

if TYPE_CHECKING:
    from surveyor.ui.tabs.capture import CaptureTab

log = logging.getLogger(__name__)


class PositionController(QObject):
    """Readings of the current point → the session → the position read-outs."""

    def __init__(self, tab: CaptureTab, panel: PositionDetails, readout: QLabel) -> None:
        super().__init__(tab)
        self.tab = tab
        self.panel = panel
        self.readout = readout
        self.runner = TaskRunner(self, synchronous=tab.context.synchronous)
        self.runner.succeeded.connect(self._on_readings)
        self.runner.failed.connect(self._on_failed)
        panel.measure_button.clicked.connect(self.measure)
        panel.reading_edit.returnPressed.connect(self.enter_reading)

    def _unit(self) -> str:
        return self.tab.context.settings.value.length_unit

    def problem(self, message: str) -> None:
        log.warning("position: %s", message)
        self.panel.readings.setText(message)
        colour(self.panel.readings, "fail")

    # -- measured ------------------------------------------------------------------------------
    def measure(self) -> None:
        """Measure the distances the session suggests (virtual: aimed automatically)."""
        tab = self.tab
        rangefinder = tab.devices.get("rangefinder")
        if tab.target is None or rangefinder is None or tab.references() is None:
            self.problem("no rangefinder or no reference planes for this floor (Site & plan)")
            return
        operator = tab.devices.operator
        self.runner.submit(
            jobs.measure_readings,
            rangefinder,
            tab.session.suggested_readings(),
            rangefinder_aimer(operator) if operator is not None else None,
            tab.target.label,
            name="measuring",
        )

    def _on_failed(self, error: BaseException) -> None:
        self.problem(f"the rangefinder failed: {error} — press M to measure again, or type the distance")

    def _on_readings(self, measured: jobs.Measured) -> None:
        tab = self.tab
        if tab.target is None or measured.label != tab.target.label:
            return  # the operator moved on while measuring: these readings are of another point
        try:
            for reading in measured.readings:
                tab.session.add_range_reading(reading)
        except UserInputError as error:
            self.problem(str(error))
            return
        self.update()

    # -- typed ---------------------------------------------------------------------------------
    def fill_planes(self) -> None:
        """The typed-reading choices at the current point: every plane in front of it, the
        suggested ones (the nearest per axis) first."""
        combo = self.panel.plane_combo
        combo.clear()
        session = self.tab.session
        point = None if session is None else session.point
        if point is None:
            return
        suggested = [(plane, direction) for plane, direction, _ in session.suggested_readings()]
        others = [
            (plane, f"{sign}{plane.axis}")
            for plane in session.references.planes.values()
            for sign in "+-"
            if plane.covers(point.position)
            and (plane, f"{sign}{plane.axis}") not in suggested
            and expected_distance_m(point.position, plane, f"{sign}{plane.axis}", session.setup) > 0
        ]
        for plane, direction in suggested + others:
            expected = expected_distance_m(point.position, plane, direction, session.setup)
            text = f"{direction} to {plane.name} (≈ {format_length(expected, self._unit())})"
            combo.addItem(text, (plane.name, direction))

    def enter_reading(self) -> None:
        """Add the typed distance (a bare number is in the display unit) along the chosen plane."""
        edit, combo = self.panel.reading_edit, self.panel.plane_combo
        text = edit.text().strip()
        if not text:
            return  # a stray Enter in the empty field: nothing to add, and never a shot
        session, choice = self.tab.session, combo.currentData()
        try:
            if session is None or self.tab.target is None or choice is None:
                raise UserInputError("no target or no reference planes: nothing to measure to")
            distance_m = parse_distance_m(text, self._unit())
            session.add_range_reading(RangeReading(choice[0], choice[1], distance_m, None))
        except UserInputError as error:
            self.problem(str(error))
            return
        edit.clear()
        if combo.currentIndex() + 1 < combo.count():
            combo.setCurrentIndex(combo.currentIndex() + 1)  # the next axis
        self.update()

    # -- showing -------------------------------------------------------------------------------
    def show_readings(self) -> None:
        session = self.tab.session
        readings = session.range_readings if session is not None else []
        label = self.panel.readings
        colour(label, "idle")
        if not readings:
            label.setText("not measured yet — press M or type the distances")
            return
        age = session.live().rangefinder_age_s
        label.setText(
            "; ".join(
                f"{r.direction} to {r.plane}: {format_length(r.distance_m, self._unit())}" for r in readings
            )
            + ("" if age is None else f" (measured at this point {age:.0f} s ago)")
        )

    def update(self) -> None:
        """Show the readings and the position they give against the plan."""
        tab = self.tab
        if tab.target is None:
            return
        if tab.references() is None:
            self.panel.readings.setText(
                "no reference planes for this floor (Site & plan ▸ Reference planes): "
                "the planned position is used"
            )
        else:
            self.show_readings()
        assessment = tab.session.assess()
        fix = assessment.fix
        checks = [
            c for c in assessment.report.checks if c.name in ("readings", "position", "rangefinder age")
        ]
        if fix is None:
            self.readout.setText("; ".join(c.message for c in checks if str(c.verdict) == "fail"))
            colour(self.readout, "fail")
            return
        if not any(source == "rangefinder" for source in fix.sources):
            self.readout.setText("planned position only (not measured)")
            colour(self.readout, "warn")
            return
        unit, p = self._unit(), fix.position
        self.readout.setText(
            f"{100 * fix.horizontal_deviation_m:.1f} cm from the plan · x {format_length(p[0], unit)}, "
            f"y {format_length(p[1], unit)}, z {format_length(p[2], unit)} "
            f"(uncertainty {1000 * fix.uncertainty_m:.1f} mm)"
        )
        colour(self.readout, str(worst(c.verdict for c in checks)))

"""Capture: the live preview, the target, the phone's attitude against it, the rangefinder
position, the shutter checks and the committed shots of the current point.

The tab is a view of a :class:`~surveyor.survey.session.CaptureSession` (walking order, current
target, readings of the point, the shutter checks, the capture record); the tab only feeds it
the devices' readings (measured, or typed in by the operator), takes the still on its worker
and commits the session's :class:`~surveyor.survey.session.CaptureRecord` to the project file
the moment it is taken. A shot whose checks fail is not stored unless the operator presses
*Capture anyway*.

Keys (one hand): Space = shoot, Shift+Space = capture anyway, R = retake the last shot,
N = skip to the next target, M = measure the position again; a distance typed into the reading
field + Enter adds a reading (a keyboard-mode rangefinder types the same).
"""

from __future__ import annotations

import contextlib
import functools
import html
import logging
import math

import numpy as np
from PySide6.QtCore import QSize, Qt, QTimer, Signal
from PySide6.QtGui import QKeySequence, QShortcut
from PySide6.QtWidgets import (
    QComboBox,
    QFormLayout,
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QScrollArea,
    QSizePolicy,
    QSplitter,
    QVBoxLayout,
    QWidget,
)

from surveyor.errors import SurveyorError, UserInputError
from surveyor.survey.coverage import CaptureSummary, compute_coverage
from surveyor.survey.plan import heading_yaw
from surveyor.survey.position import FloorReferences, RangeReading, expected_distance_m
from surveyor.survey.quality import QualitySettings, worst
from surveyor.survey.session import CaptureSession, resume_done
from surveyor.survey.walk import Target
from surveyor.ui import jobs
from surveyor.ui.context import AppContext
from surveyor.ui.plan_view import PlanView
from surveyor.ui.preview import LivePreview, PreviewWidget
from surveyor.ui.settings import format_length
from surveyor.ui.tabs.base import Tab
from surveyor.ui.tabs.localization import to_pixmap
from surveyor.ui.virtual_operator import VirtualWalker, rangefinder_aimer
from surveyor.ui.worker import TaskRunner

log = logging.getLogger(__name__)

VERDICT_COLOURS = {"pass": "#c8f0c8", "warn": "#ffe08a", "fail": "#ffb3b3"}
THUMB_W, THUMB_H = 112, 84


class CaptureTab(Tab):
    """Shoot the survey: target by target, each shot checked and committed at once."""

    #: A capture was committed (its id) — tests and the demo wait on it.
    committed = Signal(int)

    def __init__(self, context: AppContext) -> None:
        super().__init__(context, "captureTab")
        self.project = context.project
        self.devices = context.devices
        self.session: CaptureSession | None = None
        self.last: Target | None = None  # the last committed target (for retakes)
        self.shots = 0
        self._force = False  # the shot being taken was "Capture anyway"
        self.measure_runner = TaskRunner(self, synchronous=context.synchronous)
        self.walker: VirtualWalker | None = None
        self.camera_id: int | None = None
        self._thumbs_point: str | None = None

        # -- preview and thumbnails
        self.preview = PreviewWidget()
        self.live = LivePreview(self.preview, self)
        self.live.new_frame.connect(self._on_frame)
        thumbs = QWidget()
        thumbs_layout = QHBoxLayout(thumbs)
        thumbs_layout.setContentsMargins(0, 0, 0, 0)
        self.thumbs: dict[int, QLabel] = {}
        for h in range(1, 9):
            label = QLabel(f"h{h}\n{45 * (h - 1)}°", objectName=f"thumb{h}")
            label.setFixedSize(THUMB_W + 6, THUMB_H + 6)
            label.setAlignment(Qt.AlignmentFlag.AlignCenter)
            label.setStyleSheet("border: 3px solid #d0d0d0; background: #f4f4f4")
            self.thumbs[h] = label
            thumbs_layout.addWidget(label)
        thumbs_layout.addStretch(1)

        # -- target and attitude
        target_box = QGroupBox("Target")
        target_form = QFormLayout(target_box)
        self.target_label = QLabel("no plan", objectName="targetLabel")
        font = self.target_label.font()
        font.setPointSize(font.pointSize() + 4)
        font.setBold(True)
        self.target_label.setFont(font)
        self.progress_label = QLabel("", objectName="captureProgress")
        target_form.addRow(self.target_label)
        target_form.addRow("Survey", self.progress_label)

        attitude_box = QGroupBox("Phone attitude")
        attitude_form = QFormLayout(attitude_box)
        self.heading_label = QLabel("–", objectName="headingLabel")
        self.tilt_label = QLabel("–", objectName="tiltLabel")
        self.hold_label = QLabel("–", objectName="holdLabel")
        for label in (self.heading_label, self.tilt_label, self.hold_label):
            label.setMargin(3)
        attitude_form.addRow("Heading", self.heading_label)
        attitude_form.addRow("Pitch / roll", self.tilt_label)
        attitude_form.addRow("Steadiness", self.hold_label)

        range_box = QGroupBox("Position (rangefinder)")
        range_layout = QVBoxLayout(range_box)
        self.readings_label = QLabel("no readings", objectName="readingsLabel")
        self.readings_label.setWordWrap(True)
        self.position_label = QLabel("–", objectName="positionLabel")
        self.position_label.setWordWrap(True)
        self.position_label.setMargin(3)
        self.measure_button = QPushButton("Measure position (M)", objectName="measureButton")
        self.measure_button.setShortcut("M")
        self.measure_button.clicked.connect(self.measure)
        # Typed readings: a handheld unit read by the operator, or a rangefinder in keyboard mode
        # (it types the distance and Enter into the focused field).
        self.plane_combo = QComboBox(objectName="readingPlane")
        self.plane_combo.setToolTip("The wall (or the floor) measured to, and the beam direction")
        self.reading_edit = QLineEdit(objectName="readingEdit")
        self.reading_edit.setPlaceholderText("distance + Enter")
        self.reading_edit.returnPressed.connect(self.enter_reading)
        typed = QHBoxLayout()
        typed.addWidget(self.plane_combo, 2)
        typed.addWidget(self.reading_edit, 1)
        range_layout.addWidget(self.readings_label)
        range_layout.addWidget(self.position_label)
        range_layout.addLayout(typed)
        range_layout.addWidget(self.measure_button)

        quality_box = QGroupBox("Last shot: quality checks")
        quality_layout = QVBoxLayout(quality_box)
        self.verdict_label = QLabel("no shot yet", objectName="verdictLabel")
        self.verdict_label.setMargin(4)
        self.checks = QLabel("", objectName="checksLabel")
        self.checks.setWordWrap(True)
        self.checks.setTextFormat(Qt.TextFormat.RichText)
        self.checks.setAlignment(Qt.AlignmentFlag.AlignTop | Qt.AlignmentFlag.AlignLeft)
        quality_layout.addWidget(self.verdict_label)
        scroll = QScrollArea()
        scroll.setWidgetResizable(True)
        scroll.setFrameShape(QScrollArea.Shape.NoFrame)
        scroll.setWidget(self.checks)
        quality_layout.addWidget(scroll)

        buttons = QGridLayout()
        self.shoot_button = QPushButton("Capture (Space)", objectName="shootButton")
        self.shoot_button.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Fixed)
        self.shoot_button.setMinimumHeight(40)
        self.shoot_button.clicked.connect(self.shoot)
        self.force_button = QPushButton("Capture anyway (Shift+Space)", objectName="forceButton")
        self.force_button.setToolTip("Store the shot although a check fails (it is poor in the coverage)")
        self.force_button.clicked.connect(self.shoot_anyway)
        retake = QPushButton("Retake last (R)", objectName="retakeButton")
        retake.clicked.connect(self.retake)
        skip = QPushButton("Skip (N)", objectName="skipButton")
        skip.clicked.connect(self.skip)
        buttons.addWidget(self.shoot_button, 0, 0, 1, 2)
        buttons.addWidget(self.force_button, 1, 0, 1, 2)
        buttons.addWidget(retake, 2, 0)
        buttons.addWidget(skip, 2, 1)
        for key, slot in (
            ("Space", self.shoot),
            ("Shift+Space", self.shoot_anyway),
            ("R", self.retake),
            ("N", self.skip),
        ):
            shortcut = QShortcut(QKeySequence(key), self)
            shortcut.setContext(Qt.ShortcutContext.WidgetWithChildrenShortcut)
            shortcut.activated.connect(slot)
        # A Bluetooth shutter remote types Volume Up or Enter: forwarded to the ``keys:`` trigger,
        # which debounces them and reports a press (→ shoot).
        for key, name in (
            (Qt.Key.Key_VolumeUp, "Volume Up"),
            (Qt.Key.Key_Return, "Return"),
            (Qt.Key.Key_Enter, "Enter"),
        ):
            shortcut = QShortcut(QKeySequence(key), self)
            shortcut.setContext(Qt.ShortcutContext.WidgetWithChildrenShortcut)
            shortcut.activated.connect(lambda n=name: self._remote_key(n))

        self.plan_view = PlanView(title="Click a point to shoot it")
        self.plan_view.setMinimumHeight(200)
        self.plan_view.clicked.connect(self._on_plan_click)

        side = QWidget()
        side_layout = QVBoxLayout(side)
        for widget in (target_box, attitude_box, range_box):
            side_layout.addWidget(widget)
        side_layout.addLayout(buttons)
        side_layout.addWidget(quality_box, 1)
        left = QWidget()
        left_layout = QVBoxLayout(left)
        left_layout.setContentsMargins(0, 0, 0, 0)
        left_split = QSplitter(Qt.Orientation.Vertical)
        left_split.addWidget(self.preview)
        left_split.addWidget(self.plan_view)
        left_split.setSizes([560, 220])
        left_layout.addWidget(left_split, 1)
        left_layout.addWidget(QLabel("This point's 8 headings (border: green good, orange warn, red fail)"))
        left_layout.addWidget(thumbs)
        splitter = QSplitter(Qt.Orientation.Horizontal)
        splitter.addWidget(left)
        splitter.addWidget(side)
        splitter.setSizes([900, 420])
        QVBoxLayout(self).addWidget(splitter)
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)

        self.runner.succeeded.connect(self._on_shot)
        self.runner.failed.connect(lambda error: self.error("Capture", error))
        self.measure_runner.succeeded.connect(self._on_readings)
        self.measure_runner.failed.connect(lambda error: self.error("Rangefinder", error))
        self.project.points_changed.connect(self.reload)
        self.project.changed.connect(self._project_changed)
        self.project.cameras_changed.connect(self._cameras_changed)
        if hasattr(self.devices, "pressed"):
            self.devices.pressed.connect(lambda _key: self.shoot())
            self.devices.started.connect(self.start_devices)
        self._attitude_timer = QTimer(self)
        self._attitude_timer.setInterval(150)
        self._attitude_timer.timeout.connect(self._update_attitude)
        self._attitude_timer.start()
        self.reload()

    # -- settings ------------------------------------------------------------------------
    def quality_settings(self) -> QualitySettings:
        """Shutter thresholds from the user's tolerances (warn at the tolerance, fail at twice it)."""
        s = self.context.settings.value
        width = getattr(self.devices, "camera_model", None)
        working = min(912, width.width) if width is not None else 912  # never upsample small stills
        return QualitySettings(
            working_width_px=max(64, working),
            heading_warn_deg=s.heading_tolerance_deg,
            heading_fail_deg=2 * s.heading_tolerance_deg,
            level_warn_deg=s.tilt_tolerance_deg,
            level_fail_deg=max(8.0, 2 * s.tilt_tolerance_deg),
            position_warn_m=s.position_tolerance_m,
            position_fail_m=3 * s.position_tolerance_m,
        )

    # -- model sync ----------------------------------------------------------------------
    def _cameras_changed(self) -> None:
        self.camera_id = None  # looked up again at the next shot

    def _project_changed(self) -> None:
        self.camera_id = None
        self._thumbs_point = None
        self.session, self.last, self.shots = None, None, 0
        self.reload()

    def references(self) -> FloorReferences | None:
        """The floor's reference planes: the project's own, else the virtual building's (demo)."""
        return self.project.references(default=getattr(self.devices, "references", None))

    def reload(self) -> None:
        """Rebuild the session from the project (plan, planes, done targets); keep the current target
        and, at the same point, its readings."""
        plan = self.project.grid_plan()
        previous = self.session
        references = self.references()
        if not len(plan):
            self.session = None
        else:
            store = self.project.store
            self.session = CaptureSession(
                plan,
                references if references is not None else FloorReferences(),
                settings=self.quality_settings(),
                store=self._store_record,
                done=resume_done(self._summaries(), plan),
                existing_names=store.capture_names() if store is not None else set(),
                # Without a rangefinder an unmeasured axis takes the planned value with a warning.
                require_rangefinder=self._rangefinder() is not None and references is not None,
                clock=self.devices.clock,
            )
            current = previous.target if previous is not None else None
            if current is not None and current.label in plan:
                self.session.jump_to(current.label, current.heading)
                for reading in previous.range_readings:
                    with contextlib.suppress(UserInputError):  # the planes changed under it: measure again
                        self.session.add_range_reading(reading)
        self._refresh_progress()
        self.plan_view.set_points(plan.points, labels=len(plan) <= 40)
        self._target_changed()

    def _summaries(self) -> list[CaptureSummary]:
        return [
            CaptureSummary.from_quality(c.point_label, c.heading, c.quality, c.id)
            for c in self.project.captures("reference")
        ]

    def _refresh_progress(self) -> None:
        report = compute_coverage(self.project.grid_plan(), self._summaries())
        self.progress_label.setText(report.summary())

    @property
    def target(self) -> Target | None:
        return None if self.session is None else self.session.target

    # -- target ----------------------------------------------------------------------------
    def jump_to(self, label: str, heading: int | None = None) -> None:
        """Aim at ``label`` (heading 1…8, or its first heading not done)."""
        if self.session is None:
            return
        try:
            self.session.jump_to(label, heading)
        except UserInputError as error:
            self.error("Capture", error)
            return
        self._target_changed()

    def skip(self) -> None:
        if self.session is not None and self.session.target is not None:
            self.session.skip()
            self._target_changed()

    def retake(self) -> None:
        """Go back to the last shot's target (the next shot replaces it in the coverage)."""
        if self.session is not None and self.last is not None:
            self.session.retake(self.last.label, self.last.heading)
            self._target_changed()

    def _remote_key(self, name: str) -> None:
        if name in ("Return", "Enter") and self.reading_edit.hasFocus():
            self.enter_reading()  # Enter after a typed distance adds the reading; it is no shutter
            return
        trigger = self.devices.get("trigger") if hasattr(self.devices, "get") else None
        if trigger is not None and hasattr(trigger, "press"):
            trigger.press(name)  # its press callback arrives as DeviceHub.pressed → shoot()

    def _on_plan_click(self, x: float, y: float) -> None:
        if self.session is None:
            return
        point = self.session.plan.nearest(x, y, max_distance_m=0.5)
        if point is not None:
            self.jump_to(point.label)

    def _target_changed(self) -> None:
        target = self.target
        if target is None:
            done = self.session is not None
            self.target_label.setText("Survey complete ✔" if done else "No grid points: lay them out first")
            self.plan_view.set_selected(None)
            self.preview.overlay = self.target_label.text()
            self._fill_planes()  # the position labels keep the last shot's
            return
        point = self.session.point
        self.target_label.setText(
            f"Point {target.label} · heading {target.heading} "
            f"({math.degrees(heading_yaw(target.heading)):.0f}°)"
        )
        self.plan_view.set_selected(point, target.heading, arrow_length_m=0.25)
        self.plan_view.focus((point.x - 3, point.x + 3), (point.y - 2, point.y + 2), padding=0)
        self.preview.overlay = f"{target.label} h{target.heading}  ({point.x:.2f}, {point.y:.2f}) m"
        self._fill_planes()
        self._update_position()
        if self._thumbs_point != target.label:
            self._fill_thumbs(target.label)
        if self.walker is not None:
            self.walker.go_to(point.position, heading_yaw(target.heading))

    # -- devices -----------------------------------------------------------------------------
    def start_devices(self) -> None:
        """Start the preview (and the virtual operator in demo mode) once the devices are open."""
        self.reload()  # the rangefinder (and in the demo the building's planes) may be new
        camera = self.devices.get("camera") if hasattr(self.devices, "get") else None
        if camera is not None and self.options_preview():
            self.live.start(camera, self.context.settings.value.preview_fps)
        operator = getattr(self.devices, "operator", None)
        if self.context.demo and operator is not None and self.walker is None:
            hold = self.quality_settings().hold_window_s + 0.1
            self.walker = VirtualWalker(
                operator, self.devices.clock, np.random.default_rng(7), hold, parent=self
            )
            self.walker.arrived.connect(self._on_arrived)
            self._target_changed()

    def options_preview(self) -> bool:
        return bool(self.context.options.get("preview", True))

    def _on_frame(self, frame, _timestamp: float) -> None:
        self.devices.last_frame = frame
        self.devices.note_frame(self.preview.fps)

    def _on_arrived(self) -> None:
        """In demo mode the operator measures the position on arriving at a new point."""
        if self.target is not None and not self.session.range_readings and self._rangefinder() is not None:
            self.measure()

    def _rangefinder(self):
        return self.devices.get("rangefinder") if hasattr(self.devices, "get") else None

    def _phone_attitude(self, phone, t: float):
        """The phone's attitude over the hold window ending at ``t``, fed to the session; the
        reading is timed by the phone's newest sample (so a silent phone ages)."""
        hold = self.session.settings.hold_window_s
        estimate = phone.attitude_at(t - hold / 2, hold)
        return self.session.add_attitude(estimate.R_wc, min(t, phone.newest_t()), estimate.spread_rad)

    def _update_attitude(self) -> None:
        phone = self.devices.get("phone") if hasattr(self.devices, "get") else None
        if phone is None or self.session is None:
            return
        try:
            attitude = self._phone_attitude(phone, self.devices.clock())
        except SurveyorError:
            self.heading_label.setText("no phone data")
            self._colour(self.heading_label, "fail")
            return
        self.devices.last_attitude = attitude.R_wc
        live = self.session.live()
        settings = self.session.settings
        if live.target is not None:
            error = live.heading_error_deg
            on_target = str(live.heading_verdict) == "pass"
            turn = "" if on_target else (" → turn right" if error > 0 else " → turn left")
            self.heading_label.setText(
                f"{live.yaw_deg % 360:.1f}° (target {live.target_yaw_deg:.0f}°, {error:+.1f}°){turn}"
            )
            self._colour(self.heading_label, "pass" if on_target else "fail")
        tilt = max(abs(live.pitch_deg), abs(live.roll_deg))
        self.tilt_label.setText(f"{live.pitch_deg:+.1f}° / {live.roll_deg:+.1f}°")
        self._colour(self.tilt_label, "pass" if tilt <= settings.level_warn_deg else "warn")
        steady = live.steadiness_deg <= settings.steadiness_warn_deg
        self.hold_label.setText(
            f"{live.steadiness_deg:.2f}° over {settings.hold_window_s:.1f} s"
            + ("" if steady else " — hold still")
        )
        self._colour(self.hold_label, "pass" if steady else "warn")
        if live.rangefinder_age_s is not None:
            self._show_readings()

    @staticmethod
    def _colour(label: QLabel, verdict: str) -> None:
        label.setStyleSheet(f"background: {VERDICT_COLOURS[verdict]}; color: black")

    # -- position ------------------------------------------------------------------------------
    def measure(self) -> None:
        """Measure the distances the session suggests (virtual: aimed automatically), off the GUI thread."""
        rangefinder = self._rangefinder()
        if self.target is None or rangefinder is None or self.references() is None:
            self.error("Rangefinder", "no rangefinder or no reference planes for this floor (Site & plan)")
            return
        operator = getattr(self.devices, "operator", None)
        self.measure_runner.submit(
            jobs.measure_readings,
            rangefinder,
            self.session.suggested_readings(),
            rangefinder_aimer(operator) if operator is not None else None,
            self.target.label,
            name="measuring",
        )

    def _on_readings(self, measured: jobs.Measured) -> None:
        if self.target is None or measured.label != self.target.label:
            return  # the operator moved on while measuring: these readings are of another point
        try:
            for reading in measured.readings:
                self.session.add_range_reading(reading)
        except UserInputError as error:
            self.error("Rangefinder", error)
        self._update_position()

    def _fill_planes(self) -> None:
        """The typed-reading choices at the current point: every plane in front of it, the
        suggested ones (the nearest per axis) first."""
        self.plane_combo.clear()
        point = None if self.session is None else self.session.point
        if point is None:
            return
        suggested = [(plane, direction) for plane, direction, _ in self.session.suggested_readings()]
        others = [
            (plane, f"{sign}{plane.axis}")
            for plane in self.session.references.planes.values()
            for sign in "+-"
            if plane.covers(point.position)
            and (plane, f"{sign}{plane.axis}") not in suggested
            and expected_distance_m(point.position, plane, f"{sign}{plane.axis}", self.session.setup) > 0
        ]
        unit = self.context.settings.value.length_unit
        for plane, direction in suggested + others:
            expected = expected_distance_m(point.position, plane, direction, self.session.setup)
            self.plane_combo.addItem(
                f"{direction} to {plane.name} (≈ {format_length(expected, unit)})", (plane.name, direction)
            )

    def enter_reading(self) -> None:
        """Add the typed distance (in the display unit) along the chosen plane and direction."""
        text = self.reading_edit.text().strip().replace(",", ".")
        choice = self.plane_combo.currentData()
        if not text:
            return
        try:
            if self.session is None or self.target is None or choice is None:
                raise UserInputError("no target or no reference planes: nothing to measure to")
            try:
                value = float(text.removesuffix("mm").removesuffix("m"))
            except ValueError:
                raise UserInputError(f"{text!r} is not a distance") from None
            distance_m = value / 1000.0 if self.context.settings.value.length_unit == "mm" else value
            self.session.add_range_reading(RangeReading(choice[0], choice[1], distance_m, None))
        except UserInputError as error:
            self.error("Reading", error)
            return
        self.reading_edit.clear()
        if self.plane_combo.currentIndex() + 1 < self.plane_combo.count():
            self.plane_combo.setCurrentIndex(self.plane_combo.currentIndex() + 1)  # the next axis
        self._update_position()

    def _show_readings(self) -> None:
        readings = self.session.range_readings if self.session is not None else []
        if not readings:
            self.readings_label.setText("not measured yet — press M or type the distances")
            return
        unit = self.context.settings.value.length_unit
        age = self.session.live().rangefinder_age_s
        self.readings_label.setText(
            "; ".join(f"{r.direction} to {r.plane}: {format_length(r.distance_m, unit)}" for r in readings)
            + ("" if age is None else f" (oldest {age:.0f} s ago)")
        )

    def _update_position(self) -> None:
        if self.target is None:
            return
        if self.references() is None:
            self.readings_label.setText(
                "no reference planes for this floor (Site & plan ▸ Reference planes): "
                "the planned position is used"
            )
        else:
            self._show_readings()
        assessment = self.session.assess()
        fix = assessment.fix
        names = ("readings", "position", "rangefinder age")
        checks = [c for c in assessment.report.checks if c.name in names]
        if fix is None:
            self.position_label.setText("; ".join(c.message for c in checks if str(c.verdict) == "fail"))
            self._colour(self.position_label, "fail")
            return
        if not any(source == "rangefinder" for source in fix.sources):
            self.position_label.setText("planned position only")
            self._colour(self.position_label, "warn")
            return
        unit = self.context.settings.value.length_unit
        p = fix.position
        self.position_label.setText(
            f"x {format_length(p[0], unit)}, y {format_length(p[1], unit)}, z {format_length(p[2], unit)} — "
            f"{100 * fix.horizontal_deviation_m:.1f} cm from the plan "
            f"(±{1000 * fix.uncertainty_m:.1f} mm)"
        )
        self._colour(self.position_label, str(worst(c.verdict for c in checks)))

    # -- shutter ---------------------------------------------------------------------------------
    def shoot(self, force: bool = False) -> None:
        """Take the still of the current target (worker), then let the session check and commit it
        (main thread); with ``force`` a shot that fails a check is stored anyway."""
        target = self.target
        camera = self.devices.get("camera") if hasattr(self.devices, "get") else None
        if target is None:
            return
        if camera is None:
            self.error("Capture", "the camera is not connected (Tools ▸ Reconnect devices)")
            return
        if self.runner.is_running():
            return  # one shot at a time: a second press while shooting is ignored
        try:
            self.project.require()
        except UserInputError as error:
            self.error("Capture", error)
            return
        self._force = force
        self.session.settings = self.quality_settings()  # the tolerances may have changed
        self.runner.submit(
            jobs.take_still,
            camera,
            self.devices.get("phone"),
            self.session.settings.hold_window_s,
            phone_url=self.devices.url_for("phone"),
            name=f"shot {target.label} h{target.heading}",
        )

    def shoot_anyway(self) -> None:
        self.shoot(force=True)

    def _ensure_camera(self) -> int:
        if self.camera_id is not None:
            return self.camera_id
        store = self.project.require()
        url = self.devices.url_for("camera")
        device = self.devices.get("camera")
        model = getattr(device, "camera", None) or self.devices.camera_model
        for record in store.cameras():
            if record.device_url == url and record.camera.size == model.size:
                self.camera_id = record.id
                return record.id
        name = "virtual camera" if url.startswith("virtual:") else f"camera {url}"
        names = {r.name for r in store.cameras()}
        base, n = name, 1
        while name in names:
            n += 1
            name = f"{base} ({n})"
        self.camera_id = store.add_camera(model, name=name, device_url=url)
        return self.camera_id

    def _store_record(self, record, samples: list | None = None) -> int:
        """The session's ``store``: one transaction with the image, labels and the phone samples."""
        from db import NewCapture

        camera_id = self._ensure_camera()
        active = self.project.require().active_calibration(camera_id)
        return self.project.add_capture(
            NewCapture(
                **record.new_capture_fields(),
                camera_id=camera_id,
                calibration_id=None if active is None else active.id,
                floor_id=self.project.floor_id,
                source=self.devices.url_for("camera"),
                sensor_samples=samples or [],
            )
        )

    def _on_shot(self, still: jobs.Still) -> None:
        if self.session is None or self.target is None:
            return
        phone = self.devices.get("phone")
        try:
            if phone is not None:
                self._phone_attitude(phone, still.timestamp)
        except SurveyorError:
            pass  # no attitude: the session refuses to label the shot and says so
        self.session.store = functools.partial(self._store_record, samples=still.samples)
        try:
            outcome = self.session.capture(still.image, now=still.timestamp, force=self._force)
        except (UserInputError, OSError) as error:
            self.error("Capture not stored", error)
            return
        self._show_quality(outcome.assessment.report, stored=outcome.stored)
        if not outcome.stored:
            return
        record = outcome.record
        self.last = Target(record.point_label, record.heading)
        self.shots += 1
        log.info("captured %s: %s", record.name, record.verdict)
        self._refresh_progress()
        self._set_thumb(record.heading, record.image, str(record.verdict))
        self._target_changed()
        self.committed.emit(outcome.capture_id)

    def _show_quality(self, report, *, stored: bool) -> None:
        verdict = str(report.verdict)
        reasons = ", ".join(report.reasons)
        text = verdict.upper() + (f": {reasons}" if reasons else " — all checks passed")
        if not stored:
            text += " — NOT stored: fix it and shoot again, or Capture anyway (Shift+Space)"
        self.verdict_label.setText(text)
        self._colour(self.verdict_label, verdict)
        rows = "".join(
            f"<tr><td style='background:{VERDICT_COLOURS[str(c.verdict)]}; color:black'>"
            f"&nbsp;{html.escape(c.name)}&nbsp;</td><td>&nbsp;{html.escape(c.message)}</td></tr>"
            for c in report.checks
        )
        self.checks.setText(f"<table cellspacing='2'>{rows}</table>")

    # -- thumbnails -------------------------------------------------------------------------
    def _fill_thumbs(self, label: str) -> None:
        self._thumbs_point = label
        latest = {}
        for capture in self.project.captures("reference"):
            if capture.point_label == label and capture.heading is not None:
                latest[capture.heading] = capture
        for h, widget in self.thumbs.items():
            capture = latest.get(h)
            if capture is None:
                widget.clear()
                widget.setText(f"h{h}\n{45 * (h - 1)}°\nmissing")
                widget.setStyleSheet("border: 3px solid #d0d0d0; background: #f4f4f4")
                continue
            self._set_thumb(
                h, self.project.store.image(capture.id), str(capture.quality.get("verdict", "pass"))
            )

    def _set_thumb(self, heading: int, image: np.ndarray, verdict: str) -> None:
        widget = self.thumbs[heading]
        widget.setPixmap(to_pixmap(image, QSize(THUMB_W, THUMB_H)))
        border = {"pass": "#30a040", "warn": "#f0a020", "fail": "#d02020"}.get(verdict, "#d0d0d0")
        widget.setStyleSheet(f"border: 3px solid {border}")

    # -- life cycle -------------------------------------------------------------------------
    def runners(self) -> list[TaskRunner]:
        return [self.runner, self.measure_runner]

    def shutdown(self) -> None:
        self._attitude_timer.stop()
        if self.walker is not None:
            self.walker.stop()
        self.live.stop()

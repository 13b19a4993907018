"""Capture: the live preview, the target, the phone's attitude against it, the rangefinder
position, the shutter checks and the committed shots of the current point.

The tab's model is :class:`CaptureModel` (walking order, current target, readings of the
point, last shot); the walking order is :class:`~surveyor.survey.walk.WalkOrder`, coverage
:func:`~surveyor.survey.coverage.compute_coverage`, the position
:func:`~surveyor.survey.position.position_from_readings`, the checks
:func:`~surveyor.survey.quality.assess_capture` (run inside :func:`surveyor.ui.jobs.take_shot`
on the tab's worker). Every shot is committed to the project file the moment it is taken.

Keys (one hand): Space = shoot, R = retake the last shot, N = skip to the next target,
M = measure the position again.
"""

from __future__ import annotations

import html
import logging
import math
from dataclasses import dataclass, field

import numpy as np
from PySide6.QtCore import QSize, Qt, QTimer, Signal
from PySide6.QtGui import QKeySequence, QShortcut
from PySide6.QtWidgets import (
    QFormLayout,
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QPushButton,
    QScrollArea,
    QSizePolicy,
    QSplitter,
    QVBoxLayout,
    QWidget,
)

from surveyor.errors import SurveyorError, UserInputError
from surveyor.geometry.attitude import yaw_pitch_roll
from surveyor.survey.coverage import CaptureSummary, compute_coverage
from surveyor.survey.plan import heading_yaw
from surveyor.survey.position import position_from_readings, suggested_readings
from surveyor.survey.quality import QualitySettings, check_position, heading_error_deg, worst
from surveyor.survey.walk import Target, WalkOrder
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


@dataclass
class CaptureModel:
    """State of the capture session (no Qt).

    Attributes
    ----------
    walk:
        The walking order of the plan (``None`` without points).
    done:
        Targets with a good capture (from coverage).
    target:
        What to shoot now.
    readings:
        Rangefinder readings taken at ``readings_point``.
    last:
        The last committed target (for retakes).
    """

    walk: WalkOrder | None = None
    done: set = field(default_factory=set)
    target: Target | None = None
    readings: list = field(default_factory=list)
    readings_point: str | None = None
    last: Target | None = None
    shots: int = 0


class CaptureTab(Tab):
    """Shoot the survey: target by target, each shot checked and committed at once."""

    #: A capture was committed (its id) — tests and the demo wait on it.
    committed = Signal(int)

    def __init__(self, context: AppContext) -> None:
        super().__init__(context, "captureTab")
        self.project = context.project
        self.devices = context.devices
        self.model = CaptureModel()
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
        range_layout.addWidget(self.readings_label)
        range_layout.addWidget(self.position_label)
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
        retake = QPushButton("Retake last (R)", objectName="retakeButton")
        retake.clicked.connect(self.retake)
        skip = QPushButton("Skip (N)", objectName="skipButton")
        skip.clicked.connect(self.skip)
        buttons.addWidget(self.shoot_button, 0, 0, 1, 2)
        buttons.addWidget(retake, 1, 0)
        buttons.addWidget(skip, 1, 1)
        for key, slot in (("Space", self.shoot), ("R", self.retake), ("N", self.skip)):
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
        self.model = CaptureModel()
        self.reload()

    def reload(self) -> None:
        """Rebuild the walking order and the done set from the project; keep the current target."""
        plan = self.project.grid_plan()
        current = self.model.target
        self.model.walk = WalkOrder(plan) if len(plan) else None
        self._refresh_done()
        self.plan_view.set_points(plan.points, labels=len(plan) <= 40)
        if self.model.walk is None:
            self.model.target = None
        elif current is not None and current.label in plan:
            self.model.walk.jump_to(current.label, current.heading)
            self.model.target = current
        else:
            self.model.target = self.model.walk.next_target(self.model.done)
        self._target_changed()

    def _refresh_done(self) -> None:
        plan = self.project.grid_plan()
        summaries = [
            CaptureSummary.from_quality(c.point_label, c.heading, c.quality, c.id)
            for c in self.project.captures("reference")
        ]
        report = compute_coverage(plan, summaries)
        self.model.done = report.done
        self.progress_label.setText(report.summary())

    def point(self, label: str):
        return self.model.walk.point(label)

    # -- target ----------------------------------------------------------------------------
    def jump_to(self, label: str, heading: int | None = None) -> None:
        """Aim at ``label`` (heading 1…8, or its first heading not done)."""
        if self.model.walk is None:
            return
        try:
            self.model.target = self.model.walk.jump_to(label, heading, self.model.done)
        except UserInputError as error:
            self.error("Capture", error)
            return
        self._target_changed()

    def skip(self) -> None:
        if self.model.walk is not None and self.model.target is not None:
            self.model.target = self.model.walk.next_target(self.model.done, include_after=False)
            self._target_changed()

    def retake(self) -> None:
        """Go back to the last shot's target (the next shot replaces it in the coverage)."""
        if self.model.last is not None:
            self.jump_to(self.model.last.label, self.model.last.heading)

    def _remote_key(self, name: str) -> None:
        trigger = self.devices.get("trigger") if hasattr(self.devices, "get") else None
        if trigger is not None and hasattr(trigger, "press"):
            trigger.press(name)  # its press callback arrives as DeviceHub.pressed → shoot()

    def _on_plan_click(self, x: float, y: float) -> None:
        plan = self.project.grid_plan()
        point = plan.nearest(x, y, max_distance_m=0.5)
        if point is not None:
            self.jump_to(point.label)

    def _target_changed(self) -> None:
        target = self.model.target
        if target is None:
            done = self.model.walk is not None
            self.target_label.setText("Survey complete ✔" if done else "No grid points: lay them out first")
            self.plan_view.set_selected(None)
            self.preview.overlay = self.target_label.text()
            return
        point = self.point(target.label)
        self.target_label.setText(
            f"Point {target.label} · heading {target.heading} "
            f"({math.degrees(heading_yaw(target.heading)):.0f}°)"
        )
        self.plan_view.set_selected(point, target.heading, arrow_length_m=0.25)
        self.plan_view.focus((point.x - 3, point.x + 3), (point.y - 2, point.y + 2), padding=0)
        self.preview.overlay = f"{target.label} h{target.heading}  ({point.x:.2f}, {point.y:.2f}) m"
        if self.model.readings_point != target.label:
            self.model.readings = []
            self.model.readings_point = target.label
            self._update_position()
        if self._thumbs_point != target.label:
            self._fill_thumbs(target.label)
        if self.walker is not None:
            self.walker.go_to(point.position, heading_yaw(target.heading))

    # -- devices -----------------------------------------------------------------------------
    def start_devices(self) -> None:
        """Start the preview (and the virtual operator in demo mode) once the devices are open."""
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
        target = self.model.target
        if target is not None and not self.model.readings and self.devices.get("rangefinder") is not None:
            self.measure()

    def _update_attitude(self) -> None:
        phone = self.devices.get("phone") if hasattr(self.devices, "get") else None
        target = self.model.target
        if phone is None:
            return
        hold = self.quality_settings().hold_window_s
        try:
            estimate = phone.attitude_at(self.devices.clock() - hold / 2, hold)
        except SurveyorError:
            self.heading_label.setText("no phone data")
            self._colour(self.heading_label, "fail")
            return
        self.devices.last_attitude = estimate.R_wc
        yaw, pitch, roll = yaw_pitch_roll(estimate.R_wc)
        s = self.context.settings.value
        if target is not None:
            error = heading_error_deg(yaw, target.heading)
            turn = (
                ""
                if abs(error) <= s.heading_tolerance_deg
                else (" → turn right" if error > 0 else " → turn left")
            )
            self.heading_label.setText(
                f"{math.degrees(yaw) % 360:.1f}° (target "
                f"{math.degrees(heading_yaw(target.heading)):.0f}°, {error:+.1f}°){turn}"
            )
            self._colour(self.heading_label, "pass" if abs(error) <= s.heading_tolerance_deg else "fail")
        tilt_ok = max(abs(math.degrees(pitch)), abs(math.degrees(roll))) <= s.tilt_tolerance_deg
        self.tilt_label.setText(f"{math.degrees(pitch):+.1f}° / {math.degrees(roll):+.1f}°")
        self._colour(self.tilt_label, "pass" if tilt_ok else "warn")
        spread = math.degrees(estimate.spread_rad)
        self.hold_label.setText(
            f"{spread:.2f}° over {hold:.1f} s" + (" — hold still" if estimate.hold_still else "")
        )
        self._colour(self.hold_label, "warn" if estimate.hold_still else "pass")

    @staticmethod
    def _colour(label: QLabel, verdict: str) -> None:
        label.setStyleSheet(f"background: {VERDICT_COLOURS[verdict]}; color: black")

    # -- position ------------------------------------------------------------------------------
    def measure(self) -> None:
        """Measure the distances the plan suggests (virtual: aimed automatically), off the GUI thread."""
        target = self.model.target
        rangefinder = self.devices.get("rangefinder") if hasattr(self.devices, "get") else None
        references = getattr(self.devices, "references", None)
        if target is None or rangefinder is None or references is None:
            self.error("Rangefinder", "no rangefinder or no reference planes for this floor")
            return
        suggestions = suggested_readings(self.point(target.label).position, references)
        operator = getattr(self.devices, "operator", None)
        self.measure_runner.submit(
            jobs.measure_readings,
            rangefinder,
            suggestions,
            rangefinder_aimer(operator) if operator is not None else None,
            name="measuring",
        )

    def _on_readings(self, readings: list) -> None:
        target = self.model.target
        if target is None:
            return
        self.model.readings = readings
        self.model.readings_point = target.label
        self._update_position()

    def _update_position(self) -> None:
        target = self.model.target
        references = getattr(self.devices, "references", None)
        if target is None or references is None:
            self.readings_label.setText("no reference planes for this floor: the planned position is used")
            self.position_label.setText("–")
            return
        readings = self.model.readings
        if not readings:
            self.readings_label.setText("not measured yet — press M")
            self.position_label.setText("planned position only")
            self._colour(self.position_label, "warn")
            return
        unit = self.context.settings.value.length_unit
        self.readings_label.setText(
            "; ".join(f"{r.direction} to {r.plane}: {format_length(r.distance_m, unit)}" for r in readings)
        )
        try:
            fix = position_from_readings(readings, references, planned=self.point(target.label).position)
        except UserInputError as error:
            self.position_label.setText(str(error))
            self._colour(self.position_label, "fail")
            return
        p = fix.position
        self.position_label.setText(
            f"x {format_length(p[0], unit)}, y {format_length(p[1], unit)}, z {format_length(p[2], unit)} — "
            f"{100 * fix.horizontal_deviation_m:.1f} cm from the plan "
            f"(±{1000 * fix.uncertainty_m:.1f} mm)"
        )
        verdicts = [fix.check().verdict, check_position(fix.deviation_m, self.quality_settings()).verdict]
        self._colour(self.position_label, str(worst(verdicts)))

    # -- shutter ---------------------------------------------------------------------------------
    def shoot(self) -> None:
        """Take the shot of the current target (worker), then commit it (main thread)."""
        target = self.model.target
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
        settings = self.quality_settings()
        self.runner.submit(
            jobs.take_shot,
            camera,
            self.devices.get("phone"),
            target,
            self.point(target.label).position,
            list(self.model.readings),
            getattr(self.devices, "references", None),
            settings,
            hold_window_s=settings.hold_window_s,
            phone_url=self.devices.url_for("phone"),
            name=f"shot {target.label} h{target.heading}",
        )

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

    def _on_shot(self, shot: jobs.Shot) -> None:
        from db import NewCapture

        target = self.model.target
        self._show_quality(shot)
        if shot.attitude is None:
            self.error(
                "Capture", "no phone attitude at the shutter: the shot cannot be labelled; check the phone"
            )
            return
        try:
            store = self.project.require()
            name = f"{target.label}_h{target.heading}.jpg"
            attempt = 1
            while store.capture_by_name(name) is not None:
                attempt += 1
                name = f"{target.label}_h{target.heading}_r{attempt}.jpg"
            capture_id = self.project.add_capture(
                NewCapture(
                    name=name,
                    image=shot.encoded,
                    camera_id=self._ensure_camera(),
                    position=shot.fix.position,
                    rotation_wc=shot.attitude.R_wc,
                    role="reference",
                    floor_id=self.project.floor_id,
                    point_label=target.label,
                    heading=target.heading,
                    rangefinder=shot.fix.to_dict(),
                    quality=shot.quality.to_dict(),
                    source=self.devices.url_for("camera"),
                    sensor_samples=shot.samples,
                )
            )
        except (UserInputError, OSError) as error:
            self.error("Capture not stored", error)
            return
        self.model.last = target
        self.model.shots += 1
        log.info("captured %s: %s", name, shot.quality.verdict)
        self._refresh_done()
        self._set_thumb(target.heading, shot.image, str(shot.quality.verdict))
        if self.model.walk is not None:
            self.model.target = self.model.walk.advance(self.model.done)
        self._target_changed()
        self.committed.emit(capture_id)

    def _show_quality(self, shot: jobs.Shot) -> None:
        verdict = str(shot.quality.verdict)
        reasons = ", ".join(shot.quality.reasons)
        self.verdict_label.setText(
            f"{verdict.upper()}" + (f": {reasons}" if reasons else " — all checks passed")
        )
        self._colour(self.verdict_label, verdict)
        rows = "".join(
            f"<tr><td style='background:{VERDICT_COLOURS[str(c.verdict)]}; color:black'>"
            f"&nbsp;{html.escape(c.name)}&nbsp;</td><td>&nbsp;{html.escape(c.message)}</td></tr>"
            for c in shot.quality.checks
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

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
field + Enter adds a reading (a keyboard-mode rangefinder types the same), Esc leaves the field.
Every shutter press gets an answer on screen (accepted, or refused and why; refusals are logged).
The panels are in :mod:`surveyor.ui.tabs.capture_panels`; this module is the controller.
"""

from __future__ import annotations

import contextlib
import logging
import math

import numpy as np
from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtGui import QKeySequence, QShortcut
from PySide6.QtWidgets import QHBoxLayout, QLabel, QSplitter, QToolButton, QVBoxLayout, QWidget

from surveyor.errors import SurveyorError, UserInputError
from surveyor.qt.worker import TaskRunner
from surveyor.survey.coverage import CaptureSummary
from surveyor.survey.plan import heading_yaw
from surveyor.survey.position import FloorReferences
from surveyor.survey.quality import QualitySettings
from surveyor.survey.session import CaptureSession, resume_done
from surveyor.survey.walk import Target
from surveyor.ui import jobs
from surveyor.ui.context import AppContext
from surveyor.ui.images import thumbnail_pixmap, to_pixmap
from surveyor.ui.messages import ask
from surveyor.ui.plan_view import PlanView
from surveyor.ui.preview import LivePreview, PreviewWidget
from surveyor.ui.tabs.base import Tab, vertical_scroll
from surveyor.ui.tabs.capture_delete import ShotDeleter
from surveyor.ui.tabs.capture_panels import (
    AttitudeDetails,
    ChecksTable,
    KeyReadouts,
    PositionDetails,
    ShutterButtons,
    ThumbStrip,
    colour,
)
from surveyor.ui.tabs.capture_position import PositionController
from surveyor.ui.undo import RetakeShot
from surveyor.ui.virtual_operator import VirtualWalker
from surveyor.workflows.capture import commit_capture, retake
from surveyor.workflows.coverage import capture_summaries, floor_coverage

log = logging.getLogger(__name__)

#: Readings belong to the point (they are dropped when the target moves to another point) and a
#: point's 8 headings take minutes: their age alone says little, so it only warns after this long.
READING_AGE_WARN_S = 600.0
READING_AGE_FAIL_S = 3600.0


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
        self.walker: VirtualWalker | None = None
        self.camera_id: int | None = None
        self._thumbs_point: str | None = None

        self.preview = PreviewWidget()
        self.live = LivePreview(self.preview, self)
        self.live.new_frame.connect(self._on_frame)
        self.strip = ThumbStrip()
        self.readouts = KeyReadouts()
        self.attitude = AttitudeDetails()
        self.position = PositionDetails()
        self.checks = ChecksTable()
        self.buttons = ShutterButtons()
        self.plan_view = PlanView(title="Click a point to shoot it")
        self.plan_view.setMinimumHeight(120)
        self.plan_view.clicked.connect(self._on_plan_click)
        self.confirm = lambda text: ask(self, text)
        self.deleter = ShotDeleter(self, self.strip, self._captures_edited)
        self._lay_out()
        self.positioning = PositionController(self, self.position, self.readouts.position)
        self._connect_keys()

        self.runner.succeeded.connect(self._on_shot)
        self.runner.failed.connect(self._on_shot_failed)
        self.project.points_changed.connect(self.reload)
        self.project.changed.connect(self._project_changed)
        self.project.cameras_changed.connect(self._cameras_changed)
        self.devices.pressed.connect(self._on_remote)
        self.devices.started.connect(self.start_devices)
        self._attitude_timer = QTimer(self)
        self._attitude_timer.setInterval(150)
        self._attitude_timer.timeout.connect(self._update_attitude)
        self._attitude_timer.start()
        self.reload()

    def _lay_out(self) -> None:
        details = QWidget()
        details_layout = QVBoxLayout(details)
        details_layout.setContentsMargins(0, 0, 0, 0)
        for widget in (self.attitude, self.position, QLabel("Checks of the last shot"), self.checks):
            details_layout.addWidget(widget)
        details_layout.addStretch(1)
        scroll = vertical_scroll(details, "captureDetails")
        side = QWidget()
        side.setMinimumWidth(300)
        side.setMaximumWidth(460)
        side_layout = QVBoxLayout(side)
        side_layout.setContentsMargins(0, 0, 0, 0)
        side_layout.addWidget(self.readouts)
        side_layout.addWidget(self.buttons)
        side_layout.addWidget(scroll, 1)
        left = QWidget()
        left_layout = QVBoxLayout(left)
        left_layout.setContentsMargins(0, 0, 0, 0)
        left_split = QSplitter(Qt.Orientation.Vertical)
        left_split.addWidget(self.preview)
        left_split.addWidget(self.plan_view)
        left_split.setSizes([560, 220])
        left_layout.addWidget(left_split, 1)
        strip_row = QHBoxLayout()
        strip_row.addWidget(QLabel("This point's 8 headings (border: green good, orange warn, red fail; "
                                   "click to select)"), 1)
        delete_button = QToolButton(objectName="deleteShotButton")
        delete_button.setDefaultAction(self.deleter.action)
        strip_row.addWidget(delete_button)
        left_layout.addLayout(strip_row)
        left_layout.addWidget(self.strip)
        splitter = QSplitter(Qt.Orientation.Horizontal)
        splitter.addWidget(left)
        splitter.addWidget(side)
        splitter.setStretchFactor(0, 1)
        splitter.setSizes([900, 400])
        QVBoxLayout(self).addWidget(splitter)
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)

    def _connect_keys(self) -> None:
        self.buttons.shoot.clicked.connect(lambda: self.shoot())
        self.buttons.force.clicked.connect(self.shoot_anyway)
        self.buttons.retake.clicked.connect(self.retake)
        self.buttons.skip.clicked.connect(self.skip)
        self.position.reading_edit.escaped.connect(self.setFocus)
        for key, slot in (
            ("Space", lambda: self.shoot()),
            ("Shift+Space", self.shoot_anyway),
            ("R", self.retake),
            ("N", self.skip),
        ):
            shortcut = QShortcut(QKeySequence(key), self)
            shortcut.setContext(Qt.ShortcutContext.WidgetWithChildrenShortcut)
            shortcut.activated.connect(slot)
        # A Bluetooth shutter remote types Volume Up or Enter: forwarded to the ``keys:`` trigger,
        # which debounces them and reports a press (→ shoot). In the distance field Enter is the
        # reading's (the field takes it before any shortcut).
        for key, name in (
            (Qt.Key.Key_VolumeUp, "Volume Up"),
            (Qt.Key.Key_Return, "Return"),
            (Qt.Key.Key_Enter, "Enter"),
        ):
            shortcut = QShortcut(QKeySequence(key), self)
            shortcut.setContext(Qt.ShortcutContext.WidgetWithChildrenShortcut)
            shortcut.activated.connect(lambda n=name: self._remote_key(n))

    # -- settings ------------------------------------------------------------------------
    def quality_settings(self) -> QualitySettings:
        """Shutter thresholds from the user's tolerances (warn at the tolerance, fail at twice it)."""
        s = self.context.settings.value
        model = self.devices.camera_model
        working = min(912, model.width) if model is not None else 912  # never upsample small stills
        return QualitySettings(
            rangefinder_age_warn_s=READING_AGE_WARN_S,
            rangefinder_age_fail_s=READING_AGE_FAIL_S,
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
        return self.project.references(default=self.devices.references)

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
        if previous is None or self.session is None:
            self._clear_shot()

    def _summaries(self) -> list[CaptureSummary]:
        store = self.project.store
        return [] if store is None else capture_summaries(store, self.project.floor_id)

    def _refresh_progress(self) -> None:
        store = self.project.store
        if store is None:
            self.readouts.progress.setText("no project")
            return
        self.readouts.progress.setText(floor_coverage(store, self.project.floor_id).report.summary())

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
        """Go back to the last shot's target: the next shot replaces its reference (the project
        file keeps the old one as history only)."""
        if self.session is None or self.last is None or not self.project.is_open:
            self._shutter("retake refused: no shot taken yet in this session", "fail")
            return
        planned = retake(
            self.project.store, self.session, self.last.label, self.last.heading, self.project.floor_id
        )
        replaced = planned.replaces.name if planned.replaces is not None else "nothing stored yet"
        self._shutter(
            f"retake {self.last.label} h{self.last.heading}: the next shot replaces {replaced}", "warn"
        )
        self._target_changed()

    def _remote_key(self, name: str) -> None:
        """A remote's key typed into the window: the ``keys:`` trigger debounces it; its press
        arrives as ``DeviceHub.pressed`` → :meth:`_on_remote`."""
        if not self.devices.press(name):
            self._shutter(f"{name}: ignored (a bounce of the last press, or no keyboard trigger)", "warn")

    def _on_remote(self, key: str) -> None:
        self.shoot(source=f"remote ({key})")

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
            self.readouts.target.setText(
                "Survey complete ✔" if done else "No grid points: lay them out first"
            )
            self.plan_view.set_selected(None)
            self.preview.overlay = self.readouts.target.text()
            self.positioning.fill_planes()  # the position labels keep the last shot's
            return
        point = self.session.point
        self.readouts.target.setText(
            f"Point {target.label} · heading {target.heading} "
            f"({math.degrees(heading_yaw(target.heading)):.0f}°)"
        )
        self.plan_view.set_selected(point, target.heading, arrow_length_m=0.25)
        self.plan_view.focus((point.x - 3, point.x + 3), (point.y - 2, point.y + 2), padding=0)
        self.preview.overlay = f"{target.label} h{target.heading}  ({point.x:.2f}, {point.y:.2f}) m"
        self.positioning.fill_planes()
        self.positioning.update()
        if self._thumbs_point != target.label:
            self._fill_thumbs(target.label)
        if self.walker is not None:
            self.walker.go_to(point.position, heading_yaw(target.heading))

    # -- devices -----------------------------------------------------------------------------
    def start_devices(self) -> None:
        """Start the preview (and the virtual operator in demo mode) once the devices are open."""
        self.reload()  # the rangefinder (and in the demo the building's planes) may be new
        camera = self.devices.get("camera")
        if camera is not None and self.options_preview():
            self.live.start(camera, self.context.settings.value.preview_fps)
        operator = self.devices.operator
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
            self.positioning.measure()

    def _rangefinder(self):
        return self.devices.get("rangefinder")

    def _phone_attitude(self, phone, t: float):
        """The phone's attitude over the hold window ending at ``t``, fed to the session; the
        reading is timed by the phone's newest sample (so a silent phone ages)."""
        hold = self.session.settings.hold_window_s
        estimate = phone.attitude_at(t - hold / 2, hold)
        return self.session.add_attitude(estimate.R_wc, min(t, phone.newest_t()), estimate.spread_rad)

    def _update_attitude(self) -> None:
        phone = self.devices.get("phone")
        if phone is None or self.session is None:
            return
        try:
            attitude = self._phone_attitude(phone, self.devices.clock())
        except SurveyorError:
            self.readouts.heading.setText("no phone data")
            colour(self.readouts.heading, "fail")
            return
        self.devices.last_attitude = attitude.R_wc
        live = self.session.live()
        settings = self.session.settings
        if live.target is not None:
            error = live.heading_error_deg
            on_target = str(live.heading_verdict) == "pass"
            turn = "" if on_target else (" → turn right" if error > 0 else " → turn left")
            self.readouts.heading.setText(
                f"{live.yaw_deg % 360:.1f}° (target {live.target_yaw_deg:.0f}°, {error:+.1f}°){turn}"
            )
            colour(self.readouts.heading, "pass" if on_target else "fail")
        tilt = max(abs(live.pitch_deg), abs(live.roll_deg))
        self.attitude.tilt.setText(f"{live.pitch_deg:+.1f}° / {live.roll_deg:+.1f}°")
        colour(self.attitude.tilt, "pass" if tilt <= settings.level_warn_deg else "warn")
        steady = live.steadiness_deg <= settings.steadiness_warn_deg
        self.attitude.hold.setText(
            f"{live.steadiness_deg:.2f}° over {settings.hold_window_s:.1f} s"
            + ("" if steady else " — hold still")
        )
        colour(self.attitude.hold, "pass" if steady else "warn")
        if live.rangefinder_age_s is not None:
            self.positioning.show_readings()

    # -- shutter ---------------------------------------------------------------------------------
    def _shutter(self, text: str, state: str) -> None:
        """Answer a shutter press on screen; a refusal is also logged."""
        self.readouts.show_shutter(text, state)
        if state == "fail":
            log.warning("shutter: %s", text)

    def _refusal(self) -> str | None:
        """Why a shot cannot be taken now (``None`` when it can)."""
        if self.session is None:
            return "no grid points: lay them out in Site & plan"
        if self.target is None:
            return "nothing left to shoot: every target is done"
        if self.devices.get("camera") is None:
            return "the camera is not connected (Tools ▸ Reconnect devices)"
        if not self.project.is_open:
            return "open or create a project first (File ▸ New project…)"
        if self.runner.is_running():
            return "the previous shot is still being taken"
        return None

    def shoot(self, force: bool = False, source: str = "key") -> None:
        """Take the still of the current target (worker), then let the session check and commit it
        (main thread); with ``force`` a shot that fails a check is stored anyway. Every press is
        answered: accepted, or refused with the reason."""
        refusal = self._refusal()
        if refusal is not None:
            self._shutter(f"press by {source} refused: {refusal}", "fail")
            return
        target = self.target
        self._force = force
        self.session.settings = self.quality_settings()  # the tolerances may have changed
        self._shutter(f"press by {source} accepted: shooting {target.label} h{target.heading}…", "pass")
        self.runner.submit(
            jobs.take_still,
            self.devices.get("camera"),
            self.devices.get("phone"),
            self.session.settings.hold_window_s,
            phone_url=self.devices.url_for("phone"),
            name=f"shot {target.label} h{target.heading}",
        )

    def shoot_anyway(self) -> None:
        self.shoot(force=True)

    def _on_shot_failed(self, error: BaseException) -> None:
        self._shutter(f"the camera failed: {error}", "fail")
        self.error("Capture", error)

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

    def _on_shot(self, still: jobs.Still) -> None:
        if self.session is None or self.target is None:
            return
        phone = self.devices.get("phone")
        try:
            if phone is not None:
                self._phone_attitude(phone, still.timestamp)
        except SurveyorError:
            pass  # no attitude: the session refuses to label the shot and says so
        try:
            outcome = commit_capture(
                self.project.require(),
                self.session,
                still.image,
                camera_id=self._ensure_camera(),
                now=still.timestamp,
                force=self._force,
                floor_id=self.project.floor_id,
                source=self.devices.url_for("camera"),
                samples=still.samples,
            )
        except (UserInputError, OSError) as error:
            self._shutter(f"not stored: {error}", "fail")
            self.error("Capture not stored", error)
            return
        self._show_quality(outcome.assessment.report, stored=outcome.stored)
        if not outcome.stored:
            self._shutter(f"refused by the checks: {', '.join(outcome.assessment.report.reasons)}", "fail")
            return
        record = outcome.record
        self.project.capture_committed(outcome.capture_id)
        self._shutter(f"stored {record.name} ({record.verdict})", "pass")
        self.last = Target(record.point_label, record.heading)
        self.shots += 1
        log.info("captured %s: %s", record.name, record.verdict)
        self._refresh_progress()
        self.strip.set_thumb(record.heading, to_pixmap(record.image), str(record.verdict), outcome.capture_id)
        self._retake_undoable(outcome.capture_id)
        self._target_changed()
        self.committed.emit(outcome.capture_id)

    def _retake_undoable(self, capture_id: int) -> None:
        """A shot that replaced a reference goes on the undo stack (Ctrl+Z: the old one is back)."""
        replaced = self.project.store.retaken(capture_id)
        if replaced:
            new = self.project.store.capture(capture_id)
            text = f"retake {new.point_label} h{new.heading}"
            self.context.undo.push(
                RetakeShot(self.project, replaced[-1].id, capture_id, text, self.error, self._refill_thumbs)
            )

    def _refill_thumbs(self) -> None:
        if self._thumbs_point is not None:
            self._fill_thumbs(self._thumbs_point)

    def _captures_edited(self) -> None:
        """A capture was deleted or restored: the done targets, the strip and the progress follow."""
        self.reload()
        self._refill_thumbs()

    def _show_quality(self, report, *, stored: bool) -> None:
        verdict = str(report.verdict)
        reasons = ", ".join(report.reasons)
        text = verdict.upper() + (f": {reasons}" if reasons else " — all checks passed")
        if not stored:
            text += " — NOT stored: fix it and shoot again, or Capture anyway (Shift+Space)"
        self.readouts.verdict.setText(text)
        colour(self.readouts.verdict, verdict)
        self.checks.show_checks(report.checks)

    def _clear_shot(self) -> None:
        """No last shot on screen (another project, or no plan)."""
        self.readouts.verdict.setText("no shot yet")
        colour(self.readouts.verdict, "idle")
        self.readouts.show_shutter("shutter: ready", "idle")
        self.checks.clear()

    # -- thumbnails -------------------------------------------------------------------------
    def _fill_thumbs(self, label: str) -> None:
        if self._thumbs_point != label:
            self.strip.select(None)
        self._thumbs_point = label
        latest = {}
        for capture in self.project.captures_at(label):
            if capture.heading is not None:
                latest[capture.heading] = capture
        for h in self.strip.thumbs:
            capture = latest.get(h)
            if capture is None:
                self.strip.set_missing(h)
            else:
                pixmap = thumbnail_pixmap(self.project.store, capture.id)
                self.strip.set_thumb(h, pixmap, str(capture.quality.get("verdict", "pass")), capture.id)

    # -- life cycle -------------------------------------------------------------------------
    def runners(self) -> list[TaskRunner]:
        return [self.runner, self.positioning.runner]

    def shutdown(self) -> None:
        self._attitude_timer.stop()
        if self.walker is not None:
            self.walker.stop()
        self.live.stop()

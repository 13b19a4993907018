"""Cameras of the project and their calibrations; the active one is marked and can be changed."""

from __future__ import annotations

import logging

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QDialog,
    QDialogButtonBox,
    QLabel,
    QPushButton,
    QTreeWidget,
    QTreeWidgetItem,
    QVBoxLayout,
    QWidget,
)

from surveyor.errors import UserInputError
from surveyor.ui.messages import show_error

log = logging.getLogger(__name__)


class CamerasDialog(QDialog):
    """A tree: camera → its calibrations (date, RMS, accepted); ★ marks the active calibration."""

    #: A calibration was made active.
    activated = Signal()

    def __init__(self, store, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setObjectName("camerasDialog")
        self.setWindowTitle("Cameras and calibrations")
        self.resize(720, 360)
        self.store = store
        self.tree = QTreeWidget(objectName="cameraTree")
        self.tree.setHeaderLabels(["camera / calibration", "size (px)", "fx, fy (px)", "RMS (px)", "status"])
        self.hint = QLabel("Select a calibration and press “Make active” to use it for new captures.")
        self.hint.setWordWrap(True)
        self.make_active = QPushButton("Make active", objectName="makeActive")
        self.make_active.clicked.connect(self._make_active)
        buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Close)
        buttons.rejected.connect(self.reject)
        layout = QVBoxLayout(self)
        layout.addWidget(self.tree)
        layout.addWidget(self.hint)
        layout.addWidget(self.make_active)
        layout.addWidget(buttons)
        self.fill()

    def fill(self) -> None:
        self.tree.clear()
        for record in self.store.cameras():
            cam = record.camera
            top = QTreeWidgetItem(
                [
                    record.name,
                    f"{cam.width}×{cam.height}",
                    f"{cam.fx:.1f}, {cam.fy:.1f}",
                    "",
                    record.device_url or "",
                ]
            )
            self.tree.addTopLevelItem(top)
            active_calibration = self.store.active_calibration(record.id)
            active_id = None if active_calibration is None else active_calibration.id
            for calibration in self.store.calibrations(record.id):
                c = calibration.camera
                active = calibration.id == active_id
                rms = "" if calibration.rms is None else f"{calibration.rms:.3f}"
                status = ("★ active" if active else "") + (" · accepted" if calibration.accepted else "")
                item = QTreeWidgetItem(
                    [
                        f"calibration {calibration.id} ({calibration.created_at[:16]})",
                        f"{c.width}×{c.height}",
                        f"{c.fx:.1f}, {c.fy:.1f}",
                        rms,
                        status,
                    ]
                )
                item.setData(0, Qt.ItemDataRole.UserRole, (record.id, calibration.id))
                top.addChild(item)
            top.setExpanded(True)
        for col in range(self.tree.columnCount()):
            self.tree.resizeColumnToContents(col)

    def _make_active(self) -> None:
        item = self.tree.currentItem()
        ids = None if item is None else item.data(0, Qt.ItemDataRole.UserRole)
        if not ids:
            show_error(self, "Active calibration", "select a calibration (below its camera) first")
            return
        try:
            self.store.set_active_calibration(*ids)
        except UserInputError as error:
            show_error(self, "Active calibration", error)
            return
        self.activated.emit()
        log.info("camera %d now uses calibration %d", *ids)
        self.fill()

"""The settings dialog: edits a copy of :class:`AppSettings`; OK validates and hands it back."""

from __future__ import annotations

import dataclasses

from PySide6.QtCore import Signal
from PySide6.QtWidgets import (
    QComboBox,
    QDialog,
    QDialogButtonBox,
    QDoubleSpinBox,
    QFormLayout,
    QGroupBox,
    QLabel,
    QLineEdit,
    QVBoxLayout,
    QWidget,
)

from surveyor.errors import UserInputError
from surveyor.ui.settings import AppSettings
from surveyor.workflows.distributed import parse_cluster

# (field, label, minimum, maximum, decimals, suffix) of the numeric settings.
_NUMBERS = (
    ("heading_tolerance_deg", "Heading tolerance", 0.1, 45.0, 1, " °"),
    ("tilt_tolerance_deg", "Tilt tolerance", 0.1, 45.0, 1, " °"),
    ("position_tolerance_m", "Position tolerance", 0.001, 2.0, 3, " m"),
    ("declination_deg", "Magnetic declination (east +)", -180.0, 180.0, 2, " °"),
    ("preview_fps", "Preview frame rate", 1.0, 60.0, 0, " fps"),
)
_URLS = (
    ("camera_url", "Camera"),
    ("rangefinder_url", "Rangefinder"),
    ("phone_url", "Phone attitude"),
    ("trigger_url", "Shutter remote"),
)


class SettingsDialog(QDialog):
    """Devices by URL, tolerances, declination and units.

    Emits :attr:`accepted_settings` with a new, validated :class:`AppSettings` on OK; Cancel
    leaves the caller's settings untouched (the dialog only ever edits a copy).
    """

    accepted_settings = Signal(object)

    def __init__(self, settings: AppSettings, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setObjectName("settingsDialog")
        self.setWindowTitle("Settings")
        self._original = settings
        layout = QVBoxLayout(self)

        devices = QGroupBox("Devices (URL; virtual: uses the virtual building)")
        device_form = QFormLayout(devices)
        self.url_edits: dict[str, QLineEdit] = {}
        for name, label in _URLS:
            edit = QLineEdit(getattr(settings, name))
            edit.setObjectName(name)
            edit.setPlaceholderText("virtual:  |  serial:///dev/rfcomm0?protocol=…  |  opencv:0")
            device_form.addRow(label, edit)
            self.url_edits[name] = edit
        layout.addWidget(devices)

        survey = QGroupBox("Survey")
        survey_form = QFormLayout(survey)
        self.number_edits: dict[str, QDoubleSpinBox] = {}
        for name, label, low, high, decimals, suffix in _NUMBERS:
            spin = QDoubleSpinBox()
            spin.setObjectName(name)
            spin.setRange(low, high)
            spin.setDecimals(decimals)
            spin.setSuffix(suffix)
            spin.setValue(getattr(settings, name))
            survey_form.addRow(label, spin)
            self.number_edits[name] = spin
        self.unit = QComboBox()
        self.unit.setObjectName("length_unit")
        self.unit.addItems(["m", "mm"])
        self.unit.setCurrentText(settings.length_unit)
        survey_form.addRow("Show lengths in", self.unit)
        layout.addWidget(survey)

        batch = QGroupBox("Batch work (the localizability check; docs/cluster.md)")
        batch_form = QFormLayout(batch)
        self.cluster = QLineEdit(settings.cluster)
        self.cluster.setObjectName("cluster")
        self.cluster.setPlaceholderText("empty: here  |  2: local Dask workers  |  tcp://HOST:8786")
        batch_form.addRow("Run on", self.cluster)
        layout.addWidget(batch)

        self.message = QLabel()
        self.message.setStyleSheet("color: #b00000")
        self.message.setWordWrap(True)
        layout.addWidget(self.message)
        standard = QDialogButtonBox.StandardButton
        buttons = QDialogButtonBox(standard.Ok | standard.Cancel)
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        layout.addWidget(buttons)

    def edited(self) -> AppSettings:
        """The settings as currently shown (validated)."""
        values = {name: edit.text().strip() for name, edit in self.url_edits.items()}
        values.update({name: spin.value() for name, spin in self.number_edits.items()})
        values["length_unit"] = self.unit.currentText()
        values["cluster"] = self.cluster.text().strip()
        parse_cluster(values["cluster"])  # a bad address, or Dask missing: said here, not at the check
        settings = dataclasses.replace(self._original, **values)
        for name, label in _URLS:
            if not values[name]:
                raise UserInputError(f"{label} URL is empty (use virtual: for the virtual device)")
        settings.validate()
        return settings

    def accept(self) -> None:
        try:
            settings = self.edited()
        except UserInputError as error:
            self.message.setText(str(error))
            return
        self.accepted_settings.emit(settings)
        super().accept()

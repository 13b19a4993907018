"""The keyboard shortcuts, listed once: the Help ▸ Keyboard shortcuts dialog shows this table."""

from __future__ import annotations

from PySide6.QtWidgets import (
    QDialog,
    QDialogButtonBox,
    QHeaderView,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

#: ``(key, where, action)``, in the order a survey goes.
SHORTCUTS = (
    ("Space", "Capture", "shoot the target (the Bluetooth shutter remote does the same)"),
    ("Shift+Space", "Capture", "capture anyway (store a shot whose checks fail)"),
    ("R / N / M", "Capture", "retake the last shot / skip the target / measure the position"),
    ("Del", "Capture", "delete the selected shot (click its thumbnail; asks first; Ctrl+Z restores it)"),
    ("Enter", "Capture, distance field", "add the typed distance (never a shutter press there)"),
    ("Esc", "Capture, distance field", "leave the field (Space, R, N shoot, retake, skip again)"),
    ("S / A", "Site & plan", "select tool / add-point tool"),
    ("Del", "Site & plan", "remove the highlighted table row (asks first; Ctrl+Z brings it back)"),
    ("Ctrl+Z / Ctrl+Shift+Z", "everywhere", "undo / redo plan edits, point deletes, retakes, shot deletes"),
    ("Alt+1…5", "everywhere", "switch tabs"),
    ("Ctrl+R", "Coverage", "run the localizability check"),
    ("Ctrl+L", "Localization", "localize the queries"),
    ("Ctrl+N / Ctrl+O / Ctrl+Shift+S / Ctrl+W", "everywhere", "new / open / save as / close project"),
    ("Ctrl+,", "everywhere", "settings"),
    ("Ctrl+K / Ctrl+D", "everywhere", "calibration wizard / reconnect devices"),
    ("F1", "everywhere", "this list"),
)


class ShortcutsDialog(QDialog):
    """A read-only table of :data:`SHORTCUTS`."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setObjectName("shortcutsDialog")
        self.setWindowTitle("Keyboard shortcuts")
        table = QTableWidget(len(SHORTCUTS), 3, self)
        table.setObjectName("shortcutTable")
        table.setHorizontalHeaderLabels(["key", "where", "action"])
        table.verticalHeader().setVisible(False)
        table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        for row, values in enumerate(SHORTCUTS):
            for column, text in enumerate(values):
                table.setItem(row, column, QTableWidgetItem(text))
        table.resizeColumnsToContents()
        table.horizontalHeader().setSectionResizeMode(2, QHeaderView.ResizeMode.Stretch)
        buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Close)
        buttons.rejected.connect(self.reject)
        layout = QVBoxLayout(self)
        layout.addWidget(table)
        layout.addWidget(buttons)
        self.resize(760, 480)


def show_shortcuts(parent: QWidget | None) -> ShortcutsDialog:
    dialog = ShortcutsDialog(parent)
    dialog.open()
    return dialog

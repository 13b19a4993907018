"""The batch-work setting: checked in the settings dialog, passed by the Coverage tab to its job."""

from __future__ import annotations

import pytest


def test_settings_dialog_checks_the_cluster_line(window, qtbot, tmp_path):
    pytest.importorskip("distributed")
    from surveyor.ui.settings import SettingsStore
    from surveyor.ui.settings_dialog import SettingsDialog

    dialog = SettingsDialog(window.context.settings.value, window)
    qtbot.addWidget(dialog)
    dialog.accepted_settings.connect(window._apply_settings)
    assert dialog.cluster.text() == ""  # default: here, serially
    dialog.cluster.setText("10.0.0.5:8786")
    dialog.accept()
    assert "give an address like tcp://HOST:8786" in dialog.message.text()
    dialog.cluster.setText(" 2 ")
    dialog.accept()
    assert SettingsStore(tmp_path / "config").load().cluster == "2"


def test_coverage_check_job_gets_the_cluster_setting(window, tmp_path, monkeypatch):
    from surveyor.ui.tabs import coverage as coverage_module

    window.context.settings.value.cluster = "tcp://10.0.0.5:8786"
    assert window.create_project(tmp_path / "c.survey", demo_site=True)
    coverage = window.tab_by_name["coverageTab"]
    coverage.confirm = lambda text: True
    submitted: list[tuple] = []
    monkeypatch.setattr(coverage.runner, "submit", lambda fn, *args, **kwargs: submitted.append((fn, kwargs)))
    coverage.run_check()
    assert submitted and submitted[0][0] is coverage_module.run_check
    assert submitted[0][1]["cluster"] == "tcp://10.0.0.5:8786"

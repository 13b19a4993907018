"""The five survey tabs, each a small widget with its own model."""

from __future__ import annotations


def default_tabs():
    """``[(title, factory(context))]`` in the order a survey goes."""
    from surveyor.ui.tabs.capture import CaptureTab
    from surveyor.ui.tabs.coverage import CoverageTab
    from surveyor.ui.tabs.localization import LocalizationTab
    from surveyor.ui.tabs.sensors import SensorsTab
    from surveyor.ui.tabs.site import SiteTab

    return [
        ("Site && plan", SiteTab),
        ("Capture", CaptureTab),
        ("Sensors", SensorsTab),
        ("Coverage", CoverageTab),
        ("Localization", LocalizationTab),
    ]

"""The localization tab."""

from __future__ import annotations

from surveyor.ui.context import AppContext
from surveyor.ui.tabs.base import Tab


class LocalizationTab(Tab):
    def __init__(self, context: AppContext) -> None:
        super().__init__(context, "localizationTab")
